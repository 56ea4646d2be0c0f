"""Error-bounded mode against SZ3 and ZFP at the same bound.

Takes a dataset the pipeline has run on (default: results/synthetic, from `make run`),
encodes it in error-bounded mode with its trained model at each relative bound, checks
the bound on every voxel, and compresses every (t, k) volume with SZ3 (absolute error
bound) and ZFP (fixed-accuracy tolerance) at the same bound. Ratios are raw float32 bytes
over all the bytes each needs to decode (cvr: latents, residuals, exact values and the
decoder's weights).

    .venv/bin/python bench/error_bound.py
    .venv/bin/python bench/error_bound.py --results results/synthetic --bounds 1e-2 1e-3

Prints a table and writes bench/out/error_bound.json.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np
from common import OUT, ROOT, write_json

from cvr import config as cvr_config
from cvr.codecs import SZ3Codec, ZFPCodec
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.formats.raw import open_raw
from cvr.formats.stats import load_stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=ROOT / "results" / "synthetic")
    parser.add_argument("--bounds", type=float, nargs="+", default=[1e-2, 1e-3, 1e-4],
                        help="bounds as fractions of each variable's range")  # fmt: skip
    args = parser.parse_args()
    d = args.results
    for needed in ("raw.zarr", "stats.json", "model/model.pt"):
        if not (d / needed).exists():
            raise SystemExit(f"{d / needed} is missing: run `make run` (or the DAG on your config) first")
    raw = open_raw(d / "raw.zarr")["data"][:]
    stats = load_stats(d / "stats.json")
    spans = np.array([v["max"] - v["min"] for v in stats["variables"]], dtype=np.float64)
    t, k = raw.shape[:2]
    raw_bytes = raw.size * 4
    work = OUT / "error_bound"
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for e in args.bounds:
        cfg = cvr_config.load({"encode": {"max_abs_error": e, "error_bound": "relative"}})
        out = work / f"eb_{e:g}.zarr"
        start = time.perf_counter()
        encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", out)
        seconds = time.perf_counter() - start
        store = LatentStore(out, device="cpu")
        worst = max(float(np.abs(store.decode_volume(i, v).astype(np.float64) - raw[i, v]).max() / spans[v])
                    for i in range(t) for v in range(k))  # fmt: skip
        b = store.bytes
        sizes = {"sz3": 0, "zfp": 0}
        worst_base = {"sz3": 0.0, "zfp": 0.0}
        for i in range(t):
            for v in range(k):
                bound = e * spans[v]
                vol = raw[i, v]
                for name, blob, codec in (("sz3", SZ3Codec().encode(vol, bound), SZ3Codec()),
                                          ("zfp", ZFPCodec().encode(vol, int(np.floor(np.log2(bound)))),
                                           ZFPCodec())):  # fmt: skip
                    sizes[name] += len(blob)
                    err = float(np.abs(codec.decompress(blob).astype(np.float64) - vol).max() / spans[v])
                    worst_base[name] = max(worst_base[name], err)
        row = {"bound": e, "cvr_ratio": raw_bytes / b["total_bytes"],
               "cvr_ratio_without_decoder": raw_bytes / (b["total_bytes"] - b["decoder_bytes"]),
               "cvr_outliers": store.attrs["error_bound"]["outliers"], "cvr_worst": worst,
               "cvr_encode_s": seconds, "sz3_ratio": raw_bytes / sizes["sz3"], "sz3_worst": worst_base["sz3"],
               "zfp_ratio": raw_bytes / sizes["zfp"], "zfp_worst": worst_base["zfp"]}  # fmt: skip
        rows.append(row)
        shutil.rmtree(out)
    print(f"\n{t} x {k} volumes of {raw.shape[2:]}; bound relative to each variable's range; ratio = raw / all bytes")
    print(f"{'bound':>8} {'cvr':>8} {'(no dec)':>9} {'worst':>8} {'outliers':>9} {'SZ3':>8} {'worst':>8} "
          f"{'ZFP':>8} {'worst':>8}")  # fmt: skip
    for r in rows:
        print(f"{r['bound']:8.0e} {r['cvr_ratio']:8.2f} {r['cvr_ratio_without_decoder']:9.2f} {r['cvr_worst']:8.2e} "
              f"{r['cvr_outliers']:9d} {r['sz3_ratio']:8.2f} {r['sz3_worst']:8.2e} {r['zfp_ratio']:8.2f} "
              f"{r['zfp_worst']:8.2e}")  # fmt: skip
    print("(worst: the largest error found over every voxel, as a fraction of the range; ZFP's tolerance is the "
          "largest power of two within the bound)")  # fmt: skip
    write_json("error_bound", {"results": str(d), "rows": rows})


if __name__ == "__main__":
    main()
