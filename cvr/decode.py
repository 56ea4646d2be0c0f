"""``cvr decode``: latent.zarr back to .npy or Zarr in original units, needing nothing else."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

from cvr import __version__
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.integrity import ARRAY_CONFIG, seal, with_checksum, writes_stores
from cvr.outputs import atomic_path, claim

log = logging.getLogger("cvr")


@writes_stores
def decode(path, out, timestep: int | None = None, device: str = "auto", precision: str | None = None,
           fill: bool = False) -> Path:  # fmt: skip
    """Decode one timestep to ``.npy`` (K, Z, Y, X), or all (or one) to a Zarr store.

    NaN and Inf come back where the source had them, unless ``fill``."""
    out = Path(out)
    if out.suffix not in (".npy", ".zarr"):
        raise CvrError(f"{out}: output must end in .npy (one timestep) or .zarr.")
    claim(out, "decoded-npy" if out.suffix == ".npy" else "decoded", [path])
    store = LatentStore(path, device, precision, nonfinite="fill" if fill else "restore")
    if out.suffix == ".npy":
        if timestep is None:
            raise CvrError(f"{out}: a .npy output holds one timestep; give --timestep or a .zarr output.")
        t = store.timestep_index(timestep)
        with atomic_path(out, "decoded-npy", [path]) as tmp, open(tmp, "wb") as f:
            np.save(f, store.decode_timestep(t))
        log.info("wrote %s: timestep %s decoded to (K, Z, Y, X) %s", out, store.timesteps[t], store.shape[1:])
        return out
    if out.suffix != ".zarr":
        raise CvrError(f"{out}: output must end in .npy (one timestep) or .zarr.")
    steps = range(store.shape[0]) if timestep is None else [store.timestep_index(timestep)]
    with atomic_path(out, "decoded", [path]) as tmp:
        group = zarr.open_group(tmp, mode="w")
        _, k, z, y, x = store.shape
        data = group.create_array(
            "data", shape=(len(steps), k, z, y, x), chunks=(1, 1, z, y, x), dtype="float32",
            dimension_names=("time", "variable", "z", "y", "x"), compressors=with_checksum(ZstdCodec(level=3)),
            config=ARRAY_CONFIG,
        )  # fmt: skip
        for j, t in enumerate(steps):
            data[j] = store.decode_timestep(t)
        group.attrs.update(
            {"cvr_output": "decoded", "variables": store.variables, "timesteps": [store.timesteps[t] for t in steps],
             "decoded_from": str(path), "cvr_version": __version__}
        )  # fmt: skip
        seal(tmp)
    log.info("wrote %s: %d decoded timesteps", out, len(steps))
    return out
