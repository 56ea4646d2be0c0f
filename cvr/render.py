"""Render from latent.zarr (``cvr render``): previews, progressive passes, animations,
single images, and the paper's Fig. 6 comparison.

Previews: for each chosen timestep and variable, the volume is decoded slice by slice
from the latent store (nothing else is read) and ray cast to ``previews/t<index>_<var>.png``.

Progressive (``--progressive``): every s-th z-slice decoded first (s = 8, 4, 2, 1 by
default), the slices between them linear in z, one frame per pass; the last pass is the
full decode. Animations: one GIF per variable over the timesteps.

Comparison (Fig. 6): one intermediate timestep of one variable rendered from the
original data, from the best wavelet at the autoencoder's bytes, and from the
autoencoder, side by side, with the transfer function plotted under them.
"""

from __future__ import annotations

import functools
import json
import logging
import time
from pathlib import Path

import numpy as np
from PIL import ImageDraw

from cvr.codecs import WaveletCodec
from cvr.codecs.wavelet import PAPER_WAVELETS
from cvr.formats.latent import LatentStore
from cvr.formats.raw import open_raw
from cvr.formats.stats import load_stats, ranges, to_unit
from cvr.legend import legend_text, with_legend
from cvr.outputs import PNG_METADATA, atomic_path, claim, png_info, read_json
from cvr.progress import progress
from cvr.quality import error_metrics
from cvr.raycast import render
from cvr.transfer_function import (
    TransferFunction,
    fitted_window,
    load_transfer_function,
    variable_window,
    windowed,
)

log = logging.getLogger("cvr")


def image_size(r: dict, size: int | None = None) -> tuple[int, int]:
    """(width, height) from ``render.image_size`` and ``render.image_height``."""
    width = size or r["image_size"]
    height = r["image_height"] if size is None and r.get("image_height") else width
    return int(width), int(height)


def _render(volume: np.ndarray, tf: TransferFunction, config: dict, spacing, size: int | None = None,
            device=None) -> np.ndarray:  # fmt: skip
    r = config["render"]
    return render(
        volume, tf, spacing=spacing, azimuth=r["azimuth"], elevation=r["elevation"], zoom=r["zoom"],
        size=image_size(r, size), step=r["step"], background=r["background"], projection=r["projection"],
        fov=r["fov"], shading=r["shading"], device=device,
    )  # fmt: skip


def _save_png(image: np.ndarray, path: Path, tf: TransferFunction, legend: tuple[float, float, str]) -> None:
    with_legend(image, tf, legend).save(path, format="PNG", pnginfo=png_info())


def _windows(store: LatentStore, config: dict):
    """Variable k's window (:func:`~cvr.transfer_function.variable_window`), fitted once a variable."""
    return functools.cache(lambda k: variable_window(store, k, config["render"]["window"]))


def _jobs(config: dict, store: LatentStore) -> list[tuple[int, int]]:
    steps = sorted({store.timestep_index(t) for t in config["render"]["timesteps"]})
    variables = [store.variable_index(v) for v in config["render"]["variables"]]
    return [(t, k) for t in steps for k in variables]


def _decode(store: LatentStore, t: int, k: int, factor: int) -> np.ndarray:
    """Slice by slice from latent.zarr, at full resolution or 1/factor."""
    return store.decode_volume(t, k, "unit", batch=1) if factor == 1 else store.decode_at(t, k, factor)


def _spacing(store: LatentStore, factor: int = 1) -> list[float]:
    return [float(s) * factor for s in store.attrs["spacing"]]


def previews(config: dict, latent_path, out_dir) -> list[Path]:
    store = LatentStore(latent_path, device=config["train"]["device"])
    tf = load_transfer_function(config)
    out_dir = Path(out_dir)
    factor = config["render"]["resolution"]
    written, window_of = [], _windows(store, config)
    with atomic_path(out_dir, "previews", [latent_path], folder_kind="previews") as tmp:
        tmp.mkdir(parents=True)
        for t, k in progress(_jobs(config, store), desc="render", unit="image"):
            unit = _decode(store, t, k, factor)
            window = window_of(k)  # one a variable, from its first, middle and last timesteps
            name = f"t{t:04d}_{store.variables[k]}.png"
            _save_png(_render(windowed(unit, window), tf, config, _spacing(store, factor)), tmp / name, tf,
                      legend_text(store, k, window))  # fmt: skip
            written.append(out_dir / name)
    log.info("wrote %d previews to %s", len(written), out_dir)
    return written


def render_image(config: dict, latent_path, out, timestep: int, variable) -> Path:
    """One PNG of one timestep and variable, with the config's camera and transfer function."""
    store = LatentStore(latent_path, device=config["train"]["device"])
    t, k = store.timestep_index(timestep), store.variable_index(variable)
    factor = config["render"]["resolution"]
    unit = _decode(store, t, k, factor)
    tf = load_transfer_function(config)
    window = variable_window(store, k, config["render"]["window"])  # as the previews and the animation draw it
    image = _render(windowed(unit, window), tf, config, _spacing(store, factor))
    with atomic_path(out, "png", [latent_path]) as tmp:
        _save_png(image, tmp, tf, legend_text(store, k, window))
    log.info("wrote %s: %s at timestep %s", out, store.variables[k], store.timesteps[t])
    return Path(out)


def progressive(config: dict, latent_path, out_dir) -> list[Path]:
    """The frames of each progressive pass, for the preview timesteps and variables."""
    store = LatentStore(latent_path, device=config["train"]["device"])
    tf = load_transfer_function(config)
    out_dir = Path(out_dir)
    strides = config["render"]["progressive_strides"]
    written, timings, window_of = [], [], _windows(store, config)
    with atomic_path(out_dir, "progressive", [latent_path], folder_kind="progressive") as tmp:
        tmp.mkdir(parents=True)
        for t, k in _jobs(config, store):
            start = time.perf_counter()
            passes = store.decode_progressive(t, k, strides)
            window = window_of(k)
            for i, (stride, unit) in enumerate(progress(passes, total=len(set(strides)), desc="progressive",
                                                    unit="pass")):  # fmt: skip
                name = f"t{t:04d}_{store.variables[k]}_pass{i + 1}_stride{stride}.png"
                _save_png(_render(windowed(unit, window), tf, config, _spacing(store)), tmp / name, tf,
                          legend_text(store, k, window))  # fmt: skip
                timings.append({"timestep": t, "variable": store.variables[k], "pass": i + 1, "stride": stride,
                                "seconds_since_switch": time.perf_counter() - start})  # fmt: skip
                written.append(out_dir / name)
        (tmp / "timings.json").write_text(json.dumps(timings, indent=1) + "\n")
    for row in timings:
        log.info("progressive: t%d %s pass %d (every %d-th slice) after %.2f s", row["timestep"],
                 row["variable"], row["pass"], row["stride"], row["seconds_since_switch"])  # fmt: skip
    log.info("wrote %d progressive frames to %s", len(written), out_dir)
    return written


def animation(config: dict, latent_path, out_dir) -> list[Path]:
    """One GIF per variable: every timestep (or ``render.animation.timesteps``) in turn."""
    a = config["render"]["animation"]
    store = LatentStore(latent_path, device=config["train"]["device"])
    tf = load_transfer_function(config)
    out_dir = Path(out_dir)
    steps = range(store.shape[0]) if a["timesteps"] is None else [store.timestep_index(t) for t in a["timesteps"]]
    variables = [store.variable_index(v) for v in (a["variables"] or config["render"]["variables"])]
    written = []
    with atomic_path(out_dir, "animations", [latent_path], folder_kind="animations") as tmp:
        tmp.mkdir(parents=True)
        for k in variables:
            frames, window = [], variable_window(store, k, config["render"]["window"])  # every frame's
            for t in progress(steps, desc=f"animation {store.variables[k]}", unit="frame"):
                unit = store.decode_volume(t, k, "unit", batch=1)
                image = _render(windowed(unit, window), tf, config, _spacing(store), size=a["image_size"])
                frame = with_legend(image, tf, legend_text(store, k, window))
                ImageDraw.Draw(frame).text((4, 2), f"{store.variables[k]}  t = {store.timesteps[t]}", fill=(0, 0, 0))
                frames.append(frame)
            name = f"{store.variables[k]}.gif"
            frames[0].save(tmp / name, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(1000 / a["fps"]), loop=0)  # fmt: skip
            written.append(out_dir / name)
    log.info("wrote %d animations to %s", len(written), out_dir)
    return written


def comparison(config: dict, raw_path, stats_path, latent_path, summary_path, out) -> Path:
    """Original / best wavelet / autoencoder side by side, with the transfer function."""
    claim(out, "png", [raw_path, stats_path, latent_path, summary_path])
    raw = open_raw(raw_path)
    stats = load_stats(stats_path, raw)
    summary = read_json(summary_path, "metrics summary")
    store = LatentStore(latent_path, device=config["train"]["device"], nonfinite="fill")
    tf = load_transfer_function(config)
    t_count = store.shape[0]
    t = config["render"]["comparison_timestep"]
    t = t_count // 2 if t is None else store.timestep_index(t)
    k = store.variable_index(config["render"]["variables"][0])
    vmin, span = ranges(stats)
    original = to_unit(raw["data"][t, k], vmin[k], span[k])
    wavelet = summary["best_wavelet"]
    codec = WaveletCodec(wavelet, config["metrics"]["level"])
    blob = codec.compress(original, summary["budget_bytes_per_volume"])
    wave = codec.decompress(blob)
    auto = to_unit(store.decode_volume(t, k, "original"), vmin[k], span[k])
    spacing = store.attrs["spacing"]
    panels = [
        ("original", original, None),
        (f"{PAPER_WAVELETS.get(wavelet, wavelet)} ({wavelet})", wave, error_metrics(original, wave)),
        (store.label, auto, error_metrics(original, auto)),
    ]
    ratio = original.nbytes / len(blob)
    window = fitted_window(original, config["render"]["window"])  # the original's, for all three panels
    from matplotlib.figure import Figure  # here, not at the top: previews and animations need none of it (1.5 s)

    from cvr.plots import plot_transfer_function

    fig = Figure(figsize=(12, 5.0))
    grid = fig.add_gridspec(2, 3, height_ratios=[5, 1], hspace=0.12)
    for i, (title, vol, m) in enumerate(progress(panels, desc="comparison", unit="image")):
        ax = fig.add_subplot(grid[0, i])
        ax.imshow(_render(windowed(vol, window), tf, config, spacing))
        sub = "" if m is None else f"\nPSNR {m['psnr']:.2f} dB, max error {m['max_abs_error']:.3f}"
        ax.set_title(f"({'abc'[i]}) {title}{sub}", fontsize=10)
        ax.axis("off")
    low, high, title = legend_text(store, k, window)
    plot_transfer_function(fig.add_subplot(grid[1, :]), tf, (low, high) if high > low else None, title)
    fig.suptitle(
        f"{store.variables[k]}, timestep {store.timesteps[t]}: compressed panels at {ratio:.1f}:1",
        fontsize=11,
    )
    with atomic_path(out, "png") as tmp:
        fig.savefig(tmp, dpi=100, format="png", bbox_inches="tight", metadata=PNG_METADATA)
    log.info("wrote %s", out)
    return Path(out)
