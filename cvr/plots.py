"""Every plot cvr draws, through matplotlib's object API (no pyplot, no global backend).

Each PNG carries cvr's ``Software`` text (:data:`cvr.outputs.PNG_METADATA`), by which a
rerun knows it may replace it.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from cvr.codecs import BASELINES, STORE_METHODS
from cvr.outputs import PNG_METADATA, atomic_path
from cvr.transfer_function import TransferFunction


def _figure(figsize: tuple[float, float]):
    """A matplotlib Figure, imported when a plot is drawn (a second of import a stage that only
    labels its methods does not pay)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def timesteps_of(steps) -> str:
    """``timestep 3`` or ``timesteps 0, 5, 9``: the timesteps a figure is of, in words."""
    steps = list(steps)
    return f"timestep{'s' if len(steps) != 1 else ''} {', '.join(map(str, steps))}"


def read_training_log(path: str | Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def plot_training(log_csv: str | Path, out: str | Path) -> None:
    """Validation PSNR and training loss against step, with wall time on a second axis."""
    rows = read_training_log(log_csv)
    fig = _figure(figsize=(10, 3.4))
    ax = fig.subplots(1, 2)
    steps = [r["step"] for r in rows]
    ax[0].plot(steps, [r["val_psnr"] for r in rows], marker="o", ms=3, color="black")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("validation PSNR (dB)")
    ax[0].grid(alpha=0.3)
    top = ax[0].secondary_xaxis(
        "top",
        functions=(
            lambda s: s * (rows[-1]["elapsed_s"] / max(rows[-1]["step"], 1)),
            lambda e: e / max(rows[-1]["elapsed_s"] / max(rows[-1]["step"], 1), 1e-9),
        ),
    )
    top.set_xlabel("training time (s)")
    ax[1].plot(steps, [r["train_loss"] for r in rows], marker="o", ms=3)
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("training loss (BCE)")
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=100, format="png", metadata=PNG_METADATA)


def _finite_or(value, ceiling: float) -> float:
    return ceiling if value is None or not math.isfinite(float(value)) else float(value)


def plot_psnr(rows: list[dict], methods: list[str], variables: list[str], labels: dict, path: Path) -> None:
    """PSNR against timestep, one panel per variable (at most 8), one line per method."""
    shown = variables[:8]
    cols = min(4, len(shown))
    nrows = math.ceil(len(shown) / cols)
    fig = _figure(figsize=(4 * cols, 3 * nrows))
    axes = fig.subplots(nrows, cols, squeeze=False, sharex=True)
    from matplotlib.ticker import MaxNLocator

    for ax, var in zip(axes.flat, shown, strict=False):
        here = [r for r in rows if r["variable"] == var and r["method"] in methods]
        finite = [float(r["psnr"]) for r in here if r["psnr"] is not None and math.isfinite(float(r["psnr"]))]
        # a lossless volume (PSNR infinite) is drawn at a ceiling above every finite point, marked
        ceiling = (max(finite) if finite else 100.0) + 5.0
        exact = False
        for m in methods:
            pts = sorted((r["timestep"], _finite_or(r["psnr"], ceiling)) for r in here if r["method"] == m)
            exact |= any(y == ceiling for _, y in pts)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", ms=3, label=label_of(m, labels),
                    **style_of(m))  # fmt: skip
        if exact:
            ax.axhline(ceiling, color="grey", lw=0.6, ls=":")
            ax.annotate("lossless (PSNR infinite)", (0.01, ceiling), xycoords=("axes fraction", "data"),
                        fontsize=7, color="grey", va="bottom")  # fmt: skip
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(var)
        ax.set_xlabel("timestep")
        ax.set_ylabel("PSNR (dB)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(shown) :]:
        ax.axis("off")
    handles, names = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(len(methods), 4), fontsize=8)
    fig.tight_layout(rect=(0, 0.06 * math.ceil(len(methods) / 4), 1, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png", metadata=PNG_METADATA)


def plot_curve(result: dict, path: Path) -> None:
    """Mean PSNR against compression ratio (log axis), one line per method."""
    fig = _figure(figsize=(7.5, 4.8))
    ax = fig.subplots()
    methods = list(dict.fromkeys(p["method"] for p in result["points"]))
    for m in methods:
        pts = sorted((p["ratio"], p["mean_psnr"]) for p in result["points"] if p["method"] == m)
        label = next(p["label"] for p in result["points"] if p["method"] == m)
        if m in STORE_METHODS:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="*", ms=16, ls="none", color="black",
                    label=f"{label} (one rate)")  # fmt: skip
        else:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", ms=4, label=label, **style_of(m))
    ax.set_xscale("log", base=2)
    ax.set_xlabel("compression ratio (raw float32 bytes / bytes)")
    ax.set_ylabel("mean PSNR (dB), MAX = 1")
    ax.set_title(f"Rate-distortion on {timesteps_of(result['timesteps'])}")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png", metadata=PNG_METADATA)


def plot_transfer_function(ax, tf: TransferFunction, values: tuple[float, float] | None = None,
                           label: str | None = None) -> None:  # fmt: skip
    """Colour bar of the interpolated colours with the opacity curve over it (Fig. 6g-h); on an
    axis of the data's ``values`` (the window's ends, in the data's units, named by ``label``)
    where given, else of the intensity 0-255."""
    lo, hi = values if values is not None else (0.0, 255.0)
    s = np.linspace(0, 1, 256)
    rgb, alpha = tf(s)
    ax.imshow(rgb[None], extent=(lo, hi, 0, 1), aspect="auto")
    ax.plot(lo + s * (hi - lo), alpha, color="black", lw=1.5)
    ax.plot(lo + tf.intensity / 255.0 * (hi - lo), tf.opacity, "o", color="white", mec="black", ms=5)
    ax.set_xlim(lo, hi)
    ax.set_ylim(0, 1)
    ax.set_xlabel(label if values is not None and label else "intensity")
    ax.set_ylabel("opacity")


def transfer_function_plot(tf: TransferFunction, out) -> Path:
    """The colour bar with the opacity curve over it, as the paper's Fig. 5 and 6g-h."""
    fig = _figure(figsize=(6, 1.6))
    ax = fig.subplots()
    plot_transfer_function(ax, tf)
    ax.set_title(tf.name or "transfer function", fontsize=10)
    with atomic_path(out, "png") as tmp:
        fig.savefig(tmp, dpi=100, format="png", bbox_inches="tight", metadata=PNG_METADATA)
    return Path(out)


def label_of(method: str, labels: dict) -> str:
    return labels.get(method, method)


def style_of(method: str) -> dict:
    if method in STORE_METHODS:
        return {"lw": 2.5, "color": "black"}
    if method in BASELINES:
        return {"lw": 1.8, "ls": "--"}
    return {"lw": 1.1}
