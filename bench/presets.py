"""Each model preset trained with the same budget, then its PSNR, bytes and decode speed.

On the default config's synthetic dataset (bench/out/baselines/, made if needed), trains
each preset with the default training settings (10,000 steps of batch 16, or --steps),
caching the model under bench/out/presets/<preset>/; encodes float32 and quantized
latents; and prints mean PSNR over every (t, k) volume, the bytes, and decode Mvoxels/s
(fp32, torch threads as given).

    .venv/bin/python bench/presets.py                         # jain2017, shuffle, block8
    .venv/bin/python bench/presets.py --presets shuffle --steps 4000

Prints a table and writes bench/out/presets.json.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from common import OUT, autoencoder_psnr, prepare, write_json

from cvr import config as cvr_config
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.train import train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["jain2017", "shuffle", "block8"])
    parser.add_argument("--steps", type=int, default=None, help="training steps (default: the config's)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads for the decode timing")
    args = parser.parse_args()
    base, d = prepare("baselines")
    results = {}
    for preset in args.presets:
        folder = OUT / "presets" / preset
        cfg = cvr_config.load({**base, "model": {"preset": preset},
                               "train": {**base["train"], **({"max_steps": args.steps} if args.steps else {}),
                                         "max_minutes": 60.0}})  # fmt: skip
        if not (folder / "model" / "model.pt").exists():
            train(cfg, d / "raw.zarr", d / "stats.json", folder / "model")
        row = {"preset": preset}
        for latent in ("float32", "quantized"):
            cfg["encode"]["latent"] = latent
            out = folder / f"latent_{latent}.zarr"
            encode(cfg, d / "raw.zarr", d / "stats.json", folder / "model" / "model.pt", out)
            scores = autoencoder_psnr(out, d / "raw.zarr", d / "stats.json")
            b = LatentStore(out, device="cpu").bytes
            row[latent] = {"mean_psnr": scores["mean_psnr"], "total_bytes": b["total_bytes"],
                           "latent_bytes": b["latent_bytes"], "ratio": b["ratio_with_decoder"]}  # fmt: skip
        store = LatentStore(folder / "latent_float32.zarr", device="cpu")
        torch.set_num_threads(args.threads)
        store.decode_volume(0, 0)  # warm up
        start = time.perf_counter()
        n = 0
        for t in range(min(3, store.shape[0])):
            for k in range(store.shape[1]):
                store.decode_volume(t, k)
                n += 1
        seconds = time.perf_counter() - start
        row["decode_mvox_s"] = n * int(np.prod(store.shape[2:])) / seconds / 1e6
        row["decoder_parameters"] = store.bytes["decoder_parameters"]
        row["training"] = store.attrs["training"]
        results[preset] = row
    print(f"\n{'preset':<10} {'decoder params':>14} {'steps':>6} {'float32 PSNR':>13} {'ratio':>7} "
          f"{'quantized PSNR':>15} {'ratio':>7} {'decode Mvox/s':>14}")  # fmt: skip
    for preset, r in results.items():
        print(f"{preset:<10} {r['decoder_parameters']:>14,} {r['training']['steps']:>6} "
              f"{r['float32']['mean_psnr']:>13.2f} {r['float32']['ratio']:>7.2f} {r['quantized']['mean_psnr']:>15.2f} "
              f"{r['quantized']['ratio']:>7.2f} {r['decode_mvox_s']:>14.1f}")  # fmt: skip
    write_json("presets", results)


if __name__ == "__main__":
    main()
