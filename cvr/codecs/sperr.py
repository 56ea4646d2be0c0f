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

The filter is given ``swap=True``: SPERR's first dimension is its fastest-varying one, and
without the swap the filter hands it HDF5's dimensions slowest first, so that a volume that is
not a cube is coded as a scrambled one (the rows of X values cut into lengths of Z): at 1 bit
a voxel, a 16 x 64 x 64 box of the hydration kind 20.2 dB against 29.0 with the swap, of the
power-law kind 27.7 against 51.1 (``bench/sperr_axes.py``; cubes are the same either way).
Streams coded before, without it, still decode: the values come back in the order they went in.

Decoding calls SPERR's own C function (``sperr_decomp_3d``), which the filter's library
exports, where the chunk holds SPERR's stream alone (its first byte, the filter's missing-value
mode, 0: cvr's volumes never carry NaN into a base): the same function the filter calls, on the
same bytes, so the same values, without an HDF5 file around each stream, and outside HDF5's and
Python's locks, so several streams decode at once on several cores
(:func:`cvr.codecs.bases.decode_each`).
Anything else, or a library without the function, is read through HDF5 as the chunk was written.

The blob: a 13-byte header (tag and shape) and SPERR's chunk.
"""

from __future__ import annotations

import ctypes
import io
import os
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


#: SPERR's C functions in the filter's library, None before they are looked up, False where
#: they cannot be (then every stream is read through HDF5)
_API = None
_API_LOCK = threading.Lock()
#: the bytes before SPERR's own stream in a chunk with no missing values: the filter's mode byte
_MODE_BYTES = 1
#: SPERR's header (version, flags, three uint32 dimensions) comes first in its stream
_MIN_STREAM = 14


def _api():
    """(sperr_parse_header, sperr_decomp_3d, free) from hdf5plugin's SPERR library, or None."""
    global _API
    if _API is not None:  # looked up once: every stream after the first reads it here
        return _API or None
    with _API_LOCK:
        if _API is None:
            _API = False
            try:
                if os.name != "posix":  # SPERR's buffer is freed with the C library's free
                    raise OSError
                lib = ctypes.CDLL(_filters().get_config().registered_filters["sperr"])
                size_p, ptr = ctypes.POINTER(ctypes.c_size_t), ctypes.c_void_p
                parse, decomp, free = lib.sperr_parse_header, lib.sperr_decomp_3d, ctypes.CDLL(None).free
                parse.argtypes = [ptr, size_p, size_p, size_p, ctypes.POINTER(ctypes.c_int)]
                parse.restype = None
                decomp.argtypes = [ptr, ctypes.c_size_t, ctypes.c_int, ctypes.c_size_t, size_p, size_p, size_p,
                                   ctypes.POINTER(ptr)]  # fmt: skip
                decomp.restype = ctypes.c_int
                free.argtypes, free.restype = [ptr], None
                _API = (parse, decomp, free)
            except (OSError, AttributeError, KeyError):
                pass
        return _API or None


def _decompress_c(api, chunk: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """SPERR's stream (``chunk`` past the filter's mode byte) decoded by SPERR's C function,
    its dimensions checked against ``shape`` before any memory is given to it."""
    parse, decomp, free = api
    src = chunk.ctypes.data + _MODE_BYTES
    n = chunk.size - _MODE_BYTES
    dims = [ctypes.c_size_t() for _ in range(3)]
    is_float = ctypes.c_int()
    parse(src, *map(ctypes.byref, dims), ctypes.byref(is_float))
    x, y, z = (d.value for d in dims)
    if tuple(shape) not in ((z, y, x), (x, y, z)):  # the second: coded without the swap, as before
        raise ValueError(f"a SPERR stream of shape {(z, y, x)} where {tuple(shape)} was expected")
    out = ctypes.c_void_p()
    if decomp(src, n, 1, 1, *map(ctypes.byref, dims), ctypes.byref(out)) != 0 or not out.value:
        if out.value:
            free(out)
        raise ValueError("SPERR could not decode the stream")
    try:
        values = np.ctypeslib.as_array(ctypes.cast(out, ctypes.POINTER(ctypes.c_float)), shape=(x * y * z,))
        return values.reshape(shape).copy()
    finally:
        free(out)


def sperr_compress(volume: np.ndarray, **mode) -> bytes:
    """SPERR's stream of a (Z, Y, X) volume in one of its modes: ``rate`` (bits per voxel),
    ``peak_signal_to_noise_ratio`` or ``absolute`` (the point-wise error bound)."""
    hdf5plugin = _filters()
    import h5py

    vol = np.ascontiguousarray(volume, dtype=np.float32)
    with _LOCK, h5py.File(io.BytesIO(), "w") as f:
        dset = f.create_dataset("v", data=vol, chunks=vol.shape, **hdf5plugin.Sperr(**mode, swap=True))
        _, stream = dset.id.read_direct_chunk((0,) * vol.ndim)
    return bytes(stream)


def sperr_decompress(stream, shape: Sequence[int]) -> np.ndarray:
    """The (Z, Y, X) float32 volume back from SPERR's stream (the filter's chunk)."""
    shape = tuple(int(s) for s in shape)
    chunk = np.frombuffer(stream, dtype=np.uint8)
    # a volume with a dimension of 1 is coded by the filter as a 2D stream: read through HDF5
    plain = len(shape) == 3 and min(shape) > 1 and chunk.size >= _MODE_BYTES + _MIN_STREAM and chunk[0] == 0
    api = _api() if plain else None
    if api is not None:
        return _decompress_c(api, chunk, shape)
    hdf5plugin = _filters()
    import h5py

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
