"""Slices along z, padded at the high end of y and x to a multiple of the model's stride."""

from __future__ import annotations

import numpy as np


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
