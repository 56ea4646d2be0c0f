"""The predictions from time compiled (cvr.codecs.kernels, Numba) against numpy's arithmetic.

Two parts:

1. Each kind's volumes (scaled to [0, 1]) predicted from the timesteps before them with the
   coefficients ``temporal.fit`` gives them: the box mean (``temporal.smooth``) and the
   prediction (``temporal.predict``) timed with the compiled loops and with numpy's
   (``cvr.codecs.kernels`` switched off), one thread, the best of several calls; and whether the
   two give the same bits (they must: encoder and reader must agree, and older stores were
   written with numpy's).
2. A store written as the README's user-data path writes it (bench/versus_baselines.py's
   dataset, the default codec at a target ratio) decoded every timestep, freshly opened, with
   the compiled loops and without, passes taken in turn, the best of several; the store's
   values compared bit for bit; and the peak resident memory of a fresh process decoding it
   each way (Numba and LLVM loaded, or not).

    .venv/bin/python bench/kernels.py
    .venv/bin/python bench/kernels.py --kinds powerlaw --ratio 128 --repeats 7

Writes bench/out/kernels.json and docs/benchmarks/kernels.{md,json}.
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import time
from contextlib import contextmanager
from functools import partial
from pathlib import Path

import numpy as np
import torch
from common import OUT, best_of, write_json
from kinds import KINDS
from versus_baselines import _store_pass, dataset

from cvr import config as cvr_config
from cvr.codecs import kernels, temporal
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.memory import keep_freed_memory

WORK = OUT / "kernels"


@contextmanager
def numpy_only():
    """cvr's predictions in numpy's arithmetic while inside (the compiled loops set aside)."""
    saved = kernels._COMPILED
    kernels._COMPILED = False
    try:
        yield
    finally:
        kernels._COMPILED = saved


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))


def volumes(kind: str) -> np.ndarray:
    data, _ = KINDS[kind]()
    data = np.asarray(data, dtype=np.float64)
    lo = data.min(axis=(0, 2, 3, 4), keepdims=True)
    span = np.maximum(data.max(axis=(0, 2, 3, 4), keepdims=True) - lo, 1e-30)
    return ((data - lo) / span).astype(np.float32)


def timed_both(fn, repeats: int) -> tuple[float, float, np.ndarray, np.ndarray]:
    """ms of ``fn()`` with numpy's arithmetic and with the compiled loops (the best of
    ``repeats`` each), and what each gave."""
    with numpy_only():
        plain, numpy_s = fn(), best_of(fn, repeats)
    return numpy_s * 1e3, best_of(fn, repeats) * 1e3, plain, fn()


def part_one(kind: str, repeats: int) -> dict:
    """Part 1 on ``kind``: every variable's last timestep predicted from the four before it."""
    data = volumes(kind)
    t = data.shape[0] - 1
    rows = []
    for k in range(data.shape[1]):
        history = [data[t - j, k] for j in range(1, min(4, t) + 1)]
        coef = temporal.fit(history, data[t, k])
        predict = timed_both(partial(temporal.predict, history, coef), repeats)
        smooth = timed_both(partial(temporal.smooth, history[0]), repeats)
        rows.append({"variable": k, "terms": int(np.count_nonzero(coef[:-1])), "shape": list(history[0].shape),
                     "same_bits": same_bits(*predict[2:]) and same_bits(*smooth[2:]),
                     "predict_ms": {"numpy": predict[0], "compiled": predict[1]},
                     "smooth_ms": {"numpy": smooth[0], "compiled": smooth[1]}})  # fmt: skip
    return {"kind": kind, "rows": rows}


def part_two(kind: str, ratio: float, repeats: int) -> dict:
    """Part 2 on ``kind`` at ``ratio``: the store's pass with and without the compiled loops."""
    data, names = KINDS[kind]()
    args = argparse.Namespace(wavelets=["db2"], steps=800)
    cfg, d = dataset(kind, data, names, args, WORK)
    cfg = cvr_config.load({**cfg, "encode": {**cfg["encode"], "target_ratio": ratio}})
    out = d / f"latent_{ratio:g}.zarr"
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "no-model.pt", out)
    store = LatentStore(out, device="cpu")
    compiled = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
    with numpy_only():
        plain = LatentStore(out, device="cpu")
        reference = np.stack([plain.decode_timestep(t) for t in range(plain.shape[0])])
    pred = store.predictions()
    predicted = int((pred[0] > 0).sum()) if pred is not None else 0
    voxels = int(np.prod(store.shape))
    _store_pass(out)
    with numpy_only():
        _store_pass(out)
    best = {"compiled": np.inf, "numpy": np.inf}
    for _ in range(repeats):  # in turn, so that the machine's drift moves both alike
        best["compiled"] = min(best["compiled"], _store_pass(out))
        with numpy_only():
            best["numpy"] = min(best["numpy"], _store_pass(out))
    return {"kind": kind, "ratio": ratio, "store_ratio": float(store.bytes["ratio_with_decoder"]),
            "streams": int(pred[0].size) if pred is not None else 0, "predicted_streams": predicted,
            "same_bits": same_bits(compiled, reference),
            "pass_ms": {k: v * 1e3 for k, v in best.items()}, "memory": peak_memory(out),
            "decode_mvox_s": {k: voxels / v / 1e6 for k, v in best.items()}}  # fmt: skip


_PEAK = """
import sys
from pathlib import Path
from cvr.formats.latent import LatentStore
store = LatentStore(Path(sys.argv[1]), device="cpu")
for t in range(store.shape[0]):
    store.decode_timestep(t)
peak = next(line for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(int(peak.split()[1]) / 1024, "numba" in sys.modules)
"""


def peak_memory(path: Path) -> dict:
    """Peak resident memory (MB, the kernel's VmHWM: getrusage's maximum would carry over this
    process's own from before the exec) of a fresh process that decodes every timestep of the
    store at ``path``, with the compiled loops and without (``CVR_KERNELS=numpy``)."""
    out = {}
    for way, env in (("compiled", {}), ("numpy", {kernels.ENV: "numpy"})):
        got = subprocess.run([sys.executable, "-c", _PEAK, str(path)], capture_output=True, text=True, check=True,
                             env={**os.environ, **env})  # fmt: skip
        mb, loaded = got.stdout.split()
        out[way] = {"peak_mb": float(mb), "numba_loaded": loaded == "True"}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="+", default=["powerlaw", "hydration", "flame"], choices=list(KINDS))
    p.add_argument("--store-kinds", nargs="+", default=["powerlaw", "hydration"], choices=list(KINDS))
    p.add_argument("--ratio", type=float, default=128.0)
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    keep_freed_memory()  # as cvr's decoder has it
    torch.set_num_threads(2)
    if kernels.compiled() is None:
        raise SystemExit("bench/kernels.py: the compiled loops are not there (Numba missing, or CVR_KERNELS=numpy).")
    results = {"kinds": [], "stores": []}
    print("1. the last timestep of each variable predicted from the four before it (temporal.fit's coefficients), "
          "one thread, the best of each; ms\n")  # fmt: skip
    print("| kind | variable | terms | same bits | predict numpy | predict compiled | x | smooth numpy | "
          "smooth compiled | x |")  # fmt: skip
    print("| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for kind in args.kinds:
        start = time.perf_counter()
        got = part_one(kind, args.repeats)
        results["kinds"].append(got)
        for r in got["rows"]:
            pm, sm = r["predict_ms"], r["smooth_ms"]
            print(f"| {kind} | {r['variable']} | {r['terms']} | {r['same_bits']} | {pm['numpy']:.2f} | "
                  f"{pm['compiled']:.2f} | {pm['numpy'] / pm['compiled']:.1f} | {sm['numpy']:.2f} | "
                  f"{sm['compiled']:.2f} | {sm['numpy'] / sm['compiled']:.1f} |", flush=True)  # fmt: skip
        logging.info("%s: %.0f s", kind, time.perf_counter() - start)
    print(f"\n2. a store of the default codec at {args.ratio:g}:1 decoded every timestep, freshly opened, on "
          f"{torch.get_num_threads()} threads, passes in turn, the best of {args.repeats} each\n")  # fmt: skip
    print("| kind | ratio | predicted streams | same bits | pass numpy (ms) | pass compiled (ms) | Mvox/s numpy | "
          "Mvox/s compiled | x | peak MB numpy | peak MB compiled |")  # fmt: skip
    print("| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for kind in args.store_kinds:
        r = part_two(kind, args.ratio, args.repeats)
        results["stores"].append(r)
        ms, mv = r["pass_ms"], r["decode_mvox_s"]
        print(f"| {kind} | {r['store_ratio']:.1f} | {r['predicted_streams']} of {r['streams']} | {r['same_bits']} | "
              f"{ms['numpy']:.1f} | {ms['compiled']:.1f} | {mv['numpy']:.1f} | {mv['compiled']:.1f} | "
              f"{ms['numpy'] / ms['compiled']:.2f} | {r['memory']['numpy']['peak_mb']:.0f} | "
              f"{r['memory']['compiled']['peak_mb']:.0f} |", flush=True)  # fmt: skip
    same = all(r["same_bits"] for g in results["kinds"] for r in g["rows"]) and all(
        r["same_bits"] for r in results["stores"])
    print(f"\nthe compiled loops give numpy's bits everywhere: {same}")
    write_json("kernels", results)
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
