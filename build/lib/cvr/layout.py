"""The one place that names every path under ``{results}/{dataset}/``.

The CLI's defaults, the Snakemake rules (``workflow/rules/common.smk``) and the report all
take their paths from :func:`paths`, so the layout cannot drift between them.
"""

from __future__ import annotations

from pathlib import Path

from cvr.config import dataset_dir

#: name -> path relative to the dataset's folder; ``{block}`` is a block's index
LAYOUT = {
    "input": "input",
    "raw": "raw.zarr",
    "stats": "stats.json",
    "model_dir": "model",
    "model": "model/model.pt",
    "train_log": "model/train_log.csv",
    "training_plot": "model/training.png",
    "encode_plan": "encode/plan.json",
    "encode_block": "encode/block{block}.zarr",
    "latent": "latent.zarr",
    "metrics": "metrics",
    "metrics_table": "metrics/metrics.csv",
    "summary": "metrics/summary.json",
    "psnr_plot": "metrics/psnr.png",
    "metrics_block": "metrics/blocks/block{block}.json",
    "curve_table": "metrics/rate_distortion.csv",
    "curve": "metrics/rate_distortion.json",
    "curve_plot": "metrics/rate_distortion.png",
    "previews": "previews",
    "progressive": "progressive",
    "animations": "animations",
    "filters": "filters",
    "comparison": "comparison.png",
    "report": "report.html",
    "logs": "logs",
}


def paths(config: dict) -> dict[str, Path]:
    """Every output's path for the config's results folder and dataset."""
    return under(dataset_dir(config))


def under(folder: str | Path) -> dict[str, Path]:
    """The same layout under a dataset folder given directly."""
    folder = Path(folder)
    return {name: folder / rel for name, rel in LAYOUT.items()}


def log_path(config: dict, job: str) -> Path:
    """Where the log of one job (a rule's name, with its block) goes."""
    return dataset_dir(config) / LAYOUT["logs"] / f"{job}.log"
