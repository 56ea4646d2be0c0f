"""Fast decoders: their width at low resolution, pixel-shuffle upsampling.

The paper's decoder spends most of its work at half resolution (two 64 -> 64 3x3
convolutions there: 18,400 of its 22,600 multiply-adds per output voxel). These keep
the 64 channels at 1/8 resolution, where a pixel stands for 64 output voxels, and go up by
sub-pixel convolution (PixelShuffle, Shi et al. 2016):

* ``shuffle``: x2 three times, halving the channels each time, no convolution at full
  resolution (the last one makes 4 channels at 1/2 that become the 2 x 2 output pixels);
  4,800 multiply-adds per voxel;
* ``block8``: everything at 1/8, then one convolution to 64 channels that become each
  latent pixel's 8 x 8 block of output: a learned block transform with 3 x 3 context;
  2,300 multiply-adds per voxel.

Their encoder is the paper's, and so is the latent (4 channels at 1/8 x 1/8), so the
latent bytes are the paper's and only the decoder differs.

* ``shuffle4``: for lower ratios, a latent 4 times larger: the paper's encoder without its
  last pool, so 4 channels at 1/4 x 1/4 (1/4 of the values, quantized and coded as the
  others); decoder as ``shuffle`` from 1/4 up, 9,700 multiply-adds per voxel. At equal
  bytes it trades a coarser quantization step for four times the spatial resolution, which
  sharp-edged fields need below about 30:1.
"""

from __future__ import annotations

from torch import nn

from cvr.models.base import SliceAutoencoder, glorot_init
from cvr.models.jain2017 import Jain2017, _conv
from cvr.models.registry import register_model


def _up(cin: int, cout: int) -> list[nn.Module]:
    """x2: a 3x3 convolution to 4 * cout channels, rearranged into 2 x 2 pixels."""
    return [nn.Conv2d(cin, 4 * cout, kernel_size=3, padding=1), nn.PixelShuffle(2), nn.ReLU(inplace=True)]


@register_model("shuffle")
class Shuffle(SliceAutoencoder):
    latent_channels = 4
    downsample = 8

    def __init__(self, channels: int = 1, latent_channels: int | None = None) -> None:
        super().__init__(channels, latent_channels)
        v, c = self.channels, self.latent_channels
        self.encoder = Jain2017(v, c).encoder
        self.decoder = nn.Sequential(
            *_conv(c, 64), *_conv(64, 64), *_conv(64, 64),  # 1/8
            *_up(64, 32), *_conv(32, 32),  # 1/4
            *_up(32, 16), *_conv(16, 16),  # 1/2
            nn.Conv2d(16, 4 * v, kernel_size=3, padding=1), nn.PixelShuffle(2),  # 1
            nn.Sigmoid(),
        )  # fmt: skip
        glorot_init(self.decoder)


@register_model("block8")
class Block8(SliceAutoencoder):
    latent_channels = 4
    downsample = 8

    def __init__(self, channels: int = 1, latent_channels: int | None = None) -> None:
        super().__init__(channels, latent_channels)
        v, c = self.channels, self.latent_channels
        self.encoder = Jain2017(v, c).encoder
        self.decoder = nn.Sequential(
            *_conv(c, 64), *_conv(64, 64), *_conv(64, 64), *_conv(64, 64),  # 1/8
            nn.Conv2d(64, 64 * v, kernel_size=3, padding=1), nn.PixelShuffle(8),  # each pixel: an 8 x 8 block
            nn.Sigmoid(),
        )  # fmt: skip
        glorot_init(self.decoder)


@register_model("shuffle4")
class Shuffle4(SliceAutoencoder):
    latent_channels = 4
    downsample = 4

    def __init__(self, channels: int = 1, latent_channels: int | None = None) -> None:
        super().__init__(channels, latent_channels)
        v, c = self.channels, self.latent_channels
        paper = list(Jain2017(v, c).encoder.children())
        self.encoder = nn.Sequential(*paper[:-2], paper[-1])  # without the third max-pool
        self.decoder = nn.Sequential(
            *_conv(c, 64), *_conv(64, 64),  # 1/4
            *_up(64, 32), *_conv(32, 32),  # 1/2
            nn.Conv2d(32, 4 * v, kernel_size=3, padding=1), nn.PixelShuffle(2),  # 1
            nn.Sigmoid(),
        )  # fmt: skip
        glorot_init(self)
