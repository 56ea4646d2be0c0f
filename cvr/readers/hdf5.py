"""HDF5 files through h5py: one dataset per variable, timesteps as files or as datasets."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cvr.errors import CvrError
from cvr.readers import register
from cvr.readers.base import ArrayInfo, Index, Reader, cf_marks


def _open(path: Path):
    import h5py

    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise CvrError(f"{path}: not a readable HDF5 file ({str(e).splitlines()[0]}).") from None


@register
class Hdf5Reader(Reader):
    name = "hdf5"
    extensions = (".h5", ".hdf5", ".hdf", ".he5")

    def arrays(self, path: Path) -> dict[str | None, ArrayInfo]:
        import h5py

        found: dict[str | None, ArrayInfo] = {}

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                found[name] = (tuple(obj.shape), obj.dtype)

        with _open(path) as f:
            f.visititems(visit)
        return found

    def describe(self, path: Path, key: str | None) -> dict:
        """The dataset's attrs and the root group's (HDF5 has no coordinates of its own)."""
        with _open(path) as f:
            return {"attrs": dict(f[key].attrs), "global": dict(f.attrs)}

    def missing_marks(self, path: Path, key: str | None) -> dict[str, list[float]]:
        """The dataset's ``_FillValue`` and ``missing_value`` attrs (CF's, as netCDF-4 writes them
        into HDF5); h5py reads the marks themselves, which ingest then stores as missing."""
        with _open(path) as f:
            return cf_marks(f[key].attrs)

    def read(self, path: Path, key: str | None, index: Index) -> np.ndarray:
        with _open(path) as f:
            try:
                return np.asarray(f[key][index])
            except (OSError, ValueError, KeyError) as e:
                raise CvrError(f"{path}: cannot read dataset {key!r} ({str(e).splitlines()[0]}).") from None
