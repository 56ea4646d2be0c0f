"""SZ3 (``pysz``): prediction (interpolation + Lorenzo) with error-bounded quantization.

The knob is SZ3's absolute error bound; :func:`match_budget` bisects it until the stream
fills the byte budget. The blob is a 13-byte header (tag and shape, which ``pysz`` needs
to decompress) and SZ3's own stream, which carries its configuration.
"""

from __future__ import annotations

import struct

import numpy as np

from cvr.codecs.base import Codec, match_budget, require

_HEADER = struct.Struct("<B3I")


class SZ3Codec(Codec):
    name = "sz3"
    label = "SZ3"

    def encode(self, volume: np.ndarray, abs_error: float) -> bytes:
        pysz = require("pysz", "SZ3")
        vol = np.ascontiguousarray(volume, dtype=np.float32)
        conf = pysz.szConfig()
        conf.setDims(vol.shape)
        conf.errorBoundMode = pysz.szErrorBoundMode.ABS
        conf.absErrorBound = float(abs_error)
        stream, _ = pysz.sz.compress(vol, conf)
        return _HEADER.pack(1, *vol.shape) + stream.tobytes()

    def compress(self, volume: np.ndarray, budget_bytes: int) -> bytes:
        blob, self.encode_seconds = match_budget(lambda e: self.encode(volume, e), budget_bytes, 1e-12, 1.0)
        return blob

    def decompress(self, blob: bytes) -> np.ndarray:
        pysz = require("pysz", "SZ3")
        _, *shape = _HEADER.unpack_from(blob)
        stream = np.frombuffer(blob, dtype=np.uint8, offset=_HEADER.size)
        out, _ = pysz.sz.decompress(stream, np.float32, tuple(shape))
        return np.asarray(out, dtype=np.float32).reshape(shape)
