"""What bf16 autocast costs in PSNR and gains in speed when training on this CPU.

Trains `jain2017` from the same seed for the same number of steps in fp32 and in bf16
autocast (weights, encoding and decoding stay fp32), then reports the validation PSNR,
the full-dataset mean PSNR and steps per second of each. Writes bench/out/precision.json.

    .venv/bin/python bench/precision.py --steps 1500
"""

from __future__ import annotations

import argparse
import logging

from common import autoencoder_psnr, prepare, write_json

from cvr.encode import encode
from cvr.train import train


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1500)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    results = {}
    for precision in ["bf16", "fp32"]:
        cfg, d = prepare("precision", {"train": {"precision": precision, "max_steps": args.steps,
                                                 "max_minutes": 600, "patience": 10**6}})  # fmt: skip
        out = d / f"model-{precision}"
        summary = train(cfg, d / "raw.zarr", d / "stats.json", out)
        encode(cfg, d / "raw.zarr", d / "stats.json", out / "model.pt", d / f"latent-{precision}.zarr")
        ae = autoencoder_psnr(d / f"latent-{precision}.zarr", d / "raw.zarr", d / "stats.json")
        results[precision] = {"steps": summary["steps"], "seconds": summary["elapsed_s"],
                              "steps_per_s": summary["steps"] / summary["elapsed_s"],
                              "val_psnr": summary["val_psnr"], **ae}  # fmt: skip
    print(f"{'precision':>9} {'steps':>6} {'steps/s':>8} {'val PSNR':>9} {'mean PSNR':>10}")
    for name, r in results.items():
        print(f"{name:>9} {r['steps']:>6} {r['steps_per_s']:>8.1f} {r['val_psnr']:>9.2f} {r['mean_psnr']:>10.2f}")
    b, f = results["bf16"], results["fp32"]
    print(f"bf16 vs fp32: {b['steps_per_s'] / f['steps_per_s']:.2f}x the steps/s, "
          f"{b['mean_psnr'] - f['mean_psnr']:+.2f} dB mean PSNR at equal steps")  # fmt: skip
    write_json("precision", results)


if __name__ == "__main__":
    main()
