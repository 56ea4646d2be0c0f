"""SZ3 (``pysz``): prediction (interpolation + Lorenzo) with error-bounded quantization.

The knob is SZ3's absolute error bound; :func:`match_budget` bisects it until the stream
fills the byte budget. The blob is a 13-byte header (tag and shape, which ``pysz`` needs
to decompress) and SZ3's own stream, which carries its configuration.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence

import numpy as np

from cvr.codecs.base import Codec, match_budget, require

_HEADER = struct.Struct("<B3I")


#: SZ3's predictors at SZ3's own settings, its default first
ALGORITHMS = ("INTERP_LORENZO", "INTERP", "LORENZO_REG")

#: predictors of SZ3's with settings of cvr's choosing: the SZ3 algorithm each runs and the
#: INI file of its settings (``cvr/codecs/sz3_settings/``, read by SZ3's ``loadcfg``). Each
#: stream records its settings, so any SZ3 decodes it.
SETTINGS = {
    "INTERP_CUBIC_LEVELS": ("INTERP", "cubic.config"),
    "INTERP_LINEAR_LEVELS": ("INTERP", "linear.config"),
}

#: SZ3's interpolation with QoZ's level-wise error bounds (Liu et al., SC'22; SZ3's
#: ``InterpolationAlpha``/``Beta``), the predictors of :data:`SETTINGS`: a point ``l`` levels
#: above the finest is quantised at bound / min(2^l, 8), so the coarse points the rest are
#: interpolated from are nearer the data. At a byte budget its bound is looser than the
#: others' (a stream is larger at the same bound), so :func:`cvr.codecs.corrected.fit_best`
#: finds each one's bound of its own. ``bench/sz3_search.py``: up to 3 dB nearer the data
#: than the best of :data:`ALGORITHMS` at 128:1 on the mostly empty flame.
LEVELWISE = tuple(SETTINGS)

#: the predictors :func:`sz3_smallest` tries under an error bound: the level-wise ones gave
#: streams up to 1.4 % smaller than the best of :data:`ALGORITHMS` and SPERR's (power-law at
#: 1e-2; the mostly empty n-body 0.5 % at 1e-4). SZ3's interpolation-and-Lorenzo without its
#: anchor grid was tried too and left out: its streams were smaller still where it was kept,
#: but the time-predicted store of the power-law kind at 1e-3 came out 2 % larger with it
#: (its decoded values, the next timestep's prediction, are farther from the data)
AT_BOUND = ALGORITHMS + LEVELWISE


@functools.cache
def _settings(name: str) -> str:
    """The path of a :data:`SETTINGS` predictor's INI file (looked up once a process)."""
    from importlib.resources import files

    return str(files("cvr.codecs") / "sz3_settings" / SETTINGS[name][1])


def sz3_compress(volume: np.ndarray, abs_error: float, algorithm: str = ALGORITHMS[0]) -> bytes:
    """SZ3's stream of a (Z, Y, X) float32 volume at an absolute error bound (cvr's one pysz
    call), with one of :data:`ALGORITHMS` or :data:`SETTINGS`."""
    pysz = require("pysz", "SZ3")
    vol = np.ascontiguousarray(volume, dtype=np.float32)
    conf = pysz.szConfig()
    if algorithm in SETTINGS:
        conf.loadcfg(_settings(algorithm))
        algorithm = SETTINGS[algorithm][0]
    conf.setDims(vol.shape)
    conf.errorBoundMode = pysz.szErrorBoundMode.ABS
    conf.absErrorBound = float(abs_error)
    conf.cmprAlgo = getattr(pysz.szAlgorithm, algorithm)
    stream, _ = pysz.sz.compress(vol, conf)
    return stream.tobytes()


def sz3_smallest(volume: np.ndarray, abs_error: float) -> bytes:
    """The smallest of SZ3's streams over the predictors of :data:`AT_BOUND`, all at the same
    bound (its stream names the predictor and its settings, so any decodes the same way)."""
    return min((sz3_compress(volume, abs_error, a) for a in AT_BOUND), key=len)


def sz3_decompress(stream, shape: Sequence[int]) -> np.ndarray:
    pysz = require("pysz", "SZ3")
    out, _ = pysz.sz.decompress(np.frombuffer(stream, dtype=np.uint8), np.float32, tuple(int(s) for s in shape))
    return np.asarray(out, dtype=np.float32).reshape(tuple(shape))


class SZ3Codec(Codec):
    name = "sz3"
    label = "SZ3"

    def encode(self, volume: np.ndarray, abs_error: float) -> bytes:
        vol = np.ascontiguousarray(volume, dtype=np.float32)
        return _HEADER.pack(1, *vol.shape) + sz3_compress(vol, abs_error)

    def compress(self, volume: np.ndarray, budget_bytes: int) -> bytes:
        blob, self.encode_seconds = match_budget(lambda e: self.encode(volume, e), budget_bytes, 1e-12, 1.0)
        return blob

    def decompress(self, blob: bytes) -> np.ndarray:
        _, *shape = _HEADER.unpack_from(blob)
        return sz3_decompress(memoryview(blob)[_HEADER.size :], shape)
