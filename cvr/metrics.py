"""Metrics: the autoencoder against the paper's wavelets at the same bytes (``cvr metrics``).

Per timestep and variable, on data normalised to [0, 1] with the min and max of
``stats.json``: MSE, PSNR = 10 log10(1 / MSE) (MAX = 1, as the paper) and the largest
absolute error. Every wavelet gets, per (t, k) volume, the autoencoder's bytes per volume:
its latents plus an equal share of the decoder's weights.

Writes ``metrics.csv`` (one row per timestep, variable and method), ``summary.json``
(one entry per method) and ``psnr.png`` (PSNR against timestep).
"""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch

from cvr.codecs import WaveletCodec
from cvr.codecs.wavelet import PAPER_WAVELETS
from cvr.ingest import open_raw
from cvr.latent import LatentStore
from cvr.normalise import load_stats, ranges, to_unit
from cvr.parallel import dask_workers, map_timesteps, torch_threads
from cvr.store import atomic_path, write_json

log = logging.getLogger("cvr")

FIELDS = ["timestep", "variable", "method", "bytes", "ratio", "mse", "psnr", "max_abs_error"]
AUTOENCODER = "autoencoder"


def error_metrics(reference: np.ndarray, reconstruction: np.ndarray) -> dict:
    diff = reconstruction.astype(np.float64) - reference.astype(np.float64)
    mse = float(np.mean(diff**2))
    return {
        "mse": mse,
        "psnr": math.inf if mse == 0 else 10 * math.log10(1.0 / mse),
        "max_abs_error": float(np.max(np.abs(diff))),
    }


def _summarise(rows: list[dict], method: str, raw_bytes: int) -> dict:
    mine = [r for r in rows if r["method"] == method]
    mse = np.array([r["mse"] for r in mine])
    psnr = np.array([r["psnr"] for r in mine])
    total = int(sum(r["bytes"] for r in mine))
    finite = psnr[np.isfinite(psnr)]
    mean_mse = float(mse.mean())
    return {
        "method": method,
        "label": PAPER_WAVELETS.get(method, "CNN autoencoder" if method == AUTOENCODER else method),
        "bytes": total,
        "ratio": raw_bytes / total,
        "mean_mse": mean_mse,
        "mean_psnr": float(finite.mean()) if finite.size else None,
        "min_psnr": float(finite.min()) if finite.size else None,
        "psnr_of_mean_mse": None if mean_mse == 0 else 10 * math.log10(1.0 / mean_mse),
        "max_abs_error": float(max(r["max_abs_error"] for r in mine)),
        "mean_psnr_per_variable": {
            var: float(np.mean([r["psnr"] for r in mine if r["variable"] == var]))
            for var in dict.fromkeys(r["variable"] for r in mine)
        },
    }


def compute_metrics(config: dict, raw_path, stats_path, latent_path, out_dir) -> dict:
    out_dir = Path(out_dir)
    raw = open_raw(raw_path)
    data = raw["data"]
    t, k, z, y, x = data.shape
    stats = load_stats(stats_path)
    vmin, span = ranges(stats)
    store = LatentStore(latent_path, device=config["train"]["device"])
    accounting = store.bytes
    budget = accounting["total_bytes"] // (t * k)
    volume_raw_bytes = z * y * x * 4
    codecs = [WaveletCodec(w, config["metrics"]["level"]) for w in config["metrics"]["wavelets"]]
    torch.set_num_threads(torch_threads(dask_workers(config, t)))
    names = raw.attrs["variables"]

    def one_timestep(i: int) -> list[dict]:
        rows = []
        volume = data[i]
        for v in range(k):
            ref = to_unit(volume[v], vmin[v], span[v])
            decoded = to_unit(store.decode_volume(i, v, "original"), vmin[v], span[v])
            rows.append({"timestep": i, "variable": names[v], "method": AUTOENCODER,
                         "bytes": accounting["total_bytes"] / (t * k),
                         **error_metrics(ref, decoded)})  # fmt: skip
            for codec in codecs:
                blob = codec.compress(ref, budget)
                rows.append({"timestep": i, "variable": names[v], "method": codec.name,
                             "bytes": len(blob),
                             **error_metrics(ref, codec.decompress(blob))})  # fmt: skip
        for r in rows:
            r["ratio"] = volume_raw_bytes / r["bytes"]
        return rows

    rows = [r for part in map_timesteps(one_timestep, range(t), config, desc="metrics") for r in part]
    methods = [AUTOENCODER, *[c.name for c in codecs]]
    summary = {
        "budget_bytes_per_volume": budget,
        "bytes": accounting,
        "methods": [_summarise(rows, m, accounting["raw_bytes"]) for m in methods],
    }
    wavelets = [s for s in summary["methods"] if s["method"] != AUTOENCODER]
    summary["best_wavelet"] = max(wavelets, key=lambda s: s["mean_psnr"] or -math.inf)["method"]
    ae = summary["methods"][0]
    summary["autoencoder_beats_every_wavelet"] = all(
        (ae["mean_psnr"] or -math.inf) > (s["mean_psnr"] or -math.inf) for s in wavelets
    )

    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / "metrics.csv") as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        for r in rows:
            writer.writerow({key: r[key] for key in FIELDS})
    write_json(out_dir / "summary.json", _json_safe(summary))
    plot_psnr(rows, methods, names, out_dir / "psnr.png")
    log.info("wrote %s: metrics.csv, summary.json, psnr.png", out_dir)
    return summary


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    return obj


def plot_psnr(rows: list[dict], methods: list[str], variables: list[str], path: Path) -> None:
    """PSNR against timestep, one panel per variable (at most 8), one line per method."""
    shown = variables[:8]
    cols = min(4, len(shown))
    nrows = math.ceil(len(shown) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 3 * nrows), squeeze=False, sharex=True)
    for ax, var in zip(axes.flat, shown, strict=False):
        for m in methods:
            pts = sorted((r["timestep"], r["psnr"]) for r in rows if r["variable"] == var and r["method"] == m)
            label = PAPER_WAVELETS.get(m, "CNN autoencoder" if m == AUTOENCODER else m)
            style = {"lw": 2.5, "color": "black"} if m == AUTOENCODER else {"lw": 1.2}
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", ms=3, label=label, **style)
        ax.set_title(var)
        ax.set_xlabel("timestep")
        ax.set_ylabel("PSNR (dB)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(shown) :]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(methods), fontsize=8)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
