"""Slices along z: padded at the high end of y and x to a multiple of the model's stride,
grouped into the model's input channels, and decoded from their latents (what decoding,
rate control and error bounds all compute).

A *group* is the variables one latent codes: each variable on its own (K groups of one,
the paper's way) or all K together as channels (``model.joint``, one group).
"""

from __future__ import annotations

import numpy as np
import torch

#: the most voxels of slices a batch of the networks' passes holds (outside training): about
#: 740 bytes of activations a voxel in float32 (jain2017, one variable), so about 1.5 GB. A fixed
#: count of slices had made 32 slices of 1024 x 1024 a batch, about 25 GB of activations (training's
#: validation on a 24 GiB machine held 15 GB when it was stopped)
BATCH_VOXELS = 1 << 21


def slices_per_batch(batch: int, y: int, x: int) -> int:
    """``batch`` slices of y x x voxels, or fewer (at least one) to stay within :data:`BATCH_VOXELS`."""
    return max(1, min(int(batch), BATCH_VOXELS // max(1, int(y) * int(x))))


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


def groups(n_variables: int, joint: bool) -> list[list[int]]:
    """The variables of each latent group, in order."""
    return [list(range(n_variables))] if joint else [[v] for v in range(n_variables)]


def group_of(variable: int, joint: bool) -> tuple[int, int]:
    """(group, channel within the group) of a variable."""
    return (0, variable) if joint else (variable, 0)


def model_input(unit_volumes: list[np.ndarray], multiple: int) -> np.ndarray:
    """(Z, Y, X) volumes in [0, 1], one per variable of a group, to the padded (Z, V, Yp, Xp)."""
    return pad(np.stack(unit_volumes, axis=1), multiple)


@torch.no_grad()
def predict_slices(decoder, latents: np.ndarray, device, y: int, x: int) -> np.ndarray:
    """(n, C, h, w) float32 latents to (n, V, Y, X) in [0, 1]: what decoding computes."""
    lat = torch.from_numpy(np.ascontiguousarray(latents, dtype=np.float32)).to(device)
    rec = decoder(lat.contiguous(memory_format=torch.channels_last)).float()
    return rec[:, :, :y, :x].cpu().numpy()


def predict_volume(decoder, latents: np.ndarray, device, y: int, x: int, batch: int = 16,
                   channel: int | None = None) -> np.ndarray:  # fmt: skip
    """(Z, C, h, w) latents to (Z, V, Y, X) in [0, 1], or (Z, Y, X) of one ``channel``, ``batch``
    slices at a time (fewer where the slices are large: :func:`slices_per_batch`)."""
    out = None
    batch = slices_per_batch(batch, y, x)
    for i in range(0, latents.shape[0], batch):
        rec = predict_slices(decoder, latents[i : i + batch], device, y, x)
        rec = rec if channel is None else rec[:, channel]
        if out is None:
            out = np.empty((latents.shape[0], *rec.shape[1:]), dtype=np.float32)
        out[i : i + batch] = rec
    return out
