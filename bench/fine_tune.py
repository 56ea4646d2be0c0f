"""Reusing a trained model for new timesteps: fine-tuning against training afresh.

Splits the default synthetic series (bench/out/baselines/input/) into its first and last
halves. Trains a model on the first half (--steps); then, on the second half, scores that
model as it is, fine-tuned from it (`train.init_from`, --tune steps), and trained from
scratch for the same --tune steps and for --steps. Mean PSNR over every volume of the
second half, float32 latents (so only the model differs).

    .venv/bin/python bench/fine_tune.py --steps 4000 --tune 1000

Prints a table and writes bench/out/fine_tune.json.
"""

from __future__ import annotations

import argparse
import logging

from common import OUT, autoencoder_psnr, prepare, write_json

from cvr import config as cvr_config
from cvr import synthetic
from cvr.encode import encode
from cvr.ingest import ingest
from cvr.normalise import normalise
from cvr.train import train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--tune", type=int, default=1000)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    base, d = prepare("baselines")
    files = sorted((d / "input").glob("t*.npy"))
    half = len(files) // 2
    names = synthetic.variable_names(base["synthetic"]["variables"])
    work = OUT / "fine_tune"

    def dataset(name: str, chosen) -> tuple[dict, object]:
        cfg = cvr_config.load({**base, "dataset": name, "results": str(work), "synthetic": {"enabled": False},
                               "input": {"files": [str(f) for f in chosen],
                                         "rename": {f"var{i}": n for i, n in enumerate(names)}},
                               "encode": {"latent": "float32", "decoder_dtype": "float32"}})  # fmt: skip
        out = cvr_config.dataset_dir(cfg)
        if not (out / "stats.json").exists():
            ingest(cfg, out / "raw.zarr")
            normalise(cfg, out / "raw.zarr", out / "stats.json")
        return cfg, out

    old_cfg, _ = dataset("first_half", files[:half])
    new_cfg, new = dataset("second_half", files[half:])

    def fit(cfg, folder, steps, init=None):
        if not (folder / "model.pt").exists():
            train(cvr_config.load({**cfg, "train": {**cfg["train"], "max_steps": steps, "max_minutes": 120.0,
                                                    "init_from": init}}), *paths(cfg), folder)  # fmt: skip
        return folder / "model.pt"

    def paths(cfg):
        dd = cvr_config.dataset_dir(cfg)
        return dd / "raw.zarr", dd / "stats.json"

    def score(model, label):
        out = new / f"latent_{label}.zarr"
        encode(new_cfg, new / "raw.zarr", new / "stats.json", model, out)
        return autoencoder_psnr(out, new / "raw.zarr", new / "stats.json")["mean_psnr"]

    first = fit(old_cfg, work / "models" / "first_half", args.steps)
    rows = {
        f"trained on the first half ({args.steps} steps), as is": score(first, "as_is"),
        f"fine-tuned from it, {args.tune} steps": score(
            fit(new_cfg, work / "models" / "tuned", args.tune, str(first)), "tuned"),
        f"from scratch, {args.tune} steps": score(fit(new_cfg, work / "models" / "scratch_short", args.tune),
                                                  "scratch_short"),
        f"from scratch, {args.steps} steps": score(fit(new_cfg, work / "models" / "scratch_long", args.steps),
                                                   "scratch_long"),
    }  # fmt: skip
    print(f"\nmean PSNR (dB) on the second half ({len(files) - half} timesteps x {len(names)} variables)")
    for label, psnr in rows.items():
        print(f"  {label:<50} {psnr:6.2f}")
    write_json("fine_tune", {"steps": args.steps, "tune": args.tune, "rows": rows})


if __name__ == "__main__":
    main()
