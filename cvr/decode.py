"""``cvr decode``: latent.zarr back to .npy, Zarr, NetCDF or VTK in original units, needing nothing else."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

from cvr import __version__, export
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.integrity import ARRAY_CONFIG, consolidate, seal, with_checksum, writes_stores
from cvr.metadata import grid
from cvr.outputs import NPY_MARK, PVD_MARK, atomic_path, claim, overwriting
from cvr.progress import progress

log = logging.getLogger("cvr")


FORMATS = {".npy": "npy", ".zarr": "zarr", ".nc": "netcdf", ".pvd": "vti"}


@writes_stores
def decode(path, out, timestep: int | None = None, device: str = "auto", precision: str | None = None,
           fill: bool = False, fmt: str | None = None) -> Path:  # fmt: skip
    """Decode one timestep to ``.npy`` (K, Z, Y, X), or all (or one) to Zarr, NetCDF (CF) or
    VTK ImageData (``.pvd`` and one ``.vti`` a timestep); ``fmt`` as the extension by default.

    NaN and Inf come back where the source had them, unless ``fill``. Every format but .npy
    streams, one decoded timestep in memory at a time."""
    out = Path(out)
    fmt = fmt or FORMATS.get(out.suffix)
    if fmt not in FORMATS.values() or FORMATS.get(out.suffix) != fmt:
        wanted = ", ".join(f"{f} ({e})" for e, f in FORMATS.items())
        raise CvrError(f"{out}: the output's extension must name its format: {wanted}.")
    kind = {"npy": "decoded-npy", "zarr": "decoded", "netcdf": "decoded-netcdf", "vti": "decoded-vti"}[fmt]
    claim(out, kind, [path])
    store = LatentStore(path, device, precision, nonfinite="fill" if fill else "restore")
    if fmt == "npy":
        if timestep is None:
            raise CvrError(f"{out}: a .npy output holds one timestep; give --timestep or a .zarr output.")
        _write_npy(store, path, out, store.timestep_index(timestep))
        return out
    steps = range(store.shape[0]) if timestep is None else [store.timestep_index(timestep)]
    {"netcdf": _write_netcdf, "vti": _write_vti, "zarr": _write_zarr}[fmt](store, path, out, steps)
    return out


def _spacing(store) -> list[float]:
    return [float(s) for s in store.attrs.get("spacing", [1.0, 1.0, 1.0])]


def _write_npy(store, path, out: Path, t: int) -> None:
    with atomic_path(out, "decoded-npy", [path]) as tmp, open(tmp, "wb") as f:
        np.save(f, store.decode_timestep(t))
        f.write(NPY_MARK)  # after the array, which np.load reads alone: how a rerun knows the file is cvr's
    log.info("wrote %s: timestep %s decoded to (K, Z, Y, X) %s", out, store.timesteps[t], store.shape[1:])


def _write_netcdf(store, path, out: Path, steps) -> None:
    with atomic_path(out, "decoded-netcdf", [path]) as tmp:
        bar = progress(total=len(steps), desc="decode", unit="timestep")

        def timestep(t: int) -> np.ndarray:
            values = store.decode_timestep(t)
            bar.update(1)
            return values

        with bar:
            export.write_netcdf(tmp, store, steps, timestep, {"cvr_output": "decoded-netcdf",
                                                              "decoded_from": str(path)})  # fmt: skip
    log.info("wrote %s: %d decoded timesteps (NetCDF 4, CF)", out, len(steps))


def _write_vti(store, path, out: Path, steps) -> None:
    series = out.with_suffix("")
    with overwriting(False):  # --force replaces the .pvd named, never a folder beside it that is not cvr's
        claim(series, "decoded-vti", [path])
    with atomic_path(series, "decoded-vti", [path], folder_kind="decoded-vti") as tmp:
        tmp.mkdir()
        axes = grid(store.metadata, store.shape[2:], _spacing(store))
        uneven = [a for a in "zyx" if axes[a]["spacing"] is None]
        if uneven:
            raise CvrError(f"{out}: the store's {uneven[0]} coordinates are unevenly spaced, which VTK ImageData "
                           "cannot hold; decode to .nc (NetCDF keeps every coordinate) instead.")  # fmt: skip
        time = store.metadata.get("time")
        lines = export.write_vti_series(tmp.parent, tmp.name, store.variables, store.timesteps,
                                        [axes[a]["spacing"] for a in "zyx"],
                                        progress(steps, desc="decode", unit="timestep"), store.decode_timestep,
                                        origin=[axes[a]["origin"] for a in "zyx"],
                                        times=None if not time else time["values"])  # fmt: skip
    text = "\n".join(lines).replace(f"{tmp.name}/", f"{series.name}/")
    text = text.replace("<VTKFile", f"{PVD_MARK}\n<VTKFile", 1)
    with atomic_path(out, "decoded-vti", [path]) as tmp:
        tmp.write_text(text)
    log.info("wrote %s and %s/: %d timesteps as VTK ImageData (.vti), for ParaView", out, series, len(steps))


def _write_zarr(store, path, out: Path, steps) -> None:
    with atomic_path(out, "decoded", [path]) as tmp:
        group = zarr.open_group(tmp, mode="w")
        _, k, z, y, x = store.shape
        data = group.create_array(
            "data", shape=(len(steps), k, z, y, x), chunks=(1, 1, z, y, x), dtype="float32",
            dimension_names=("time", "variable", "z", "y", "x"), compressors=with_checksum(ZstdCodec(level=3)),
            config=ARRAY_CONFIG,
        )  # fmt: skip
        for j, t in enumerate(progress(steps, desc="decode", unit="timestep")):
            data[j] = store.decode_timestep(t)
        group.attrs.update(
            {"cvr_output": "decoded", "variables": store.variables, "timesteps": [store.timesteps[t] for t in steps],
             "decoded_from": str(path), "cvr_version": __version__}
        )  # fmt: skip
        seal(tmp)
        consolidate(tmp)
    log.info("wrote %s: %d decoded timesteps", out, len(steps))
