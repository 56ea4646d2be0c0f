"""Shared set-up of the benches: the default config's synthetic dataset, ingested once."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cvr import config as cvr_config  # noqa: E402
from cvr import synth  # noqa: E402
from cvr.formats.latent import LatentStore  # noqa: E402
from cvr.formats.raw import open_raw  # noqa: E402
from cvr.formats.stats import load_stats, ranges, to_unit  # noqa: E402
from cvr.ingest import ingest  # noqa: E402
from cvr.normalise import normalise  # noqa: E402
from cvr.quality import error_metrics  # noqa: E402

OUT = ROOT / "bench" / "out"


def prepare(name: str, overrides: dict | None = None) -> tuple[dict, Path]:
    """The default config (with overrides) and its dataset folder under bench/out/."""
    cfg = cvr_config.load(ROOT / "config" / "config.yaml")
    cfg["results"] = str(OUT)
    cfg["dataset"] = name
    for key, value in (overrides or {}).items():
        cfg[key].update(value)
    cfg = cvr_config.load(cfg)
    return cfg, ingested(cfg)


def ingested(cfg: dict, keep_input: bool = True) -> Path:
    """The dataset folder of a synthetic config, written, ingested and normalised once."""
    d = cvr_config.dataset_dir(cfg)
    if not (d / "stats.json").exists():
        synth.write(cfg, d / "input")
        ingest(cfg, d / "raw.zarr")
        normalise(cfg, d / "raw.zarr", d / "stats.json")
        if not keep_input:
            shutil.rmtree(d / "input")
    return d


def best_of(fn, repeats: int, warm_up: bool = True) -> float:
    """The fastest of ``repeats`` timed calls of ``fn``, in seconds (after one untimed call)."""
    if warm_up:
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def autoencoder_psnr(latent: Path, raw_path: Path, stats_path: Path, precision: str = "fp32") -> dict:
    """Mean over (t, k) of the PSNR of the decoded volume, as `cvr metrics` computes it."""
    store = LatentStore(latent, device="auto", precision=precision)
    raw = open_raw(raw_path)["data"]
    vmin, span = ranges(load_stats(stats_path))
    values = []
    for t in range(raw.shape[0]):
        for k in range(raw.shape[1]):
            truth = to_unit(raw[t, k], vmin[k], span[k])
            rec = to_unit(store.decode_volume(t, k), vmin[k], span[k])
            values.append(error_metrics(truth, rec)["psnr"])
    return {"mean_psnr": float(np.mean(values)), "min_psnr": float(np.min(values))}


def write_json(name: str, data: dict) -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.json"
    path.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {path}")
    return path
