"""Wavelet baselines of the paper's Table 3: keep the largest 3D DWT coefficients.

The volume is transformed with PyWavelets' ``wavedecn`` (mode ``periodization``, so there
are exactly as many coefficients as voxels when the sides divide by 2**level), the
coefficients of largest magnitude are kept, and the rest set to zero.

Bytes count values *and positions*: each kept coefficient is a float32, and the positions
are stored as whichever is smaller, a bitmap over all coefficients (1 bit each) or a list
of uint32 indices (4 bytes each), plus a small header. The number kept is the largest that
fits the byte budget, so the codec meets a budget exactly from below.

The paper's "Biorthogonal 9/3" is PyWavelets' ``bior2.4``: its decomposition low-pass
filter has 9 non-zero taps and its reconstruction low-pass 3 (the spline 9/3 pair;
``bior2.2`` is the 5/3 and ``bior4.4`` the CDF 9/7).
"""

from __future__ import annotations

import json
import struct
import threading
import time
import warnings

import numpy as np
import pywt

from cvr.codecs.base import Codec
from cvr.errors import CvrError

PAPER_WAVELETS = {
    "db1": "Daubechies1",
    "db2": "Daubechies2",
    "db3": "Daubechies3",
    "dmey": "Discrete Meyer",
    "bior2.4": "Biorthogonal 9/3",
}


def _position_bytes(n_kept: int, n_total: int) -> int:
    return min(4 * n_kept, (n_total + 7) // 8)


#: held while pywt runs under a warnings filter of its own (see WaveletCodec._transform)
_QUIET = threading.Lock()


class WaveletCodec(Codec):
    """Keep the largest coefficients that fit the budget.

    With ``count_positions=False`` the paper's own reading of its Table 3: the budget buys
    coefficient values only (4 bytes each, "7 % of coefficients kept"), the positions are
    free. The blob still holds them, so it decodes; ``counted_bytes`` is what the paper
    counts. Such rows are labelled so, and are not a codec anyone could ship.
    """

    def __init__(self, wavelet: str, level: int = 3, count_positions: bool = True):
        if wavelet not in pywt.wavelist(kind="discrete"):
            raise CvrError(f"unknown discrete wavelet {wavelet!r} (see pywt.wavelist()).")
        self.wavelet = wavelet
        self.level = level
        self.count_positions = count_positions
        self.name = wavelet if count_positions else f"{wavelet}-paper"
        label = PAPER_WAVELETS.get(wavelet, wavelet)
        self.label = label if count_positions else f"{label}, paper's count (values only, positions free)"

    def _header(self, shape, n_kept, bitmap: bool) -> bytes:
        meta = json.dumps(
            {"w": self.wavelet, "l": self.level, "s": list(shape), "n": n_kept, "b": int(bitmap)},
            separators=(",", ":"),
        ).encode()
        return struct.pack("<H", len(meta)) + meta

    def _transform(self, volume):
        # long filters (dmey) on short axes: every coefficient sees the boundary, which
        # periodization handles exactly; the warning says nothing more. warnings' filters are
        # the process's: one thread's context ending would drop another's, so one at a time
        with _QUIET, warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Level value of .* is too high")
            coeffs = pywt.wavedecn(volume.astype(np.float64), self.wavelet, mode="periodization",
                                   level=self.level)  # fmt: skip
        return pywt.ravel_coeffs(coeffs)

    def kept_for_budget(self, shape, n_total: int, budget_bytes: int) -> int:
        """The largest number of coefficients whose encoding fits ``budget_bytes``."""
        if not self.count_positions:
            return min(n_total, budget_bytes // 4)
        header = len(self._header(shape, n_total, True))
        lo, hi = 0, n_total
        while lo < hi:  # bisection on the kept count: size grows with it
            mid = (lo + hi + 1) // 2
            if header + 4 * mid + _position_bytes(mid, n_total) <= budget_bytes:
                lo = mid
            else:
                hi = mid - 1
        return lo

    def compress(self, volume: np.ndarray, budget_bytes: int) -> bytes:
        start = time.perf_counter()
        blob = self._compress(volume, budget_bytes)
        self.encode_seconds = time.perf_counter() - start
        return blob

    def _compress(self, volume: np.ndarray, budget_bytes: int) -> bytes:
        flat, _, _ = self._transform(volume)
        n_total = flat.size
        n_kept = self.kept_for_budget(volume.shape, n_total, budget_bytes)
        order = np.argsort(-np.abs(flat), kind="stable")[:n_kept]
        positions = np.sort(order)
        values = flat[positions].astype("<f4")
        bitmap = (n_total + 7) // 8 < 4 * n_kept
        if bitmap:
            mask = np.zeros(n_total, dtype=bool)
            mask[positions] = True
            where = np.packbits(mask).tobytes()
        else:
            where = positions.astype("<u4").tobytes()
        return self._header(volume.shape, n_kept, bitmap) + where + values.tobytes()

    def counted_bytes(self, blob: bytes) -> int:
        if self.count_positions:
            return len(blob)
        (size,) = struct.unpack_from("<H", blob, 0)
        return 4 * json.loads(blob[2 : 2 + size])["n"]

    def decompress(self, blob: bytes) -> np.ndarray:
        (size,) = struct.unpack_from("<H", blob, 0)
        meta = json.loads(blob[2 : 2 + size])
        shape, n_kept = tuple(meta["s"]), meta["n"]
        codec = WaveletCodec(meta["w"], meta["l"])
        template, slices, shapes = codec._transform(np.zeros(shape, dtype=np.float32))
        n_total = template.size
        body = memoryview(blob)[2 + size :]
        if meta["b"]:
            nbytes = (n_total + 7) // 8
            mask = np.unpackbits(np.frombuffer(body[:nbytes], dtype=np.uint8), count=n_total)
            positions = np.flatnonzero(mask)
        else:
            nbytes = 4 * n_kept
            positions = np.frombuffer(body[:nbytes], dtype="<u4")
        values = np.frombuffer(body[nbytes : nbytes + 4 * n_kept], dtype="<f4")
        flat = np.zeros(n_total, dtype=np.float64)
        flat[positions] = values
        coeffs = pywt.unravel_coeffs(flat, slices, shapes, output_format="wavedecn")
        out = pywt.waverecn(coeffs, meta["w"], mode="periodization")
        return out[tuple(slice(0, s) for s in shape)].astype(np.float32)
