"""Ingest throughput against a plain NumPy read-and-write, and peak memory against T.

Writes T timesteps of K smooth float32 fields (with 1 % noise) as .npy files, then, in one
run:

* throughput: a plain NumPy loop (``np.load`` each file, ``np.save`` it elsewhere) and
  ``cvr ingest`` (headers checked, values checked for NaN/Inf, SHA-256 of every file, Zarr
  chunks written with Dask) on the same files, both from a warm page cache, as MB/s of
  source data and their ratio; also cvr's MB/s on the same data as raw ``.f32`` and HDF5;
* memory: peak RSS of a ``cvr ingest`` process for the first ``--t-small`` and for all
  ``--t-large`` timesteps (same size per step), next to a process that only imports cvr.

    .venv/bin/python bench/ingest.py                  # 4 x 128^3 float32 (32 MB) per step
    .venv/bin/python bench/ingest.py --edge 64 --t-large 16

Prints a table and writes bench/out/ingest.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from common import OUT, ROOT, write_json

from cvr import config as cvr_config
from cvr.ingest import ingest
from cvr.outputs import folder_bytes

WORK = OUT / "ingest"


def smooth_fields(k: int, edge: int, t: int, rng: np.random.Generator) -> np.ndarray:
    axis = np.linspace(0, 2 * np.pi, edge, dtype=np.float32)
    z, y, x = axis[:, None, None], axis[None, :, None], axis[None, None, :]
    out = np.empty((k, edge, edge, edge), np.float32)
    for v in range(k):
        phase = np.float32(0.1 * t + v)
        out[v] = np.sin(x * (v + 1) + phase) * np.cos(y * 2 - phase) + np.sin(z + phase)
        out[v] += rng.normal(0, 0.01, size=out[v].shape).astype(np.float32)
    return out


def write_inputs(k: int, edge: int, t: int, t_other: int) -> dict[str, list[Path]]:
    """``t`` timesteps as .npy, the first ``t_other`` also as raw .f32 and HDF5."""
    rng = np.random.default_rng(0)
    dirs = {fmt: WORK / "in" / fmt for fmt in ("npy", "raw", "hdf5")}
    stamp = WORK / "in" / f".made-{k}-{edge}-{t}-{t_other}"
    if stamp.exists():
        return {fmt: sorted(d.iterdir(), key=lambda p: p.name) for fmt, d in dirs.items()}
    shutil.rmtree(WORK / "in", ignore_errors=True)
    for d in dirs.values():
        d.mkdir(parents=True)
    import h5py

    for i in range(t):
        data = smooth_fields(k, edge, i, rng)
        np.save(dirs["npy"] / f"t{i:04d}.npy", data)
        if i >= t_other:
            continue
        data.tofile(dirs["raw"] / f"t{i:04d}.f32")
        with h5py.File(dirs["hdf5"] / f"t{i:04d}.h5", "w") as f:
            for v in range(k):
                f[f"var{v}"] = data[v]
    stamp.touch()
    return {fmt: sorted(d.iterdir(), key=lambda p: p.name) for fmt, d in dirs.items()}


def drop_into_cache(files: list[Path]) -> None:
    for f in files:
        with open(f, "rb") as fh:
            while fh.read(1 << 24):
                pass


def numpy_copy(files: list[Path]) -> float:
    dst = WORK / "numpy_copy"
    shutil.rmtree(dst, ignore_errors=True)
    dst.mkdir(parents=True)
    start = time.perf_counter()
    for f in files:
        np.save(dst / f.name, np.load(f))
    seconds = time.perf_counter() - start
    shutil.rmtree(dst)
    return seconds


def user_config(fmt: str, files: list[Path], k: int, edge: int) -> dict:
    inp = {"files": [str(f) for f in files], "format": fmt}
    if fmt == "raw":
        inp["raw"] = {"shape": [k, edge, edge, edge]}
    return cvr_config.load({"dataset": f"bench_{fmt}", "results": str(WORK / "results"),
                            "synthetic": {"enabled": False}, "input": inp})  # fmt: skip


def cvr_ingest(fmt: str, files: list[Path], k: int, edge: int) -> tuple[float, int]:
    cfg = user_config(fmt, files, k, edge)
    out = WORK / "results" / f"raw_{fmt}.zarr"
    start = time.perf_counter()
    ingest(cfg, out)
    seconds = time.perf_counter() - start
    stored = folder_bytes(out)
    shutil.rmtree(out)
    return seconds, stored


_CHILD = """
import sys
code = sys.argv[1]
try:
    exec(code)
finally:
    # VmHWM is this process's own peak; ru_maxrss would include the forking parent's
    hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM"))
    print("PEAK_KB", hwm.split()[1], file=sys.stderr)
"""


def peak_rss_mb(code: str) -> float:
    """Peak resident memory of a fresh Python process running ``code``, in MB."""
    proc = subprocess.run([sys.executable, "-c", _CHILD, code], capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"child failed: {proc.stderr[-2000:]}")
    line = next(x for x in proc.stderr.splitlines() if x.startswith("PEAK_KB"))
    return int(line.split()[1]) / 1024


def ingest_rss(files: list[Path], k: int, edge: int, name: str) -> float:
    cfg = user_config("npy", files, k, edge)
    cfg["dataset"] = name
    out = WORK / "results" / f"{name}.zarr"
    argv = ["ingest", "--config", json.dumps(cfg), "--out", str(out)]
    rss = peak_rss_mb(f"import sys; from cvr.cli import main; sys.exit(main({argv!r}))")
    shutil.rmtree(out)
    return rss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, default=4, help="variables (default %(default)s)")
    parser.add_argument("--edge", type=int, default=128, help="voxels per axis (default %(default)s)")
    parser.add_argument("--t-small", type=int, default=8)
    parser.add_argument("--t-large", type=int, default=64)
    parser.add_argument("--t-throughput", type=int, default=16, help="timesteps timed per format")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs of each (default 3)")
    args = parser.parse_args()
    k, edge = args.k, args.edge
    step_mb = k * edge**3 * 4 / 1e6
    print(f"writing {args.t_large} timesteps of {k} x {edge}^3 float32 ({step_mb:.1f} MB each) under {WORK}/in")
    inputs = write_inputs(k, edge, args.t_large, args.t_throughput)
    npy = inputs["npy"]
    timed = {fmt: files[: args.t_throughput] for fmt, files in inputs.items()}
    source_mb = args.t_throughput * step_mb

    # best of a few alternating runs: the page cache and the disk's write-back make single runs noisy
    best = {"numpy": np.inf, "npy": np.inf, "raw": np.inf, "hdf5": np.inf}
    stored = {}
    for _ in range(args.repeats):
        drop_into_cache(timed["npy"])
        best["numpy"] = min(best["numpy"], numpy_copy(timed["npy"]))
        for fmt in ("npy", "raw", "hdf5"):
            drop_into_cache(timed[fmt])
            seconds, stored[fmt] = cvr_ingest(fmt, timed[fmt], k, edge)
            best[fmt] = min(best[fmt], seconds)
    numpy_rate = source_mb / best["numpy"]
    rates = {fmt: source_mb / best[fmt] for fmt in ("npy", "raw", "hdf5")}

    base = peak_rss_mb("import cvr.cli, cvr.ingest, cvr.normalise, dask.array, zarr, h5py")
    rss_small = ingest_rss(npy[: args.t_small], k, edge, "rss_small")
    rss_large = ingest_rss(npy, k, edge, "rss_large")

    print(f"\nthroughput on {args.t_throughput} x {step_mb:.1f} MB = {source_mb:.0f} MB, warm page cache, "
          f"{os.cpu_count()} cores, best of {args.repeats}")  # fmt: skip
    print(f"  numpy load + save          {numpy_rate:8.0f} MB/s")
    for fmt in ("npy", "raw", "hdf5"):
        print(f"  cvr ingest from {fmt:<6}     {rates[fmt]:8.0f} MB/s   ratio to numpy {rates[fmt] / numpy_rate:.2f}"
              f"   store {stored[fmt] / 1e6:.0f} MB")  # fmt: skip
    print(f"\npeak RSS (same {step_mb:.1f} MB per step)")
    print(f"  import only                {base:8.0f} MB")
    print(f"  cvr ingest T={args.t_small:<3}            {rss_small:8.0f} MB  (+{rss_small - base:.0f} over imports)")
    print(f"  cvr ingest T={args.t_large:<3}            {rss_large:8.0f} MB  (+{rss_large - base:.0f} over imports)")
    print(f"  growth T={args.t_large} / T={args.t_small}: {rss_large / rss_small:.2f}x")
    write_json("ingest", {
        "k": k, "edge": edge, "step_mb": step_mb, "t_throughput": args.t_throughput,
        "t_small": args.t_small, "t_large": args.t_large,
        "source_mb": source_mb, "numpy_mb_s": numpy_rate,
        "cvr_mb_s": rates, "ratio_to_numpy": {f: r / numpy_rate for f, r in rates.items()},
        "store_bytes": stored, "rss_import_mb": base, "rss_small_mb": rss_small, "rss_large_mb": rss_large,
        "rss_growth": rss_large / rss_small,
    })  # fmt: skip


if __name__ == "__main__":
    main()
