"""The pipeline on a second, different kind of field: a power-law (turbulence-like) random field.

Writes T timesteps of K Gaussian random fields with a k^-(11/3) energy spectrum (Kolmogorov-
like), drifting smoothly in time, as one .npy per timestep, then runs every stage on them
through the user-data path (`synthetic.enabled: false`), exactly as a user's files would
go. Prints the metrics table and writes bench/out/second_field.json.

    .venv/bin/python bench/second_field.py --minutes 4
"""

from __future__ import annotations

import argparse
import logging

import numpy as np
from common import OUT, ROOT, write_json

from cvr import config as cvr_config
from cvr.encode import encode
from cvr.ingest import ingest
from cvr.metrics import compute_metrics
from cvr.normalise import normalise
from cvr.train import train


def power_law_series(shape, k_vars, t_steps, slope=11 / 3, seed=0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    freqs = np.meshgrid(*[np.fft.fftfreq(n) for n in shape], indexing="ij", sparse=True)
    kk = np.sqrt(sum(f**2 for f in freqs))
    amplitude = np.where(kk > 0, kk, np.inf) ** (-(slope + 2) / 2)  # 3D: E(k) ~ k^2 |A|^2
    base = rng.normal(size=(k_vars, 2, *shape))
    phase = rng.uniform(0, 2 * np.pi, size=(k_vars, *shape))
    out = []
    for t in range(t_steps):
        steps = []
        for k in range(k_vars):
            # the phases turn with frequency: large scales drift slowly, small ones fast
            turn = np.exp(1j * (phase[k] + 0.3 * t * (1 + 20 * kk)))
            spectrum = (base[k, 0] + 1j * base[k, 1]) * amplitude * turn
            field = np.fft.ifftn(spectrum).real
            steps.append((field - field.mean()) / field.std() * (1 + k) + 10 * k)
        out.append(np.stack(steps).astype(np.float32))
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=4.0)
    p.add_argument("--steps", type=int, default=4000)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    folder = OUT / "powerlaw_input"
    folder.mkdir(parents=True, exist_ok=True)
    for i, volume in enumerate(power_law_series((64, 64, 64), 3, 8)):
        np.save(folder / f"step{i}.npy", volume)
    cfg = cvr_config.load(ROOT / "config" / "config.yaml")
    cfg.update({"results": str(OUT), "dataset": "powerlaw"})
    cfg["synthetic"]["enabled"] = False
    cfg["input"].update({"glob": str(folder / "step*.npy"), "rename": {"var0": "u", "var1": "v", "var2": "w"}})
    cfg["train"].update({"max_minutes": args.minutes, "max_steps": args.steps})
    cfg = cvr_config.load(cfg)
    d = cvr_config.dataset_dir(cfg)
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    summary = train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", d / "latent.zarr")
    metrics = compute_metrics(cfg, d / "raw.zarr", d / "stats.json", d / "latent.zarr", d / "metrics")
    print(f"power-law field, 8 x 3 x 64^3, {summary['steps']} training steps in {summary['elapsed_s']:.0f} s")
    print(f"{'method':>18} {'bytes':>9} {'ratio':>7} {'mean PSNR':>10} {'max error':>10}")
    for m in metrics["methods"]:
        print(
            f"{m['label']:>18} {m['bytes']:>9} {m['ratio']:>7.2f} {m['mean_psnr']:>10.2f} {m['max_abs_error']:>10.3f}"
        )
    write_json("second_field", {"training": summary, "methods": metrics["methods"]})


if __name__ == "__main__":
    main()
