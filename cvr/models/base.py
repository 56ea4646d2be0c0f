"""The base class every slice autoencoder implements."""

from __future__ import annotations

import torch
from torch import nn


class SliceAutoencoder(nn.Module):
    """Encodes a batch of 2D slices (N, 1, H, W) in [0, 1] to a latent (N, C, H/f, W/f).

    H and W must be multiples of ``downsample`` (cvr pads slices to that). Subclasses
    define ``encoder`` and ``decoder`` modules and the class attributes below.
    """

    preset: str = ""
    latent_channels: int = 0
    downsample: int = 1
    encoder: nn.Module
    decoder: nn.Module

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder(x)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return self.decoder(latent)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decode(self.encode(x))

    def model_config(self) -> dict:
        """Plain JSON that rebuilds this model with ``build_model``."""
        return {"preset": self.preset}


def glorot_init(module: nn.Module) -> None:
    """Keras's initialisation (the paper's framework): Glorot-uniform kernels, zero biases."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)
