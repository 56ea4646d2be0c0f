"""Decoded volumes in the formats ParaView, VisIt and the NetCDF tools read.

- NetCDF 4 (CF conventions), written by xarray's CF encoding: dims (time, z, y, x), the
  source's coordinates, times (CF units and calendar), units and attrs where the store has
  them (else coordinates from the voxel spacing and the timestep's index), the timestep
  labels in ``timestep_label``, one float32 variable per simulation variable, chunked a
  timestep at a time and zlib-coded; ParaView's NetCDF CF reader and xarray open it.
- VTK ImageData (``.vti``, XML, raw appended binary), one file per timestep with one point
  array per variable and the spacing, plus a ``.pvd`` collection that makes them a time
  series in ParaView.

Both stream: one decoded timestep in memory at a time.

The VTK files are written here, not by a library, for want of one that fits: meshio writes
no ImageData; pyevtk (1.7) packs every value as an argument of one ``struct.pack`` call (a
128^3 volume took 3.0 s and 101 MB at peak, against 0.01 s and 34 MB here, measured by hand
on this project's 2-core machine: a 1000^3 timestep would take tens of minutes and tens of
GB); vtk's own writer needs the 100 MB ``vtk`` package. What is written is checked by vtk's
reader in the tests (tests/test_export.py, tests/test_metadata.py: names, values, origin,
spacing and times).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from cvr.errors import CvrError


def write_netcdf(path: Path, store, steps: Sequence[int], timestep: Callable[[int], np.ndarray],
                 attrs: dict) -> None:  # fmt: skip
    """``timestep(t)`` (K, Z, Y, X) for each t of ``steps`` into a CF NetCDF 4 file at ``path``,
    through xarray's CF encoding (:func:`cvr.xarray_backend.store_dataset`: the source's
    coordinates, times, units and attrs where the store has them), one timestep decoded at a
    time.

    The NetCDF library reports a full disk or a failed write as a RuntimeError of its own; it
    comes back as the OSError (or the sentence) it stands for, naming the file."""
    try:
        _write_netcdf(path, store, steps, timestep, attrs)
    except RuntimeError as e:
        import errno
        import shutil

        if shutil.disk_usage(Path(path).parent).free < 64 * 2**20:
            raise OSError(errno.ENOSPC, "no space left on device", str(path)) from None
        raise CvrError(f"{path}: the NetCDF library could not write the file ({e}).") from None


def _write_netcdf(path, store, steps, timestep, attrs) -> None:
    import dask
    import dask.array as da

    from cvr.xarray_backend import store_dataset

    _, k, z, y, x = store.shape
    steps = list(steps)
    decoded = [da.from_delayed(dask.delayed(timestep)(t), shape=(k, z, y, x), dtype=np.float32) for t in steps]
    values = da.stack(decoded)  # (T, K, Z, Y, X), a timestep a chunk: decoded once for all its variables
    ds = store_dataset(store, {name: values[:, i] for i, name in enumerate(store.variables)}, steps)
    ds.attrs.update(attrs)
    # where the store puts NaN back (the source's NaN and its marks of missing data), the file says
    # so: NaN is the variables' _FillValue, and a reader (cvr ingest, xarray) takes them as missing
    fill = np.float32(np.nan) if store.masked and store.restore else None
    encoding = {name: {"zlib": True, "complevel": 1, "chunksizes": (1, z, y, x), "dtype": "float32",
                       "_FillValue": fill} for name in store.variables}  # fmt: skip
    for axis in "zyx":
        encoding[axis] = {"_FillValue": None}
        if "units" not in ds[axis].attrs:  # CF asks coordinates for units: an index times the spacing has none
            ds[axis].attrs.update(units="1", comment="the voxel index times the store's spacing (the source named "
                                                     "no coordinates or units)")  # fmt: skip
    encoding["timestep_label"] = {"dtype": "S1"}  # CF has no variable-length strings: a char array
    if "timestep_label" in ds.coords:  # the source's times
        encoding["time"] = {"_FillValue": None, "dtype": "float64"}
        # CF asks every variable for a standard_name or long_name: the source's where it had them
        ds["time"].attrs = {"standard_name": "time", "long_name": "time", **ds["time"].attrs}
    else:  # no times in the store: the timestep's index, dimensionless, and its label beside it
        ds = ds.assign_coords(timestep_label=("time", ds.time.values, {"long_name": "timestep label"}),
                              time=("time", np.asarray(steps, dtype=np.int32),
                                    {"long_name": "timestep index", "units": "1"}))  # fmt: skip
        encoding["time"] = {"_FillValue": None}
    with dask.config.set(scheduler="synchronous"):  # one timestep in memory at a time
        ds.to_netcdf(path, format="NETCDF4", engine="netcdf4", encoding=encoding, unlimited_dims=["time"])


def _vti_bytes(values: np.ndarray, variables: list[str], spacing: Sequence[float],
               origin: Sequence[float] = (0.0, 0.0, 0.0)) -> bytes:  # fmt: skip
    """One (K, Z, Y, X) timestep as VTK XML ImageData, the arrays appended raw (x fastest)."""
    _, z, y, x = values.shape
    extent = f"0 {x - 1} 0 {y - 1} 0 {z - 1}"
    arrays, blobs, offset = [], [], 0
    for name, volume in zip(variables, values, strict=True):
        data = np.ascontiguousarray(volume, dtype="<f4").tobytes()
        arrays.append(f'        <DataArray type="Float32" Name={quoteattr(name)} format="appended" '
                      f'offset="{offset}"/>')  # fmt: skip
        blobs.append(struct.pack("<Q", len(data)) + data)
        offset += 8 + len(data)
    dz, dy, dx = (float(s) for s in spacing)
    oz, oy, ox = (float(o) for o in origin)
    head = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
        f'  <ImageData WholeExtent="{extent}" Origin="{ox!r} {oy!r} {oz!r}" Spacing="{dx!r} {dy!r} {dz!r}">\n'
        f'    <Piece Extent="{extent}">\n'
        f"      <PointData Scalars={quoteattr(variables[0])}>\n" + "\n".join(arrays) + "\n"
        "      </PointData>\n    </Piece>\n  </ImageData>\n"
        '  <AppendedData encoding="raw">\n   _'
    )
    return head.encode() + b"".join(blobs) + b"\n  </AppendedData>\n</VTKFile>\n"


def write_vti_series(folder: Path, stem: str, variables: list[str], labels: list, spacing: Sequence[float],
                     steps: Sequence[int], timestep: Callable[[int], np.ndarray],
                     origin: Sequence[float] = (0.0, 0.0, 0.0),
                     times: Sequence[float] | None = None) -> list[str]:  # fmt: skip
    """``folder/<stem>/t<index>.vti`` for each timestep and the ``.pvd`` text that lists them:
    each file's time the source's (``times``, a number a timestep) where given, else its index."""
    (folder / stem).mkdir(parents=True, exist_ok=True)
    entries = []
    for t in steps:
        name = f"{stem}/t{t:04d}.vti"
        (folder / name).write_bytes(_vti_bytes(timestep(t), variables, spacing, origin))
        when = t if times is None else repr(float(times[t]))
        entries.append(f'    <DataSet timestep="{when}" group="" part="0" file={quoteattr(name)} '
                       f"name={quoteattr(str(labels[t]))}/>")  # fmt: skip
    return ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
            "  <Collection>", *entries, "  </Collection>", "</VTKFile>", ""]  # fmt: skip
