"""The learned correction's size against its PSNR and its decode speed: what the default is chosen by.

The correction network (encode.correction: ``channels`` wide, ``layers`` 3x3x3 convolutions)
is most of a corrected store's decode time on a CPU (bench/decode_speed.py). For each size
this bench encodes each kind at each target ratio with ``encode.codec: corrected-sz3`` (the
plan keeps the correction only where it pays on the sample, as always) and prints the store's
mean PSNR (every (timestep, variable), each variable in [0, 1] over the run, as `cvr metrics`),
whether the correction was kept, its weights' bytes, and the store's decode speed (every
timestep of a freshly opened store, this machine's torch threads, fp32 unless bf16 is on)
beside SZ3's decompression of the same volumes at the store's first bound in the same run, on
one core and on as many as cvr's decoder has (bench/versus_baselines.py's measures, each the
best of three passes); cvr's share is of the faster of those two.

    .venv/bin/python bench/correction_size.py
    .venv/bin/python bench/correction_size.py --kinds hydration --ratios 32 --sizes 8x3 4x2
    .venv/bin/python bench/correction_size.py --tables-from bench/out/correction_size.json   # reprint

Prints a table a kind and writes docs/benchmarks/correction_size.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np
import torch
from common import OUT, print_measured_by, write_json
from kinds import KINDS
from versus_baselines import dataset, paired_decode_speeds, sz3_best

from cvr import config as cvr_config
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.formats.stats import load_stats, ranges, to_unit
from cvr.quality import error_metrics


def one(cfg: dict, d, ratio: float, size: tuple[int, int] | None, data: np.ndarray) -> dict:
    """The kind encoded at ``ratio`` with a correction of ``size`` (channels, layers) alone, or
    where None the default's (channels x layers, then the smaller sizes tried: the plan's choice)."""
    fixed = {} if size is None else {"channels": size[0], "layers": size[1], "smaller": []}
    enc = {**cfg["encode"], "target_ratio": ratio, "correction": {**cfg["encode"]["correction"], **fixed}}
    run = cvr_config.load({**cfg, "encode": enc})
    out = d / f"size_{'default' if size is None else '{}x{}'.format(*size)}_{ratio:g}.zarr"
    start = time.perf_counter()
    encode(run, d / "raw.zarr", d / "stats.json", d / "no-model.pt", out)
    seconds = time.perf_counter() - start
    vmin, span = ranges(load_stats(d / "stats.json"))
    store = LatentStore(out, device="cpu")
    psnrs = []
    for t in range(data.shape[0]):
        decoded = store.decode_timestep(t)
        for k in range(data.shape[1]):
            truth = to_unit(data[t, k], vmin[k], span[k])
            psnrs.append(error_metrics(truth, to_unit(decoded[k], vmin[k], span[k]))["psnr"])
    first_bound = float(store.sz3_bounds(0)[0, 0]) / float(store.span[0])
    sz3 = paired_decode_speeds(out, data, first_bound)
    if size is not None:
        network = {"channels": size[0], "layers": size[1]}
    else:  # the network the plan kept, or (none kept) the default's main size
        network = (store.attrs["codec"].get("correction") or {}).get("network") or run["encode"]["correction"]
    return {"target_ratio": ratio, "size": "default" if size is None else "{}x{}".format(*size),
            "channels": network["channels"], "layers": network["layers"], "ratio": store.bytes["ratio_with_decoder"],
            "psnr": float(np.mean(psnrs)), "kept": store.joint, "weights_bytes": int(store.bytes["decoder_bytes"]),
            "encode_s": seconds, "decode_mvox_s": sz3["cvr"],
            "sz3_decode_mvox_s": sz3["one_core"], "sz3_decode_mvox_s_all_cores": sz3["all_cores"],
            "sz3_decode_cores": sz3["cores"],
            # the plan's tries: a try stopped by correction.minutes (the safety net) before its steps
            # is trained less than the others, and what it gives moves with the machine's other work
            "tries": [{"network": f"{t['network']['channels']}x{t['network']['layers']}",
                       "bases": t["allocation"].get("bases"), "steps": t["training"]["steps"],
                       "stopped_by": t["training"]["stopped_by"], "sample_psnr": t["sample_psnr"], "kept": t["kept"]}
                      for t in store.attrs["codec"]["plan"].get("tried_corrections", [])]}  # fmt: skip


def header(kind: str, shape, names, first: str) -> None:
    print(f"\n## {kind}: {shape[0]} timesteps x {', '.join(names)} x {'x'.join(map(str, shape[2:]))}\n")
    print(f"| target | size | kept | ratio | PSNR (dB) | vs {first} (dB) | weights (bytes) | decode Mvox/s "
          "| SZ3 Mvox/s (one core / cvr's cores) | cvr / SZ3 (the faster) | encode s |")
    print("| ---: | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")


def line(r: dict, first: dict) -> None:
    label = f"{r['channels']}x{r['layers']}" + (" (the default's choice)" if r.get("size") == "default" else "")
    cores = f" / {r['sz3_decode_mvox_s_all_cores']:.0f}" if "sz3_decode_mvox_s_all_cores" in r else ""
    print(f"| {r['target_ratio']:g}:1 | {label} | {'yes' if r['kept'] else 'no'} "
          f"| {r['ratio']:.1f} | {r['psnr']:.2f} | {r['psnr'] - first['psnr']:+.2f} "
          f"| {r['weights_bytes']} | {r['decode_mvox_s']:.1f} | {r['sz3_decode_mvox_s']:.0f}{cores} "
          f"| {100 * r['decode_mvox_s'] / sz3_best(r):.0f} % | {r['encode_s']:.0f} |", flush=True)  # fmt: skip


def short(rows: list[dict]) -> None:
    """The plan's tries that correction.minutes stopped before their steps (runs that recorded them)."""
    for r in rows:
        for t in r.get("tries", []):
            if t["stopped_by"] != "steps":
                print(f"{r['target_ratio']:g}:1, {r['size']}: the try of {t['network']} on "
                      f"{'/'.join(t['bases'] or ['sz3'])} stopped at {t['steps']} steps (correction.minutes); "
                      f"sample {t['sample_psnr']:.2f} dB, {'kept' if t['kept'] else 'not kept'}")


def reprint(results: dict) -> None:
    """The tables of a run again, from its JSON (how it was measured on top)."""
    print_measured_by("correction_size", results)
    print(f"the correction's size (channels x layers) against the store's PSNR and decode speed; "
          f"{results['torch_threads']} torch threads, encode.codec corrected-sz3, {results.get('steps', 800)} "
          "training steps")
    for kind, res in results["kinds"].items():
        rows = res["rows"]
        header(kind, res["shape"], res["variables"], rows[0].get("size", f"{rows[0]['channels']}x{rows[0]['layers']}"))
        first = None
        for r in rows:
            if first is None or r["target_ratio"] != first["target_ratio"]:
                first = r
            line(r, first)
        short(rows)
    write_json("correction_size", results)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="+", default=["hydration"], choices=list(KINDS))
    p.add_argument("--ratios", nargs="+", type=float, default=[8, 32, 128])
    p.add_argument("--sizes", nargs="+", default=["8x3", "16x3", "4x2", "default"],
                   help="channels x layers, each alone; default: the default config's (8x3, then the smaller "
                        "sizes tried on the sample, the plan's choice kept)")
    p.add_argument("--steps", type=int, default=800, help="the correction's training steps (the default config's)")
    p.add_argument("--tables-from", type=Path, default=None,
                   help="print the tables again from a run's bench/out/correction_size.json, measuring nothing")
    args = p.parse_args()
    if args.tables_from is not None:
        return reprint(json.loads(args.tables_from.read_text()))
    args.wavelets = ["db2"]  # versus_baselines.dataset's config wants them; no baseline is scored here
    logging.basicConfig(level=logging.WARNING)
    sizes = [None if s == "default" else tuple(int(v) for v in s.split("x")) for s in args.sizes]
    print(f"the correction's size (channels x layers) against the store's PSNR and decode speed; "
          f"{torch.get_num_threads()} torch threads, encode.codec corrected-sz3, {args.steps} training steps")
    results: dict = {"kinds": {}, "torch_threads": torch.get_num_threads(), "steps": args.steps}
    for kind in args.kinds:
        data, names = KINDS[kind]()
        cfg, d = dataset(kind, data, names, args, OUT / "correction_size")  # apart from that bench's stores
        rows = []
        header(kind, data.shape, names, args.sizes[0])
        for ratio in args.ratios:
            first = None
            for size in sizes:
                r = one(cfg, d, ratio, size, data)
                first = first or r
                rows.append(r)
                line(r, first)
        short(rows)
        results["kinds"][kind] = {"shape": list(data.shape), "variables": names, "rows": rows}
    write_json("correction_size", results)


if __name__ == "__main__":
    main()
