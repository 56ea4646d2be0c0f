"""The paper's convolutional autoencoder, exactly as its Table 1.

S. Jain, W. Griffin, A. Godil, J. W. Bullard, J. Terrill, A. Varshney,
"Compressed Volume Rendering using Deep Learning", Table 1: all filters 3x3, stride 1,
ReLU after every convolution but the latent (Convolutional^E, no activation) and the
output (Convolutional^D, sigmoid). Three 2x2 max-pools and three 2x2 upsamplings, so the
latent is 4 channels at 1/8 x 1/8 of the slice: 1/16 of the values. With biases the
encoder has 99,036 parameters and the decoder 135,961. (``channels`` and
``latent_channels`` other than 1 and 4 change only the first and last convolutions of
each half, for joint coding of several variables; the defaults are Table 1.)

Weights start as Keras (the paper's framework) starts them: Glorot-uniform kernels and
zero biases. PyTorch's own default init leaves this 15-convolution ReLU stack stuck at
the mean for thousands of ADADELTA steps (measured: 9.9 dB after 1,000 steps against
17 dB with Glorot init on the default synthetic dataset).
"""

from __future__ import annotations

from torch import nn

from cvr.models.base import SliceAutoencoder, glorot_init
from cvr.models.registry import register_model


def _conv(cin: int, cout: int, activation: bool = True) -> list[nn.Module]:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, kernel_size=3, stride=1, padding=1)]
    if activation:
        layers.append(nn.ReLU(inplace=True))
    return layers


@register_model("jain2017")
class Jain2017(SliceAutoencoder):
    latent_channels = 4
    downsample = 8

    def __init__(self, channels: int = 1, latent_channels: int | None = None) -> None:
        super().__init__(channels, latent_channels)
        v, c = self.channels, self.latent_channels
        self.encoder = nn.Sequential(
            *_conv(v, 64), *_conv(64, 64),  # 1-2
            nn.MaxPool2d(2),  # 3
            *_conv(64, 64), *_conv(64, 32),  # 4-5
            nn.MaxPool2d(2),  # 6
            *_conv(32, 16), *_conv(16, 8),  # 7-8
            nn.MaxPool2d(2),  # 9
            *_conv(8, c, activation=False),  # 10: E, the compressed slice
        )  # fmt: skip
        self.decoder = nn.Sequential(
            *_conv(c, 8), *_conv(8, 16), *_conv(16, 32),  # 11-13
            nn.Upsample(scale_factor=2, mode="nearest"),  # 14
            *_conv(32, 64), *_conv(64, 64),  # 15-16
            nn.Upsample(scale_factor=2, mode="nearest"),  # 17
            *_conv(64, 64), *_conv(64, 64),  # 18-19
            nn.Upsample(scale_factor=2, mode="nearest"),  # 20
            *_conv(64, v, activation=False),  # 21: D, the reconstructed slice
            nn.Sigmoid(),
        )  # fmt: skip
        glorot_init(self)
