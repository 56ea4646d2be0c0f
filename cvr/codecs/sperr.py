"""SPERR (Li, Lindstrom and Clyne, IPDPS 2023): a wavelet transform whose coefficients are
coded bit plane by bit plane (SPECK), with outlier correction in its error-bounded mode.

cvr calls it through ``hdf5plugin``'s HDF5 filter (H5Z-SPERR), the build a scientist
installs with ``pip install hdf5plugin``: a volume is written as one chunk of an in-memory
HDF5 dataset with the filter, and the chunk's bytes, read back raw, are SPERR's stream; to
decode, the stream is written back as that chunk and the dataset read. The stream is
self-describing (its mode and quality travel in it).

The knob matched to a byte budget is SPERR's rate (bits per voxel): its embedded coding
stops at the bit budget it is given, so the stream's size is near ``rate x voxels / 8``
plus a header; the rate is lowered by the overshoot until the stream fits.

The blob: a 13-byte header (tag and shape) and SPERR's chunk.
"""

from __future__ import annotations

import io
import struct
import threading
import time
from collections.abc import Sequence

import numpy as np

from cvr.codecs.base import Codec, require
from cvr.errors import CvrError

_HEADER = struct.Struct("<B3I")
#: the rates (bits per voxel of a float32 volume) tried: SPERR's filter refuses rates near 0
MIN_RATE, MAX_RATE = 1e-3, 32.0
#: HDF5 runs one call at a time in a process; h5py holds its own lock, this one keeps the
#: in-memory file and its read-back together
_LOCK = threading.Lock()


def _filters():
    require("h5py", "SPERR")
    return require("hdf5plugin", "SPERR")


def sperr_compress(volume: np.ndarray, **mode) -> bytes:
    """SPERR's stream of a (Z, Y, X) volume in one of its modes: ``rate`` (bits per voxel),
    ``peak_signal_to_noise_ratio`` or ``absolute`` (the point-wise error bound)."""
    hdf5plugin = _filters()
    import h5py

    vol = np.ascontiguousarray(volume, dtype=np.float32)
    with _LOCK, h5py.File(io.BytesIO(), "w") as f:
        dset = f.create_dataset("v", data=vol, chunks=vol.shape, **hdf5plugin.Sperr(**mode))
        _, stream = dset.id.read_direct_chunk((0,) * vol.ndim)
    return bytes(stream)


def sperr_decompress(stream, shape: Sequence[int]) -> np.ndarray:
    """The (Z, Y, X) float32 volume back from SPERR's stream."""
    hdf5plugin = _filters()
    import h5py

    shape = tuple(int(s) for s in shape)
    with _LOCK, h5py.File(io.BytesIO(), "w") as f:  # the declared mode is not used: the stream names its own
        dset = f.create_dataset("v", shape=shape, dtype="float32", chunks=shape, **hdf5plugin.Sperr(rate=1.0))
        dset.id.write_direct_chunk((0,) * len(shape), bytes(stream))
        return np.asarray(dset[...], dtype=np.float32)


def sperr_fit(volume: np.ndarray, budget: float) -> tuple[bytes | None, float]:
    """SPERR's stream of ``volume`` in rate mode, the largest found within ``budget`` bytes (or
    the smallest tried, where none fits; None where its filter refuses the volume), and the
    seconds its one encode took."""
    vol = np.ascontiguousarray(volume, dtype=np.float32)
    rate = min(MAX_RATE, 8.0 * max(budget, 0.0) / vol.size)
    smallest, seconds = None, 0.0
    for _ in range(8):  # the overshoot is the header and rounding: one or two tries in practice
        start = time.perf_counter()
        try:
            stream = sperr_compress(vol, rate=max(rate, MIN_RATE))
        except RuntimeError:  # the filter refused the rate (or the shape)
            break
        took = time.perf_counter() - start
        if len(stream) <= budget:
            return stream, took
        if smallest is None or len(stream) < len(smallest):
            smallest, seconds = stream, took
        if rate <= MIN_RATE:
            break
        rate *= 0.995 * budget / len(stream)
    return smallest, seconds


class SPERRCodec(Codec):
    name = "sperr"
    label = "SPERR"

    def encode(self, volume: np.ndarray, rate: float) -> bytes:
        vol = np.ascontiguousarray(volume, dtype=np.float32)
        return _HEADER.pack(1, *vol.shape) + sperr_compress(vol, rate=float(rate))

    def compress(self, volume: np.ndarray, budget_bytes: int) -> bytes:
        vol = np.ascontiguousarray(volume, dtype=np.float32)
        stream, self.encode_seconds = sperr_fit(vol, budget_bytes - _HEADER.size)
        if stream is None:
            raise CvrError(f"SPERR cannot code a volume of shape {vol.shape} (its filter refused it).")
        return _HEADER.pack(1, *vol.shape) + stream

    def decompress(self, blob: bytes) -> np.ndarray:
        _, *shape = _HEADER.unpack_from(blob)
        return sperr_decompress(memoryview(blob)[_HEADER.size :], shape)
