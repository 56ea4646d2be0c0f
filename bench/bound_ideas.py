"""Two ways past SZ3 under a point-wise error bound, measured before building either.

Issue 28 asks, under bounds of 1e-2, 1e-3 and 1e-4 of the range, for 1.15 times the ratio of
the better of SZ3 and SPERR on half of the kinds. cvr's store picks the smallest of SZ3's five
predictors, SPERR and ZFP per stream and codes from the timesteps before where that pays
(docs/benchmarks/versus_baselines.md: 1.00 to 1.42 times the better); NeurLZ's strict mode was
measured not to pay (strict_bound.md). This bench measures two more ideas on the same volumes
(each variable scaled to [0, 1] over its timesteps; the first, middle and last timestep):

- **across variables**: each variable coded, at the bound, as its residual from the
  least-squares prediction by a variable coded before it (its decoded values, smoothed once,
  and a constant: 12 bytes a stream), where that residual's SZ3 stream is smaller than the
  variable's own; every voxel checked within the bound;
- **an entropy coder with contexts**: SZ3's kind of predictor (cubic interpolation along z, y,
  x, level by level, each value quantized in steps of twice the bound, every voxel checked)
  with its quantization indices coded under a context model: each index's context the local
  variation of the values it is interpolated from (log2 of ``|x[i+s] - x[i-s]| / 2e``) and,
  in a second model, its level too. The bytes are the indices' empirical entropy in each
  context, with no table cost ("ideal", a lower bound on any static coder of these contexts)
  and with 3 bytes for each symbol a context holds ("with tables"): against SZ3's smallest
  stream at the same bound (cvr.codecs.sz3.sz3_smallest).

And what cvr's SZ3 streams under a bound already do beyond SZ3's five predictors: the order
of the axes whose interpolation gives the smallest stream (cvr.codecs.sz3.smallest_order),
each interpolating predictor coded in it too ("axis orders: x five predictors").

    .venv/bin/python bench/bound_ideas.py
    .venv/bin/python bench/bound_ideas.py --kinds flame --bounds 1e-2

Writes bench/out/bound_ideas.json and docs/benchmarks/bound_ideas.md.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from common import write_json
from kinds import KINDS

from cvr.codecs.sz3 import AT_BOUND, sz3_compress, sz3_decompress, sz3_smallest
from cvr.codecs.temporal import smooth

#: bytes a stream predicted from another variable carries: its three float32 coefficients
COEF_BYTES = 12
#: bytes a (context, symbol) entry of a coded table would cost, in the "with tables" figure
TABLE_ENTRY = 3
#: the variation contexts (log2 steps), and the levels told apart in the second model
CONTEXTS, LEVELS = 12, 4


def scaled(data: np.ndarray) -> np.ndarray:
    """(T, K, Z, Y, X) with each variable scaled to [0, 1] over its timesteps (cvr's bounds' range)."""
    lo = data.min(axis=(0, 2, 3, 4), keepdims=True)
    hi = data.max(axis=(0, 2, 3, 4), keepdims=True)
    return ((data - lo) / np.where(hi > lo, hi - lo, 1)).astype(np.float32)


def across_variables(volumes: np.ndarray, e: float) -> dict:
    """Bytes of one timestep's (K, Z, Y, X) variables each at bound ``e``: alone (SZ3's smallest),
    and the better of alone and from a variable coded before it."""
    alone = across = 0
    decoded: list[np.ndarray] = []
    chosen = []
    for k, x in enumerate(volumes):
        own = sz3_smallest(x, e)
        best, how, values = len(own), None, sz3_decompress(own, x.shape)
        for j, y in enumerate(decoded):
            terms = np.stack([y.ravel(), smooth(y).ravel(), np.ones(y.size, np.float32)], 1).astype(np.float64)
            coef, *_ = np.linalg.lstsq(terms, x.ravel().astype(np.float64), rcond=None)
            guess = (terms @ coef).reshape(x.shape).astype(np.float32)
            stream = sz3_smallest(x - guess, e)
            if len(stream) + COEF_BYTES < best:
                back = guess + sz3_decompress(stream, x.shape)
                if np.abs(back - x).max() <= e:  # the sum's rounding kept within the bound
                    best, how, values = len(stream) + COEF_BYTES, j, back
        if np.abs(values - x).max() > e:
            raise AssertionError(f"variable {k} decodes beyond the bound {e:g}")
        decoded.append(values)
        alone += len(own)
        across += best
        chosen.append(how)
    return {"alone": alone, "across": across, "from": chosen}


def _passes(shape: tuple[int, ...]):
    """SZ3's interpolation order: levels coarse to fine, along z, y, x in turn, each pass the
    (level, stride, axis, index arrays) of the values it predicts."""
    top = max(math.ceil(math.log2(n)) for n in shape if n > 1)
    for level in range(top, 0, -1):
        s = 2 ** (level - 1)
        for d in range(3):
            idx = [np.arange(0, n, s) if a < d else np.arange(s, n, 2 * s) if a == d else np.arange(0, n, 2 * s)
                   for a, n in enumerate(shape)]  # fmt: skip
            if all(len(i) for i in idx):
                yield level, s, d, idx


def _interpolated(dec: np.ndarray, s: int, d: int, idx: list) -> tuple[np.ndarray, np.ndarray]:
    """Cubic interpolation along axis d (linear near an edge, the value before at the far end)
    of the values at ``idx`` from those s and 3s away, and the local variation |x[i+s] - x[i-s]|."""
    n, i = dec.shape[d], idx[d]

    def at(j: np.ndarray) -> np.ndarray:
        where = list(idx)
        where[d] = np.clip(j, 0, n - 1)
        return dec[np.ix_(*where)]

    shape = [1, 1, 1]
    shape[d] = len(i)
    a, b, c, f = at(i - s), at(i + s), at(i - 3 * s), at(i + 3 * s)
    linear = np.where((i + s < n).reshape(shape), np.float32(0.5) * (a + b), a)
    cubic = np.float32(-1 / 16) * c + np.float32(9 / 16) * a + np.float32(9 / 16) * b + np.float32(-1 / 16) * f
    full = ((i + s < n) & (i - 3 * s >= 0) & (i + 3 * s < n)).reshape(shape)
    return np.where(full, cubic, linear).astype(np.float32), np.abs(b - a)


def entropy_coded(x: np.ndarray, e: float) -> dict:
    """Bytes of ``x`` at bound ``e`` with an interpolation predictor and context-modelled indices."""
    dec = np.zeros_like(x)
    step = np.float32(2 * e)
    dec.flat[0] = np.float32(np.round(x.flat[0] / step) * step)
    symbols, contexts, levels, exact = [], [], [], 0
    for level, s, d, idx in _passes(x.shape):
        guess, variation = _interpolated(dec, s, d, idx)
        values = x[np.ix_(*idx)]
        q = np.round((values - guess) / step)
        back = (guess + q.astype(np.float32) * step).astype(np.float32)
        off = np.abs(back - values) > e  # the float sum's rounding past the bound: stored exactly
        exact += int(off.sum())
        back[off] = values[off]
        dec[np.ix_(*idx)] = back
        symbols.append(q.astype(np.int64).ravel())
        contexts.append(np.minimum(np.floor(np.log2(1 + variation / step)), CONTEXTS - 1).astype(np.int64).ravel())
        levels.append(np.full(q.size, min(level, LEVELS), dtype=np.int64))
    if np.abs(dec - x).max() > e:
        raise AssertionError(f"the interpolation coder decodes beyond the bound {e:g}")
    q, ctx, lev = np.concatenate(symbols), np.concatenate(contexts), np.concatenate(levels)

    def coded(groups: np.ndarray) -> tuple[float, float]:
        bits, table = 0.0, 0
        for g in np.unique(groups):
            _, counts = np.unique(q[groups == g], return_counts=True)
            bits -= float((counts * np.log2(counts / counts.sum())).sum())
            table += TABLE_ENTRY * counts.size
        ideal = bits / 8 + 4 * exact
        return ideal, ideal + table

    out = {"exact_values": exact}
    for name, groups in (("one_context", np.zeros_like(q)), ("variation", ctx), ("variation_level", lev * 100 + ctx)):
        out[name], out[name + "_tables"] = coded(groups)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="+", default=["hydration", "powerlaw", "flame"], choices=list(KINDS))
    p.add_argument("--bounds", nargs="+", type=float, default=[1e-2, 1e-3, 1e-4])
    args = p.parse_args()
    start = time.perf_counter()
    results: dict = {"bounds": args.bounds, "kinds": {}}
    print("Under a point-wise bound (a fraction of each variable's range), bytes of the first, middle and last "
          "timestep: SZ3's smallest stream (its five predictors, then its axis orders) against two ideas; x SZ3 = "
          "SZ3's bytes / the idea's (above 1: the idea is smaller)\n")  # fmt: skip
    print("| kind | bound | SZ3 bytes | axis orders: x five predictors | across variables: x SZ3 | "
          "streams from another variable | context coder, one context: x SZ3 | "
          "variation contexts: ideal / with tables | variation and level: ideal / with tables |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for kind in args.kinds:
        data, names = KINDS[kind]()
        data = scaled(np.asarray(data, dtype=np.float32))
        steps = sorted({0, data.shape[0] // 2, data.shape[0] - 1})
        rows = []
        for e in args.bounds:
            sz3 = across = five = 0
            tally = {"one_context": 0.0, "variation": 0.0, "variation_tables": 0.0, "variation_level": 0.0,
                     "variation_level_tables": 0.0}  # fmt: skip
            predicted = 0
            for t in steps:
                got = across_variables(data[t], e)
                sz3 += got["alone"]
                across += got["across"]
                predicted += sum(j is not None for j in got["from"])
                for k in range(data.shape[1]):
                    five += min(len(sz3_compress(data[t, k], e, a)) for a in AT_BOUND)
                    coded = entropy_coded(data[t, k], e)
                    for key in tally:
                        tally[key] += coded[key]
            row = {"bound": e, "sz3_bytes": sz3, "five_predictors_bytes": five, "across_bytes": across,
                   "streams_from_another": predicted,
                   "streams": len(steps) * data.shape[1], **{f"{k}_bytes": v for k, v in tally.items()}}  # fmt: skip
            rows.append(row)
            print(f"| {kind} | {e:g} | {sz3} | {five / sz3:.3f} | {sz3 / across:.3f} | "
                  f"{predicted} of {row['streams']} | "
                  f"{sz3 / tally['one_context']:.3f} | {sz3 / tally['variation']:.3f} / "
                  f"{sz3 / tally['variation_tables']:.3f} | {sz3 / tally['variation_level']:.3f} / "
                  f"{sz3 / tally['variation_level_tables']:.3f} |", flush=True)
        results["kinds"][kind] = {"variables": names, "timesteps": steps, "rows": rows}
    best = max(r["sz3_bytes"] / min(r["across_bytes"], r["variation_bytes"], r["variation_level_bytes"])
               for k in results["kinds"].values() for r in k["rows"])  # fmt: skip
    results["best_x_sz3"] = best
    print(f"\nthe most either idea gave at any kind and bound (the context coder's ideal, no table cost): "
          f"x{best:.3f} SZ3's bytes; issue 28 asks 1.15 times the better of SZ3 and SPERR "
          f"({time.perf_counter() - start:.0f} s)")
    write_json("bound_ideas", results)


if __name__ == "__main__":
    main()
