"""cvr's codec against SZ3, ZFP and the best wavelet at matched ratios, on two kinds of data.

Datasets: the default synthetic hydration series (bench/out/baselines/) and a power-law
(k^-11/3, turbulence-like) random field that this bench writes (bench/out/powerlaw_rd/,
8 timesteps x 3 variables x 64^3). For each model preset it trains once with the given
step budget (cached under bench/out/presets/ for the synthetic data, bench/out/rd_powerlaw/
for the other), then encodes with quantized latents and `encode.target_ratio` at each
ratio; the ratio counts every byte, the decoder's weights included. SZ3, ZFP and the five
wavelets get the same bytes per volume; the best wavelet at each ratio is shown.

    .venv/bin/python bench/rate_distortion.py --presets jain2017 shuffle
    .venv/bin/python bench/rate_distortion.py --datasets powerlaw --steps 4000

A preset written ``shuffle+joint:8`` codes the K variables jointly with 8 latent channels
per slice (``model.joint``, ``model.latent_channels``).

Prints a table per dataset and writes bench/out/rate_distortion.json.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np
from common import OUT, autoencoder_psnr, prepare, write_json
from second_field import power_law_series

from cvr import config as cvr_config
from cvr.codecs import build_baselines
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.formats.raw import open_raw
from cvr.formats.stats import load_stats, ranges, to_unit
from cvr.ingest import ingest
from cvr.metrics import score_codec
from cvr.normalise import normalise
from cvr.train import train


def dataset(name: str) -> tuple[dict, object, object]:
    """(config, dataset folder, model cache folder) of a dataset, made if needed."""
    if name == "synthetic":
        cfg, d = prepare("baselines")
        return cfg, d, OUT / "presets"
    folder = OUT / "powerlaw_rd_input"
    if not folder.exists():
        folder.mkdir(parents=True)
        for i, volume in enumerate(power_law_series((64, 64, 64), 3, 8)):
            np.save(folder / f"step{i}.npy", volume)
    cfg = cvr_config.load({"dataset": "powerlaw_rd", "results": str(OUT), "synthetic": {"enabled": False},
                           "input": {"glob": str(folder / "step*.npy")}})  # fmt: skip
    d = cvr_config.dataset_dir(cfg)
    if not (d / "stats.json").exists():
        ingest(cfg, d / "raw.zarr")
        normalise(cfg, d / "raw.zarr", d / "stats.json")
    return cfg, d, OUT / "rd_powerlaw"


def model_section(spec: str) -> dict:
    """``preset`` or ``preset+joint:C`` to the config's model section."""
    preset, _, joint = spec.partition("+")
    if not joint:
        return {"preset": preset}
    _, _, channels = joint.partition(":")
    return {"preset": preset, "joint": True, "latent_channels": int(channels) if channels else None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=["synthetic", "powerlaw"])
    parser.add_argument("--presets", nargs="+", default=["jain2017", "shuffle", "shuffle4", "shuffle+joint:8"])
    parser.add_argument("--ratios", type=float, nargs="+", default=[14, 16, 32, 64, 128])
    parser.add_argument("--steps", type=int, default=10000, help="training steps where no model is cached")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    report = {}
    for name in args.datasets:
        base, d, cache = dataset(name)
        raw = open_raw(d / "raw.zarr")["data"]
        vmin, span = ranges(load_stats(d / "stats.json"))
        t, k = raw.shape[:2]
        volumes = [(v, to_unit(raw[i, v], vmin[v], span[v])) for i in range(t) for v in range(k)]
        voxels = volumes[0][1].size
        rows: dict[str, dict] = {}
        for preset in args.presets:
            folder = cache / preset.replace(":", "_")
            budget = {"max_steps": args.steps, "max_minutes": 120.0}
            cfg = cvr_config.load({**base, "model": model_section(preset), "train": {**base["train"], **budget}})
            if not (folder / "model" / "model.pt").exists():
                train(cfg, d / "raw.zarr", d / "stats.json", folder / "model")
            rows[preset] = {}
            for ratio in args.ratios:
                cfg["encode"].update({"latent": "quantized", "target_ratio": ratio})
                out = folder / f"rd_{ratio:g}.zarr"
                encode(cfg, d / "raw.zarr", d / "stats.json", folder / "model" / "model.pt", out)
                achieved = LatentStore(out, device="cpu").bytes["ratio_with_decoder"]
                psnr = autoencoder_psnr(out, d / "raw.zarr", d / "stats.json")["mean_psnr"]
                rows[preset][ratio] = {"ratio": achieved, "mean_psnr": psnr}
        codecs = build_baselines(base["metrics"], paper_rows=False)
        wavelets = base["metrics"]["wavelets"]
        for codec in codecs:
            rows[codec.name] = {}
            for ratio in args.ratios:
                budget = int(voxels * 4 / ratio)
                scored = [score_codec(codec, vol, budget, float(span[v]), None) for v, vol in volumes]
                rows[codec.name][ratio] = {"ratio": voxels * 4 * len(scored) / sum(s["bytes"] for s in scored),
                                           "mean_psnr": float(np.mean([s["psnr"] for s in scored]))}  # fmt: skip
        best = {r: max(wavelets, key=lambda w, r=r: rows[w][r]["mean_psnr"]) for r in args.ratios}
        report[name] = {"rows": rows, "best_wavelet": best, "volumes": len(volumes)}
        print(f"\n{name}: {t} x {k} volumes of {raw.shape[2:]}; mean PSNR (dB, MAX = 1) at matched ratios "
              f"(achieved ratio in brackets; cvr counts its decoder's weights)")  # fmt: skip
        print(f"{'method':<22}" + "".join(f"{r:>16g}:1" for r in args.ratios))
        shown = [*args.presets, "sz3", "zfp"]
        for method in shown:
            cells = "".join(f"{rows[method][r]['mean_psnr']:>9.2f} ({rows[method][r]['ratio']:6.1f})"
                            for r in args.ratios)  # fmt: skip
            print(f"{method:<22}{cells}")
        cells = "".join(f"{rows[best[r]][r]['mean_psnr']:>9.2f} {best[r]:>8}" for r in args.ratios)
        print(f"{'best wavelet':<22}{cells}")
    write_json("rate_distortion", {"steps": args.steps, "datasets": report})


if __name__ == "__main__":
    main()
