"""Render previews from latent.zarr and the paper's Fig. 6 comparison (``cvr render``).

Previews: for each chosen timestep and variable, the volume is decoded slice by slice
from the latent store (nothing else is read) and ray cast to ``previews/t<index>_<var>.png``.

Comparison (Fig. 6): one intermediate timestep of one variable rendered from the
original data, from the best wavelet at the autoencoder's bytes, and from the
autoencoder, side by side, with the transfer function plotted under them.
"""

from __future__ import annotations

import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from PIL import Image
from tqdm.auto import tqdm

from cvr.codecs import WaveletCodec
from cvr.codecs.wavelet import PAPER_WAVELETS
from cvr.config import REPO_ROOT
from cvr.ingest import open_raw
from cvr.latent import LatentStore
from cvr.metrics import error_metrics
from cvr.normalise import load_stats, ranges, to_unit
from cvr.raycast import render, to_uint8
from cvr.store import atomic_path, read_json
from cvr.transfer_function import TransferFunction

log = logging.getLogger("cvr")


def load_transfer_function(config: dict) -> TransferFunction:
    path = Path(config["render"]["transfer_function"])
    if not path.is_absolute() and not path.exists() and (REPO_ROOT / path).exists():
        path = REPO_ROOT / path
    return TransferFunction.load(path)


def _render(volume: np.ndarray, tf: TransferFunction, config: dict, spacing) -> np.ndarray:
    r = config["render"]
    return render(
        volume, tf, spacing=spacing, azimuth=r["azimuth"], elevation=r["elevation"],
        size=(r["image_size"], r["image_size"]), step=r["step"], background=r["background"],
    )  # fmt: skip


def plot_transfer_function(ax, tf: TransferFunction) -> None:
    """Colour bar of the interpolated colours with the opacity curve over it (Fig. 6g-h)."""
    s = np.linspace(0, 1, 256)
    rgb, alpha = tf(s)
    ax.imshow(rgb[None], extent=(0, 255, 0, 1), aspect="auto")
    ax.plot(s * 255, alpha, color="black", lw=1.5)
    ax.plot(tf.intensity, tf.opacity, "o", color="white", mec="black", ms=5)
    ax.set_xlim(0, 255)
    ax.set_ylim(0, 1)
    ax.set_xlabel("intensity")
    ax.set_ylabel("opacity")


def previews(config: dict, latent_path, out_dir) -> list[Path]:
    store = LatentStore(latent_path, device=config["train"]["device"])
    tf = load_transfer_function(config)
    out_dir = Path(out_dir)
    steps = sorted({store.timestep_index(t) for t in config["render"]["timesteps"]})
    variables = [store.variable_index(v) for v in config["render"]["variables"]]
    written = []
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        jobs = [(t, k) for t in steps for k in variables]
        for t, k in tqdm(jobs, desc="render", unit="image"):
            unit = store.decode_volume(t, k, "unit")  # slice by slice from latent.zarr
            image = _render(unit, tf, config, store.attrs["spacing"])
            name = f"t{t:04d}_{store.variables[k]}.png"
            Image.fromarray(to_uint8(image)).save(tmp / name)
            written.append(out_dir / name)
    log.info("wrote %d previews to %s", len(written), out_dir)
    return written


def comparison(config: dict, raw_path, stats_path, latent_path, summary_path, out) -> Path:
    """Original / best wavelet / autoencoder side by side, with the transfer function."""
    raw = open_raw(raw_path)
    stats = load_stats(stats_path)
    summary = read_json(summary_path, "metrics summary")
    store = LatentStore(latent_path, device=config["train"]["device"])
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
        ("CNN autoencoder", auto, error_metrics(original, auto)),
    ]
    ratio = original.nbytes / len(blob)
    fig = plt.figure(figsize=(12, 5.0))
    grid = fig.add_gridspec(2, 3, height_ratios=[5, 1], hspace=0.12)
    for i, (title, vol, m) in enumerate(tqdm(panels, desc="comparison", unit="image")):
        ax = fig.add_subplot(grid[0, i])
        ax.imshow(_render(vol, tf, config, spacing))
        sub = "" if m is None else f"\nPSNR {m['psnr']:.2f} dB, max error {m['max_abs_error']:.3f}"
        ax.set_title(f"({'abc'[i]}) {title}{sub}", fontsize=10)
        ax.axis("off")
    plot_transfer_function(fig.add_subplot(grid[1, :]), tf)
    fig.suptitle(
        f"{store.variables[k]}, timestep {store.timesteps[t]}: compressed panels at {ratio:.1f}:1",
        fontsize=11,
    )
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=100, format="png", bbox_inches="tight")
    plt.close(fig)
    log.info("wrote %s", out)
    return Path(out)
