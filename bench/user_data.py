"""The README's user-data path on shapes of data the bench's simulated kinds do not have: an
overlay config naming one ``.npy`` a timestep, the DAG run under Snakemake with the default
config, as a new user runs it (``snakemake --profile profiles/local --configfile ... --cores 2``).

    .venv/bin/python bench/user_data.py [--kinds wide long empty flat thin f64 tiny land land_undeclared] [--keep]
    .venv/bin/python bench/user_data.py --kinds land_netcdf --name user_data_netcdf

The kinds, made here: ``wide`` one timestep of 8 x 1024 x 1024 (slices in the thousands of
voxels), ``long`` 120 timesteps of 2 x 32^3 (a blob that drifts, a noisy wave), ``empty`` 4
timesteps of 40 x 96 x 72 zeros but for thin, sharp filaments, ``flat`` 3 timesteps of one
256 x 256 slice (2D output), ``thin`` 2 timesteps of 600 x 8 x 12 (slices smaller than the
network's crop), ``f64`` 5 timesteps of 2 x 20 x 40 x 30 written as float64, one variable
integer-valued, ``tiny`` one 32^3 volume of noise, and ``land`` 4 timesteps of 2 x 24 x 96 x 96
(a temperature in kelvin and a wind) whose land is 1e35, as Hurricane Isabel's raw files mark it,
run with ``input.missing_value: 1.0e35`` in the overlay (``land_undeclared``: the same files
without it), and ``land_netcdf`` the same fields in one CF NetCDF file (time, z, y, x) whose
``_FillValue`` is 1e35, run with nothing in the overlay but the file and its variables (the
file declares its land itself). For each: the wall time of the run, each stage's wall time and peak memory (its
log's last line), the store's ratio and mean PSNR against the best baseline's at the store's
bytes (metrics/summary.json), its decode speed against SZ3's in the same run, the variables
ingest warned of as holding a value that looks like a mark of missing data, and for ``land``
and ``land_netcdf`` whether the store decodes NaN exactly where the files had 1e35.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import ROOT, write_json


def _save(folder: Path, volumes, dtype=np.float32) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for t, v in enumerate(volumes):
        np.save(folder / f"step_{t}.npy", np.asarray(v, dtype=dtype))


def make(kind: str, folder: Path) -> tuple[int, ...]:
    """Kind ``kind``'s files in ``folder``; its shape (T, K, Z, Y, X)."""
    rng = np.random.default_rng(7)
    if kind == "wide":
        z, y, x = np.meshgrid(np.linspace(0, 1, 8), np.linspace(0, 1, 1024), np.linspace(0, 1, 1024), indexing="ij")
        v = np.sin(6 * y) * np.cos(9 * x) + 0.3 * z
        for _ in range(40):
            cy, cx, s = rng.random(3)
            v += np.exp(-((y - cy) ** 2 + (x - cx) ** 2) / (0.001 + 0.01 * s))
        v += 0.003 * rng.standard_normal(v.shape)
        vols = [v[None]]
    elif kind == "long":
        z, y, x = np.meshgrid(*(np.arange(32.0),) * 3, indexing="ij")
        vols = []
        for t in range(120):
            c = 8 + 16 * (t / 119)
            a = np.exp(-((z - c) ** 2 + (y - 16) ** 2 + (x - 0.5 * c - 8) ** 2) / 20)
            b = np.sin(0.3 * x + 0.05 * t) * np.cos(0.2 * y) + 0.01 * rng.standard_normal(x.shape)
            vols.append(np.stack([a, b]))
    elif kind == "empty":
        vols = []
        for t in range(4):
            v = np.zeros((40, 96, 72))
            for _ in range(30):
                p, d = rng.integers(0, (40, 96, 72)), rng.standard_normal(3)
                d /= np.linalg.norm(d)
                for s in range(60):
                    v[tuple(np.round(p + d * s).astype(int) % (40, 96, 72))] = 1e3 * (1 + t) * rng.random()
            vols.append(v[None])
    elif kind == "flat":
        y, x = np.meshgrid(np.linspace(0, 1, 256), np.linspace(0, 1, 256), indexing="ij")
        vols = [(np.sin(8 * x + t) * np.cos(5 * y) + 0.1 * rng.standard_normal(x.shape))[None, None] for t in range(3)]
    elif kind == "thin":
        v = np.sin(np.arange(600)[:, None, None] / 30.0) + 0.05 * rng.standard_normal((600, 8, 12))
        vols = [v[None], 1.01 * v[None]]
    elif kind == "f64":
        z, y, x = np.meshgrid(np.arange(20), np.arange(40), np.arange(30), indexing="ij")
        vols = [np.stack([1e5 * np.exp(-((z - 10) ** 2 + (y - 20 - t) ** 2 + (x - 15) ** 2) / 30.0),
                          np.floor(10 * np.sin(0.2 * x + t))]) for t in range(5)]  # fmt: skip
        _save(folder, vols, np.float64)
        return (len(vols), *vols[0].shape)
    elif kind == "tiny":
        vols = [rng.standard_normal((1, 32, 32, 32))]
    elif kind in ("land", "land_undeclared", "land_netcdf"):  # as Hurricane Isabel's raw files mark land: 1e35
        z, y, x = np.meshgrid(np.linspace(0, 1, 24), np.linspace(0, 1, 96), np.linspace(0, 1, 96), indexing="ij")
        coast = 0.35 + 0.1 * np.sin(7 * y)
        vols = []
        for t in range(4):
            kelvin = 300 - 40 * z + 3 * np.sin(9 * x + 0.4 * t) * np.cos(5 * y) + 0.2 * rng.standard_normal(x.shape)
            wind = 20 * np.cos(6 * y - 0.3 * t) * (1 - z) + 0.5 * rng.standard_normal(x.shape)
            both = np.stack([kelvin, wind])
            both[:, (x < coast) & (z < 0.3)] = 1e35
            vols.append(both)
        if kind == "land_netcdf":  # CF: the land NaN in xarray, 1e35 in the file, its _FillValue
            import xarray as xr

            both = np.asarray(vols, dtype=np.float32)
            both[both == np.float32(1e35)] = np.nan
            dims = ("time", "z", "y", "x")
            ds = xr.Dataset({name: (dims, both[:, v], {"units": unit}) for v, (name, unit) in
                             enumerate((("temperature", "K"), ("wind", "m s-1")))})  # fmt: skip
            folder.mkdir(parents=True, exist_ok=True)
            ds.to_netcdf(folder / "run.nc", encoding={n: {"_FillValue": np.float32(1e35)} for n in ds.data_vars})
            return both.shape
    else:
        raise SystemExit(f"unknown kind {kind!r}")
    _save(folder, vols)
    return (len(vols), *vols[0].shape)


KINDS = ("tiny", "thin", "f64", "flat", "empty", "long", "wide", "land", "land_undeclared", "land_netcdf")
#: what a kind's overlay adds to the README's: the value its files mark missing data with
DECLARED = {"land": "  missing_value: 1.0e35\n"}
#: a kind whose files declare their own marks of missing data: its overlay's input section
SELF_DECLARED = {"land_netcdf": "input:\n  files: [{folder}/run.nc]\n  variables: [temperature, wind]\n"
                                "  axis_order: tzyx\n"}
#: ingest's warning of a value that looks like a mark of missing data (cvr.ingest._warn_suspects)
SUSPECT = re.compile(r"variable (\S+) holds (\S+) in (\d+) voxels")
STAGE = re.compile(r"(\w+) finished in ([\d.]+) s; peak memory \(RSS\) (\d+) MB")


def run(kind: str, work: Path) -> dict:
    shape = make(kind, work / "data" / kind)
    overlay = work / f"{kind}.yaml"
    folder = work / "data" / kind
    section = SELF_DECLARED[kind].format(folder=folder) if kind in SELF_DECLARED else \
        f"input:\n  glob: {folder}/step_*.npy\n{DECLARED.get(kind, '')}"  # fmt: skip
    overlay.write_text(f"dataset: {kind}\nresults: {work / 'results'}\nsynthetic:\n  enabled: false\n{section}")
    snakemake = Path(sys.executable).parent / "snakemake"
    start = time.perf_counter()
    with open(work / f"{kind}.log", "w") as log:
        command = [str(snakemake), "--profile", "profiles/local", "--configfile", str(overlay), "--cores", "2"]
        rc = subprocess.run(command, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log, stderr=log).returncode
    seconds = time.perf_counter() - start
    out = {"shape": list(shape), "seconds": seconds, "status": rc, "stages": {}}
    d = work / "results" / kind
    ingest_log = d / "logs" / "ingest.log"
    out["warned_missing"] = sorted({m[0] for m in SUSPECT.findall(ingest_log.read_text())}) if ingest_log.exists() \
        else []  # fmt: skip
    if (kind in DECLARED or kind in SELF_DECLARED) and (d / "latent.zarr").exists():  # the land decodes as NaN,
        from cvr.formats.latent import LatentStore  # and nothing else does

        store = LatentStore(d / "latent.zarr", device="cpu")
        if kind in SELF_DECLARED:  # the file's values at its _FillValue, read as they are stored
            import xarray as xr

            with xr.open_dataset(folder / "run.nc", mask_and_scale=False) as ds:
                files = [np.stack([ds[n].values[t] for n in ("temperature", "wind")]) for t in range(store.shape[0])]
        else:
            files = [np.load(folder / f"step_{t}.npy") for t in range(store.shape[0])]
        out["nan_where_missing"] = all(np.array_equal(np.isnan(store.decode_timestep(t)), f == np.float32(1e35))
                                       for t, f in enumerate(files))  # fmt: skip
    for path in sorted((d / "logs").glob("*.log")):
        found = STAGE.findall(path.read_text())
        if found:
            out["stages"][path.stem] = {"seconds": float(found[-1][1]), "peak_mb": int(found[-1][2])}
    summary = d / "metrics" / "summary.json"
    if summary.exists():
        s = json.loads(summary.read_text())
        by = {m["method"]: m for m in s["methods"]}
        store, best = by[s["store_method"]], by[s["best_baseline"]]
        out.update(store={k: store[k] for k in ("label", "ratio", "mean_psnr", "max_abs_error", "decompress_mvox_s")},
                   best_baseline={k: best[k] for k in ("label", "ratio", "mean_psnr")},
                   sz3_decompress_mvox_s=by["sz3"]["decompress_mvox_s"] if "sz3" in by else None)  # fmt: skip
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    parser.add_argument("--keep", action="store_true", help="keep the data and the results")
    parser.add_argument("--name", default="user_data", help="the docs/benchmarks page written")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="cvr-user-data-"))
    rows = {}
    print("the README's user-data path (snakemake --profile profiles/local --configfile OVERLAY --cores 2), "
          "default config; stage times and peak memory from each stage's log\n")  # fmt: skip
    print("| kind | T x K x Z x Y x X | exit | wall (s) | train (s) | encode (s, MB) | metrics (s) | curve (s) | "
          "store ratio | store PSNR | best baseline | its PSNR | dB ahead | decode Mvox/s (SZ3's) | "
          "warned of a mark of missing data |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | --- |")
    for kind in args.kinds:
        r = rows[kind] = run(kind, work)
        st = r["stages"]

        def sec(name: str, st=st) -> str:
            return f"{st[name]['seconds']:.0f}" if name in st else "-"

        enc = f"{st['encode']['seconds']:.0f}, {st['encode']['peak_mb']}" if "encode" in st else "-"
        if "store" in r:
            s, b = r["store"], r["best_baseline"]
            # a PSNR of None: every volume decoded exactly (infinite, which JSON cannot hold)
            ps, pb = (math.inf if x["mean_psnr"] is None else x["mean_psnr"] for x in (s, b))
            ahead = "exact" if ps == math.inf else f"{ps - pb:+.2f}"
            tail = (f"{s['ratio']:.1f} | {ps:.2f} | {b['label']} | {pb:.2f} | {ahead} | "
                    f"{s['decompress_mvox_s']:.1f} ({r['sz3_decompress_mvox_s']:.0f}) |")  # fmt: skip
        else:
            tail = "- | - | - | - | - | - |"
        warned = ", ".join(r["warned_missing"]) or "no"
        if "nan_where_missing" in r:
            warned += (f" ({'the file declares it' if kind in SELF_DECLARED else 'declared'}; NaN exactly where "
                       f"missing: {r['nan_where_missing']})")  # fmt: skip
        print(f"| {kind} | {' x '.join(map(str, r['shape']))} | {r['status']} | {r['seconds']:.0f} | {sec('train')} | "
              f"{enc} | {sec('metrics')} | {sec('curve')} | {tail} {warned} |", flush=True)  # fmt: skip
    peak = max((v["peak_mb"] for r in rows.values() for v in r["stages"].values()), default=0)
    print(f"\nevery run exited 0: {all(r['status'] == 0 for r in rows.values())}; the largest peak memory of "
          f"any stage: {peak} MB")  # fmt: skip
    write_json(args.name, {"kinds": rows})
    if args.keep:
        print(f"kept {work}")
    else:
        shutil.rmtree(work, ignore_errors=True)
    if any(r["status"] for r in rows.values()):
        sys.exit(1)


if __name__ == "__main__":
    main()
