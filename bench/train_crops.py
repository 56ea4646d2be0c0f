"""Training on large slices: random crops against whole slices, and the default budget against 4x it.

Makes one timestep of 3 variables at 200 x 230 x 190 voxels (sides not multiples of 8, as
a user's volume; the synthetic hydration generator) under bench/out/train_crops/, then
trains `jain2017` with the default config, each run in its own process as the DAG runs it:

* whole slices (`train.crop: null`, the paper's way) for --whole-steps steps: its rate;
* the default config (random 64 x 64 crops, the default budget): its rate, its budget's
  stop, its validation PSNR;
* the same run carried on to 4x the default step budget (resumed from its checkpoint, with
  time enough that the steps stop it): the validation PSNR that 4x the budget gives.

    .venv/bin/python bench/train_crops.py

Prints a table and writes bench/out/train_crops.json (and docs/benchmarks/train_crops.md).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import time

from common import prepare, write_json

from cvr.models.io import load_model


def run(cfg: dict, d, out: str, **train) -> dict:
    """A training run in its own process; a finished one is read back, a stopped one resumes."""
    if (d / out / "model.pt").exists():
        summary = load_model(d / out / "model.pt")[1]["summary"]
        return {**summary, "steps_per_s": summary["steps"] / summary["elapsed_s"]}
    cfg = {**cfg, "train": {**cfg["train"], **train}}
    command = [sys.executable, "-m", "cvr", "train", "--config", json.dumps(cfg), "--raw", str(d / "raw.zarr"),
               "--stats", str(d / "stats.json"), "--out", str(d / out)]  # fmt: skip
    start = time.perf_counter()
    subprocess.run(command, check=True, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    summary = load_model(d / out / "model.pt")[1]["summary"]
    return {**summary, "wall_s": round(wall, 1), "steps_per_s": summary["steps"] / summary["elapsed_s"]}
    # (a run resumed from its checkpoint: wall_s is this process's, steps and elapsed_s the whole run's)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shape", type=int, nargs=3, default=[200, 230, 190])
    p.add_argument("--variables", type=int, default=3)
    p.add_argument("--whole-steps", type=int, default=40)
    p.add_argument("--fresh", action="store_true", help="train every run again (else finished runs are read back)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    name = "train_crops_" + "x".join(map(str, args.shape))
    cfg, d = prepare(name, {"synthetic": {"shape": args.shape, "variables": args.variables, "timesteps": 1}})
    default = cfg["train"]
    import shutil

    if args.fresh:
        for out in ("model_whole", "model_default", "model_4x"):
            shutil.rmtree(d / out, ignore_errors=True)
    rows = {}
    rows["whole slices"] = run(cfg, d, "model_whole", crop=None, max_steps=args.whole_steps,
                               eval_every=args.whole_steps)  # fmt: skip
    rows["default"] = run(cfg, d, "model_default")
    if not (d / "model_4x" / "checkpoint.pt").exists():  # carried on from the default run's checkpoint
        shutil.rmtree(d / "model_4x", ignore_errors=True)
        shutil.copytree(d / "model_default", d / "model_4x")
        (d / "model_4x" / "model.pt").unlink()
    # 4x the steps, and time enough that the steps, not the clock, stop it
    rows["4x the budget"] = run(cfg, d, "model_4x", max_steps=4 * default["max_steps"],
                                max_minutes=10 * default["max_minutes"])  # fmt: skip
    print(f"jain2017 on one timestep of {args.variables} variables at {' x '.join(map(str, args.shape))}, "
          f"batch {default['batch_size']}, default crops {default['crop']}:")
    print(f"{'run':<15}{'steps':>7}{'steps/s':>9}{'minutes':>9}{'epochs':>8}{'val PSNR':>10}  stopped by")
    for label, r in rows.items():
        print(f"{label:<15}{r['steps']:>7}{r['steps_per_s']:>9.2f}{r['elapsed_s'] / 60:>9.1f}"
              f"{r.get('epochs') or 0:>8.2f}{r['val_psnr']:>10.2f}  {r['stop_reason']}"
              + ("" if r.get("val_mse_still_falling") is None else
                 f" (validation MSE {'still falling' if r['val_mse_still_falling'] else 'levelled off'})"))
    gap = rows["4x the budget"]["val_psnr"] - rows["default"]["val_psnr"]
    speed = rows["default"]["steps_per_s"] / rows["whole slices"]["steps_per_s"]
    print(f"\ncrops train {speed:.1f}x as many steps a second as whole slices; 4x the budget gives "
          f"{gap:+.2f} dB of validation PSNR over the default's")
    print("(4x the budget: the default run carried on from its checkpoint to 4x its step budget. Its steps/s and "
          "minutes are over its whole training clock, which also ran while the run was stopped or shared the "
          "cores with other jobs: they measure no speed; its steps and validation PSNR do not depend on them)")
    write_json("train_crops", {"shape": args.shape, "variables": args.variables, "rows": rows,
                               "gain_4x_db": gap, "crop_speedup": speed})  # fmt: skip


if __name__ == "__main__":
    main()
