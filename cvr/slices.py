"""Slices along z: padded at the high end of y and x to a multiple of the model's stride,
and decoded from their latents (what decoding, rate control and error bounds all compute)."""

from __future__ import annotations

import numpy as np
import torch


def padding(y: int, x: int, multiple: int) -> tuple[int, int]:
    """Voxels added after the last row and column so both are multiples of ``multiple``."""
    return (-y) % multiple, (-x) % multiple


def pad(volume: np.ndarray, multiple: int) -> np.ndarray:
    """Edge-pad the last two axes (Y, X) of ``volume`` to multiples of ``multiple``."""
    py, px = padding(volume.shape[-2], volume.shape[-1], multiple)
    if py == 0 and px == 0:
        return volume
    widths = [(0, 0)] * (volume.ndim - 2) + [(0, py), (0, px)]
    return np.pad(volume, widths, mode="edge")


@torch.no_grad()
def predict_slices(decoder, latents: np.ndarray, device, y: int, x: int) -> np.ndarray:
    """(n, C, h, w) float32 latents to (n, Y, X) in [0, 1]: what decoding computes."""
    lat = torch.from_numpy(np.ascontiguousarray(latents, dtype=np.float32)).to(device)
    rec = decoder(lat.contiguous(memory_format=torch.channels_last)).float()
    return rec[:, 0, :y, :x].cpu().numpy()


def predict_volume(decoder, latents: np.ndarray, device, y: int, x: int, batch: int = 16) -> np.ndarray:
    out = np.empty((latents.shape[0], y, x), dtype=np.float32)
    for i in range(0, latents.shape[0], batch):
        out[i : i + batch] = predict_slices(decoder, latents[i : i + batch], device, y, x)
    return out
