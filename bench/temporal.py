"""Time in the default codec (format 9) against the same codec without it (issue 29).

For each kind of bench/kinds.py (by default the two time-dense ones, dumped every few solver
steps, and two sparse ones), written and ingested as a user's files are, the default codec
(corrected-sz3, its bases per stream, the config's defaults) is encoded with time
(``encode.temporal.keyframe_every``, default 8) and without it (``keyframe_every: 1``):

- at each target ratio: both stores' mean PSNR (MAX = each variable's range, over every
  timestep and variable) at the same bytes, and the bytes the store without time needs for the
  PSNR the store with time reaches: the store without time is encoded at each target ratio and
  at half of it, and its ratio at that PSNR interpolated on that curve, log-linearly in the
  ratio (extrapolated from its two nearest points where the PSNR is above the curve, marked
  ">"), so "x fewer bytes" is how many times fewer bytes time needs at equal PSNR; on a
  time-dense kind also anchored the other way: the store with time is encoded at twice each
  target ratio too, and the ratio it needs for the PSNR the store without time reaches at the
  target is interpolated on that curve (the issue's "at most 2/3 of the bytes of the same codec
  without time at 32:1"), both printed, neither preferred;
- at each error bound (a fraction of each variable's range): both ratios, every voxel checked
  within the bound;
- SZ3 over time: each variable's whole run coded by SZ3 as one 4D array (time a dimension, SZ3's
  own way of using time): its mean PSNR at the store with time's bytes, and its ratio at each
  bound (the smallest of its predictors' streams), the baseline a scientist could run on a time
  series without cvr;
- decoding: every timestep in order (Mvox/s), and one timestep from a freshly opened store
  (the viewer's first frame on a timestep switch: the last timestep, the farthest from its
  keyframe), both stores.

The learned correction is off by default (``--correction`` turns it on): it is the same in
both stores and takes most of the encode time; what is measured is what time adds.

    .venv/bin/python bench/temporal.py
    .venv/bin/python bench/temporal.py --kinds turbulence_dense --ratios 32 --bounds 1e-2
    .venv/bin/python bench/temporal.py --kinds turbulence powerlaw flame nbody --name temporal_sparse
    .venv/bin/python bench/temporal.py --kinds turbulence_dense --ratios 32 --bounds 1e-3 --sweep 2 4 8 16

``--sweep`` measures the keyframe interval's trade instead (what chose the default): the gain
at the first ratio and bound against the seconds to decode one timestep of a fresh store.

Writes bench/out/temporal.json and docs/benchmarks/temporal.md (``--name``: that page instead).
"""

from __future__ import annotations

import argparse
import itertools
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import OUT, npy_config, write_json
from kinds import KINDS, TIME_DENSE, write_npy

from cvr import config as cvr_config
from cvr.codecs.sz3 import sz3_compress, sz3_decompress, sz3_smallest
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.ingest import ingest
from cvr.normalise import normalise

WORK = OUT / "temporal"


def dataset(kind: str, data: np.ndarray, names: list[str], correction: bool, reuse: bool) -> tuple[dict, Path]:
    folder = WORK / "input" / kind
    if folder.exists() and not reuse:
        shutil.rmtree(folder)
    if not folder.exists():
        write_npy(data, folder)
    cfg = npy_config(WORK, kind, folder, names)
    cfg["encode"].update({"codec": "corrected-sz3"})
    if not correction:
        cfg["encode"]["correction"] = {"enabled": False}
    cfg = cvr_config.load(cfg)
    d = cvr_config.dataset_dir(cfg)
    if reuse and (d / "stats.json").is_file():
        return cfg, d
    if d.exists():
        shutil.rmtree(d)
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    return cfg, d


REUSE = False


def store_of(cfg: dict, d: Path, name: str, every: int, **target) -> tuple[LatentStore, float]:
    if REUSE and (d / f"{name}.zarr").is_dir():  # --reuse: a store the same code wrote before
        return LatentStore(d / f"{name}.zarr", device="cpu"), float("nan")
    c = cvr_config.load({**cfg, "encode": {**{k: v for k, v in cfg["encode"].items()
                                                if k not in ("target_ratio", "target_psnr", "max_abs_error")},
                                             **target, "temporal": {"keyframe_every": every}}})  # fmt: skip
    start = time.perf_counter()
    encode(c, d / "raw.zarr", d / "stats.json", d / "no-model.pt", d / f"{name}.zarr")
    return LatentStore(d / f"{name}.zarr", device="cpu"), time.perf_counter() - start


def _spans(data: np.ndarray) -> np.ndarray:
    """Each variable's range over every timestep (the PSNR's peak, the bounds' unit)."""
    return data.max(axis=(0, 2, 3, 4)).astype(np.float64) - data.min(axis=(0, 2, 3, 4))


def scores(store: LatentStore, data: np.ndarray) -> dict:
    spans = _spans(data)
    start = time.perf_counter()
    decoded = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
    seconds = time.perf_counter() - start
    err = decoded.astype(np.float64) - data
    psnr = [10 * math.log10(spans[k] ** 2 / max(float(np.mean(err[t, k] ** 2)), 1e-300))
            for t in range(data.shape[0]) for k in range(data.shape[1])]  # fmt: skip
    fresh = LatentStore(store.path, device="cpu")
    start = time.perf_counter()
    fresh.decode_timestep(store.shape[0] - 1)
    one = time.perf_counter() - start
    return {"ratio": store.bytes["ratio_with_decoder"], "bytes": store.bytes["total_bytes"],
            "psnr": float(np.mean(psnr)), "worst": float(max(np.abs(err[:, k]).max() / spans[k]
                                                             for k in range(data.shape[1]))),
            "decode_mvox_s": data.size / seconds / 1e6, "last_timestep_s": one,
            "predicted": (store.attrs["codec"].get("temporal") or {}).get("predicted_streams", 0),
            "streams": (store.attrs["codec"].get("temporal") or {}).get("streams", 0)}  # fmt: skip


def sz3_over_time(data: np.ndarray, relative: float) -> dict:
    """SZ3 of each variable's whole run as one 4D array (time its slowest dimension: SZ3's own
    way of using time, what a scientist gets from SZ3 on a time series), the smallest of its
    predictors' streams at ``relative`` of the variable's range: its ratio and worst error."""
    spans, nbytes, worst = _spans(data), 0, 0.0
    for k in range(data.shape[1]):
        series = np.ascontiguousarray(data[:, k], dtype=np.float32)
        stream = sz3_smallest(series, relative * spans[k])
        nbytes += len(stream)
        back = sz3_decompress(stream, series.shape)
        worst = max(worst, float(np.abs(back.astype(np.float64) - series).max() / spans[k]))
    return {"ratio": data.nbytes / nbytes, "worst": worst}


def sz3_over_time_at(data: np.ndarray, nbytes: float) -> dict:
    """SZ3 over time (:func:`sz3_over_time`, its first predictor) at ``nbytes`` in all: one bound
    relative to each variable's range, bisected (log) to the largest stream within the bytes;
    its ratio and mean PSNR over every (timestep, variable), as the stores' are measured."""
    spans = _spans(data)

    def coded(rel: float) -> list[bytes]:
        return [sz3_compress(np.ascontiguousarray(data[:, k]), rel * spans[k]) for k in range(data.shape[1])]

    lo, hi = 1e-9, 0.5  # the bound: lo within the bytes, hi over them (or the loosest)
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if sum(len(s) for s in coded(mid)) <= nbytes:
            hi = mid
        else:
            lo = mid
        if hi / lo < 1.01:
            break
    streams = coded(hi)
    psnr = []
    for k, stream in enumerate(streams):
        back = sz3_decompress(stream, data[:, k].shape).astype(np.float64)
        for t in range(data.shape[0]):
            mse = max(float(np.mean((back[t] - data[t, k]) ** 2)), 1e-300)
            psnr.append(10 * math.log10(spans[k] ** 2 / mse))
    return {"ratio": data.nbytes / sum(len(s) for s in streams), "psnr": float(np.mean(psnr))}


def ratio_at(curve: list[tuple[float, float]], psnr: float) -> tuple[float, bool]:
    """The ratio at ``psnr`` on a curve of (ratio, PSNR) points, log-linear in the ratio between
    the two points around it (or the two nearest, extrapolated: then True)."""
    curve = sorted(curve)
    pairs = list(itertools.pairwise(curve))
    inside = [(a, b) for a, b in pairs if min(a[1], b[1]) <= psnr <= max(a[1], b[1])]
    (r0, p0), (r1, p1) = inside[0] if inside else (pairs[0] if psnr > curve[0][1] else pairs[-1])
    if abs(p1 - p0) < 1e-9:
        return r0, not inside
    return math.exp(math.log(r0) + (psnr - p0) * (math.log(r1) - math.log(r0)) / (p1 - p0)), not inside


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="+", default=[*TIME_DENSE, "turbulence", "hydration"], choices=list(KINDS))
    p.add_argument("--ratios", nargs="+", type=float, default=[32, 128])
    p.add_argument("--bounds", nargs="+", type=float, default=[1e-2, 1e-3])
    p.add_argument("--keyframe-every", type=int, default=None, help="default: the config's")
    p.add_argument("--correction", action="store_true", help="the learned correction on, in both stores")
    p.add_argument("--reuse", action="store_true", help="keep the stores a run before wrote (same code)")
    p.add_argument("--name", default="temporal", help="the docs/benchmarks/ page to write (temporal_sparse: the "
                   "sparse dumps, where time must never cost more than 0.1 dB)")
    p.add_argument("--sweep", nargs="+", type=int, default=None, metavar="N",
                   help="instead: each keyframe interval N on the first kind, at the first ratio and bound")
    args = p.parse_args()
    global REUSE
    REUSE = args.reuse
    if args.sweep:
        return sweep(args)
    every = args.keyframe_every or cvr_config.load({})["encode"]["temporal"]["keyframe_every"]
    print(f"the default codec with time (a keyframe every {every} timesteps) and without (every timestep a "
          f"keyframe); learned correction {'on' if args.correction else 'off'} in both\n", flush=True)
    results = {}
    for kind in args.kinds:
        start = time.perf_counter()
        data, names = KINDS[kind]()
        cfg, d = dataset(kind, data, names, args.correction, args.reuse)
        rows, bounds = [], []
        curve = {}  # the store without time at each target ratio and half of it
        for ratio in sorted({r for t in args.ratios for r in (t, t / 2)}):
            curve[ratio] = scores(store_of(cfg, d, f"alone_{ratio:g}", 1, target_ratio=ratio)[0], data)
        points = [(c["ratio"], c["psnr"]) for c in curve.values()]
        timed_curve = {}  # the store with time at each target ratio and, on a time-dense kind, twice it
        for ratio in args.ratios:
            timed, s_t = store_of(cfg, d, f"time_{ratio:g}", every, target_ratio=ratio)
            a, b = scores(timed, data), curve[ratio]
            timed_curve[ratio] = a
            equal, outside = ratio_at(points, a["psnr"])
            rows.append({"target": ratio, "time": a, "alone": b, "alone_ratio_at_psnr": equal,
                         "extrapolated": outside, "fewer_bytes": a["ratio"] / equal, "encode_s": s_t,
                         "sz3_over_time": sz3_over_time_at(data, a["bytes"])})  # fmt: skip
        if kind in TIME_DENSE:  # the other anchor: the store without time's PSNR, on the curve with time
            for ratio in args.ratios:
                if 2 * ratio not in timed_curve:
                    timed_curve[2 * ratio] = scores(store_of(cfg, d, f"time_{2 * ratio:g}", every,
                                                             target_ratio=2 * ratio)[0], data)  # fmt: skip
            timed_points = [(c["ratio"], c["psnr"]) for c in timed_curve.values()]
            for r in rows:
                equal, outside = ratio_at(timed_points, r["alone"]["psnr"])
                r.update({"time_ratio_at_alone_psnr": equal, "extrapolated_at_alone": outside,
                          "fewer_bytes_at_alone": equal / r["alone"]["ratio"]})  # fmt: skip
        for rel in args.bounds:
            timed, _ = store_of(cfg, d, f"time_b{rel:g}", every, max_abs_error=rel, error_bound="relative")
            alone, _ = store_of(cfg, d, f"alone_b{rel:g}", 1, max_abs_error=rel, error_bound="relative")
            a, b = scores(timed, data), scores(alone, data)
            over = sz3_over_time(data, rel)
            bounds.append({"bound": rel, "time": a, "alone": b, "gain": a["ratio"] / b["ratio"], "sz3_over_time": over,
                           "over_sz3_over_time": a["ratio"] / over["ratio"]})  # fmt: skip
        results[kind] = {"shape": list(data.shape), "rows": rows, "bounds": bounds,
                         "seconds": time.perf_counter() - start}  # fmt: skip
        t, k = data.shape[:2]
        print(f"## {kind}: {t} timesteps x {k} variables x {'x'.join(map(str, data.shape[2:]))} "
              f"({time.perf_counter() - start:.0f} s)\n")
        print("without time: " + ", ".join(f"{c['ratio']:.1f}:1 {c['psnr']:.2f} dB" for c in curve.values()))
        if kind in TIME_DENSE:
            print("with time: " + ", ".join(f"{c['ratio']:.1f}:1 {c['psnr']:.2f} dB"
                                            for _, c in sorted(timed_curve.items())))  # fmt: skip
        print("\n| target | ratio | PSNR with time | PSNR without | dB gained | ratio without time at the same PSNR "
              "| x fewer bytes | streams predicted | SZ3 over time (4D) at the same bytes: PSNR | dB ahead of it |")
        print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for r in rows:
            a, b, mark, o = r["time"], r["alone"], "> " if r["extrapolated"] else "", r["sz3_over_time"]
            print(f"| {r['target']:g}:1 | {a['ratio']:.1f} | {a['psnr']:.2f} | {b['psnr']:.2f} | "
                  f"{a['psnr'] - b['psnr']:+.2f} | {r['alone_ratio_at_psnr']:.1f} | {mark}{r['fewer_bytes']:.3f} | "
                  f"{a['predicted']} of {a['streams']} | {o['psnr']:.2f} ({o['ratio']:.1f}:1) | "
                  f"{a['psnr'] - o['psnr']:+.2f} |")
        if kind in TIME_DENSE:
            print("\nanchored at the store without time instead: the ratio the store with time needs for its PSNR, "
                  "on the curve with time (\">\": extrapolated)\n")
            print("| without time | its PSNR | ratio with time at that PSNR | x fewer bytes |")
            print("| ---: | ---: | ---: | ---: |")
            for r in rows:
                mark = "> " if r["extrapolated_at_alone"] else ""
                print(f"| {r['alone']['ratio']:.1f}:1 | {r['alone']['psnr']:.2f} | {r['time_ratio_at_alone_psnr']:.1f} "
                      f"| {mark}{r['fewer_bytes_at_alone']:.3f} |")
        print("\n| bound | ratio with time | without | x ratio | worst with time | worst without | SZ3 over time (4D) "
              "ratio | x its ratio |")
        print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for r in bounds:
            a, b, o = r["time"], r["alone"], r["sz3_over_time"]
            print(f"| {r['bound']:g} | {a['ratio']:.2f} | {b['ratio']:.2f} | {r['gain']:.3f} | {a['worst']:.3g} | "
                  f"{b['worst']:.3g} | {o['ratio']:.2f} | {r['over_sz3_over_time']:.3f} |")
        first = rows[0] if rows else (bounds[0] if bounds else None)
        if first:
            a, b = first["time"], first["alone"]
            slower = a["last_timestep_s"] / b["last_timestep_s"]
            print(f"\ndecode: every timestep in order {a['decode_mvox_s']:.1f} Mvox/s with time, "
                  f"{b['decode_mvox_s']:.1f} without; the last timestep from a freshly opened store "
                  f"{a['last_timestep_s']:.3f} s with time, {b['last_timestep_s']:.3f} s without ({slower:.2f}x)\n",
                  flush=True)  # fmt: skip
    print("verdicts (issue 29):")
    for kind, res in results.items():
        high = [r for r in res["rows"] if r["target"] >= 32]
        fewer = ", ".join(f"{r['fewer_bytes']:.2f}" for r in high)
        gains = ", ".join(f"{b['gain']:.3f}" for b in res["bounds"])
        if kind in TIME_DENSE:
            at_alone = ", ".join(f"{r['fewer_bytes_at_alone']:.2f}" for r in high)
            print(f"  {kind} (time-dense): at least 1.5x fewer bytes at equal PSNR at every ratio from 32:1, anchored "
                  f"at the store with time: {all(r['fewer_bytes'] >= 1.5 for r in high)} ({fewer}); anchored at the "
                  f"store without time: {all(r['fewer_bytes_at_alone'] >= 1.5 for r in high)} ({at_alone}); at least "
                  f"1.25x the ratio at every bound: {all(b['gain'] >= 1.25 for b in res['bounds'])} "
                  f"({gains})")  # fmt: skip
        else:
            never = all(r["time"]["psnr"] >= r["alone"]["psnr"] - 0.1 for r in res["rows"]) and \
                all(b["gain"] >= 0.999 for b in res["bounds"])  # fmt: skip
            print(f"  {kind}: never worse than without time (within 0.1 dB at each ratio, no lower ratio at each "
                  f"bound): {never} (x fewer bytes {fewer}; x ratio {gains})")
        ahead = ", ".join(f"{r['time']['psnr'] - r['sz3_over_time']['psnr']:+.2f}" for r in res["rows"])
        times = ", ".join(f"{b['over_sz3_over_time']:.3f}" for b in res["bounds"])
        print(f"  {kind}: against SZ3 over time (4D): dB ahead at each ratio {ahead}; x its ratio at each bound "
              f"{times}")
        print(f"  {kind}: every voxel within the bound: "
              f"{all(b['time']['worst'] <= b['bound'] * (1 + 1e-6) for b in res['bounds'])}")
    write_json(args.name, {"keyframe_every": every, "correction": args.correction, "kinds": results})


def random_access(store: LatentStore) -> float:
    """Mean seconds to decode one timestep of a freshly opened store, over every timestep."""
    seconds = []
    for t in range(store.shape[0]):
        fresh = LatentStore(store.path, device="cpu")
        start = time.perf_counter()
        fresh.decode_timestep(t)
        seconds.append(time.perf_counter() - start)
    return float(np.mean(seconds))


def sweep(args) -> None:
    """The keyframe interval's trade: bytes saved against the cost of decoding one timestep alone."""
    kind, ratio, rel = args.kinds[0], args.ratios[0], args.bounds[0]
    data, names = KINDS[kind]()
    cfg, d = dataset(kind, data, names, args.correction, args.reuse)
    curve = {r: scores(store_of(cfg, d, f"alone_{r:g}", 1, target_ratio=r)[0], data) for r in (ratio / 2, ratio)}
    points = [(c["ratio"], c["psnr"]) for c in curve.values()]
    alone_b = store_of(cfg, d, f"alone_b{rel:g}", 1, max_abs_error=rel, error_bound="relative")[0]
    base = {"ratio": scores(alone_b, data)["ratio"], "access_s": random_access(alone_b)}
    rows = []
    for every in args.sweep:
        timed = store_of(cfg, d, f"sweep{every}_{ratio:g}", every, target_ratio=ratio)[0]
        a = scores(timed, data)
        equal, outside = ratio_at(points, a["psnr"])
        bounded = store_of(cfg, d, f"sweep{every}_b{rel:g}", every, max_abs_error=rel, error_bound="relative")[0]
        b = scores(bounded, data)
        rows.append({"keyframe_every": every, "psnr": a["psnr"], "fewer_bytes": a["ratio"] / equal,
                     "extrapolated": outside, "bound_gain": b["ratio"] / base["ratio"], "worst": b["worst"],
                     "access_s": random_access(bounded), "last_timestep_s": b["last_timestep_s"]})  # fmt: skip
    print(f"## {kind}: the keyframe interval, at {ratio:g}:1 and at a bound of {rel:g} of the range "
          f"(learned correction {'on' if args.correction else 'off'})\n")
    print("| keyframe every | x fewer bytes at equal PSNR | x ratio at the bound | one timestep from a fresh store, "
          "mean (x without time) | the last timestep (x) |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        mark = "> " if r["extrapolated"] else ""
        print(f"| {r['keyframe_every']} | {mark}{r['fewer_bytes']:.3f} | {r['bound_gain']:.3f} | "
              f"{r['access_s']:.3f} s ({r['access_s'] / base['access_s']:.2f}x) | {r['last_timestep_s']:.3f} s "
              f"({r['last_timestep_s'] / base['access_s']:.2f}x) |")
    print(f"\nwithout time: one timestep from a fresh store {base['access_s']:.3f} s (mean); every voxel within "
          f"the bound at every interval: {all(r['worst'] <= rel * (1 + 1e-6) for r in rows)}")
    write_json("temporal_sweep", {"kind": kind, "ratio": ratio, "bound": rel, "correction": args.correction,
                                  "without_time": base, "rows": rows})  # fmt: skip


if __name__ == "__main__":
    main()
