"""``cvr synth``: write the synthetic hydration-like dataset (cvr.synthetic), one .npy per timestep."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cvr.outputs import atomic_path
from cvr.progress import progress
from cvr.synthetic import from_config

log = logging.getLogger("cvr")


def write(cfg: dict, out_dir: str | Path) -> list[Path]:
    """Write one ``t{i:04d}.npy`` per timestep into ``out_dir`` (atomically, as a folder)."""
    series = from_config(cfg)
    out_dir = Path(out_dir)
    with atomic_path(out_dir, "input", folder_kind="input") as tmp:
        tmp.mkdir(parents=True)
        for i in progress(range(series.t), desc="synth", unit="timestep"):
            np.save(tmp / f"t{i:04d}.npy", series.timestep(i))
    files = sorted(out_dir.glob("t*.npy"))
    log.info(
        "wrote %d timesteps of %s x %s (K x Z x Y x X) to %s",
        len(files),
        series.k,
        series.shape,
        out_dir,
    )
    return files
