"""``raw.zarr``, written by ``cvr ingest``: its layout, its mask codes, and the one way to open it.

A Zarr v3 group with one array ``data`` (T, K, Z, Y, X) float32, dimension names (time,
variable, z, y, x), and under ``input.nonfinite: fill`` (or with ``input.missing_value``) a
``mask`` of the same shape (uint8, :data:`MASK_CODES`). Format 2 seals its metadata (:func:`cvr.integrity.seal`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import zarr

from cvr import __version__
from cvr.errors import CvrError
from cvr.integrity import check_seal, open_group

DIMENSIONS = ("time", "variable", "z", "y", "x")


RAW_FORMAT_VERSION = 2  # 1: before it was recorded; 2: the metadata sealed (integrity.seal)


#: codes of the ``mask`` array written under ``input.nonfinite: fill``
MASK_CODES = {"finite": 0, "nan": 1, "posinf": 2, "neginf": 3}


def known_at(mask, i: int, v: int) -> np.ndarray | None:
    """Where volume (i, v) had a value in the source (``mask`` 0: not NaN, Inf or a missing value);
    None where every voxel did (no mask, or none masked there)."""
    if mask is None:
        return None
    known = np.asarray(mask[i, v]) == MASK_CODES["finite"]
    return None if known.all() else known


def suspect_phrase(name: str, s: dict) -> str:
    """What the attrs' ``suspected_missing_value`` say of variable ``name``, in words (the report's
    and ``cvr info``'s)."""
    return (f"{name} holds {s['value']:g} in {s['voxels']:,} voxels of timestep {s['timestep']}, far beyond its "
            f"other values ({s['other_values'][0]:g} .. {s['other_values'][1]:g})")


def declared_phrase(marks: dict) -> str:
    """The marks of missing data a variable's files declare (the attrs' ``declared_missing``: {attribute:
    [values]}), in words: "_FillValue -9999" (ingest's log and ``cvr info``)."""
    return ", ".join(f"{a} " + " ".join(f"{v:g}" if isinstance(v, (int, float)) else str(v) for v in values)
                     for a, values in marks.items())  # fmt: skip


def seal_of(group: zarr.Group) -> str:
    """What identifies this raw store's contents: its seal's SHA-256 (format 1: its source files'
    SHA-256s, which it records too)."""
    attrs = group.attrs.asdict()
    record = attrs.get("integrity")
    if isinstance(record, dict) and isinstance(record.get("sha256"), str):
        return record["sha256"]
    from cvr.integrity import digest

    return digest(attrs.get("source_files"))


def open_raw(path: str | Path) -> zarr.Group:
    """raw.zarr, its seal checked (stores of format 2 on), its arrays' shapes checked."""
    path = Path(path)
    if not path.exists():
        raise CvrError(f"{path}: raw store not found; run `cvr ingest` first.")
    group = open_group(path, check=False)  # the version first, then the seal once
    attrs = group.attrs.asdict()
    if attrs.get("format_version", 1) not in (1, RAW_FORMAT_VERSION):
        raise CvrError(f"{path}: raw format version {attrs.get('format_version')} is not supported by cvr "
                       f"{__version__}.")  # fmt: skip
    check_seal(group, str(path), required=attrs.get("format_version", 1) >= 2)
    if "data" not in group:
        raise CvrError(f"{path}: not a cvr raw store (no array data).")
    data = group["data"]
    if data.ndim != 5 or min(data.shape) < 1:
        raise CvrError(f"{path}: array data has shape {tuple(data.shape)}, not (T, K, Z, Y, X) with every size "
                       "at least 1.")  # fmt: skip
    if "mask" in group and tuple(group["mask"].shape) != tuple(data.shape):
        raise CvrError(f"{path}: array mask has shape {tuple(group['mask'].shape)}, data {tuple(data.shape)}.")
    return group
