"""Normalise: per-variable statistics of ``raw.zarr`` in one Dask pass (``cvr normalise``).

The paper normalises each variable to [0, 1] with its min and max over all timesteps;
``stats.json`` keeps those and the mean, standard deviation and NaN/Inf counts.
A constant variable (min == max) normalises to 0 and decodes back to the constant exactly.
"""

from __future__ import annotations

import logging
from pathlib import Path

import dask.array as da
import numpy as np

from cvr.formats.raw import MASK_CODES, open_raw, seal_of
from cvr.formats.stats import bind
from cvr.outputs import write_json
from cvr.parallel import compute

log = logging.getLogger("cvr")


def compute_stats(config: dict, raw: str | Path) -> dict:
    """Per-variable min, max, mean, std (float64 sums) and NaN/Inf counts, in one pass over the store.

    Ingest refuses NaN and Inf or replaces them (``input.nonfinite: fill``) and marks them in
    the ``mask`` array; the counts come from that mask, and from the data itself for a store
    written otherwise. The statistics are of the stored values, fill values included, because
    those are what is normalised and compressed.
    """
    group = open_raw(raw)
    arr = da.from_zarr(group["data"])
    axes = (0, 2, 3, 4)
    finite = da.isfinite(arr)
    clean = da.where(finite, arr, np.nan).astype(np.float64)
    parts = [
        da.nanmin(clean, axis=axes),
        da.nanmax(clean, axis=axes),
        da.nanmean(clean, axis=axes),
        da.nanstd(clean, axis=axes),
        da.isnan(arr).sum(axis=axes),
        da.isinf(arr).sum(axis=axes),
    ]
    if "mask" in group:
        mask = da.from_zarr(group["mask"])
        parts += [(mask == MASK_CODES["nan"]).sum(axis=axes),
                  ((mask == MASK_CODES["posinf"]) | (mask == MASK_CODES["neginf"])).sum(axis=axes)]  # fmt: skip
    results = compute(parts, config, arr.shape[0])
    vmin, vmax, mean, std, nans, infs = results[:6]
    if len(results) > 6:
        nans, infs = nans + results[6], infs + results[7]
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
    # the tag by which a rerun may replace it; bound to raw.zarr's seal and to its own contents
    stats = bind({"cvr_output": "stats", **compute_stats(config, raw)}, seal_of(open_raw(raw)))
    write_json(out, stats, "stats", [raw])
    log.info("wrote %s: min/max/mean/std of %d variables", out, len(stats["variables"]))
    return stats


