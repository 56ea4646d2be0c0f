"""The interface every reader implements."""

from __future__ import annotations

import abc
from pathlib import Path

import numpy as np

Index = tuple  # of int and slice, one per axis of the array
ArrayInfo = tuple[tuple[int, ...], np.dtype]  # shape and dtype


class Reader(abc.ABC):
    """Reads arrays out of one kind of file; stateless apart from its options.

    ``arrays(path)`` lists the arrays in ``path`` with their shape and dtype, without reading
    their values: HDF5 datasets, NetCDF data variables, npz members or the arrays of a Zarr
    group by name, or ``{None: ...}`` when the file is one unnamed array (a .npy, a raw binary
    file, a Zarr array). ``read(path, key, index)`` reads part of one of them.
    Errors a user can cause are raised as CvrError naming the file.
    """

    name: str = ""
    extensions: tuple[str, ...] = ()

    def __init__(self, options: dict):
        self.options = options

    @abc.abstractmethod
    def arrays(self, path: Path) -> dict[str | None, ArrayInfo]:
        """Every array of ``path``: its shape and dtype, by name."""

    @abc.abstractmethod
    def read(self, path: Path, key: str | None, index: Index) -> np.ndarray:
        """Part ``index`` of array ``key`` of ``path``."""

    def describe(self, path: Path, key: str | None) -> dict:
        """What the file says about array ``key`` beside its values (:mod:`cvr.metadata`), each
        part optional: ``attrs`` (the array's own: units, standard_name, ...), ``global`` (the
        file's), ``dims`` (a name per axis) and ``coords`` (by dim name: ``values`` and
        ``attrs``). A format that has none gives ``{}``."""
        return {}

    #: whether :meth:`read` gives back the voxels that hold a mark of :meth:`missing_marks` as NaN
    #: (xarray's decoding of NetCDF) rather than as the mark itself
    marks_read_as_nan = False

    def missing_marks(self, path: Path, key: str | None) -> dict[str, list[float]]:
        """The values the file itself declares as marks of missing data for array ``key``, by
        the attribute that names them (CF's ``_FillValue`` and ``missing_value``: ``{"_FillValue":
        [-9999.0]}``): ingest stores the voxels that hold one as missing, as it does
        ``input.missing_value``'s. A format that declares none gives ``{}``."""
        return {}

    def provenance(self) -> dict:
        """The reader's own options that decide what was read, recorded in the store's attrs."""
        return {}


#: the attributes by which CF (and so NetCDF, and HDF5 written by netCDF-4) names marks of missing data
CF_MISSING_ATTRS = ("_FillValue", "missing_value")


def cf_marks(attrs) -> dict[str, list[float]]:
    """The marks of missing data that ``attrs`` (a mapping of an array's attributes, or of the
    encoding xarray moved them to) declare: each of :data:`CF_MISSING_ATTRS` that holds numbers,
    as floats (NaN kept: a float file's NaN fill); text or an empty value declares nothing."""
    out: dict[str, list[float]] = {}
    for name in CF_MISSING_ATTRS:
        if name not in attrs:
            continue
        try:
            values = np.asarray(attrs[name]).reshape(-1)
        except (TypeError, ValueError):
            continue
        if values.size and values.dtype.kind in "iuf":
            out[name] = [float(v) for v in values]
    return out
