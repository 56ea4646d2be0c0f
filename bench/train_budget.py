"""How much training does the paper's autoencoder need to beat the wavelets at equal bytes?

Trains `jain2017` on the default synthetic dataset in segments (resuming from the
checkpoint each time), and after each segment encodes the whole dataset and computes the
autoencoder's mean PSNR exactly as `cvr metrics` does. The wavelets, which need no
training, are computed once at the autoencoder's bytes. Prints one row per milestone and
writes bench/out/train_budget.json.

    .venv/bin/python bench/train_budget.py --minutes 30
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys

from common import autoencoder_psnr, prepare, write_json

from cvr.encode import encode
from cvr.metrics import compute_metrics
from cvr.models.io import load_model


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=30.0, help="total training budget")
    p.add_argument("--milestones", type=int, nargs="+", default=[500, 1000, 2000, 4000, 8000, 16000, 32000, 64000])
    p.add_argument("--precision", default="auto")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    cfg, d = prepare("budget", {"train": {"precision": args.precision, "patience": 10**6, "eval_every": 500,
                                          "checkpoint_every": 500}})  # fmt: skip
    rows, wavelets = [], None
    for milestone in args.milestones:
        cfg["train"]["max_steps"] = milestone
        cfg["train"]["max_minutes"] = args.minutes
        # each segment in its own process, as the DAG runs it (and resuming from the checkpoint)
        command = [sys.executable, "-m", "cvr", "train", "--config", json.dumps(cfg), "--raw", str(d / "raw.zarr"),
                   "--stats", str(d / "stats.json"), "--out", str(d / "model")]  # fmt: skip
        subprocess.run(command, check=True, stderr=subprocess.DEVNULL)
        summary = load_model(d / "model" / "model.pt")[1]["summary"]
        encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", d / "latent.zarr")
        if wavelets is None:
            metrics = compute_metrics(cfg, d / "raw.zarr", d / "stats.json", d / "latent.zarr", d / "metrics")
            wavelets = {m["method"]: m["mean_psnr"] for m in metrics["methods"] if m["method"] != "autoencoder"}
            ratio = metrics["methods"][0]["ratio"]
            best = max(wavelets, key=wavelets.get)
            print(f"wavelets at {ratio:.2f}:1, mean PSNR: " + ", ".join(f"{k} {v:.2f}" for k, v in wavelets.items()))
            print(f"{'steps':>7} {'minutes':>8} {'AE mean PSNR':>13} {'best wavelet':>13} {'AE - wavelet':>13}")
        ae = autoencoder_psnr(d / "latent.zarr", d / "raw.zarr", d / "stats.json")
        row = {"steps": summary["steps"], "minutes": summary["elapsed_s"] / 60, "precision": summary["precision"],
               "batch_size": summary["batch_size"], **ae, "best_wavelet": best,
               "best_wavelet_psnr": wavelets[best]}  # fmt: skip
        rows.append(row)
        print(f"{row['steps']:>7} {row['minutes']:>8.1f} {ae['mean_psnr']:>13.2f} {wavelets[best]:>13.2f} "
              f"{ae['mean_psnr'] - wavelets[best]:>+13.2f}", flush=True)  # fmt: skip
        write_json("train_budget", {"ratio": ratio, "wavelets": wavelets, "rows": rows})
        if summary["stop_reason"] == "wall-time budget":
            break


if __name__ == "__main__":
    main()
