"""Every baseline's PSNR at 16:1, 32:1 and 64:1 on the synthetic dataset, and its speed.

Uses the default config's synthetic dataset (made under bench/out/baselines/ if needed),
normalised as the pipeline normalises it, and scores SZ3, ZFP and the five wavelets on
every (timestep, variable) volume at each ratio, one thread, with the same code as
`cvr metrics`. With a latent store (``--latent``, default the one `make run` writes) the
autoencoder's own point and decode speed are printed beside them.

    .venv/bin/python bench/baselines.py
    .venv/bin/python bench/baselines.py --ratios 16 32 64 128 --timesteps 0 5 9

Prints a table and writes bench/out/baselines.json.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from common import ROOT, prepare, write_json

from cvr.codecs import build_baselines
from cvr.formats.latent import LatentStore
from cvr.formats.raw import open_raw
from cvr.formats.stats import load_stats, ranges, to_unit
from cvr.metrics import score_codec
from cvr.quality import error_metrics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ratios", type=float, nargs="+", default=[16, 32, 64])
    parser.add_argument("--timesteps", type=int, nargs="*", default=None, help="default: all")
    parser.add_argument("--latent", type=Path, default=ROOT / "results" / "synthetic" / "latent.zarr")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    cfg, d = prepare("baselines")
    raw = open_raw(d / "raw.zarr")["data"]
    vmin, span = ranges(load_stats(d / "stats.json"))
    t, k = raw.shape[:2]
    steps = args.timesteps if args.timesteps is not None else list(range(t))
    volumes = [(i, v, to_unit(raw[i, v], vmin[v], span[v])) for i in steps for v in range(k)]
    voxels = volumes[0][2].size
    codecs = build_baselines(cfg["metrics"], paper_rows=False)
    print(f"{len(volumes)} volumes of {raw.shape[2:]} (timesteps {steps}, {k} variables), one thread")

    results: dict[str, dict] = {}
    for codec in codecs:
        per_ratio = {}
        for ratio in args.ratios:
            budget = int(voxels * 4 / ratio)
            rows = [score_codec(codec, vol, budget, float(span[v]), None) for _, v, vol in volumes]
            c_seconds = sum(voxels / (r["compress_mvox_s"] * 1e6) for r in rows)
            d_seconds = sum(voxels / (r["decompress_mvox_s"] * 1e6) for r in rows)
            per_ratio[ratio] = {
                "achieved_ratio": voxels * 4 * len(rows) / sum(r["bytes"] for r in rows),
                "mean_psnr": float(np.mean([r["psnr"] for r in rows])),
                "max_abs_error": float(max(r["max_abs_error"] for r in rows)),
                "compress_mvox_s": len(rows) * voxels / c_seconds / 1e6,
                "decompress_mvox_s": len(rows) * voxels / d_seconds / 1e6,
            }
        results[codec.name] = {"label": codec.label, "ratios": per_ratio}
        print(f"  {codec.label:<18}" + "".join(f"{per_ratio[r]['mean_psnr']:8.2f}" for r in args.ratios))

    ae = None
    store = LatentStore(args.latent, device="cpu") if args.latent.is_dir() else None
    same_data = store is not None and tuple(store.shape) == tuple(raw.shape) and np.array_equal(store.vmin, vmin)
    if same_data:
        psnrs, seconds = [], 0.0
        for i, v, vol in volumes:
            start = time.perf_counter()
            rec = store.decode_volume(i, v, "original")
            seconds += time.perf_counter() - start
            psnrs.append(error_metrics(vol, to_unit(rec, vmin[v], span[v]))["psnr"])
        b = store.bytes
        ae = {"ratio": b["ratio_with_decoder"], "ratio_without_decoder": b["ratio_without_decoder"],
              "mean_psnr": float(np.mean(psnrs)), "decompress_mvox_s": len(volumes) * voxels / seconds / 1e6,
              "compress_mvox_s": store.attrs.get("timing", {}).get("encode_mvox_s")}  # fmt: skip

    head = "".join(f"{r:>7g}:1" for r in args.ratios)
    print(f"\nmean PSNR (dB, MAX = 1) at each ratio, and speed at {args.ratios[0]:g}:1 (Mvoxels/s, one thread)")
    print(f"{'method':<20}{head}   compress  decompress")
    for res in results.values():
        pr = res["ratios"]
        first = pr[args.ratios[0]]
        print(f"{res['label']:<20}" + "".join(f"{pr[r]['mean_psnr']:9.2f}" for r in args.ratios)
              + f"   {first['compress_mvox_s']:8.1f}  {first['decompress_mvox_s']:10.1f}")  # fmt: skip
    if ae:
        enc = f"{ae['compress_mvox_s']:8.1f}" if ae["compress_mvox_s"] else "       -"
        print(f"{'CNN autoencoder':<20}{ae['mean_psnr']:9.2f} at its one rate, {ae['ratio']:.2f}:1 with the decoder "
              f"({ae['ratio_without_decoder']:.2f}:1 without)   {enc}  {ae['decompress_mvox_s']:10.1f}")  # fmt: skip
        print("  (autoencoder compress: the encode stage's wall time on 2 workers; decompress: one thread)")
    else:
        print(f"(no autoencoder row: {args.latent} is missing or holds other data; `make run` writes it)")
    write_json("baselines", {"volumes": len(volumes), "shape": list(raw.shape[2:]), "timesteps": steps,
                             "methods": results, "autoencoder": ae})  # fmt: skip


if __name__ == "__main__":
    main()
