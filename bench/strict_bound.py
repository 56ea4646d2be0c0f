"""The learned correction under a strict error bound (NeurLZ's "1x bound" mode), against the base alone.

NeurLZ's strict mode codes the base at a looser bound lam x e, adds the learned correction,
and then stores a fix-up for every voxel still farther than e from the data, so that every
voxel is within the user's bound e. Here the fix-ups are cvr's own error-bounded residual
(:func:`cvr.error_bound.encode_residual`: the residual quantized with step 2e, an int16 code
a voxel, zstd-coded as the autoencoder's residuals are stored, exact values where a code
cannot hold it); the codes' order-0 entropy is printed beside their stored bytes: what an
entropy coder of independent codes needs (zstd gets below it where the fixed voxels cluster).

For each kind of bench/kinds.py and each bound (a fraction of each variable's range), the
base alone is cvr's error-bounded stream (:func:`cvr.codecs.bases.smallest_at_bound`: the
smallest of SZ3's, SPERR's and ZFP's within the bound). Then for each lam: the same bases at
lam x e, the correction network of the default codec trained on the whole dataset (the most
it can learn), and the fix-ups, with and without the correction; every voxel is checked
within e. "x base" is the base alone's bytes over the strict mode's (above 1: the strict
mode wins).

    .venv/bin/python bench/strict_bound.py
    .venv/bin/python bench/strict_bound.py --kinds flame --bounds 1e-2 --lams 2

Writes bench/out/strict_bound.json and docs/benchmarks/strict_bound.md.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from common import write_json
from kinds import KINDS

from cvr import config as cvr_config
from cvr.codecs import bases, corrected
from cvr.error_bound import encode_residual, reconstruct, step_of


def coded_bytes(codes: np.ndarray, zstd) -> int:
    """Bytes of one volume's int16 codes as cvr stores residuals: zstd, and a 4-byte CRC-32C."""
    return len(zstd.encode(codes.tobytes())) + 4


def entropy_bytes(codes: np.ndarray) -> float:
    _, counts = np.unique(codes, return_counts=True)
    p = counts / counts.sum()
    return float(-(p * np.log2(p)).sum()) * codes.size / 8


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="+", default=["hydration", "flame", "turbulence"], choices=list(KINDS))
    p.add_argument("--bounds", nargs="+", type=float, default=[1e-2, 1e-3, 1e-4])
    p.add_argument("--lams", nargs="+", type=float, default=[1.5, 2.0])
    p.add_argument("--minutes", type=float, default=0.5, help="training time of each correction network")
    args = p.parse_args()
    torch.set_num_threads(2)
    defaults = cvr_config.load(None)
    use = tuple(defaults["encode"]["bases"])
    settings = {**defaults["encode"]["correction"], "minutes": args.minutes}
    from numcodecs import Zstd

    zstd = Zstd(level=int(defaults["encode"]["zstd_level"]))
    device, precision = torch.device("cpu"), torch.float32
    rows = []
    start = time.perf_counter()
    print(f"Strict error bound (NeurLZ's 1x mode) against the base alone; bases {', '.join(use)}; correction "
          f"{settings['channels']} channels, {settings['layers']} layers, {args.minutes:g} min of training a "
          "network; fp32, 2 threads.\n")
    for kind in args.kinds:
        data, names = KINDS[kind]()
        data = data.astype(np.float32)
        t, k = data.shape[:2]
        vmin = data.min(axis=(0, 2, 3, 4))
        span = data.max(axis=(0, 2, 3, 4)) - vmin
        print(f"## {kind}: {t} timesteps x {', '.join(names)} x {'x'.join(map(str, data.shape[2:]))}\n")
        print("| bound | lam | correction | base bytes | fix-up bytes (entropy) | voxels fixed | weights | total "
              "| x base | worst / bound |")
        print("| ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for rel in args.bounds:
            e = rel * span.astype(np.float64)
            alone = sum(len(bases.smallest_at_bound(data[i, v], e[v], use)[1]) for i in range(t) for v in range(k))
            print(f"| {rel:g} | 1 | (the base alone) | {alone} | 0 | 0 | 0 | {alone} | 1.000 | <= 1 |")
            rows.append({"kind": kind, "bound": rel, "lam": 1.0, "correction": False, "total": alone})
            for lam in args.lams:
                loose = lam * e
                decoded = np.empty_like(data)
                base_bytes = 0
                for i in range(t):
                    for v in range(k):
                        base, blob = bases.smallest_at_bound(data[i, v], loose[v], use)
                        base_bytes += len(blob)
                        decoded[i, v] = bases.decode(base, blob, data.shape[2:])
                net, _ = corrected.train(list(decoded), list(data), vmin, span, [loose.astype(np.float32)] * t,
                                         settings, device, precision)  # fmt: skip
                fast = net.for_inference()
                for with_net in (False, True):
                    fix = ent = fixed = 0
                    worst = 0.0
                    for i in range(t):
                        pred = (corrected.correct(fast, decoded[i], vmin, span, loose, device, precision)
                                if with_net else decoded[i])  # fmt: skip
                        for v in range(k):
                            codes, outliers = encode_residual(data[i, v], pred[v], float(e[v]))
                            fix += coded_bytes(codes, zstd) + 4 * outliers.size
                            ent += entropy_bytes(codes)
                            fixed += int(np.count_nonzero(codes))
                            back = reconstruct(pred[v], codes, step_of(float(e[v])), outliers)
                            worst = max(worst, float(np.max(np.abs(back.astype(np.float64) - data[i, v]))) / e[v])
                    weights = corrected.weight_bytes(net.config()) if with_net else 0
                    total = base_bytes + fix + weights
                    rows.append({"kind": kind, "bound": rel, "lam": lam, "correction": with_net,
                                 "base_bytes": base_bytes, "fixup_bytes": fix, "fixup_entropy_bytes": ent,
                                 "voxels_fixed": fixed / data.size, "weight_bytes": weights, "total": total,
                                 "over_base": alone / total, "worst_over_bound": worst})  # fmt: skip
                    print(f"| {rel:g} | {lam:g} | {'learned' if with_net else 'none'} | {base_bytes} | {fix} "
                          f"({ent:.0f}) | {100 * fixed / data.size:.1f} % | {weights} | {total} "
                          f"| {alone / total:.3f} | {worst:.4f} |", flush=True)
        print(f"\n({time.perf_counter() - start:.0f} s so far)\n")
    best = max((r for r in rows if r["lam"] > 1), key=lambda r: r["over_base"])
    print(f"Best strict mode over the base alone: x{best['over_base']:.3f} ({best['kind']}, bound {best['bound']:g}, "
          f"lam {best['lam']:g}, correction {'learned' if best['correction'] else 'none'}); "
          f"wins anywhere: {any(r['over_base'] > 1 for r in rows if r['lam'] > 1)}")
    write_json("strict_bound", {"kinds": args.kinds, "bounds": args.bounds, "lams": args.lams,
                                "minutes": args.minutes, "bases": list(use), "rows": rows})  # fmt: skip


if __name__ == "__main__":
    main()
