"""What the prediction of a stream from the timesteps before it is made of (format 10), term by
term, on the time-dense turbulence (bench/kinds.py turbulence_dense, 16 timesteps of 64^3).

Each chain (one variable over the timesteps, the whole volume one stream, a keyframe every 8) is
coded as the default codec's writer codes it, outside a store: the keyframe on its own, every
other timestep as its residual against the least-squares prediction from the decoded timesteps
before, the bases SZ3 and SPERR, in the store's unit space (each variable scaled to [0, 1]):

- at 32:1, equal bytes per stream: the mean PSNR of the chain with format 9's four terms (x(t-1),
  x(t-2), B x(t-1), 1), with format 10's (cvr.codecs.temporal.TERMS), with format 10's and the
  keyframe at 1.5, 2 and 3 times its share (the rest of the group sharing what is left), and with
  format 10's predicted from the true x(t-1) and x(t-2) rather than the decoded ones (what a
  prediction misses because of the coding error of the timesteps before);
- within 1e-3 of the range, 8 timesteps: the chain's bytes with format 10's terms, and without
  x(t-3) and x(t-4) (the prediction from two timesteps back).

    .venv/bin/python bench/temporal_terms.py
    .venv/bin/python bench/temporal_terms.py --variables 0 --quick

Writes bench/out/temporal_terms.json and docs/benchmarks/temporal_terms.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import OUT, write_json
from kinds import KINDS

from cvr.codecs import bases, temporal

BASES = ("sz3", "sperr")


def psnr(decoded: np.ndarray, data: np.ndarray) -> float:
    return float(-10 * np.log10(np.mean((decoded.astype(np.float64) - data) ** 2)))


def chain(u: np.ndarray, terms: str, budget: float | None = None, bound: float | None = None,
          key_weight: float = 1.0, true_history: bool = False, every: int = 8,
          reach: int = temporal.MAX_ORDER):  # fmt: skip
    """(mean PSNR, bytes) of ``u`` (T, Z, Y, X) coded as a chain: at ``budget`` bytes a stream
    (the keyframe of each group ``key_weight`` times it, the rest of the group sharing what is
    left) or within ``bound``."""
    t_n = u.shape[0]
    hist, ps, total = [], [], 0
    for t in range(t_n):
        x = u[t]
        first = t % every == 0
        n = min(every, t_n - (t - t % every))
        share = key_weight if first else (n - key_weight) / (n - 1)
        if not first:
            past = [u[t - j] for j in range(1, len(hist) + 1)] if true_history else hist
            c = temporal.fit(past, x, only=temporal.SIMPLE if terms == "format 9" else None)
            guess = temporal.predict(past, c)
            x_coded = x - guess
        else:
            guess, x_coded, hist = None, x, []
        if bound is None:
            base, blob, _ = bases.nearest_at_budget(x_coded, share * budget, BASES, False)
        else:
            base, blob = bases.smallest_at_bound(x_coded, bound, BASES)
        dec = bases.decode(base, blob, x.shape)
        if guess is not None:
            dec = guess + dec
        total += len(blob)
        ps.append(psnr(dec, x))
        depth = temporal.MAX_ORDER_FORMAT_9 if terms == "format 9" else reach
        hist = [dec, *hist][:depth]
    return float(np.mean(ps)), total


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variables", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--quick", action="store_true", help="32:1 rows with format 9's and 10's terms alone")
    args = p.parse_args()
    cache = OUT / "temporal_terms" / "turbulence_dense.npy"
    if cache.exists():
        data = np.load(cache)
    else:
        data, _ = KINDS["turbulence_dense"]()
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.save(cache, data)
    print(f"the time-dense turbulence: {data.shape[0]} timesteps x {data.shape[1]} variables x "
          f"{'x'.join(map(str, data.shape[2:]))}; bases {', '.join(BASES)}; a keyframe every 8\n")  # fmt: skip
    rows = [("format 9's 4 terms", {"terms": "format 9"}), ("format 10's 16 terms", {"terms": "format 10"})]
    if not args.quick:
        rows += [(f"format 10, the keyframe at {w} times its share", {"terms": "format 10", "key_weight": w})
                 for w in (1.5, 2.0, 3.0)]  # fmt: skip
        rows += [("format 10 from the true timesteps before", {"terms": "format 10", "true_history": True})]
    results: dict = {"ratio_32": {}, "bound_1e-3": {}}
    print("## 32:1, equal bytes per stream: mean PSNR of the chain, dB\n")
    print("| prediction | " + " | ".join(f"variable {v}" for v in args.variables) + " |")
    print("| --- |" + " ---: |" * len(args.variables))
    for label, kw in rows:
        figures = []
        for v in args.variables:
            u = data[:, v].astype(np.float32)
            u = (u - u.min()) / (u.max() - u.min())
            figures.append(chain(u, budget=u[0].size * 4 / 32, **kw)[0])
        results["ratio_32"][label] = figures
        print(f"| {label} | " + " | ".join(f"{f:.2f}" for f in figures) + " |", flush=True)
    if not args.quick:
        print("\n## within 1e-3 of the range, the first 8 timesteps: the chain's bytes\n")
        print("| prediction | " + " | ".join(f"variable {v}" for v in args.variables) + " |")
        print("| --- |" + " ---: |" * len(args.variables))
        for label, reach in (("format 10, from up to two timesteps back", 2),
                             ("format 10, from up to four (x(t-3), x(t-4))", temporal.MAX_ORDER)):  # fmt: skip
            figures = []
            for v in args.variables:
                u = data[:8, v].astype(np.float32)
                u = (u - u.min()) / (u.max() - u.min())
                figures.append(chain(u, "format 10", bound=1e-3, reach=reach)[1])
            results["bound_1e-3"][label] = figures
            print(f"| {label} | " + " | ".join(f"{f:,}" for f in figures) + " |", flush=True)
    write_json("temporal_terms", {"variables": args.variables, "results": results})


if __name__ == "__main__":
    main()
