"""SZ3 (``pysz``): prediction (interpolation + Lorenzo) with error-bounded quantization.

The knob is SZ3's absolute error bound; :func:`match_budget` bisects it until the stream
fills the byte budget. The blob is a 13-byte header (tag and shape, which ``pysz`` needs
to decompress) and SZ3's own stream, which carries its configuration.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from pathlib import Path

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

#: the orders in which SZ3's interpolation visits a volume's three axes at each level (3! = 6,
#: SZ3's ``InterpolationDirection``; 0 its default). Under a bound :func:`sz3_smallest` finds
#: the order whose interpolation gives the smallest stream and codes each interpolating
#: predictor in it too: where the data has a direction (a flame front, layers) the order matters: 3 to 4 % fewer
#: bytes on the flame kind at 1e-2 to 1e-4 of the range, 1 % or none on the power-law kind,
#: none on the hydration kind (``bench/bound_ideas.py``; 10 to 20 % across a sharp front,
#: ``tests/test_corrected.py``). The stream records the order, so any SZ3 decodes it.
DIRECTIONS = 6
#: the predictors that interpolate, so that :data:`DIRECTIONS` applies to them
INTERPOLATING = ("INTERP_LORENZO", "INTERP", *LEVELWISE)


@functools.cache
def _settings(name: str, direction: int = 0) -> str:
    """The path of the INI file of a :data:`SETTINGS` predictor, or of one of
    :data:`ALGORITHMS` with a :data:`DIRECTIONS` order other than SZ3's own (written once a
    process into a folder of its own, removed when the process ends)."""
    from importlib.resources import files

    own = str(files("cvr.codecs") / "sz3_settings" / SETTINGS[name][1]) if name in SETTINGS else None
    if not direction:
        return own
    text = Path(own).read_text() if own else "[AlgoSettings]\n"
    path = Path(_settings_folder()) / f"{name}-{direction}.config"
    order = f"[AlgoSettings]\nInterpolationDirection = {int(direction)}\n"
    path.write_text(text.replace("[AlgoSettings]\n", order, 1))
    return str(path)


@functools.cache
def _settings_folder() -> str:
    import atexit
    import shutil
    import tempfile

    folder = tempfile.mkdtemp(prefix="cvr-sz3-")
    atexit.register(shutil.rmtree, folder, True)
    return folder


def sz3_compress(volume: np.ndarray, abs_error: float, algorithm: str = ALGORITHMS[0], direction: int = 0) -> bytes:
    """SZ3's stream of a (Z, Y, X) float32 volume at an absolute error bound (cvr's one pysz
    call), with one of :data:`ALGORITHMS` or :data:`SETTINGS`, its interpolation in one of
    the :data:`DIRECTIONS` orders."""
    pysz = require("pysz", "SZ3")
    if direction and algorithm not in INTERPOLATING:
        raise ValueError(f"SZ3's {algorithm} does not interpolate: it has no direction")
    vol = np.ascontiguousarray(volume, dtype=np.float32)
    conf = pysz.szConfig()
    if algorithm in SETTINGS or direction:
        conf.loadcfg(_settings(algorithm, direction))
        algorithm = SETTINGS[algorithm][0] if algorithm in SETTINGS else algorithm
    conf.setDims(vol.shape)
    conf.errorBoundMode = pysz.szErrorBoundMode.ABS
    conf.absErrorBound = float(abs_error)
    conf.cmprAlgo = getattr(pysz.szAlgorithm, algorithm)
    stream, _ = pysz.sz.compress(vol, conf)
    return stream.tobytes()


def sz3_smallest(volume: np.ndarray, abs_error: float) -> bytes:
    """The smallest of SZ3's streams over the predictors of :data:`AT_BOUND`, all at the same
    bound, and over the :data:`DIRECTIONS`: the order whose SZ3 interpolation gives the smallest
    stream is tried with each predictor that interpolates (13 SZ3 calls where an order other
    than SZ3's own wins, else 10). Its stream names the predictor, its settings and its order,
    so any SZ3 decodes it the same way."""
    streams = [sz3_compress(volume, abs_error, a) for a in AT_BOUND]
    order, stream = smallest_order(volume, abs_error, streams[AT_BOUND.index("INTERP")])
    if order:
        streams.append(stream)
        streams += [sz3_compress(volume, abs_error, a, order) for a in INTERPOLATING if a != "INTERP"]
    return min(streams, key=len)


def smallest_order(volume: np.ndarray, abs_error: float, plain: bytes | None = None) -> tuple[int, bytes | None]:
    """The order of :data:`DIRECTIONS` in which SZ3's interpolation (``INTERP``) gives the
    smallest stream of ``volume`` at ``abs_error``, and that stream: 0 where SZ3's own order is
    smallest, and (0, ``plain``) where the volume has an axis of one value (no call).
    ``plain``: ``INTERP``'s stream in SZ3's own order where it was made already (5 SZ3 calls,
    else 6)."""
    if min(np.shape(volume)) <= 1:
        return 0, plain
    ordered = [plain if plain is not None else sz3_compress(volume, abs_error, "INTERP")]
    ordered += [sz3_compress(volume, abs_error, "INTERP", d) for d in range(1, DIRECTIONS)]
    order = min(range(DIRECTIONS), key=lambda d: len(ordered[d]))
    return order, ordered[order]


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
