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

    def provenance(self) -> dict:
        """The reader's own options that decide what was read, recorded in the store's attrs."""
        return {}
