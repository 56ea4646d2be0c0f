"""Decoded volumes in the formats ParaView, VisIt and the NetCDF tools read.

- NetCDF 4 (CF conventions): dims (time, z, y, x), a coordinate per axis from the voxel
  spacing, the timestep labels in ``timestep_label``, one float32 variable per simulation
  variable, chunked a timestep at a time and zlib-coded; ParaView's NetCDF CF reader and
  xarray open it.
- VTK ImageData (``.vti``, XML, raw appended binary), one file per timestep with one point
  array per variable and the spacing, plus a ``.pvd`` collection that makes them a time
  series in ParaView.

Both stream: one decoded timestep in memory at a time.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from cvr import __version__
from cvr.errors import CvrError


def write_netcdf(path: Path, shape: Sequence[int], variables: list[str], labels: list, spacing: Sequence[float],
                 steps: Sequence[int], timestep: Callable[[int], np.ndarray], attrs: dict) -> None:  # fmt: skip
    """``timestep(t)`` (K, Z, Y, X) for each t of ``steps`` into a CF NetCDF 4 file at ``path``.

    The NetCDF library reports a full disk or a failed write as a RuntimeError of its own; it
    comes back as the OSError (or the sentence) it stands for, naming the file."""
    try:
        _write_netcdf(path, shape, variables, labels, spacing, steps, timestep, attrs)
    except RuntimeError as e:
        import errno
        import shutil

        if shutil.disk_usage(Path(path).parent).free < 64 * 2**20:
            raise OSError(errno.ENOSPC, "no space left on device", str(path)) from None
        raise CvrError(f"{path}: the NetCDF library could not write the file ({e}).") from None


def _write_netcdf(path, shape, variables, labels, spacing, steps, timestep, attrs) -> None:
    import netCDF4

    _, _, z, y, x = shape
    with netCDF4.Dataset(path, "w", format="NETCDF4") as nc:
        nc.Conventions = "CF-1.8"
        nc.history = f"decoded by cvr {__version__}"
        for key, value in attrs.items():
            setattr(nc, key, value)
        nc.createDimension("time", None)
        for name, n in (("z", z), ("y", y), ("x", x)):
            nc.createDimension(name, n)
        time = nc.createVariable("time", "i4", ("time",))
        time.long_name = "timestep index"
        time.axis = "T"
        label = nc.createVariable("timestep_label", str, ("time",))
        label.long_name = "timestep label of the source"
        for name, n, d in (("z", z, spacing[0]), ("y", y, spacing[1]), ("x", x, spacing[2])):
            coord = nc.createVariable(name, "f8", (name,))
            coord[:] = np.arange(n) * float(d)
            coord.axis = name.upper()
            coord.long_name = f"{name} (voxel spacing {float(d):g})"
        arrays = []
        for name in variables:
            v = nc.createVariable(name, "f4", ("time", "z", "y", "x"), zlib=True, complevel=1,
                                  chunksizes=(1, z, y, x))  # fmt: skip
            v.long_name = name
            arrays.append(v)
        for j, t in enumerate(steps):
            values = timestep(t)
            time[j] = t
            label[j] = str(labels[t])
            for k, v in enumerate(arrays):
                v[j] = values[k]


def _vti_bytes(values: np.ndarray, variables: list[str], spacing: Sequence[float]) -> bytes:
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
    head = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
        f'  <ImageData WholeExtent="{extent}" Origin="0 0 0" Spacing="{dx:g} {dy:g} {dz:g}">\n'
        f'    <Piece Extent="{extent}">\n'
        f"      <PointData Scalars={quoteattr(variables[0])}>\n" + "\n".join(arrays) + "\n"
        "      </PointData>\n    </Piece>\n  </ImageData>\n"
        '  <AppendedData encoding="raw">\n   _'
    )
    return head.encode() + b"".join(blobs) + b"\n  </AppendedData>\n</VTKFile>\n"


def write_vti_series(folder: Path, stem: str, variables: list[str], labels: list, spacing: Sequence[float],
                     steps: Sequence[int], timestep: Callable[[int], np.ndarray]) -> list[str]:  # fmt: skip
    """``folder/<stem>/t<index>.vti`` for each timestep and the ``.pvd`` text that lists them."""
    (folder / stem).mkdir(parents=True, exist_ok=True)
    entries = []
    for t in steps:
        name = f"{stem}/t{t:04d}.vti"
        (folder / name).write_bytes(_vti_bytes(timestep(t), variables, spacing))
        entries.append(f'    <DataSet timestep="{t}" group="" part="0" file={quoteattr(name)} '
                       f"name={quoteattr(str(labels[t]))}/>")  # fmt: skip
    return ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
            "  <Collection>", *entries, "  </Collection>", "</VTKFile>", ""]  # fmt: skip
