"""cvr's codec against SZ3, SPERR, ZFP and the best wavelet at equal bytes, on several kinds of data.

For each kind of simulation output (bench/kinds.py: hydration, power-law, turbulence,
flame) the data go through the README's user-data path (one .npy a timestep, ingest,
normalise) and are encoded with ``encode.codec: corrected-sz3`` at each target ratio; then
`cvr metrics` scores the store and every baseline at the store's bytes per volume (every
byte needed to decode counted: SZ3's streams, the correction's weights). Decode speed is
the store's, all timesteps of a freshly opened store, on this machine's torch threads; SZ3's
is pysz's, on one core and on as many cores as cvr's decoder has (pysz holds Python's lock,
so those are processes); each the best of three passes. cvr's share of SZ3's speed is against
the faster of the two.

    .venv/bin/python bench/versus_baselines.py                    # every kind, 8..256:1, and the size sweep
    .venv/bin/python bench/versus_baselines.py --kinds flame --ratios 32 --no-sweep
    .venv/bin/python bench/versus_baselines.py --crop 40 64 56 --name versus_baselines_box   # not cubes

Prints one table a kind and writes docs/benchmarks/versus_baselines.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from common import OUT, npy_config, print_measured_by, write_json
from kinds import KINDS, powerlaw, write_npy

from cvr import config as cvr_config
from cvr.codecs import SZ3Codec
from cvr.codecs.sperr import sperr_compress, sperr_decompress
from cvr.codecs.sz3 import sz3_compress, sz3_decompress
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.ingest import ingest
from cvr.metrics import compute_metrics
from cvr.normalise import normalise

WORK = OUT / "versus_baselines"


def dataset(kind: str, data: np.ndarray, names: list[str], args, work: Path = WORK) -> tuple[dict, object]:
    """The kind's files written and ingested as a user's would be, under ``work``; its config."""
    folder = work / "input" / kind
    if folder.exists():
        shutil.rmtree(folder)
    write_npy(data, folder)
    cfg = npy_config(work, kind, folder, names)
    cfg["metrics"].update({"wavelets": args.wavelets, "paper_wavelet_rows": False})
    cfg["encode"].update({"codec": "corrected-sz3", "max_psnr_loss": 0.1})
    cfg["encode"]["correction"] = {"steps": args.steps}
    cfg = cvr_config.load(cfg)
    d = cvr_config.dataset_dir(cfg)
    if d.exists():
        shutil.rmtree(d)
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    return cfg, d


#: decode speeds are the best of this many passes (the machine's other work moves a single pass by
#: up to 2x: SZ3's speed on the same volumes read 109 and 246 Mvox/s in two rows of one run)
SPEED_REPEATS = 3


def _store_pass(path: Path) -> float:
    """Seconds to decode every timestep, in order, of a freshly opened store (its opening not counted)."""
    store = LatentStore(path, device="cpu")
    start = time.perf_counter()
    for t in range(store.shape[0]):
        store._recent.clear()
        store.decode_timestep(t)
    return time.perf_counter() - start


def decode_speed(path: Path, voxels: int, repeats: int = SPEED_REPEATS) -> float:
    """Mvox/s of decoding every timestep, in order, of a freshly opened store (the best of ``repeats``)."""
    return voxels / min(_store_pass(path) for _ in range(repeats)) / 1e6


_STREAMS: list = []


def _keep_streams(streams: list) -> None:
    """A decoding process's streams, sent once (its pool's initializer)."""
    _STREAMS[:] = streams


def _decode_kept(part: tuple[int, int]) -> int:
    """Decode the process's streams ``part`` (first, past the last): nothing sent back but a count."""
    for s, shape in _STREAMS[part[0] : part[1]]:
        sz3_decompress(s, shape)
    return part[1] - part[0]


def _sz3_streams(data: np.ndarray, relative: float) -> list:
    """pysz's stream of every volume, coded at ``relative`` of each variable's range."""
    spans = data.max(axis=(0, 2, 3, 4)) - data.min(axis=(0, 2, 3, 4))
    return [(sz3_compress(data[t, k], relative * spans[k]), data.shape[2:])
            for t in range(data.shape[0]) for k in range(data.shape[1])]  # fmt: skip


def _sz3_pass(streams: list) -> float:
    """Seconds for pysz to decompress ``streams`` one after another on this core."""
    start = time.perf_counter()
    for s, shape in streams:
        sz3_decompress(s, shape)
    return time.perf_counter() - start


def _sz3_all_cores(streams: list, voxels: int, cores: int, repeats: int) -> float:
    """Mvox/s of pysz decompressing ``streams`` on ``cores`` at once (the best of ``repeats``). pysz
    holds Python's lock while it decodes, so several cores take several processes: each decodes its
    share of the streams it was sent beforehand, nothing sent back, timed from the first share given
    to the last one done."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    n = len(streams)
    parts = [(n * j // cores, n * (j + 1) // cores) for j in range(cores)]
    ctx = multiprocessing.get_context("spawn")  # not fork: this process runs torch's threads
    with ProcessPoolExecutor(cores, mp_context=ctx, initializer=_keep_streams, initargs=(streams,)) as pool:
        list(pool.map(_decode_kept, parts))  # every process started and warm
        best = math.inf
        for _ in range(repeats):
            start = time.perf_counter()
            list(pool.map(_decode_kept, parts))
            best = min(best, time.perf_counter() - start)
    return voxels / best / 1e6


def sz3_decode_speed(data: np.ndarray, relative: float, repeats: int = SPEED_REPEATS,
                     cores: int | None = None) -> dict:  # fmt: skip
    """Mvox/s of pysz decompressing every volume, coded at ``relative`` of each variable's range
    (the best of ``repeats``): on one core (``one_core``), and on ``cores`` (this machine's
    torch threads: cvr's decoder's) at once (``all_cores``)."""
    cores = max(1, int(cores or torch.get_num_threads()))
    streams = _sz3_streams(data, relative)
    out = {"one_core": data.size / min(_sz3_pass(streams) for _ in range(repeats)) / 1e6, "cores": cores}
    all_cores = out["one_core"] if cores == 1 else _sz3_all_cores(streams, data.size, cores, repeats)
    return {**out, "all_cores": all_cores}


#: the paired timing's passes of each: the store's and SZ3's in turn, so that the machine's drift
#: over a run moves both alike (SZ3's one-core speed on the same power-law volumes at 128:1 read 213
#: and 410 Mvox/s in two runs, timed apart from the store; paired, the best of 5 still read 235 and
#: 353 in two pairings in one process: SZ3's pass there is 15 to 25 ms)
PAIRED_REPEATS = 7


def paired_decode_speeds(path: Path, data: np.ndarray, relative: float, repeats: int = PAIRED_REPEATS) -> dict:
    """Mvox/s of the store ``path`` decoded anew (``cvr``, as `decode_speed`) and of SZ3 on the same
    volumes at ``relative`` (``one_core``, ``all_cores``, as `sz3_decode_speed`), the store's pass and
    SZ3's one-core pass timed in turn, the best of ``repeats`` each."""
    cores = max(1, int(torch.get_num_threads()))
    streams = _sz3_streams(data, relative)
    _sz3_pass(streams)  # both warm before the first pair
    _store_pass(path)
    mine, theirs = math.inf, math.inf
    for _ in range(repeats):
        mine = min(mine, _store_pass(path))
        theirs = min(theirs, _sz3_pass(streams))
    one_core = data.size / theirs / 1e6
    all_cores = one_core if cores == 1 else _sz3_all_cores(streams, data.size, cores, repeats)
    return {"cvr": data.size / mine / 1e6, "one_core": one_core, "all_cores": all_cores, "cores": cores}


def one_ratio(cfg: dict, d, ratio: float, data: np.ndarray) -> dict:
    cfg = cvr_config.load({**cfg, "encode": {**cfg["encode"], "target_ratio": ratio}})
    out = d / f"latent_{ratio:g}.zarr"
    start = time.perf_counter()
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "no-model.pt", out)
    seconds = time.perf_counter() - start
    summary = compute_metrics(cfg, d / "raw.zarr", d / "stats.json", out, d / f"metrics_{ratio:g}")
    store = LatentStore(out, device="cpu")
    methods = {m["method"]: m for m in summary["methods"]}
    mine = summary["methods"][0]
    wavelet = methods[summary["best_wavelet"]]
    plan = store.attrs["codec"]["plan"]
    tried = plan.get("tried_correction") or {}
    row = {
        "target_ratio": ratio, "codec": mine["label"], "ratio": mine["ratio"], "psnr": mine["mean_psnr"],
        "ssim": mine["mean_ssim"], "max_error": mine["max_abs_error"],
        "sz3": {k: methods["sz3"][k] for k in ("ratio", "mean_psnr", "mean_ssim", "max_abs_error")},
        "zfp": {k: methods["zfp"][k] for k in ("ratio", "mean_psnr", "mean_ssim", "max_abs_error")},
        "sperr": ({k: methods["sperr"][k] for k in ("ratio", "mean_psnr", "mean_ssim", "max_abs_error")}
                  if "sperr" in methods else None),
        "wavelet": {"name": wavelet["method"], **{k: wavelet[k] for k in ("ratio", "mean_psnr", "mean_ssim")}},
        "correction_kept": store.joint, "correction_gain_on_sample": (tried.get("sample_psnr", np.nan) - plan.get(
            "sample_psnr_alone", plan["sample_psnr_sz3"])),
        "streams_by_base": store.attrs["codec"].get("streams_by_base"),
        "weights_share": store.bytes["decoder_bytes"] / store.bytes["total_bytes"],
        "encode_s": seconds,
    }  # fmt: skip
    speeds = paired_decode_speeds(out, data, float(store.sz3_bounds(0)[0, 0]) / float(store.span[0]))
    row.update(decode_mvox_s=speeds["cvr"], sz3_decode_mvox_s=speeds["one_core"],
               sz3_decode_mvox_s_all_cores=speeds["all_cores"], sz3_decode_cores=speeds["cores"])
    for part in (row, row["sz3"], row["zfp"], row["sperr"], row["wavelet"]):  # a lossless stream: PSNR None in JSON
        for key in ("psnr", "mean_psnr"):
            if part is not None and key in part and part[key] is None:
                part[key] = math.inf
    row["delta_db"] = row["psnr"] - row["sz3"]["mean_psnr"]
    return with_best_baseline(row)


def with_best_baseline(row: dict) -> dict:
    """The row with the best of its baselines (SZ3, SPERR, ZFP, the best wavelet) by PSNR, and cvr's lead on it."""
    others = {"SZ3": row["sz3"], "ZFP": row["zfp"], "SPERR": row.get("sperr"), row["wavelet"]["name"]: row["wavelet"]}
    name, best = max(((n, m) for n, m in others.items() if m), key=lambda nm: nm[1]["mean_psnr"])
    row["best_baseline"] = {"name": name, "mean_psnr": best["mean_psnr"], "ratio": best["ratio"]}
    row["delta_best_db"] = row["psnr"] - best["mean_psnr"]
    return row


def bounded(cfg: dict, d, data: np.ndarray, e: float) -> dict:
    """Error-bounded mode at a bound relative to each variable's range, with ``encode.codec: auto``
    (as a user's default config), every voxel checked; SZ3 on every volume at the same bound."""
    cfg = cvr_config.load({**cfg, "encode": {**cfg["encode"], "codec": "auto", "max_abs_error": e,
                                             "error_bound": "relative"}})  # fmt: skip
    out = d / f"bounded_{e:g}.zarr"
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "no-model.pt", out)
    store = LatentStore(out, device="cpu")
    spans = (data.max(axis=(0, 2, 3, 4)).astype(np.float64) - data.min(axis=(0, 2, 3, 4)))
    worst, sz3_bytes, sz3_worst, sperr_bytes, sperr_worst = 0.0, 0, 0.0, 0, 0.0
    for t in range(data.shape[0]):
        decoded = store.decode_timestep(t)
        for k in range(data.shape[1]):
            worst = max(worst, float(np.abs(decoded[k].astype(np.float64) - data[t, k]).max() / spans[k]))
            blob = SZ3Codec().encode(data[t, k], e * spans[k])  # counted as everywhere: its 13-byte header too
            sz3_bytes += len(blob)
            back = SZ3Codec().decompress(blob)
            sz3_worst = max(sz3_worst, float(np.abs(back.astype(np.float64) - data[t, k]).max() / spans[k]))
            # SPERR's point-wise error mode, its stream and the same 13-byte header
            stream = sperr_compress(data[t, k], absolute=e * spans[k])
            sperr_bytes += len(stream) + 13
            back = sperr_decompress(stream, data.shape[2:])
            sperr_worst = max(sperr_worst, float(np.abs(back.astype(np.float64) - data[t, k]).max() / spans[k]))
    return {"bound": e, "codec": store.label, "ratio": store.bytes["ratio_with_decoder"], "worst": worst,
            "sz3_ratio": data.size * 4 / sz3_bytes, "sz3_worst": sz3_worst,
            "sperr_ratio": data.size * 4 / sperr_bytes, "sperr_worst": sperr_worst,
            "streams_by_base": store.attrs["codec"].get("streams_by_base")}  # fmt: skip


def print_kind(kind: str, res: dict) -> None:
    shape, names = res["shape"], res["variables"]
    took = f" ({res['seconds']:.0f} s)" if "seconds" in res else ""
    title = f"{kind}: {shape[0]} timesteps x {', '.join(names)} x {'x'.join(map(str, shape[2:]))}{took}"
    if res["rows"]:
        table(title, res["rows"])
    if res.get("bounded"):
        print(f"\n{title}, error-bounded (encode.max_abs_error relative to each variable's range, codec auto); "
              "worst: the largest error over every voxel, as a fraction of the range\n")
        print("| bound | cvr codec | cvr ratio | cvr worst | SZ3 ratio | SZ3 worst | SPERR ratio | SPERR worst "
              "| cvr / the better |")
        print("| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for r in res["bounded"]:
            sperr = (f"{r['sperr_ratio']:.2f} | {r['sperr_worst']:.3g}" if "sperr_ratio" in r else "- | -")
            print(f"| {r['bound']:g} | {r['codec']} | {r['ratio']:.2f} | {r['worst']:.3g} | {r['sz3_ratio']:.2f} "
                  f"| {r['sz3_worst']:.3g} | {sperr} | {r['ratio'] / _better_bounded(r):.4f} |",
                  flush=True)  # fmt: skip


def _better_bounded(r: dict) -> float:
    """The better of SZ3's and SPERR's ratios at a bound (SZ3's alone in runs before SPERR)."""
    return max(r["sz3_ratio"], r.get("sperr_ratio", 0.0))


def print_sweep(sweep: list[dict]) -> None:
    table("size sweep: power-law field, 2 timesteps x 1 variable at 64^3, 4x and 16x the voxels "
          "(rows in that order at 32:1 and 128:1)", sweep)


def reprint(results: dict, args) -> None:
    """The tables and verdicts of a run again, from its JSON (how it was measured on top)."""
    print_measured_by(args.name, results)
    print(f"cvr (encode.codec: corrected-sz3) against SZ3, SPERR, ZFP and the best wavelet at the store's bytes; mean "
          f"PSNR (dB, MAX = 1) over every (timestep, variable); {results['torch_threads']} torch threads.")
    separate = OUT / f"{args.name}_error_bound.json"
    if separate.exists():  # error-bounded mode measured on its own page: its rows replace these
        print(f"Error-bounded mode: docs/benchmarks/{separate.name.replace('.json', '.md')} (measured on its own).")
        for kind, res in json.loads(separate.read_text())["kinds"].items():
            if kind in results["kinds"]:
                results["kinds"][kind]["bounded"] = []
                results["kinds"][kind]["bounded_on_its_own_page"] = res["bounded"]
    for kind, res in results["kinds"].items():
        res["rows"] = [with_best_baseline(r) for r in res["rows"]]
        print_kind(kind, res)
    if results.get("sweep"):
        results["sweep"] = [with_best_baseline(r) for r in results["sweep"]]
        print_sweep(results["sweep"])
    results["verdict"] = verdicts(results)
    write_json(args.name, results)


def table(title: str, rows: list[dict]) -> None:
    print(f"\n## {title}\n")
    print("| target | cvr codec | cvr ratio | cvr PSNR | SZ3 ratio | SZ3 PSNR | cvr - SZ3 (dB) | SPERR PSNR | "
          "cvr - SPERR (dB) | ZFP PSNR | best wavelet PSNR | cvr - best baseline (dB) | cvr SSIM | SZ3 SSIM "
          "| cvr max err | weights' share | decode Mvox/s (cvr / SZ3 one core / SZ3 on cvr's cores) | cvr / SZ3 "
          "(same cores) |")
    print("| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
          "| ---: | ---: |")
    for r in rows:
        sperr = r.get("sperr")  # runs before SPERR was a baseline have none
        print(f"| {r['target_ratio']:g}:1 | {r['codec']} | {r['ratio']:.1f} | {r['psnr']:.2f} "
              f"| {r['sz3']['ratio']:.1f} | {r['sz3']['mean_psnr']:.2f} | {r['delta_db']:+.2f} "
              + (f"| {sperr['mean_psnr']:.2f} | {r['psnr'] - sperr['mean_psnr']:+.2f} " if sperr else "| - | - ")
              + f"| {r['zfp']['mean_psnr']:.2f} "
              f"| {r['wavelet']['mean_psnr']:.2f} ({r['wavelet']['name']}) "
              + (f"| {r['delta_best_db']:+.2f} ({r['best_baseline']['name']}) " if "delta_best_db" in r else "| - ")
              + f"| {r['ssim']:.3f} "
              f"| {r['sz3']['mean_ssim']:.3f} | {r['max_error']:.3g} | {100 * r['weights_share']:.1f} % "
              f"| {r['decode_mvox_s']:.0f} / {r['sz3_decode_mvox_s']:.0f} / {_all_cores(r)} | {_share(r)} |",
              flush=True)  # fmt: skip


def _all_cores(r: dict) -> str:
    return f"{r['sz3_decode_mvox_s_all_cores']:.0f}" if "sz3_decode_mvox_s_all_cores" in r else "-"


def sz3_best(r: dict) -> float:
    """SZ3's decode speed on cvr's cores: the faster of one process and one a core (on this
    2-core machine two processes have measured slower than one)."""
    return max(r["sz3_decode_mvox_s"], r.get("sz3_decode_mvox_s_all_cores", 0.0))


def _share(r: dict) -> str:
    """cvr's decode speed as a share of SZ3's on the same cores (runs before that measure: of SZ3's on one)."""
    return f"{100 * r['decode_mvox_s'] / sz3_best(r):.0f} %" + ("" if "sz3_decode_mvox_s_all_cores" in r else
                                                                " (one core)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="*", default=list(KINDS), choices=list(KINDS), help="none: the sweep alone")
    p.add_argument("--ratios", nargs="*", type=float, default=[8, 16, 32, 64, 128, 256])
    p.add_argument("--steps", type=int, default=800, help="the correction's training steps (the default config's)")
    p.add_argument("--wavelets", nargs="+", default=["db2", "bior2.4"])
    p.add_argument("--no-sweep", action="store_true", help="leave out the size sweep")
    p.add_argument("--bounds", nargs="*", type=float, default=[1e-2, 1e-3, 1e-4],
                   help="error bounds (fractions of each variable's range) for error-bounded mode")
    p.add_argument("--name", default="versus_baselines", help="the docs/benchmarks/ page to write")
    p.add_argument("--crop", nargs=3, type=int, default=None, metavar=("Z", "Y", "X"),
                   help="each kind's volumes cut to their first Z x Y x X voxels (a grid that is not a cube)")
    p.add_argument("--tables-from", type=Path, default=None,
                   help="print the tables and verdicts again from a run's bench/out/<name>.json, measuring nothing")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.tables_from is not None:
        return reprint(json.loads(args.tables_from.read_text()), args)
    results: dict = {"kinds": {}, "sweep": [], "torch_threads": torch.get_num_threads()}
    print(f"cvr (encode.codec: corrected-sz3) against SZ3, SPERR, ZFP and the best of {', '.join(args.wavelets)} at "
          f"the store's bytes; mean PSNR (dB, MAX = 1) over every (timestep, variable); {torch.get_num_threads()} "
          "torch threads.")
    for kind in args.kinds:
        start = time.perf_counter()
        data, names = KINDS[kind]()
        if args.crop:
            data = np.ascontiguousarray(data[:, :, : args.crop[0], : args.crop[1], : args.crop[2]])
        cfg, d = dataset(kind, data, names, args)
        rows = [one_ratio(cfg, d, r, data) for r in args.ratios]
        eb = [bounded(cfg, d, data, e) for e in args.bounds]
        results["kinds"][kind] = {"shape": list(data.shape), "variables": names, "rows": rows, "bounded": eb,
                                  "seconds": time.perf_counter() - start}  # fmt: skip
        print_kind(kind, results["kinds"][kind])
    if not args.no_sweep:
        sweep = []
        for shape in [(64, 64, 64), (64, 128, 128), (128, 128, 256)]:
            data, names = powerlaw(shape=shape, variables=1, timesteps=2, seed=3)
            cfg, d = dataset(f"sweep_{'x'.join(map(str, shape))}", data, names, args)
            for r in (32, 128):
                row = one_ratio(cfg, d, r, data)
                row["shape"] = list(shape)
                sweep.append(row)
        results["sweep"] = sweep
        print_sweep(sweep)
    results["verdict"] = verdicts(results)
    write_json(args.name, results)


def fewer_bytes(row: dict, rows: list[dict]) -> float | None:
    """How many fewer bytes cvr needs than SZ3 for cvr's PSNR: SZ3's PSNR against log ratio over
    this kind's rows, interpolated linearly at cvr's PSNR (None where that is outside them)."""
    pts = sorted((r["sz3"]["mean_psnr"], np.log(r["sz3"]["ratio"])) for r in rows)
    psnrs, logs = [p for p, _ in pts], [q for _, q in pts]
    if not psnrs[0] <= row["psnr"] <= psnrs[-1]:
        return None
    sz3_ratio = float(np.exp(np.interp(row["psnr"], psnrs, logs)))
    return 1.0 - sz3_ratio / row["ratio"]


def verdicts(results: dict) -> list[dict]:
    """Issue 28's measures, per kind: at or above the best baseline (SZ3, SPERR, ZFP, the
    wavelets) at every ratio, 1 dB above it at every ratio from 32:1; error-bounded ratios at
    least the better of SZ3's and SPERR's (and 1.15 times it), every voxel within the bound;
    decoding at 20 % of SZ3's speed or more (SZ3 on as many cores as cvr's decoder).
    Issue 16's against SZ3 alone beside them."""
    out = []
    print()
    for kind, res in results["kinds"].items():
        rows, eb = res["rows"], res.get("bounded", [])
        v = {"kind": kind}
        if rows:
            v["never_below_sz3"] = all(r["psnr"] >= r["sz3"]["mean_psnr"] - 1e-9 for r in rows)
            high = [r for r in rows if r["target_ratio"] >= 32]
            for r in high:
                r["fewer_bytes_at_cvr_psnr"] = fewer_bytes(r, rows)
            if all("delta_best_db" in r for r in rows):
                v["never_below_best_baseline"] = all(r["delta_best_db"] >= -1e-9 for r in rows)
                v["1_db_above_best_from_32"] = bool(high) and all(r["delta_best_db"] >= 1.0 for r in high)
                print(f"{kind}: at or above the best baseline at every ratio: {v['never_below_best_baseline']} ("
                      + ", ".join(f"{r['target_ratio']:g}:1 {r['delta_best_db']:+.2f} dB against "
                                  f"{r['best_baseline']['name']}" for r in rows)
                      + f"); 1 dB above it at every ratio from 32:1: {v['1_db_above_best_from_32']}")  # fmt: skip
            savings = ", ".join(f"{r['target_ratio']:g}:1 {r['delta_db']:+.2f} dB / "
                                + ("-" if r["fewer_bytes_at_cvr_psnr"] is None else
                                   f"{100 * r['fewer_bytes_at_cvr_psnr']:.0f} %") for r in high)  # fmt: skip
            print(f"{kind}: at or above SZ3's PSNR at every ratio: {v['never_below_sz3']}; from 32:1 (dB above SZ3 "
                  f"/ fewer bytes than SZ3 needs for cvr's PSNR): {savings}")  # fmt: skip
            if all("sz3_decode_mvox_s_all_cores" in r for r in rows):
                v["decode_20_percent_of_sz3"] = all(r["decode_mvox_s"] >= 0.2 * sz3_best(r) for r in rows)
                print(f"{kind}: decodes at 20 % of SZ3's speed or more, SZ3 on the same {rows[0]['sz3_decode_cores']} "
                      f"cores: {v['decode_20_percent_of_sz3']} ("
                      + ", ".join(f"{r['target_ratio']:g}:1 {_share(r)}" for r in rows) + ")")
        if eb:
            v["bounded_ratio_at_least_the_better"] = all(r["ratio"] >= _better_bounded(r) for r in eb)
            v["bounded_1_15_times_the_better"] = all(r["ratio"] >= 1.15 * _better_bounded(r) for r in eb)
            v["bounded_within_bound"] = all(r["worst"] <= r["bound"] for r in eb)
            print(f"{kind}: error-bounded ratio at least the better of SZ3's and SPERR's at every bound: "
                  f"{v['bounded_ratio_at_least_the_better']} (1.15 times it: {v['bounded_1_15_times_the_better']}); "
                  f"every voxel within the bound: {v['bounded_within_bound']}")
        out.append(v)
    if results.get("sweep"):
        below = [f"{'x'.join(map(str, r['shape']))} at {r['target_ratio']:g}:1 ({r['delta_db']:+.2f} dB)"
                 for r in results["sweep"] if r["psnr"] < r["sz3"]["mean_psnr"] - 1e-9]  # fmt: skip
        out.append({"kind": "size sweep", "never_below_sz3": not below})
        print(f"size sweep: at or above SZ3's PSNR at every point: {not below}"
              + (f"; below at {', '.join(below)}" if below else ""))
    return out


if __name__ == "__main__":
    main()
