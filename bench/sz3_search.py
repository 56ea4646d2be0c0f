"""SZ3 at a byte budget: the bisection's stream against the best of a search around its bound.

SZ3's stream size is not monotone in its error bound and its error is not smooth in it (SZ3
tunes its predictor to the bound). For three volumes of each kind of bench/kinds.py
(first, middle and last timestep), normalised to [0, 1], and each ratio, this bench finds
the bisection's stream (the largest within budget, as cvr's SZ3 baseline gets it) and then
the stream with the highest PSNR within the same budget over each grid of factors of that
bound and set of SZ3's predictors. It prints the mean and median PSNR gain over the
bisection and the extra SZ3 calls a stream, per grid; cvr's default
(`cvr.codecs.corrected.SEARCH_FACTORS` with every predictor) is marked.

    .venv/bin/python bench/sz3_search.py
    .venv/bin/python bench/sz3_search.py --ratios 32 128

Writes bench/out/sz3_search.json and docs/benchmarks/sz3_search.md.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import write_json
from kinds import KINDS

from cvr.codecs import corrected


def psnr_of(stream: bytes, unit: np.ndarray) -> float:
    d = corrected.sz3_decompress(stream, unit.shape)
    mse = float(np.mean(np.square(d - unit, dtype=np.float64)))
    return 200.0 if mse == 0 else min(200.0, -10 * np.log10(mse))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ratios", nargs="+", type=float, default=[8, 32, 64, 128, 256])
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=list(KINDS))
    args = p.parse_args()
    algos = corrected.ALGORITHMS
    grids = {
        "cvr: 17 factors 0.85..1.2, 3 predictors": (corrected.SEARCH_FACTORS, algos),
        "25 factors 0.7..1.4, 3 predictors": (np.geomspace(0.7, 1.4, 25), algos),
        "13 factors 0.8..1.25, 3 predictors": (np.geomspace(0.8, 1.25, 13), algos),
        "25 factors 0.7..1.4, SZ3's default predictor": (np.geomspace(0.7, 1.4, 25), algos[:1]),
        "9 factors 0.6..1.8, 3 predictors": (np.geomspace(0.6, 1.8, 9), algos),
    }
    gains: dict[str, list[float]] = {g: [] for g in grids}
    start = time.perf_counter()
    streams = 0
    for kind in args.kinds:
        data = KINDS[kind]()[0]
        t = data.shape[0]
        for i, v in dict.fromkeys([(0, 0), (t // 2, data.shape[1] // 2), (t - 1, data.shape[1] - 1)]):
            o = data[i, v].astype(np.float32)
            unit = ((o - o.min()) / max(float(o.max() - o.min()), 1e-30)).astype(np.float32)
            for ratio in args.ratios:
                budget = unit.size * 4 / ratio
                blob, bound = corrected.fit(lambda e, u=unit: corrected.sz3_compress(u, e), budget)
                base = psnr_of(blob, unit)
                seen: dict = {}
                for g, (factors, predictors) in grids.items():
                    best = base
                    for a in predictors:
                        for f in factors:
                            key = (a, round(float(f), 9))
                            if key not in seen:
                                s = corrected.sz3_compress(unit, bound * float(f), a)
                                seen[key] = psnr_of(s, unit) if len(s) <= budget else -np.inf
                            best = max(best, seen[key])
                    gains[g].append(best - base)
                streams += 1
            print(f"{kind} t{i} v{v} done ({time.perf_counter() - start:.0f} s)", flush=True)
    print(f"\nPSNR gain (dB) of the best stream within the budget over the bisection's, {streams} streams "
          f"({', '.join(args.kinds)}; 3 volumes each; {', '.join(f'{r:g}' for r in args.ratios)} : 1)\n")
    print("| search | SZ3 calls a stream | mean gain | median gain | streams improved (> 0.05 dB) |")
    print("| --- | ---: | ---: | ---: | ---: |")
    rows = []
    for g, (factors, predictors) in grids.items():
        x = np.array(gains[g])
        row = {"search": g, "calls": len(factors) * len(predictors), "mean_gain_db": float(x.mean()),
               "median_gain_db": float(np.median(x)), "improved": float(np.mean(x > 0.05))}  # fmt: skip
        rows.append(row)
        print(f"| {g} | {row['calls']} | {row['mean_gain_db']:.2f} | {row['median_gain_db']:.2f} "
              f"| {100 * row['improved']:.0f} % |")
    write_json("sz3_search", {"ratios": args.ratios, "kinds": args.kinds, "streams": streams, "rows": rows})


if __name__ == "__main__":
    main()
