"""What the writer's lean predictions from time (cvr.codecs.temporal.lean_fit) cost and save.

For each kind and ratio the data go through the README's user-data path (ingest, normalise,
as bench/versus_baselines.py has them) and are encoded twice with the default codec: with
``temporal.LEAN_ERROR`` as it is (where all the terms win, fewer that the reader makes faster,
within 1 % of their squared error) and with it 0 (every term that helps kept). For each store:
its ratio and mean PSNR (MAX = each variable's range, over every (timestep, variable)), how many
streams are predicted, the passes over a slab its predictions cost the reader
(``temporal.passes_of``, summed), and its decode speed, every timestep of a freshly opened store,
the best of several passes taken in turn with the other store's.

    .venv/bin/python bench/lean_terms.py
    .venv/bin/python bench/lean_terms.py --kinds powerlaw --ratios 128

Prints a table and writes bench/out/lean_terms.json and docs/benchmarks/lean_terms.{md,json}.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np
import torch
from common import OUT, write_json
from decode_time import store_psnr
from kinds import KINDS
from versus_baselines import _store_pass, dataset

from cvr import config as cvr_config
from cvr.codecs import temporal
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.formats.raw import open_raw
from cvr.formats.stats import load_stats, ranges

#: the two writers compared: LEAN_ERROR as cvr has it, and 0
SETTINGS = {"lean": temporal.LEAN_ERROR, "every term": 0.0}


def one(cfg: dict, d: Path, ratio: float, name: str, raw, span) -> dict:
    cfg = cvr_config.load({**cfg, "encode": {**cfg["encode"], "target_ratio": ratio}})
    out = d / f"latent_{ratio:g}_{name.replace(' ', '_')}.zarr"
    temporal.LEAN_ERROR = SETTINGS[name]
    try:
        start = time.perf_counter()
        encode(cfg, d / "raw.zarr", d / "stats.json", d / "no-model.pt", out)
        seconds = time.perf_counter() - start
    finally:
        temporal.LEAN_ERROR = SETTINGS["lean"]
    store = LatentStore(out, device="cpu")
    found = store.predictions()
    pred, coef = (found[0], found[1]) if found is not None else (np.zeros(1), None)
    where = list(zip(*np.nonzero(pred), strict=True)) if coef is not None else []
    return {"path": str(out), "ratio": store.bytes["ratio_with_decoder"], "psnr": store_psnr(out, raw, span),
            "predicted": len(where), "streams": int(np.size(pred)), "encode_s": seconds,
            "passes": int(sum(temporal.passes_of(coef[w]) for w in where))}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="+", default=["powerlaw", "hydration"], choices=list(KINDS))
    p.add_argument("--ratios", nargs="+", type=float, default=[32, 128])
    p.add_argument("--steps", type=int, default=800, help="the correction's training steps (the default config's)")
    p.add_argument("--repeats", type=int, default=9, help="decode passes of each store, taken in turn")
    args = p.parse_args()
    args.wavelets = ["db2"]  # versus_baselines.dataset's config wants them; no wavelet is scored here
    logging.basicConfig(level=logging.WARNING)
    print(f"the writer's predictions from time with fewer terms (LEAN_ERROR {SETTINGS['lean']:g}) and with every "
          f"term (0); {torch.get_num_threads()} torch threads, fp32\n")  # fmt: skip
    print("| kind | target | writer | ratio | mean PSNR (dB) | streams predicted | passes of their predictions | "
          "decode Mvox/s (best of passes in turn) |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |")
    results: dict = {"kinds": {}, "lean_error": SETTINGS["lean"], "torch_threads": torch.get_num_threads()}
    for kind in args.kinds:
        data, names = KINDS[kind]()
        cfg, d = dataset(kind, data, names, args, OUT / "lean_terms")
        raw = open_raw(d / "raw.zarr")["data"]
        span = np.asarray(ranges(load_stats(d / "stats.json"))[1], dtype=np.float64)
        rows = results["kinds"][kind] = []
        for ratio in args.ratios:
            pair = {name: one(cfg, d, ratio, name, raw, span) for name in SETTINGS}
            best = dict.fromkeys(pair, np.inf)
            for _ in range(args.repeats):
                for name, r in pair.items():
                    best[name] = min(best[name], _store_pass(Path(r["path"])))
            for name, r in pair.items():
                r.update(target_ratio=ratio, writer=name, decode_mvox_s=data.size / best[name] / 1e6)
                rows.append(r)
                print(f"| {kind} | {ratio:g}:1 | {name} | {r['ratio']:.1f} | {r['psnr']:.2f} | {r['predicted']} of "
                      f"{r['streams']} | {r['passes']} | {r['decode_mvox_s']:.1f} |", flush=True)  # fmt: skip
        write_json("lean_terms", results)  # each kind as it is done
    lean = [r for rs in results["kinds"].values() for r in rs if r["writer"] == "lean"]
    full = [r for rs in results["kinds"].values() for r in rs if r["writer"] == "every term"]
    dpsnr = [a["psnr"] - b["psnr"] for a, b in zip(lean, full, strict=True)]
    share = [a["passes"] / b["passes"] for a, b in zip(lean, full, strict=True) if b["passes"]]
    speed = [a["decode_mvox_s"] / b["decode_mvox_s"] for a, b in zip(lean, full, strict=True)]
    print(f"\nlean against every term: PSNR {min(dpsnr):+.2f} to {max(dpsnr):+.2f} dB; the predictions' passes "
          f"{min(share, default=1):.2f} to {max(share, default=1):.2f} of theirs; decode speed "
          f"x{min(speed):.2f} to x{max(speed):.2f}")  # fmt: skip
    write_json("lean_terms", results)


if __name__ == "__main__":
    main()
