"""The base class every slice autoencoder implements."""

from __future__ import annotations

import torch
from torch import nn


class SliceAutoencoder(nn.Module):
    """Encodes a batch of 2D slices (N, V, H, W) in [0, 1] to a latent (N, C, H/f, W/f).

    V (``channels``) is 1 when each variable is coded on its own, as the paper, and K when
    the K variables are coded jointly (``model.joint``). H and W must be multiples of
    ``downsample`` (cvr pads slices to that). Subclasses define ``encoder`` and ``decoder``
    modules, ``downsample`` and their default ``latent_channels``.
    """

    preset: str = ""
    latent_channels: int = 0
    downsample: int = 1
    encoder: nn.Module
    decoder: nn.Module

    def __init__(self, channels: int = 1, latent_channels: int | None = None) -> None:
        super().__init__()
        self.channels = int(channels)
        self.default_latent_channels = type(self).latent_channels
        self.latent_channels = int(latent_channels or type(self).latent_channels)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder(x)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return self.decoder(latent)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decode(self.encode(x))

    def model_config(self) -> dict:
        """Plain JSON that rebuilds this model with ``build_model``."""
        config = {"preset": self.preset}
        if self.channels != 1:
            config["channels"] = self.channels
        if self.latent_channels != self.default_latent_channels:
            config["latent_channels"] = self.latent_channels
        return config


def glorot_init(module: nn.Module) -> None:
    """Keras's initialisation (the paper's framework): Glorot-uniform kernels, zero biases."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)
