"""Inter-slice striping: the autoencoder's slice-by-slice decode against corrected SZ3's 3D one.

The striping index of a volume is its mean jump between neighbouring z-slices over its mean
in-plane jump (tests/test_corrected.py's measure). Slice-by-slice coding makes neighbouring
slices' errors independent, so the index of a decoded volume rises above the original's.
Takes the jain2017 store bench/render.py trains (bench/out/render/), encodes the same data
with corrected-sz3 at that store's ratio, and prints both indices per (timestep, variable).

    .venv/bin/python bench/render.py && .venv/bin/python bench/striping.py
"""

from __future__ import annotations

import logging
import shutil

import numpy as np
from common import OUT, write_json

from cvr import config as cvr_config
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.formats.raw import open_raw


def striping(volume: np.ndarray) -> float:
    dz = np.abs(np.diff(volume, axis=0)).mean()
    plane = 0.5 * (np.abs(np.diff(volume, axis=1)).mean() + np.abs(np.diff(volume, axis=2)).mean())
    return float(dz / plane)


def main() -> None:
    logging.basicConfig(level=logging.WARNING)
    d = OUT / "render"
    ae_path = d / "jain2017" / "latent.zarr"
    if not ae_path.exists():
        raise SystemExit(f"{ae_path} is missing: run bench/render.py first")
    ae = LatentStore(ae_path, device="cpu")
    ratio = ae.bytes["ratio_with_decoder"]
    out = OUT / "striping_corrected.zarr"
    if out.exists():
        shutil.rmtree(out)
    cfg = cvr_config.load({"encode": {"codec": "corrected-sz3", "target_ratio": ratio}})
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "no-model.pt", out)
    sz3 = LatentStore(out, device="cpu")
    raw = open_raw(d / "raw.zarr")["data"]
    rows = []
    print(f"striping index (mean |dz| / mean in-plane |d|), {raw.shape[0]} x {raw.shape[1]} volumes of "
          f"{'x'.join(map(str, raw.shape[2:]))}; autoencoder {ratio:.1f}:1, corrected SZ3 "
          f"{sz3.bytes['ratio_with_decoder']:.1f}:1 ({sz3.label})\n")
    print("| timestep | variable | original | autoencoder (jain2017) | corrected SZ3 |")
    print("| ---: | --- | ---: | ---: | ---: |")
    for t in range(raw.shape[0]):
        for k in range(raw.shape[1]):
            original = np.asarray(raw[t, k], dtype=np.float64)
            if original.std() == 0:
                continue
            row = {"timestep": t, "variable": ae.variables[k], "original": striping(original),
                   "autoencoder": striping(ae.decode_volume(t, k).astype(np.float64)),
                   "corrected_sz3": striping(sz3.decode_volume(t, k).astype(np.float64))}  # fmt: skip
            rows.append(row)
            print(f"| {t} | {row['variable']} | {row['original']:.3f} | {row['autoencoder']:.3f} "
                  f"| {row['corrected_sz3']:.3f} |")
    write_json("striping", {"rows": rows, "autoencoder_ratio": ratio,
                            "corrected_ratio": sz3.bytes["ratio_with_decoder"]})


if __name__ == "__main__":
    main()
