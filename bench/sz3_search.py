"""SZ3 at a byte budget: the bisection's stream against the best of a search around its bound.

SZ3's stream size is not monotone in its error bound and its error is not smooth in it (SZ3
tunes its predictor to the bound). For three volumes of each kind of bench/kinds.py
(first, middle and last timestep), normalised to [0, 1], and each ratio, this bench finds
the bisection's stream (the largest within budget, as cvr's SZ3 baseline gets it) and then
the stream with the highest PSNR within the same budget over each grid of factors of that
bound and set of SZ3's predictors. It prints the mean and median PSNR gain over the
bisection and the extra SZ3 calls a stream, per grid; cvr's default
(`cvr.codecs.corrected.SEARCH_FACTORS` with every predictor) is marked. Then cvr's own search
(`corrected.fit_best`) with and without SZ3's interpolation at level-wise bounds
(`cvr.codecs.sz3.LEVELWISE`, each bisected to a bound of its own), and with the order of the
axes whose interpolation gives the smallest stream searched too (`cvr.codecs.sz3.DIRECTIONS`),
their PSNR gains over the bisection, how often a level-wise stream or another order is the
one kept, and their times against the bisection's.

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

from cvr.codecs import corrected, sz3


def psnr_of(stream: bytes, unit: np.ndarray) -> float:
    d = sz3.sz3_decompress(stream, unit.shape)
    mse = float(np.mean(np.square(d - unit, dtype=np.float64)))
    return 200.0 if mse == 0 else min(200.0, -10 * np.log10(mse))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ratios", nargs="+", type=float, default=[8, 32, 64, 128, 256])
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=list(KINDS))
    args = p.parse_args()
    algos = sz3.ALGORITHMS
    f17 = np.geomspace(0.85, 1.2, 17)
    # a grid: (factors, predictors) tried every one, or "two-stage": each predictor at the bound
    # itself first, then the factors with the best of them alone (len(predictors) - 1 + factors calls)
    own = corrected.SEARCH_FACTORS
    grids = {
        f"cvr (default): {len(own)} factors {own[0]:g}..{own[-1]:g}, 3 predictors": (own, algos),
        "17 factors 0.85..1.2, 3 predictors": (f17, algos),
        "two-stage: 3 predictors at the bound, then 17 factors 0.85..1.2 with the best": (f17, "two-stage"),
        "17 factors 0.85..1.2, SZ3's default predictor": (f17, algos[:1]),
        "25 factors 0.7..1.4, 3 predictors": (np.geomspace(0.7, 1.4, 25), algos),
        "13 factors 0.8..1.25, 3 predictors": (np.geomspace(0.8, 1.25, 13), algos),
        "25 factors 0.7..1.4, SZ3's default predictor": (np.geomspace(0.7, 1.4, 25), algos[:1]),
        "9 factors 0.6..1.8, 3 predictors": (np.geomspace(0.6, 1.8, 9), algos),
    }
    gains: dict[str, list[float]] = {g: [] for g in grids}
    start = time.perf_counter()
    streams = 0
    # cvr's own fit_best, timed apart from the grids, without and with the level-wise predictors
    seconds = {"bisection": 0.0, "search": 0.0, "search_without_orders": 0.0, "search_without_levelwise": 0.0}
    own_gains: dict[str, list[float]] = {"search": [], "search_without_orders": [], "search_without_levelwise": []}
    kept_levelwise = kept_order = 0
    stream_ratios: list[float] = []
    for kind in args.kinds:
        data = KINDS[kind]()[0]
        t = data.shape[0]
        for i, v in dict.fromkeys([(0, 0), (t // 2, data.shape[1] // 2), (t - 1, data.shape[1] - 1)]):
            o = data[i, v].astype(np.float32)
            unit = ((o - o.min()) / max(float(o.max() - o.min()), 1e-30)).astype(np.float32)
            for ratio in args.ratios:
                budget = unit.size * 4 / ratio
                t0 = time.perf_counter()
                blob, bound = corrected.fit(lambda e, u=unit: sz3.sz3_compress(u, e), budget)
                t1 = time.perf_counter()
                ordered, _ = corrected.fit_best(unit, budget)
                t2 = time.perf_counter()
                with_lw, _ = corrected.fit_best(unit, budget, orders=False)
                t3 = time.perf_counter()
                without_lw, _ = corrected.fit_best(unit, budget, levelwise=(), orders=False)
                seconds["bisection"] += t1 - t0
                seconds["search"] += t2 - t1
                seconds["search_without_orders"] += t3 - t2
                seconds["search_without_levelwise"] += time.perf_counter() - t3
                base = psnr_of(blob, unit)
                own_gains["search"].append(psnr_of(ordered, unit) - base)
                own_gains["search_without_orders"].append(psnr_of(with_lw, unit) - base)
                own_gains["search_without_levelwise"].append(psnr_of(without_lw, unit) - base)
                kept_levelwise += with_lw != without_lw
                kept_order += ordered != with_lw
                stream_ratios.append(ratio)
                seen: dict = {}
                def at(a: str, f: float, seen=seen, unit=unit, bound=bound, budget=budget) -> float:
                    key = (a, round(float(f), 9))
                    if key not in seen:
                        s = sz3.sz3_compress(unit, bound * float(f), a)
                        seen[key] = psnr_of(s, unit) if len(s) <= budget else -np.inf
                    return seen[key]

                seen[(algos[0], 1.0)] = base
                for g, (factors, predictors) in grids.items():
                    if predictors == "two-stage":
                        first = max(algos, key=lambda a: at(a, 1.0))
                        best = max([base, *(at(a, 1.0) for a in algos), *(at(first, f) for f in factors)])
                    else:
                        best = max([base, *(at(a, f) for a in predictors for f in factors)])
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
        calls = len(algos) - 1 + len(factors) if predictors == "two-stage" else len(factors) * len(predictors)
        row = {"search": g, "calls": calls, "mean_gain_db": float(x.mean()),
               "median_gain_db": float(np.median(x)), "improved": float(np.mean(x > 0.05))}  # fmt: skip
        rows.append(row)
        print(f"| {g} | {row['calls']} | {row['mean_gain_db']:.2f} | {row['median_gain_db']:.2f} "
              f"| {100 * row['improved']:.0f} % |")
    print(f"\ncvr's search (encode.sz3_search: true), {streams} streams, its PSNR gain over the bisection:\n")
    print("| search | mean gain | median gain | at 128:1 and above | seconds | x the bisection |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    high = np.array(stream_ratios) >= 128
    own_rows = []
    for key, label in (("search_without_levelwise", "SZ3's 3 predictors around the bisection's bound"),
                       ("search_without_orders", "and the 2 level-wise predictors, each around its own bound"),
                       ("search", "and the axes' order whose interpolation is smallest (cvr)")):
        x = np.array(own_gains[key])
        row = {"search": label, "mean_gain_db": float(x.mean()), "median_gain_db": float(np.median(x)),
               "mean_gain_high_db": float(x[high].mean()) if high.any() else None,
               "seconds": seconds[key], "over_bisection": seconds[key] / seconds["bisection"]}
        own_rows.append(row)
        hi = "" if row["mean_gain_high_db"] is None else f"{row['mean_gain_high_db']:.2f}"
        print(f"| {label} | {row['mean_gain_db']:.2f} | {row['median_gain_db']:.2f} | {hi} "
              f"| {row['seconds']:.0f} | {row['over_bisection']:.1f} |")
    print(f"\na level-wise stream was kept for {kept_levelwise} of the {streams} streams (in SZ3's order), "
          f"a stream in another order for {kept_order}; "
          f"the bisection alone (sz3_search: false) took {seconds['bisection']:.0f} s")
    write_json("sz3_search", {"ratios": args.ratios, "kinds": args.kinds, "streams": streams, "rows": rows,
                              "seconds": seconds, "own_search": own_rows, "kept_levelwise": int(kept_levelwise),
                              "kept_order": int(kept_order)})


if __name__ == "__main__":
    main()
