"""Ingest: one .npy file per timestep into ``raw.zarr`` (``cvr ingest``).

The store is a Zarr v3 group with one array ``data`` of shape (T, K, Z, Y, X), float32,
dimension names (time, variable, z, y, x), one chunk per (t, k) volume. Slices for the
autoencoder are taken along z, so a slice is a (Y, X) image. Attributes record the variable
names, timestep labels, voxel spacing and every source file's name, size and SHA-256.
"""

from __future__ import annotations

import glob
import hashlib
import logging
import re
from pathlib import Path

import numpy as np
import zarr

from cvr import __version__, synth
from cvr.config import input_glob
from cvr.errors import CvrError
from cvr.parallel import map_timesteps
from cvr.store import atomic_path

log = logging.getLogger("cvr")

DIMENSIONS = ("time", "variable", "z", "y", "x")


def natural_key(path: str) -> list:
    """Sort key that puts t2 before t10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(path))]


def find_timesteps(pattern: str) -> list[Path]:
    files = sorted(glob.glob(pattern), key=natural_key)
    if not files:
        raise CvrError(f"{pattern}: no input files match this glob.")
    return [Path(f) for f in files]


def _header(path: Path) -> tuple[tuple[int, ...], np.dtype]:
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise CvrError(f"{path}: not a readable .npy file ({e}).") from None
    if not isinstance(arr, np.ndarray):
        raise CvrError(f"{path}: holds several arrays; give one .npy array per timestep.")
    return arr.shape, arr.dtype


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def inspect_inputs(files: list[Path]) -> tuple[tuple[int, int, int, int], np.dtype]:
    """Check that every file holds one real-valued array of the same shape and dtype."""
    shape0, dtype0 = _header(files[0])
    if len(shape0) not in (3, 4):
        raise CvrError(f"{files[0]}: array has shape {shape0}; expected (K, Z, Y, X) or (Z, Y, X).")
    if not (np.issubdtype(dtype0, np.floating) or np.issubdtype(dtype0, np.integer)):
        raise CvrError(f"{files[0]}: dtype {dtype0} is not a real number type.")
    for f in files[1:]:
        shape, dtype = _header(f)
        if shape != shape0:
            raise CvrError(f"{f}: shape {shape} differs from {shape0} of {files[0].name}.")
        if dtype != dtype0:
            raise CvrError(f"{f}: dtype {dtype} differs from {dtype0} of {files[0].name}.")
    kzyx = shape0 if len(shape0) == 4 else (1, *shape0)
    return tuple(int(s) for s in kzyx), dtype0


def variable_names(config: dict, k: int) -> list[str]:
    if config["synthetic"]["enabled"]:
        return synth.variable_names(k)
    names = list(config["input"]["variables"])
    if not names:
        return [f"var{i}" for i in range(k)]
    if len(names) != k:
        raise CvrError(f"config key input.variables names {len(names)} variables but the files hold {k}.")
    if len(set(names)) != len(names):
        raise CvrError("config key input.variables has a name twice.")
    return names


def spacing(config: dict) -> list[float]:
    """Voxel size (z, y, x): the synthetic voxel edge, or input.spacing for the user's files."""
    if config["synthetic"]["enabled"]:
        return [float(config["synthetic"]["voxel_size_um"])] * 3
    return [float(s) for s in config["input"]["spacing"]]


def ingest(config: dict, out: str | Path) -> Path:
    """Read the timesteps named by the config into the Zarr store ``out``."""
    out = Path(out)
    files = find_timesteps(input_glob(config))
    (k, z, y, x), dtype = inspect_inputs(files)
    names = variable_names(config, k)
    t = len(files)
    if dtype != np.float32:
        log.warning("input dtype is %s; the store holds float32 (cast recorded in attrs)", dtype)
    with atomic_path(out) as tmp:
        group = zarr.open_group(tmp, mode="w")
        data = group.create_array(
            "data",
            shape=(t, k, z, y, x),
            chunks=(1, 1, z, y, x),
            dtype="float32",
            dimension_names=DIMENSIONS,
        )

        def write_timestep(i: int) -> dict:
            path = files[i]
            volume = np.load(path, allow_pickle=False).reshape(k, z, y, x)
            bad = ~np.isfinite(volume)
            if bad.any():
                per_var = bad.reshape(k, -1).sum(axis=1)
                v = int(np.argmax(per_var > 0))
                raise CvrError(
                    f"{path}: variable {names[v]} has {int(per_var[v])} NaN or Inf values "
                    f"({int(bad.sum())} in all); clean the data before ingest."
                )
            data[i] = volume.astype(np.float32, copy=False)
            return {"file": str(path), "bytes": path.stat().st_size, "sha256": _sha256(path)}

        sources = map_timesteps(write_timestep, range(t), config, desc="ingest")
        group.attrs.update(
            {
                "cvr_version": __version__,
                "stage": "ingest",
                "variables": names,
                "timesteps": [f.stem for f in files],
                "spacing": spacing(config),
                "source_dtype": str(dtype),
                "source_files": sources,
                "reader": {"format": config["input"]["format"], "glob": input_glob(config)},
            }
        )
    log.info("wrote %s: %d timesteps x %d variables x %s voxels", out, t, k, (z, y, x))
    return out


def open_raw(path: str | Path) -> zarr.Group:
    path = Path(path)
    if not path.exists():
        raise CvrError(f"{path}: raw store not found; run `cvr ingest` first.")
    try:
        group = zarr.open_group(path, mode="r")
        group["data"]
    except (KeyError, FileNotFoundError, ValueError) as e:
        raise CvrError(f"{path}: not a cvr raw store ({e}).") from None
    return group
