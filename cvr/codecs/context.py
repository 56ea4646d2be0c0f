"""What every store codec's encoder shares: raw.zarr, the statistics, the error bound, the
mask, and verification of what was written (the base of each codec's encoder class)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

from cvr import error_bound
from cvr.device import resolve_device
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.formats.raw import known_at, open_raw
from cvr.formats.stats import load_stats, ranges
from cvr.integrity import ARRAY_CONFIG, consolidate, seal, with_checksum
from cvr.parallel import dask_workers, use_all_cores
from cvr.progress import progress
from cvr.quality import mean_psnr, psnr

log = logging.getLogger("cvr")


def source_rounding(raw_attrs: dict, stats: dict) -> np.ndarray:
    """Per variable, the most that float32 rounding moved a value of the source files (0 for
    float32 sources, and for stores ingested before ingest measured it)."""
    counts = raw_attrs.get("nonfinite_and_rounded") or {}
    names = [v.get("name") for v in stats["variables"]]
    return np.array([float((counts.get(n) or {}).get("max_abs_rounding", 0.0)) for n in names], dtype=np.float64)


def chunk_bytes(array_dir: Path) -> int:
    """Bytes of an array's chunk files (its zarr.json left out)."""
    return sum(p.stat().st_size for p in array_dir.rglob("*") if p.is_file() and p.name != "zarr.json")


class EncodeContext:
    """What every codec's encoder needs: raw.zarr, the statistics, the bound, the mask."""

    def __init__(self, config: dict, raw_path, stats_path):
        self.config, self.raw_path = config, raw_path
        self.raw = open_raw(raw_path)
        self.stats = load_stats(stats_path, self.raw)
        self.data = self.raw["data"]
        t, k, z, y, x = self.data.shape
        self.shape = (t, k, z, y, x)
        if len(self.stats["variables"]) != k:
            raise CvrError(f"{stats_path}: has {len(self.stats['variables'])} variables, {raw_path} has {k}.")
        self.device = resolve_device(config["train"]["device"])
        self.vmin, self.span = ranges(self.stats)
        self.vmax = np.array([v["max"] for v in self.stats["variables"]], dtype=np.float32)
        self.workers = dask_workers(config, t)
        use_all_cores()  # map_timesteps shares them out among its workers
        vmin_stats = np.array([v["min"] for v in self.stats["variables"]])
        self.requested_bound = error_bound.bounds(config["encode"], vmin_stats, self.vmax)
        self.rounding = source_rounding(self.raw.attrs.asdict(), self.stats)
        self.bound = error_bound.against_raw(self.requested_bound, self.rounding, raw_path)
        self.mask = self.raw.get("mask", None)
        self.zstd = with_checksum(ZstdCodec(level=config["encode"]["zstd_level"]))

    def bound_attrs(self, n_exact: int) -> dict | None:
        if self.bound is None:
            return None
        ecfg = self.config["encode"]
        return {"mode": ecfg["error_bound"], "max_abs_error": ecfg["max_abs_error"], "per_variable": self.bound,
                "requested_per_variable": self.requested_bound, "source_rounding": self.rounding,
                "outliers": n_exact}  # fmt: skip

    def create_mask(self, group: zarr.Group) -> None:
        t, k, z, y, x = self.shape
        if self.mask is not None:
            group.create_array("mask", shape=(t, k, z, y, x), chunks=(1, 1, z, y, x), dtype="uint8",
                               compressors=self.zstd, dimension_names=("time", "variable", "z", "y", "x"),
                               config=ARRAY_CONFIG)  # fmt: skip

    def count_mask(self, path: Path, accounting: dict) -> None:
        if self.mask is not None:  # needed to decode NaN and Inf where they were: counted
            accounting["mask_bytes"] = chunk_bytes(path / "mask")
            accounting["total_bytes"] += accounting["mask_bytes"]
            accounting["ratio_with_decoder"] = accounting["raw_bytes"] / accounting["total_bytes"]
            accounting["ratio_without_decoder"] = accounting["raw_bytes"] / (
                accounting["total_bytes"] - accounting["decoder_bytes"])

    def seal_and_verify(self, path: Path) -> None:
        seal(path)  # read back as any reader will, then sealed again with what that found
        mode = self.config["encode"]["verify"]
        if mode != "off":
            zarr.open_group(path, mode="r+").attrs["verified"] = self.verify_written(path, mode)
            seal(path)
        consolidate(path)

    def verify_written(self, path: Path, mode: str) -> dict:
        """Decode the store as a reader will (checksums included) and compare with the original."""
        t, k = self.shape[:2]
        pairs = [(i, v) for i in range(t) for v in range(k)]
        if mode == "sample" and len(pairs) > 16:
            pairs = [pairs[int(j)] for j in np.linspace(0, len(pairs) - 1, 16).round()]
        store = LatentStore(path, device=str(self.device), nonfinite="fill")
        psnrs, worst = [], 0.0
        for i, v in progress(pairs, desc="verify", unit="volume"):
            decoded = store.decode_volume(i, v).astype(np.float64)
            original = np.asarray(self.data[i, v], dtype=np.float64)
            if not np.isfinite(decoded).all():
                raise CvrError(f"{path}: timestep {i}, variable {v} decodes to non-finite values; nothing was written.")
            err = np.abs(decoded - original)
            if self.bound is not None and err.max() > float(self.bound[v]):
                raise CvrError(f"{path}: timestep {i}, variable {v} decodes {err.max():.3g} from the original, "
                               f"beyond the bound {float(self.bound[v]):.3g}; nothing was written.")  # fmt: skip
            span = float(self.span[v])
            known = known_at(self.mask, i, v)  # the PSNR of the voxels the source had a value at, as the metrics'
            if known is not None:
                err = err[known] if known.any() else np.zeros(1)
            mse = float(np.mean((err / span) ** 2))
            psnrs.append(psnr(mse))
            worst = max(worst, float(err.max() / span))
        mean = mean_psnr(psnrs)  # an exact volume counted at the ceiling, as the metrics count it
        log.info("encode: verified %d volumes decoded from the store: mean PSNR %.2f dB", len(pairs),
                 float("inf") if mean is None else mean)  # fmt: skip
        return {"mode": mode, "volumes": len(pairs), "mean_psnr": mean,
                "max_abs_error_normalised": worst,
                "note": "decoded from the written store, checksums read, against raw.zarr"}  # fmt: skip
