"""NetCDF (3 and 4) through xarray: one data variable per cvr variable.

Values are read as xarray decodes them: ``scale_factor``/``add_offset`` are applied and a
value of ``_FillValue`` or ``missing_value`` becomes NaN, which ingest stores as missing (the
file declares it so: :meth:`NetcdfReader.missing_marks`), whatever ``input.nonfinite`` says. Times are
not decoded: their numbers and CF ``units``/``calendar`` are kept as the file has them
(``describe``), with each variable's attrs, the file's and its coordinates'. The netCDF C
library is not thread-safe, so calls take a lock.
"""

from __future__ import annotations

import threading
import warnings
from pathlib import Path

import numpy as np

from cvr.errors import CvrError
from cvr.readers import register
from cvr.readers.base import ArrayInfo, Index, Reader, cf_marks

_ERRORS = (OSError, ValueError, RuntimeError, KeyError)


def _open(path: Path):
    import xarray as xr

    with open(path, "rb") as f:
        magic = f.read(8)
    if not (magic[:3] == b"CDF" or magic == b"\x89HDF\r\n\x1a\n"):
        raise CvrError(f"{path}: not a readable NetCDF file (no NetCDF-3 or NetCDF-4/HDF5 signature).")
    try:
        with warnings.catch_warnings():  # both become NaN, both missing to cvr (missing_marks): nothing to warn of
            warnings.filterwarnings("ignore", message=".*has multiple fill values")
            return xr.open_dataset(path, decode_times=False, cache=False)
    except _ERRORS as e:
        raise CvrError(f"{path}: not a readable NetCDF file ({str(e).splitlines()[0]}).") from None


@register
class NetcdfReader(Reader):
    name = "netcdf"
    extensions = (".nc", ".nc4", ".cdf", ".netcdf")
    lock = threading.Lock()

    def arrays(self, path: Path) -> dict[str | None, ArrayInfo]:
        with self.lock, _open(path) as ds:
            return {str(name): (tuple(var.shape), var.dtype) for name, var in ds.data_vars.items()}

    def describe(self, path: Path, key: str | None) -> dict:
        with self.lock, _open(path) as ds:
            var = ds[key]
            coords = {}
            for dim in var.dims:
                if dim in ds.variables:
                    c = ds.variables[dim]
                    coords[str(dim)] = {"values": np.asarray(c.values), "attrs": dict(c.attrs)}
            for name, c in ds.coords.items():  # a scalar time coordinate: one timestep a file
                if c.ndim == 0 and str(name) not in coords:
                    coords[str(name)] = {"values": np.asarray(c.values).reshape(1), "attrs": dict(c.attrs)}
            return {"attrs": dict(var.attrs), "global": dict(ds.attrs), "dims": [str(d) for d in var.dims],
                    "coords": coords}  # fmt: skip

    #: xarray decodes a value of _FillValue or missing_value to NaN
    marks_read_as_nan = True

    def missing_marks(self, path: Path, key: str | None) -> dict[str, list[float]]:
        """The variable's ``_FillValue`` and ``missing_value`` (where xarray's decoding moved them:
        its encoding), which :meth:`read` gives back as NaN."""
        with self.lock, _open(path) as ds:
            var = ds[key]
            return cf_marks({**var.attrs, **var.encoding})

    def read(self, path: Path, key: str | None, index: Index) -> np.ndarray:
        with self.lock, _open(path) as ds:
            try:
                return np.asarray(ds[key][index].values)
            except _ERRORS as e:
                raise CvrError(f"{path}: cannot read variable {key!r} ({str(e).splitlines()[0]}).") from None
