"""Encode at scale: peak memory against the number of timesteps, and throughput against Dask workers.

Makes synthetic series of the same per-step size (--variables x --edge^3 float32) with
T = --t-small and --t-large timesteps under bench/out/scale/, trains one small model on
the first (--steps; the encode's memory and speed do not depend on how well it is
trained), then

* encodes each series in a fresh process and reads that process's peak RSS (VmHWM): the
  growth from T small to T large should stay near 1, since memory follows the workers'
  timesteps in flight, not T;
* encodes the --t-throughput series with 1 and with 2 Dask workers (torch threads sized
  so that workers x threads = the cores), best of --repeats, in Mvoxels/s.

    .venv/bin/python bench/scale.py
    .venv/bin/python bench/scale.py --edge 96 --t-large 32

Prints the figures and writes bench/out/scale.json.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import time

import zarr
from common import OUT, ingested, write_json
from ingest import peak_rss_mb

from cvr import config as cvr_config
from cvr.encode import encode
from cvr.train import train

WORK = OUT / "scale"


def series(t: int, args) -> tuple[dict, object]:
    cfg = cvr_config.load({
        "dataset": f"T{t}", "results": str(WORK),
        "synthetic": {"shape": [args.edge] * 3, "variables": args.variables, "timesteps": t, "seed": 5},
        "train": {"max_steps": args.steps, "eval_every": max(25, args.steps // 2), "max_minutes": 30.0},
    })  # fmt: skip
    return cfg, ingested(cfg, keep_input=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--edge", type=int, default=64)
    parser.add_argument("--variables", type=int, default=4)
    parser.add_argument("--t-small", type=int, default=8)
    parser.add_argument("--t-large", type=int, default=64)
    parser.add_argument("--t-throughput", type=int, default=16)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    cfg, d = series(args.t_small, args)
    model = WORK / "model" / "model.pt"
    if not model.exists():
        train(cfg, d / "raw.zarr", d / "stats.json", model.parent)
    step_mb = args.variables * args.edge**3 * 4 / 2**20
    results = {"per_step_mb": step_mb, "rss_mb": {}, "mvox_s": {}, "wall_mvox_s": {}}
    for t in (args.t_small, args.t_large):
        cfg, d = series(t, args)
        out = WORK / f"latent_T{t}.zarr"
        shutil.rmtree(out, ignore_errors=True)
        argv = ["encode", "--config", json.dumps(cfg), "--raw", str(d / "raw.zarr"), "--stats",
                str(d / "stats.json"), "--model", str(model), "--out", str(out)]  # fmt: skip
        results["rss_mb"][t] = peak_rss_mb(f"import sys; from cvr.cli import main; sys.exit(main({argv!r}))")
        shutil.rmtree(out)
    cfg, d = series(args.t_throughput, args)
    voxels = args.t_throughput * args.variables * args.edge**3
    for workers in (1, 2):
        run = cvr_config.load({**cfg, "dask": {"workers": workers}})
        best = best_wall = float("inf")
        for _ in range(args.repeats):
            out = WORK / f"latent_w{workers}.zarr"
            shutil.rmtree(out, ignore_errors=True)
            start = time.perf_counter()
            encode(run, d / "raw.zarr", d / "stats.json", model, out)
            wall = time.perf_counter() - start
            phase = zarr.open_group(out, mode="r").attrs["timing"]["encode_seconds"]
            best = min(best, phase)
            best_wall = min(best_wall, wall)
            shutil.rmtree(out)
        results["mvox_s"][workers] = voxels / best / 1e6
        results["wall_mvox_s"][workers] = voxels / best_wall / 1e6
    small, large = results["rss_mb"][args.t_small], results["rss_mb"][args.t_large]
    results["rss_growth"] = large / small
    results["worker_speedup"] = results["mvox_s"][2] / results["mvox_s"][1]
    print(f"encode of {args.variables} x {args.edge}^3 float32 a timestep ({step_mb:.0f} MB):")
    print(f"  peak RSS: T={args.t_small}: {small:.0f} MB, T={args.t_large}: {large:.0f} MB "
          f"({results['rss_growth']:.2f}x for {args.t_large / args.t_small:.0f}x the timesteps)")  # fmt: skip
    print(f"  encoding every slice (T={args.t_throughput}): 1 Dask worker {results['mvox_s'][1]:.1f} Mvox/s, "
          f"2 workers {results['mvox_s'][2]:.1f} Mvox/s ({results['worker_speedup']:.2f}x)")
    print(f"  the whole stage (rate control and verification included): {results['wall_mvox_s'][1]:.2f} and "
          f"{results['wall_mvox_s'][2]:.2f} Mvox/s")  # fmt: skip
    write_json("scale", results)


if __name__ == "__main__":
    main()
