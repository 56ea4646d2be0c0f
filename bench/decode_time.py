"""Where the default codec's decode time goes, and what the settings that decode faster cost.

For each kind and ratio: the default config's store (encode.codec corrected-sz3) decoded
timestep by timestep as versus_baselines.py times it, the time it spends in each part summed
over the threads that run it (each base codec's streams, the predictions from the timesteps
before, the learned correction, the rest); then the same data coded with settings a user can
choose to decode faster (the correction off; time off; SZ3 alone, neither) and the correction kept
whatever its decode speed (``correction.min_decode_share: 0``: the default keeps it only where the
store decodes at 20 % of SZ3's speed or more on the sample), or SPERR wherever it is the nearest
base (the default keeps it only where it is well ahead where the bases alone would decode below
that share), each with its
PSNR and decode speed. SZ3's own decode speed is measured on the same volumes at the same
bytes (one relative bound for all, bisected), on one core and on cvr's cores in processes,
once a ratio and again beside each store (its pass and SZ3's timed in turn, as in
versus_baselines.py); a store's share is its speed over the faster of the two SZ3 speeds
timed beside it (issue 28 asks 20 % or more).

    .venv/bin/python bench/decode_time.py
    .venv/bin/python bench/decode_time.py --kinds hydration --ratios 32 128

Prints tables and writes bench/out/decode_time.json and docs/benchmarks/decode_time.{md,json}.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
from common import OUT, print_measured_by, write_json
from kinds import KINDS
from versus_baselines import dataset, paired_decode_speeds, sz3_decode_speed

from cvr import config as cvr_config
from cvr.codecs import bases, corrected, temporal
from cvr.codecs.base import fit_budget
from cvr.codecs.sz3 import sz3_compress, sz3_decompress
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.formats.raw import open_raw
from cvr.formats.stats import load_stats, ranges
from cvr.quality import psnr

#: the settings tried beside the default, each a change to the config's ``encode``
VARIANTS = {
    "default": {},
    # the correction wherever it pays, whatever its decode speed (correction.min_decode_share 0)
    "correction kept at any speed": {"correction": {"min_decode_share": 0}},
    "correction off": {"correction": {"enabled": False}},
    # the bases as before the plan held them to the floor too: SPERR wherever nearest, no correction
    "SPERR wherever nearest, no correction": {"correction": {"enabled": False, "min_decode_share": 0}},
    "time off": {"temporal": {"keyframe_every": 1}},
    "SZ3 alone, no correction": {"bases": ["sz3"], "correction": {"enabled": False}},
}


def merged(base: dict, change: dict) -> dict:
    out = dict(base)
    for key, value in change.items():
        out[key] = merged(base.get(key, {}), value) if isinstance(value, dict) else value
    return out


#: a volume's PSNR counted at most this in a mean (a lossless one would make it infinite), as the plan counts it
PSNR_CAP = 200.0


def store_psnr(path, raw, span: np.ndarray) -> float:
    """Mean PSNR (MAX = each variable's range) over every (timestep, variable), as versus_baselines scores it."""
    store = LatentStore(path, device="cpu")
    values = []
    for t in range(store.shape[0]):
        d = store.decode_timestep(t).astype(np.float64)
        o = np.asarray(raw[t], dtype=np.float64)
        values += [min(PSNR_CAP, psnr(float(np.mean(((d[k] - o[k]) / span[k]) ** 2)))) for k in range(d.shape[0])]
    return float(np.mean(values))


class Timers:
    """Seconds spent in each part of decoding, summed over the threads that run it."""

    PARTS = ("SZ3 streams", "SPERR streams", "ZFP streams", "predictions from time", "correction")

    def __init__(self):
        self.seconds = collections.Counter()
        self.lock = threading.Lock()
        self.saved = []

    def wrap(self, module, name: str, part) -> None:
        original = getattr(module, name)

        @functools.wraps(original)
        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                with self.lock:
                    self.seconds[part(*args) if callable(part) else part] += time.perf_counter() - start

        self.saved.append((module, name, original))
        setattr(module, name, timed)

    def __enter__(self):
        labels = {"sz3": "SZ3 streams", "sperr": "SPERR streams", "zfp": "ZFP streams"}
        self.wrap(bases, "decode", lambda base, *_: labels.get(base, f"{base} streams"))
        self.wrap(temporal, "predict", "predictions from time")
        self.wrap(corrected, "correct", "correction")
        return self

    def __exit__(self, *exc):
        for module, name, original in reversed(self.saved):
            setattr(module, name, original)


def breakdown(path, repeats: int = 3) -> dict:
    """The best of ``repeats`` passes over every timestep of a fresh store: its wall seconds and
    the seconds of each part in that pass."""
    best = None
    for _ in range(repeats):
        store = LatentStore(path, device="cpu")
        with Timers() as timers:
            start = time.perf_counter()
            for t in range(store.shape[0]):
                store._recent.clear()
                store.decode_timestep(t)
            wall = time.perf_counter() - start
        if best is None or wall < best["wall_s"]:
            best = {"wall_s": wall, "parts_s": dict(timers.seconds)}
    return best


ROOT = Path(__file__).resolve().parents[1]
#: a pass over a store in a process of its own, its allocator as CVR_MALLOC leaves it: the best
#: of ``repeats`` passes (a fresh store each), and the page faults and kernel time of that pass
_PASS = """
import json, resource, sys, time
from cvr.formats.latent import LatentStore
best = None
for _ in range(int(sys.argv[2])):
    store = LatentStore(sys.argv[1], device="cpu")
    before, start = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    for t in range(store.shape[0]):
        store.decode_timestep(t)
    wall, after = time.perf_counter() - start, resource.getrusage(resource.RUSAGE_SELF)
    if best is None or wall < best["wall_s"]:
        best = {"wall_s": wall, "page_faults": after.ru_minflt - before.ru_minflt,
                "kernel_s": after.ru_stime - before.ru_stime}
print(json.dumps(best))
"""


def allocator_passes(path, rounds: int = 3, repeats: int = 7) -> dict:
    """The store's pass with cvr's allocator thresholds (:mod:`cvr.memory`) and with glibc's own
    (``CVR_MALLOC=system``), each in fresh processes taken in turn ``rounds`` times: the best pass
    of each."""
    best: dict = {}
    for _ in range(rounds):
        for name, env in (("cvr", {}), ("system", {"CVR_MALLOC": "system"})):
            out = subprocess.run([sys.executable, "-c", _PASS, str(path), str(repeats)], capture_output=True,
                                 text=True, check=True, env={**os.environ, **env}, cwd=ROOT)  # fmt: skip
            found = json.loads(out.stdout.splitlines()[-1])
            if name not in best or found["wall_s"] < best[name]["wall_s"]:
                best[name] = found
    return best


def in_unit(data: np.ndarray) -> list[np.ndarray]:
    """Every (timestep, variable) volume scaled to [0, 1] over the variable's range, as SZ3's baseline codes it."""
    lo = data.min(axis=(0, 2, 3, 4))
    spans = data.max(axis=(0, 2, 3, 4)) - lo
    return [((data[t, k] - lo[k]) / spans[k]).astype(np.float32)
            for t in range(data.shape[0]) for k in range(data.shape[1])]  # fmt: skip


def sz3_psnr(unit: list[np.ndarray], bound: float) -> float:
    """SZ3's mean PSNR over the volumes ``unit`` (:func:`in_unit`), each coded at ``bound``."""
    values = [min(PSNR_CAP, psnr(float(np.mean((sz3_decompress(sz3_compress(u, bound), u.shape) - u) ** 2,
                                                dtype=np.float64)))) for u in unit]  # fmt: skip
    return float(np.mean(values))


def sz3_at_ratio(unit: list[np.ndarray], ratio: float) -> float:
    """The one relative bound (of each variable's range) at which SZ3 codes every volume of
    ``unit`` (:func:`in_unit`) in ``raw bytes / ratio`` or just under."""

    def all_streams(e: float) -> bytes:
        return b"".join(sz3_compress(u, e) for u in unit)

    _, bound, _ = fit_budget(all_streams, 4.0 * sum(u.size for u in unit) / ratio, 1e-7, 1.0, 30)
    return float(bound)


def one(cfg: dict, d, ratio: float, name: str, change: dict, data: np.ndarray, raw, span, bound: float) -> dict:
    cfg = cvr_config.load({**cfg, "encode": merged({**cfg["encode"], "target_ratio": ratio}, change)})
    out = d / f"latent_{ratio:g}_{name.replace(' ', '_').replace(',', '')}.zarr"
    start = time.perf_counter()
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "no-model.pt", out)
    seconds = time.perf_counter() - start
    store = LatentStore(out, device="cpu")
    # the store's pass and SZ3's at the same bytes timed in turn, so that the row's share is of an SZ3
    # timed beside it: timed once a ratio, SZ3 had moved the shares of two stores of the same streams
    speeds = paired_decode_speeds(out, data, bound)
    row = {"settings": name, "change": change, "target_ratio": ratio, "label": store.label,
           "ratio": store.bytes["ratio_with_decoder"],
           "psnr": store_psnr(out, raw, span), "decode_mvox_s": speeds["cvr"], "encode_s": seconds,
           "sz3_beside": {k: speeds[k] for k in ("one_core", "all_cores")},
           "network": (store.correction or {}).get("network"),
           "decode_estimate": store.attrs["codec"].get("plan", {}).get("decode_estimate")}  # fmt: skip
    if name == "default":
        row["breakdown"] = breakdown(out)
        row["allocator"] = allocator_passes(out)
    return row


def print_kind(kind: str, res: dict, threads: int) -> None:
    print(f"\n## {kind}: {res['shape'][0]} timesteps x {res['shape'][1]} variables x "
          f"{'x'.join(map(str, res['shape'][2:]))}")
    for ratio in res["ratios"]:
        rows = [r for r in res["rows"] if r["target_ratio"] == ratio]
        s = res["sz3_by_ratio"][f"{ratio:g}"]
        fastest = max(s["one_core"], s["all_cores"])
        print(f"\n{ratio:g}:1 - SZ3 at the same bytes (bound {s['bound']:.3g} of the range): {s['psnr']:.2f} dB, "
              f"decodes {s['one_core']:.0f} Mvox/s on one core, {s['all_cores']:.0f} on {s['cores']} in processes\n")
        print("| settings | store | ratio | PSNR (dB) | vs default (dB) | vs SZ3 (dB) | decode Mvox/s "
              "| SZ3 timed beside it (one core / in processes) | share of SZ3's |")
        print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        first = rows[0]
        for r in rows:
            net = f", network {r['network']['channels']} x {r['network']['layers']}" if r["network"] else ""
            b = r.get("sz3_beside")  # a run before the paired timing: the ratio's SZ3 alone
            row_fastest = max(b["one_core"], b["all_cores"]) if b else fastest
            beside = f"{b['one_core']:.0f} / {b['all_cores']:.0f}" if b else "-"
            print(f"| {r['settings']} | {r['label']}{net} | {r['ratio']:.1f} | {r['psnr']:.2f} | "
                  f"{r['psnr'] - first['psnr']:+.2f} | {r['psnr'] - s['psnr']:+.2f} | {r['decode_mvox_s']:.1f} | "
                  f"{beside} | {100 * r['decode_mvox_s'] / row_fastest:.0f} % |")
        est = first.get("decode_estimate")
        if est:
            net, kept = est.get("not_kept"), est.get("share_with_correction")
            print(f"\nthe default's plan, estimated on the sample: the bases alone decode at "
                  f"{100 * est['share_without_correction']:.0f} % of SZ3's speed, "
                  + (f"with the correction of {net['channels']} x {net['layers']} below "
                     f"correction.min_decode_share's {100 * est['min_share']:.0f} %: not kept" if net else
                     f"with the correction kept {100 * kept:.0f} %" if kept is not None else
                     "no correction paid for its weights"))
            fb = est.get("faster_bases")
            if fb:
                where = ("left out" if fb["margin_db"] is None else
                         f"kept only where {fb['margin_db']:g} dB nearer the data than the faster bases")
                print(f"(SPERR wherever nearest they would have decoded at {100 * fb['share_all_bases']:.0f} %, "
                      f"below the floor: SPERR {where}, the sample's PSNR {fb['sample_psnr']:.2f} dB against "
                      f"{fb['sample_psnr_all_bases']:.2f}, each base alone at most "
                      f"{max(fb['sample_psnr_each_base_alone'].values()):.2f})")
        b = first["breakdown"]
        parts = ", ".join(f"{p} {1e3 * b['parts_s'][p]:.0f} ms" for p in Timers.PARTS if p in b["parts_s"])
        print(f"\nthe default store's pass over time: {1e3 * b['wall_s']:.0f} ms of wall time, SZ3's "
              f"{1e3 * res['voxels'] / 1e6 / fastest:.0f} ms at its faster speed; the time of each part's calls, "
              f"summed (SPERR's side by side on the decoding threads, the correction's one at a time, each "
              f"on torch's {threads} threads): {parts}")
        a = first.get("allocator")
        if a:
            mvox = {name: res["voxels"] / 1e6 / a[name]["wall_s"] for name in a}
            print(f"\nthe allocator (cvr.memory), the default store's pass in processes of its own: glibc's own "
                  f"thresholds (CVR_MALLOC=system) {1e3 * a['system']['wall_s']:.0f} ms ({mvox['system']:.0f} Mvox/s), "
                  f"{a['system']['page_faults']} page faults, {1e3 * a['system']['kernel_s']:.0f} ms in the kernel; "
                  f"cvr's {1e3 * a['cvr']['wall_s']:.0f} ms ({mvox['cvr']:.0f} Mvox/s), {a['cvr']['page_faults']} "
                  f"page faults, {1e3 * a['cvr']['kernel_s']:.0f} ms in the kernel")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="+", default=["hydration", "powerlaw"], choices=list(KINDS))
    p.add_argument("--ratios", nargs="+", type=float, default=[32])
    p.add_argument("--steps", type=int, default=800, help="the correction's training steps (the default config's)")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--tables-from", type=Path, default=None,
                   help="print the tables again from a run's bench/out/decode_time.json, measuring nothing")
    args = p.parse_args()
    if args.tables_from is not None:
        results = json.loads(args.tables_from.read_text())
        print_measured_by("decode_time", results)
        for kind, res in results["kinds"].items():
            print_kind(kind, res, results["torch_threads"])
        write_json("decode_time", results)
        return
    args.wavelets = ["db2"]  # versus_baselines.dataset's config wants them; no wavelet is scored here
    logging.basicConfig(level=logging.WARNING)
    variants = ["default"] + [v for v in args.variants if v != "default"]
    print(f"where the default codec's decode time goes, and the settings that decode faster; "
          f"{torch.get_num_threads()} torch threads, fp32, {args.steps} training steps")
    results: dict = {"kinds": {}, "torch_threads": torch.get_num_threads(), "steps": args.steps}
    for kind in args.kinds:
        data, names = KINDS[kind]()
        cfg, d = dataset(kind, data, names, args, OUT / "decode_time")
        raw = open_raw(d / "raw.zarr")["data"]
        span = np.asarray(ranges(load_stats(d / "stats.json"))[1], dtype=np.float64)
        res = {"shape": list(data.shape), "variables": names, "voxels": int(data.size), "ratios": args.ratios,
               "rows": [], "sz3_by_ratio": {}}  # fmt: skip
        unit = in_unit(data)
        for ratio in args.ratios:
            bound = sz3_at_ratio(unit, ratio)
            res["sz3_by_ratio"][f"{ratio:g}"] = {"bound": bound, "psnr": sz3_psnr(unit, bound),
                                                 **sz3_decode_speed(data, bound)}  # fmt: skip
            for name in variants:
                res["rows"].append(one(cfg, d, ratio, name, VARIANTS[name], data, raw, span, bound))
        results["kinds"][kind] = res
        print_kind(kind, res, torch.get_num_threads())
        write_json("decode_time", results)  # each kind as it is done: a later kind's failure loses nothing


if __name__ == "__main__":
    main()
