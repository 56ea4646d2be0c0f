"""Normalise: per-variable statistics of ``raw.zarr`` in one Dask pass (``cvr normalise``).

The paper normalises each variable to [0, 1] with its min and max over all timesteps;
``stats.json`` keeps those and the mean, standard deviation and NaN/Inf counts.
A constant variable (min == max) normalises to 0 and decodes back to the constant exactly.
"""

from __future__ import annotations

import logging
from pathlib import Path

import dask
import dask.array as da
import numpy as np

from cvr.ingest import open_raw
from cvr.parallel import dask_workers
from cvr.store import read_json, write_json

log = logging.getLogger("cvr")


def compute_stats(config: dict, raw: str | Path) -> dict:
    group = open_raw(raw)
    arr = da.from_zarr(group["data"])  # chunks: one (t, k) volume
    axes = (0, 2, 3, 4)
    finite = da.isfinite(arr)
    results = dask.compute(
        da.nanmin(da.where(finite, arr, np.nan), axis=axes),
        da.nanmax(da.where(finite, arr, np.nan), axis=axes),
        da.nanmean(da.where(finite, arr, np.nan), axis=axes),
        da.nanstd(da.where(finite, arr, np.nan), axis=axes),
        da.isnan(arr).sum(axis=axes),
        da.isinf(arr).sum(axis=axes),
        scheduler=config["dask"]["scheduler"],
        num_workers=dask_workers(config, arr.shape[0]),
    )
    vmin, vmax, mean, std, nans, infs = results
    names = group.attrs["variables"]
    return {
        "source": str(raw),
        "count_per_variable": int(np.prod(arr.shape) // arr.shape[1]),
        "variables": [
            {
                "name": names[i],
                "min": float(vmin[i]),
                "max": float(vmax[i]),
                "mean": float(mean[i]),
                "std": float(std[i]),
                "nan": int(nans[i]),
                "inf": int(infs[i]),
            }
            for i in range(len(names))
        ],
    }


def normalise(config: dict, raw: str | Path, out: str | Path) -> dict:
    stats = compute_stats(config, raw)
    write_json(out, stats)
    log.info("wrote %s: min/max/mean/std of %d variables", out, len(stats["variables"]))
    return stats


def load_stats(path: str | Path) -> dict:
    return read_json(path, "statistics file")


def ranges(stats: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per-variable (min, max - min) as float32; a constant variable gets a span of 1.

    With span 1 the normalised constant is 0 and ``x * span + min`` gives it back exactly.
    """
    vmin = np.array([v["min"] for v in stats["variables"]], dtype=np.float32)
    vmax = np.array([v["max"] for v in stats["variables"]], dtype=np.float32)
    span = vmax - vmin
    return vmin, np.where(span > 0, span, np.float32(1.0)).astype(np.float32)


def to_unit(volume: np.ndarray, vmin: float, span: float) -> np.ndarray:
    """Original units to [0, 1]."""
    return ((volume - np.float32(vmin)) / np.float32(span)).astype(np.float32, copy=False)


def from_unit(volume: np.ndarray, vmin: float, span: float) -> np.ndarray:
    """[0, 1] to original units."""
    return (volume * np.float32(span) + np.float32(vmin)).astype(np.float32, copy=False)
