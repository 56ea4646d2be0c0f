"""What a corrected store's reader needs without torch: its codec's name and labels, and its
slabs of z-slices (:mod:`cvr.codecs.corrected` has the numerics and the network). A store
without a correction network then reads with NumPy, zarr and the base codecs alone."""

from __future__ import annotations

from collections.abc import Sequence

NAME = "corrected-sz3"
LABEL = "SZ3 + learned correction"
PLAIN_LABEL = "SZ3 (cvr store)"


def slab_size(shape: Sequence[int], voxels: int = 1 << 24) -> int:
    """z-slices per slab: the whole volume up to ``voxels`` (64 MiB of float32), else at least 8 slices."""
    z, y, x = (int(s) for s in shape)
    return min(z, max(8, voxels // max(1, y * x)))


def slabs(z: int, size: int) -> list[tuple[int, int]]:
    return [(a, min(z, a + size)) for a in range(0, z, size)]
