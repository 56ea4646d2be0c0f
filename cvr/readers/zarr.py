"""An existing Zarr store (v2 or v3): one array, or a group with one array per variable."""

from __future__ import annotations

import base64
import struct
from pathlib import Path

import numpy as np
import zarr

from cvr.errors import CvrError
from cvr.readers import register
from cvr.readers.base import ArrayInfo, Index, Reader, cf_marks

_ERRORS = (FileNotFoundError, ValueError, KeyError, OSError, RuntimeError, TypeError)


def _open(path: Path):
    try:
        return zarr.open(path, mode="r")
    except _ERRORS as e:
        raise CvrError(f"{path}: not a readable Zarr store ({e}).") from None


@register
class ZarrReader(Reader):
    name = "zarr"
    extensions = (".zarr",)

    def arrays(self, path: Path) -> dict[str | None, ArrayInfo]:
        node = _open(path)
        if isinstance(node, zarr.Array):
            return {None: (tuple(node.shape), np.dtype(node.dtype))}
        return {
            name: (tuple(member.shape), np.dtype(member.dtype))
            for name, member in node.members(max_depth=None)
            if isinstance(member, zarr.Array)
        }

    def describe(self, path: Path, key: str | None) -> dict:
        """The array's attrs and the group's (the root's), and its dimension names where it has them."""
        node = _open(path)
        array = node if key is None else node[key]
        out = {"attrs": {k: v for k, v in array.attrs.asdict().items() if k != "_ARRAY_DIMENSIONS"}}
        if key is not None:
            out["global"] = node.attrs.asdict()
        names = getattr(array.metadata, "dimension_names", None) or array.attrs.get("_ARRAY_DIMENSIONS")
        if names and all(names):
            out["dims"] = [str(n) for n in names]
        return out

    def missing_marks(self, path: Path, key: str | None) -> dict[str, list[float]]:
        """The array's ``_FillValue`` and ``missing_value`` attrs (CF's, as xarray writes them into
        Zarr v3: a float fill as the base64 of its little-endian float64; into v2, the array's own
        fill value where it is NaN), which zarr reads as they are."""
        node = _open(path)
        array = node if key is None else node[key]
        attrs = dict(array.attrs.asdict())
        fill = attrs.get("_FillValue")
        if isinstance(fill, str):  # v3
            try:
                packed = base64.b64decode(fill, validate=True)
                attrs["_FillValue"] = struct.unpack("<d", packed)[0] if len(packed) == 8 else None
            except (ValueError, struct.error):
                attrs.pop("_FillValue")
        elif fill is None and "_ARRAY_DIMENSIONS" in attrs and array.metadata.zarr_format == 2:
            # xarray's Zarr v2: the array's own fill value is its _FillValue. Taken where it is NaN
            # alone: a v2 array's fill of 0 is as often zarr's default as a mark of missing data
            own = array.metadata.fill_value
            if isinstance(own, (float, np.floating)) and np.isnan(own):
                attrs["_FillValue"] = float("nan")
        return cf_marks({k: v for k, v in attrs.items() if v is not None})

    def read(self, path: Path, key: str | None, index: Index) -> np.ndarray:
        node = _open(path)
        try:
            array = node if key is None else node[key]
            return np.asarray(array[index])
        except _ERRORS as e:
            raise CvrError(f"{path}: cannot read {key or 'the array'} ({e}).") from None
