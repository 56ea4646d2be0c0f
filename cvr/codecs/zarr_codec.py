"""The base codecs' streams as Zarr v3 codecs, so that a plain Zarr reader decodes them.

From format 10 each stream of a corrected store (``sz3/t<t>_v<k>_s<s>``) is a float32 array of
its slab's shape (z-slices, Y, X) whose codecs are one of these (array to bytes) and a CRC-32C:
``cvr.sz3``, ``cvr.sperr`` or ``cvr.zfp``, configured with the ``scale`` and ``offset`` that
take the stream's values to the data's units (``values * scale + offset`` in float32, as cvr's
reader does). The chunk's bytes are the base codec's stream as cvr wrote it before format 10
(then a uint8 array), so cvr's own reader reads them as it did; what a plain reader gets is
the base's values alone, with none of what cvr adds on top (docs/formats.md: the correction,
the prediction from the timesteps before, the NaN/Inf mask).

cvr registers them when imported and through the entry points ``zarr.codecs`` of its package,
so ``zarr.open_array(".../latent.zarr/sz3/t0_v0_s0")[...]`` decodes with cvr installed and not
imported. They decode only: cvr's encoder writes the streams (a stream's bytes depend on the
bound or budget the plan chose, which a codec's configuration does not hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from zarr.abc.codec import ArrayBytesCodec
from zarr.registry import register_codec

# zarr's public API only (cvr.storage holds the rest): a chunk's Buffer and NDBuffer and its
# ArraySpec are what zarr's codec API hands a codec; they are used here by their methods alone

#: the codec's name in an array's metadata for each base codec cvr.codecs.bases knows
NAMES = {"sz3": "cvr.sz3", "sperr": "cvr.sperr", "zfp": "cvr.zfp"}


def _number(value, what: str, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"codec {name}: {what} {value!r} is not a finite number")
    return float(value)


@dataclass(frozen=True)
class _StreamCodec(ArrayBytesCodec):
    """A stream of one base codec: decoded to float32, times ``scale``, plus ``offset``."""

    base: ClassVar[str]
    is_fixed_size = False
    scale: float = 1.0
    offset: float = 0.0

    def __init__(self, *, scale: float = 1.0, offset: float = 0.0) -> None:
        name = NAMES[self.base]
        object.__setattr__(self, "scale", _number(scale, "scale", name))
        object.__setattr__(self, "offset", _number(offset, "offset", name))

    @classmethod
    def from_dict(cls, data: dict):
        name = NAMES[cls.base]
        if not isinstance(data, dict) or data.get("name") != name:
            raise ValueError(f"codec {name}: metadata {data!r} does not name it")
        configuration = data.get("configuration") or {}
        if not isinstance(configuration, dict) or set(configuration) - {"scale", "offset"}:
            raise ValueError(f"codec {name}: configuration {configuration!r} is not scale and offset")
        return cls(**configuration)

    def to_dict(self) -> dict:
        return {"name": NAMES[self.base], "configuration": {"scale": self.scale, "offset": self.offset}}

    def validate(self, *, shape, dtype, chunk_grid) -> None:
        if dtype.to_native_dtype() != np.dtype("float32"):
            raise ValueError(f"codec {NAMES[self.base]} decodes to float32, not {dtype.to_native_dtype()}")

    def _decode_sync(self, chunk_bytes, chunk_spec):
        from cvr.codecs import bases

        values = bases.decode(self.base, chunk_bytes.as_numpy_array().view(np.uint8), chunk_spec.shape)
        values = np.array(values, dtype=np.float32)  # writable, whatever the decoder returned
        if self.scale != 1.0 or self.offset != 0.0:  # float32, as cvr's reader scales them
            values *= np.float32(self.scale)
            values += np.float32(self.offset)
        return chunk_spec.prototype.nd_buffer.from_numpy_array(values)

    async def _decode_single(self, chunk_bytes, chunk_spec):
        return self._decode_sync(chunk_bytes, chunk_spec)

    async def _encode_single(self, chunk_array, chunk_spec):
        raise NotImplementedError(f"codec {NAMES[self.base]} decodes cvr's streams; they are written by cvr encode")

    def compute_encoded_size(self, input_byte_length: int, chunk_spec) -> int:
        raise NotImplementedError(f"codec {NAMES[self.base]} codes to a size its stream decides")


@dataclass(frozen=True, init=False)
class SZ3Stream(_StreamCodec):
    base = "sz3"


@dataclass(frozen=True, init=False)
class SPERRStream(_StreamCodec):
    base = "sperr"


@dataclass(frozen=True, init=False)
class ZFPStream(_StreamCodec):
    base = "zfp"


CODECS = {"sz3": SZ3Stream, "sperr": SPERRStream, "zfp": ZFPStream}

for _base, _cls in CODECS.items():
    register_codec(NAMES[_base], _cls)


def codec_for(base: str, scale: float = 1.0, offset: float = 0.0) -> _StreamCodec:
    """The codec of a stream of ``base`` whose values times ``scale`` plus ``offset`` are the data's."""
    return CODECS[base](scale=scale, offset=offset)


def base_of(array) -> str | None:
    """The base codec an array's metadata names (its codecs one of these, then a CRC-32C), else None."""
    from zarr.codecs import Crc32cCodec

    codecs = array.metadata.codecs
    if len(codecs) == 2 and isinstance(codecs[0], _StreamCodec) and isinstance(codecs[1], Crc32cCodec):
        return codecs[0].base
    return None
