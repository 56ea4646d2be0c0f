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

With --big, instead: the whole DAG at scale (config/scale_4gb.yaml over config/config.yaml:
256^3 x 4 variables x 16 timesteps, 4.3 GB of float32, blocks: 4) through Snakemake on the
local profile, as `make run` runs it, under bench/out/scale_big/; then each job's wall time
and peak resident memory (the last line of its log, written by the cvr command), per
stage; the sizes on disk; and the viewer's first frame from the store. Hours on 2 cores.

    .venv/bin/python bench/scale.py --big
    .venv/bin/python bench/scale.py --big --table-only   # the logs of that run again

Writes bench/out/scale_big.json (and docs/benchmarks/scale_big.md).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np
import zarr
from common import DOCS, OUT, ROOT, ingested, write_json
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


#: a job's log renamed so (logs/<job>_rerun.log) is that job run again by hand, with later code,
#: on the same data; bench/scale.py tables it on a row of its own
RERUN = "_rerun"


def stage_of(job: str) -> str:
    """The stage a job's log belongs to: encode and metrics blocks together, their plan and gather apart."""
    import re

    name = re.sub(r"\d+$", "", job.removesuffix(RERUN))
    label = {"encode_plan": "encode (plan)", "encode_block": "encode (blocks)", "encode_gather": "encode (gather)",
             "metrics_block": "metrics (blocks)", "metrics": "metrics (gather)"}.get(name, name)  # fmt: skip
    return f"{label}, rerun" if job.endswith(RERUN) else label


def commit() -> str:
    """The checkout's commit (short), with '+changes' where its tracked files differ from it."""
    import subprocess

    run = {"cwd": ROOT, "capture_output": True, "text": True}
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], **run).stdout.strip() or "an unknown commit"
    dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "cvr", "workflow", "Snakefile"], **run).returncode
    return f"commit {head}" + ("+changes" if dirty else "")


def big(args) -> None:
    """The whole DAG on config/scale_4gb.yaml, each stage's wall time and peak RSS from its log."""
    import re
    import subprocess
    import sys
    import threading
    import urllib.request
    from pathlib import Path

    from cvr.viewer import serve

    root = Path(__file__).resolve().parents[1]
    results = OUT / "scale_big"
    overlay = root / "config" / "scale_4gb.yaml"
    import yaml
    from snakemake.utils import update_config

    cfg = yaml.safe_load((root / "config" / "config.yaml").read_text())
    update_config(cfg, yaml.safe_load(overlay.read_text()))  # as Snakemake merges several --configfile
    cfg = cvr_config.load(cfg)
    cfg["results"] = str(results)
    d = cvr_config.dataset_dir(cfg)
    snakemake = Path(sys.executable).with_name("snakemake")
    command = [str(snakemake), "--profile", "profiles/local", "--cores", str(args.cores), "--configfile",
               "config/config.yaml", str(overlay.relative_to(root)), "--config", f"results={results}"]  # fmt: skip
    if args.carry_on or args.rerun_from:  # jobs finished with earlier code or config are kept
        command += ["--rerun-triggers", "mtime"]
    if args.rerun_from:  # that rule and everything after it run again with today's code
        command += ["--forcerun", args.rerun_from]
    if args.table_only:  # the figures of the run already made (a stage rerun by hand since, say)
        done = OUT / "scale_big.json"
        total = json.loads(done.read_text())["total_s"] if done.exists() else None
    else:
        print("running:", " ".join(command), flush=True)
        start = time.perf_counter()
        subprocess.run(command, cwd=root, check=True)
        total = time.perf_counter() - start
    usage = re.compile(r"(\S+) finished in ([0-9.]+) s; peak memory \(RSS\) ([0-9.]+) MB")
    jobs = {}
    def stale(log: Path) -> bool:  # a job's rerun by hand, once the job itself has run again since (--rerun-from)
        own = log.with_name(log.name.replace(RERUN, ""))
        return log.stem.endswith(RERUN) and own.exists() and own.stat().st_mtime > log.stat().st_mtime

    for log in [log for log in sorted((d / "logs").glob("*.log")) if not stale(log)]:
        found = [(line, m) for line in log.read_text().splitlines() if (m := usage.search(line))]
        if found:
            line, m = found[-1]
            when = line[:16] if re.match(r"\d{4}-\d\d-\d\d \d\d:\d\d", line) else ""  # the log's own clock
            jobs[log.stem] = {"seconds": float(m.group(2)), "peak_rss_mb": float(m.group(3)), "finished": when}
    stages: dict[str, dict] = {}
    for job, r in jobs.items():
        s = stages.setdefault(stage_of(job), {"jobs": 0, "seconds": 0.0, "peak_rss_mb": 0.0, "finished": ""})
        s["jobs"] += 1
        s["seconds"] += r["seconds"]
        s["peak_rss_mb"] = max(s["peak_rss_mb"], r["peak_rss_mb"])
        s["finished"] = max(s["finished"], r["finished"])

    def size(path: Path) -> int:
        return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.exists() else 0

    sizes = {name: size(d / name) for name in ("input", "raw.zarr", "latent.zarr")}
    # the viewer: the first frame of a timestep, cold (nothing decoded yet), and a switch to another
    server = serve(d / "latent.zarr", cfg, port=0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{server.server_address[1]}/frame?k=0&size=512&quick=1"
    frames = {}
    for label, t in (("first frame, cold", 0), ("first frame, another timestep", cfg["synthetic"]["timesteps"] - 1)):
        t0 = time.perf_counter()
        with urllib.request.urlopen(f"{base}&t={t}", timeout=600) as r:
            r.read()
        frames[label] = time.perf_counter() - t0
    server.shutdown()
    server.server_close()
    t, k, z, y, x = (cfg["synthetic"]["timesteps"], cfg["synthetic"]["variables"], *cfg["synthetic"]["shape"])
    raw_gb = t * k * z * y * x * 4 / 1e9
    took = f"{total / 60:.1f} min" if total is not None else "its wall time not recorded (tabled from its logs)"
    if args.carry_on:
        took = (f"{total / 60:.1f} min for the jobs left" if total is not None else took) + \
            " (carried on: the jobs already finished, some with earlier code, were kept, not rerun; " \
            "the last column says when)"
    if args.rerun_from:
        took = (f"{total / 60:.1f} min for {args.rerun_from} and the jobs after it" if total is not None else took) + \
            f" (rerun from {args.rerun_from} with {commit()}: the jobs before it were kept from an earlier pass)"
    print(f"\nthe whole DAG, {t} x {k} x {z}x{y}x{x} float32 ({raw_gb:.2f} GB), blocks: {cfg['blocks']}, "
          f"{args.cores} cores: {took}")
    print(f"{'stage':<24}{'jobs':>5}{'wall s (sum of jobs)':>22}{'peak RSS MB':>13}  last job finished (UTC)")
    for stage, r in stages.items():
        print(f"{stage:<24}{r['jobs']:>5}{r['seconds']:>22.1f}{r['peak_rss_mb']:>13.0f}  {r['finished']}")
    if any(job.endswith(RERUN) for job in jobs):
        print("(a 'rerun' row: that job run again by hand on the same data, with code later than the first pass's, "
              "its output put in place of the first pass's; its log is logs/<job>_rerun.log)")
        rerun = d / "logs" / f"train{RERUN}.log"
        budget = re.search(r"at most (\d+) steps", rerun.read_text()) if rerun.exists() else None
        if budget:
            print(f"(train, rerun: {budget.group(1)} steps; training's memory peaks before its first step, when the "
                  "validation sample is read and the pool of volumes filled)")
    blocks = range(cfg["blocks"])
    expected = ["synth", "ingest", "normalise", "train", "encode_plan", *(f"encode_block{b}" for b in blocks),
                "encode_gather", *(f"metrics_block{b}" for b in blocks), "metrics", "curve", "render", "animation",
                "comparison", "filters"]  # fmt: skip
    unfinished = [job for job in expected if job not in jobs and f"{job}{RERUN}" not in jobs]
    if unfinished or not (d / "report.html").exists():
        print(f"the run is not complete: jobs not finished: {', '.join(unfinished) or 'none'}; "
              f"report.html {'written' if (d / 'report.html').exists() else 'not written'}")
    print("on disk: " + ", ".join(f"{n} {v / 1e9:.2f} GB" for n, v in sizes.items()))
    for label, seconds in frames.items():
        print(f"viewer, {label}: {seconds:.2f} s (512 px, quick pass)")
    metrics = json.loads((d / "metrics" / "summary.json").read_text()) if (d / "metrics" / "summary.json").exists() \
        else {}  # fmt: skip
    for m in metrics.get("methods", []):
        print(f"  {m['method']:<22} ratio {m['ratio']:7.2f}:1  mean PSNR {m['mean_psnr']:.2f} dB")
    write_json("scale_big", {"raw_gb": raw_gb, "total_s": total, "unfinished": unfinished, "stages": stages,
                             "jobs": jobs, "sizes": sizes,
                             "viewer_s": frames, "methods": metrics.get("methods", [])})  # fmt: skip


_WORKER: dict = {}


def _versus_one(job: tuple) -> list[dict]:
    """cvr's store and SZ3 at the store's bytes a volume, every variable of timestep t (in a worker process)."""
    cfg, raw, stats, store_path, t = job
    os.environ["CVR_CORES"] = "1"  # a core a worker process
    from cvr.codecs.sz3 import SZ3Codec
    from cvr.metrics import _Inputs, score_codec
    from cvr.quality import error_metrics

    if _WORKER.get("store") != store_path:
        _WORKER.update(store=store_path, inp=_Inputs(cfg, raw, stats, store_path))
    inp = _WORKER["inp"]
    budget = int(inp.store.bytes["total_bytes"] // (inp.t * inp.k))
    volume, decoded = inp.data[t], inp.store.decode_timestep(t, "original")
    rows = []
    for v in range(inp.k):
        ref = inp.unit(volume[v], v)
        cvr = error_metrics(ref, inp.unit(decoded[v], v), inp.span[v])
        sz3 = score_codec(SZ3Codec(), ref, budget, inp.span[v], None)
        rows.append({"t": t, "v": v, "cvr_psnr": cvr["psnr"], "sz3_psnr": sz3["psnr"],
                     "sz3_ratio": inp.voxels * 4 / sz3["bytes"]})  # fmt: skip
    return rows


def versus_sz3(args) -> None:
    """The 4.3 GB run's store (and any other given) against SZ3 at its bytes, volume by volume, as
    `cvr metrics` scores SZ3 (its PSNR and SZ3's only: no SSIM, ZFP or wavelets, minutes not an hour)."""
    import datetime
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import yaml

    from cvr.codecs.corrected_sz3.reader import CORRECTED_ARRAY
    from cvr.formats.latent import LatentStore

    cfg = cvr_config.load(yaml.safe_load((ROOT / "config" / "config.yaml").read_text()))
    d = OUT / "scale_big" / "scale_4gb"
    stores = [Path(p).resolve() for p in args.versus_sz3] or [d / "latent.zarr"]
    print(f"cvr's store against SZ3 at its bytes, every (timestep, variable) of "
          f"{(d / 'raw.zarr').relative_to(ROOT)}; mean PSNR (dB)")
    # the stores an earlier run measured and this one does not stay, under the date they were measured
    earlier = DOCS / "scale_big_versus_sz3.json"
    results = {}
    if earlier.exists():
        before = json.loads(earlier.read_text())
        for name, r in before["data"].items():
            if name not in {p.name for p in stores}:
                results[name] = {**r, "measured": r.get("measured", before["measured"])}
                print(f"  {name} (format {r['format']}; measured {results[name]['measured']} by an earlier run): "
                      f"ratio {r['ratio']:.2f}:1, cvr {r['cvr_psnr']:.2f} dB, SZ3 {r['sz3_psnr']:.2f} dB, "
                      f"cvr - SZ3 {r['cvr_psnr'] - r['sz3_psnr']:+.2f} dB")
    for store_path in stores:
        store = LatentStore(store_path, device="cpu")
        t = store.shape[0]
        jobs = [(cfg, str(d / "raw.zarr"), str(d / "stats.json"), str(store_path), i) for i in range(t)]
        with ProcessPoolExecutor(args.cores, mp_context=multiprocessing.get_context("spawn")) as pool:
            rows = [r for part in pool.map(_versus_one, jobs) for r in part]
        cvr, sz3 = np.mean([r["cvr_psnr"] for r in rows]), np.mean([r["sz3_psnr"] for r in rows])
        flags = store.group[CORRECTED_ARRAY][...] if CORRECTED_ARRAY in store.group else None
        kept = "every stream" if flags is None else f"{int(flags.sum())} of {flags.size} streams"
        sampled = store.attrs.get("codec", {}).get("plan", {}).get("sample", {}).get("timesteps")
        sample = f"sample of {len(sampled)} of {t} timesteps" if sampled else "sample not recorded (older store)"
        name = store_path.name
        print(f"  {name} (format {store.attrs['format_version']}, {store.label}, {sample}, correction on {kept}): "
              f"ratio {store.bytes['ratio_with_decoder']:.2f}:1, cvr {cvr:.2f} dB, SZ3 {sz3:.2f} dB at "
              f"{np.mean([r['sz3_ratio'] for r in rows]):.2f}:1, cvr - SZ3 {cvr - sz3:+.2f} dB")
        worse = sum(r["cvr_psnr"] < r["sz3_psnr"] - 0.01 for r in rows)
        print(f"    volumes where cvr is more than 0.01 dB under SZ3: {worse} of {len(rows)}")
        now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        results[name] = {"format": store.attrs["format_version"], "ratio": store.bytes["ratio_with_decoder"],
                         "cvr_psnr": float(cvr), "sz3_psnr": float(sz3), "rows": rows, "measured": now,
                         "sample_timesteps": sampled}  # fmt: skip
    write_json("scale_big_versus_sz3", results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--big", action="store_true", help="the whole DAG on config/scale_4gb.yaml instead")
    parser.add_argument("--cores", type=int, default=2, help="with --big: Snakemake's cores")
    parser.add_argument("--carry-on", action="store_true",
                        help="with --big: finish a run begun with earlier code (Snakemake's --rerun-triggers mtime: "
                             "finished jobs are kept though their code or config changed since; the page says so)")
    parser.add_argument("--rerun-from", metavar="RULE",
                        help="with --big: run that rule (e.g. encode_plan) and every job after it again with today's "
                             "code, keeping the jobs before it (Snakemake's --forcerun); the page says so")
    parser.add_argument("--table-only", action="store_true",
                        help="with --big: table the run already under bench/out/scale_big/ from its logs")
    parser.add_argument("--versus-sz3", nargs="*", metavar="STORE",
                        help="with --big: its store (or these stores of its data) against SZ3 at the store's "
                             "bytes, every volume, PSNR only (bench/out/scale_big_versus_sz3.json)")  # fmt: skip
    parser.add_argument("--edge", type=int, default=64)
    parser.add_argument("--variables", type=int, default=4)
    parser.add_argument("--t-small", type=int, default=8)
    parser.add_argument("--t-large", type=int, default=64)
    parser.add_argument("--t-throughput", type=int, default=16)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.big and args.versus_sz3 is not None:
        versus_sz3(args)
        return
    if args.big:
        big(args)
        return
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
