"""``cvr encode``: every slice of raw.zarr into latent.zarr (:mod:`cvr.formats.latent`).

One process (:func:`encode`), or on a cluster rate control once (:func:`encode_plan`), one job
per block of timesteps (:func:`encode_block`) and a gather (:func:`encode_gather`), value for
value the same store. Before the store gets its final name it is decoded as a reader will
and checked against raw.zarr (``encode.verify``).
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np
import torch
import zarr
from zarr.codecs import ZstdCodec

from cvr import error_bound
from cvr import quantize as quantize_mod
from cvr.codecs import corrected
from cvr.device import resolve_device, resolve_precision
from cvr.errors import CvrError
from cvr.formats.latent import (
    AUTOENCODER_CODEC,
    CORRECTED_ARRAY,
    JOINT_DIMENSIONS,
    LATENT_DIMENSIONS,
    LatentStore,
    byte_accounting,
    store_attrs,
    sz3_array_name,
)
from cvr.formats.raw import open_raw
from cvr.formats.stats import from_unit, load_stats, ranges, to_unit, unit_to_original
from cvr.integrity import ARRAY_CONFIG, open_group, seal, with_checksum, writes_stores
from cvr.models.fold import for_inference
from cvr.models.io import group_input, load_group, load_model
from cvr.outputs import atomic_path, claim, read_json, write_json
from cvr.parallel import available_cores, block_timesteps, dask_workers, map_timesteps
from cvr.progress import progress
from cvr.quality import psnr
from cvr.slices import groups, padding, predict_volume

log = logging.getLogger("cvr")

#: dB on the sample by which one bound for all, or bytes shared by variable, must beat bytes
#: shared by stream (SZ3's own way, as the baseline spends them) to be chosen over it
PREFER_MARGIN_DB = 0.05


@torch.no_grad()
def _encode_volume(model, volume: np.ndarray, batch: int, device) -> np.ndarray:
    """(Z, V, Yp, Xp) in [0, 1] to (Z, C, h, w) float32."""
    out = []
    for i in range(0, volume.shape[0], batch):
        x = torch.from_numpy(np.ascontiguousarray(volume[i : i + batch])).to(device)
        out.append(model.encode(x.contiguous(memory_format=torch.channels_last)).float().cpu())
    return torch.cat(out).numpy()


def source_rounding(raw_attrs: dict, stats: dict) -> np.ndarray:
    """Per variable, the most that float32 rounding moved a value of the source files (0 for
    float32 sources, and for stores ingested before ingest measured it)."""
    counts = raw_attrs.get("nonfinite_and_rounded") or {}
    names = [v.get("name") for v in stats["variables"]]
    return np.array([float((counts.get(n) or {}).get("max_abs_rounding", 0.0)) for n in names], dtype=np.float64)


def _chunk_bytes(array_dir: Path) -> int:
    """Bytes of an array's chunk files (its zarr.json left out)."""
    return sum(p.stat().st_size for p in array_dir.rglob("*") if p.is_file() and p.name != "zarr.json")


def _sample(config: dict, model, data, vmin, span, f: int, batch: int, device, gs) -> quantize_mod.Sample:
    """Whole (t, group) volumes spread over the dataset, and slices of them, for rate control."""
    t, _, z, y, x = data.shape
    n_g = len(gs)
    n_total = t * n_g
    pairs = [(i // n_g, i % n_g) for i in np.linspace(0, n_total - 1, min(12, n_total)).round().astype(int)]
    pairs = list(dict.fromkeys(pairs))
    per_volume = max(1, config["encode"]["sample_slices"] // len(pairs))
    vols, slice_lat, truth = [], [], []
    for ti, gi in pairs:
        unit = load_group(data, ti, gs[gi], vmin, span, f)
        lat = _encode_volume(model, unit, batch, device)
        idx = np.unique(np.linspace(0, z - 1, min(per_volume, z)).round().astype(int))
        vols.append(lat)
        slice_lat.append(lat[idx])
        truth.append(unit[idx, :, :y, :x].astype(np.float64))
    return quantize_mod.Sample(vols, slice_lat, truth, n_total)


class _Base:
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
        torch.set_num_threads(available_cores())  # map_timesteps shares them out among its workers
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
            accounting["mask_bytes"] = _chunk_bytes(path / "mask")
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
            mse = float(np.mean((err / span) ** 2))
            psnrs.append(psnr(mse))
            worst = max(worst, float(err.max() / span))
        finite = [p for p in psnrs if np.isfinite(p)]
        log.info("encode: verified %d volumes decoded from the store: mean PSNR %.2f dB", len(pairs),
                 np.mean(finite) if finite else float("inf"))  # fmt: skip
        return {"mode": mode, "volumes": len(pairs), "mean_psnr": float(np.mean(finite)) if finite else None,
                "max_abs_error_normalised": worst,
                "note": "decoded from the written store, checksums read, against raw.zarr"}  # fmt: skip


class _Encoder(_Base):
    """The autoencoder's encoder: what every encode path shares: the data, the model, and the steps from plan to finish.

    ``encode`` runs them all in one process. On a cluster, ``encode_plan`` (rate control,
    once), ``encode_block`` (one job per block of timesteps, each its own store holding only
    its chunks) and ``encode_gather`` (links the blocks' chunk files into latent.zarr and
    writes its attrs) give the same arrays, value for value.
    """

    def __init__(self, config: dict, raw_path, stats_path, model_path):
        super().__init__(config, raw_path, stats_path)
        self.model_path = model_path
        t, k, z, y, x = self.shape
        model, self.saved = load_model(model_path, self.device)
        self.model = model.to(memory_format=torch.channels_last)
        self.f, self.c = self.model.downsample, self.model.latent_channels
        self.joint = self.model.channels > 1
        if self.model.channels not in (1, k):
            raise CvrError(f"{model_path}: codes {self.model.channels} variables jointly, but {raw_path} has {k}.")
        self.groups = groups(k, self.joint)
        self.pad = padding(y, x, self.f)
        self.latent_shape = (t, len(self.groups), z, self.c, (y + self.pad[0]) // self.f, (x + self.pad[1]) // self.f)
        self.batch = config["encode"]["batch_slices"]
        self.quantized = config["encode"]["latent"] == "quantized"
        self.n_params = sum(p.numel() for p in self.model.decoder.parameters())
        self.weight_dtype = np.dtype(config["encode"]["decoder_dtype"])
        if self.weight_dtype == np.float16:  # round once, so that everything predicts with the stored weights
            with torch.no_grad():
                for tensor in self.model.decoder.state_dict().values():
                    tensor.copy_(tensor.half().float())
        # encode and decode compute with the networks rewritten for inference (cvr.models.fold),
        # so that rate control and error-bounded residuals see what decoding will give
        self.model.encoder = for_inference(self.model.encoder)
        self.decoder = for_inference(self.model.decoder)

    def plan(self) -> dict | None:
        """Rate control on a sample of the whole dataset: the quantization every block uses."""
        if not self.quantized:
            return None
        cfg = self.config["encode"]
        quantize_mod.rate_mode(cfg)  # a config error before any encoding
        t, k, z, y, x = self.shape
        sample = _sample(self.config, self.model, self.data, self.vmin, self.span, self.f, self.batch,
                         self.device, self.groups)  # fmt: skip
        rc = quantize_mod.RateControl(sample, self.decoder, self.device, y, x, cfg["zstd_level"])
        rate = quantize_mod.choose_step(cfg, rc, t * k * z * y * x * 4, self.weight_dtype.itemsize * self.n_params)
        log.info("encode: quantization step %.4g x channel std (%s), sample PSNR %.2f dB (float32 %.2f), "
                 "estimated ratio %.2f:1", rate["relative_step"], rate["mode"], rate["sample_psnr"],
                 rate["sample_psnr_float32"], rate["estimated_ratio"])  # fmt: skip
        return rate

    def figures(self, rate: dict | None) -> dict:
        """Sample PSNR and estimated ratio (weights counted) of the plan ``rate``, or of float32 latents."""
        if rate is not None:
            return {"sample_psnr": rate["sample_psnr"], "estimated_ratio": rate["estimated_ratio"]}
        t, k, z, y, x = self.shape
        sample = _sample(self.config, self.model, self.data, self.vmin, self.span, self.f, self.batch,
                         self.device, self.groups)  # fmt: skip
        rc = quantize_mod.RateControl(sample, self.decoder, self.device, y, x, 1)
        stored = 4 * int(np.prod(self.latent_shape)) + self.weight_dtype.itemsize * self.n_params
        return {"sample_psnr": rc.float32_psnr(), "estimated_ratio": 4 * t * k * z * y * x / stored}

    def create(self, path: Path, dtype: np.dtype | None) -> zarr.Group:
        """The store's arrays, empty: latents (and residuals, outliers in error-bounded mode)."""
        t, k, z, y, x = self.shape
        group = zarr.open_group(path, mode="w")
        if self.bound is not None:
            group.create_array("residual", shape=(t, k, z, y, x), chunks=(1, 1, z, y, x), dtype="int16",
                               compressors=self.zstd, dimension_names=("time", "variable", "z", "y", "x"),
                               config=ARRAY_CONFIG)  # fmt: skip
            group.create_group("outliers")
        self.create_mask(group)
        kwargs = {"compressors": self.zstd if dtype is not None else with_checksum(), "config": ARRAY_CONFIG}
        group.create_array("latent", shape=self.latent_shape, chunks=(1, 1, *self.latent_shape[2:]),
                           dtype=dtype or "float32",
                           dimension_names=JOINT_DIMENSIONS if self.joint else LATENT_DIMENSIONS, **kwargs)  # fmt: skip
        return group

    def write(self, group: zarr.Group, rate: dict | None, dtype: np.dtype | None, timesteps) -> int:
        """Encode ``timesteps`` into ``group``'s arrays; returns the exact values kept."""
        model, device, f = self.model, self.device, self.f
        _, _, _, y, x = self.shape
        vmin, vmax, span, bound = self.vmin, self.vmax, self.span, self.bound
        latent = group["latent"]
        residual = group["residual"] if bound is not None else None
        outliers = group["outliers"] if bound is not None else None
        steps = np.array(rate["steps"], dtype=np.float32) if dtype is not None else None

        def encode_timestep(i: int) -> int:
            volume = np.asarray(self.data[i])
            if self.mask is not None:  # where the source had NaN or Inf, for decoding to put back
                group["mask"][i] = np.asarray(self.mask[i])
            marked = 0
            for g, variables in enumerate(self.groups):
                unit = group_input(volume, variables, vmin, span, f)
                codes = _encode_volume(model, unit, self.batch, device)
                del unit
                if steps is not None:
                    codes = quantize_mod.quantize(codes, steps, dtype)
                latent[i, g] = codes
                if bound is None:
                    continue
                floats = codes if steps is None else quantize_mod.dequantize(codes, steps)
                for ch, v in enumerate(variables):  # predict exactly as decoding will, then bound the residual
                    pred = unit_to_original(predict_volume(self.decoder, floats, device, y, x, channel=ch),
                                            vmin[v], vmax[v], span[v])  # fmt: skip
                    res, exact = error_bound.encode_residual(volume[v], pred, float(bound[v]))
                    residual[i, v] = res
                    if exact.size:
                        outliers.create_array(f"{i}_{v}", shape=exact.shape, dtype="float32",
                                              compressors=self.zstd)[...] = exact  # fmt: skip
                    marked += int(exact.size)
            return marked

        return int(sum(map_timesteps(encode_timestep, list(timesteps), self.config, desc="encode")))

    def write_with_retry(self, path: Path, rate: dict | None, timesteps) -> tuple[np.dtype | None, int]:
        """Create and write; if a latent overflows the planned integer type, again one size up."""
        dtype = np.dtype(rate["dtype"]) if rate is not None else None
        try:
            return dtype, self.write(self.create(path, dtype), rate, dtype, timesteps)
        except OverflowError as e:  # the sample did not see the largest latents
            wider = np.dtype(np.int16) if dtype == np.int8 else np.dtype(np.int32)
            log.info("encode: %s; writing again as %s", e, wider)
            return wider, self.write(self.create(path, wider), rate, wider, timesteps)

    def finish(self, path: Path, rate: dict | None, n_exact: int, encode_seconds: float,
               choice: dict | None = None) -> dict:  # fmt: skip
        """Decoder weights, byte accounting and attrs: what makes ``path`` a complete store."""
        t, k, z, y, x = self.shape
        group = zarr.open_group(path, mode="r+")
        decoder = group.create_group("decoder")
        for name, tensor in self.model.decoder.state_dict().items():
            arr = tensor.detach().cpu().float().numpy().astype(self.weight_dtype)
            decoder.create_array(name, shape=arr.shape, dtype=self.weight_dtype, chunks=arr.shape,
                                 compressors=with_checksum(), config=ARRAY_CONFIG)[...] = arr  # fmt: skip
        accounting = byte_accounting(self.shape, self.latent_shape, self.n_params, _chunk_bytes(path / "latent"),
                                     self.quantized, self.weight_dtype.itemsize)  # fmt: skip
        bound = self.bound
        if bound is not None:
            extra = _chunk_bytes(path / "residual") + _chunk_bytes(path / "outliers")
            accounting["residual_bytes"] = extra
            accounting["total_bytes"] += extra
            accounting["ratio_with_decoder"] = accounting["raw_bytes"] / accounting["total_bytes"]
            accounting["ratio_without_decoder"] = accounting["raw_bytes"] / (accounting["latent_bytes"] + extra)
        self.count_mask(path, accounting)
        if rate is not None:
            rate["achieved_ratio"] = accounting["ratio_with_decoder"]
            rate["achieved_latent_bytes"] = accounting["latent_bytes"]
        raw_attrs = self.raw.attrs.asdict()
        group.attrs.update(store_attrs(
            model=self.saved["model_config"], training=self.saved.get("summary", {}), raw_attrs=raw_attrs,
            shape=self.shape, pad=self.pad, stats=self.stats, span=self.span, accounting=accounting, rate=rate,
            bound=self.bound_attrs(n_exact), codec={"name": AUTOENCODER_CODEC, "label": "CNN autoencoder",
                                                      "choice": choice},
            masked=self.mask is not None,
            timing={"encode_seconds": encode_seconds, "encode_mvox_s": t * k * z * y * x / encode_seconds / 1e6,
                    "device": str(self.device), "dask_workers": self.workers},
        ))  # fmt: skip
        self.seal_and_verify(path)
        return accounting

def _nearer(corrected_values: np.ndarray, plain: np.ndarray, original: np.ndarray) -> bool:
    """Whether the correction brings a stream nearer the original than SZ3's own values (squared error)."""
    return bool(np.sum(np.square(corrected_values - original, dtype=np.float64)) <
                np.sum(np.square(plain - original, dtype=np.float64)))  # fmt: skip


def _fractions(bound: np.ndarray, span: np.ndarray) -> str:
    return "/".join(f"{b / float(s):.3g}" for b, s in zip(bound, span, strict=True))


class _CorrectedEncoder(_Base):
    """SZ3 per (timestep, variable, slab) and, where it pays, a correction network (cvr.codecs.corrected).

    ``plan`` chooses SZ3's bound (one fraction of each variable's range, or the error bound)
    and trains the network on a sample of the dataset; ``write`` codes timesteps with it;
    ``finish`` adds the weights, the byte accounting and the attrs. A plan is JSON (the
    weights as lists), so that cluster jobs share it as they share the autoencoder's.
    """

    def __init__(self, config: dict, raw_path, stats_path):
        super().__init__(config, raw_path, stats_path)
        self.settings = config["encode"]["correction"]
        self.slab = corrected.slab_size(self.shape[2:], config["encode"]["slab_voxels"])
        self.slabs = corrected.slabs(self.shape[2], self.slab)
        self.precision = resolve_precision(self.settings["precision"], self.device)
        self.search = bool(config["encode"]["sz3_search"])

    def _sample(self) -> list[corrected.Box]:
        """Pieces of the dataset, about ``correction.sample_voxels`` voxels in all (corrected.sample_boxes)."""
        return corrected.sample_boxes(self.shape, self.slab, int(self.settings["sample_voxels"]),
                                      int(self.settings["crop"]))  # fmt: skip

    def _bound(self, relative: float) -> np.ndarray:
        return relative * self.span.astype(np.float64)

    def plan(self, mode: str, target: float | None) -> dict:
        """SZ3's bounds and the correction for ``mode``: target_ratio (the ratio to reach, decoder
        weights counted), target_psnr (the mean PSNR to keep) or error_bound (the bound as given).

        Bytes are spent in whichever of three ways gives the sample the higher mean PSNR: one
        bound for all (a fraction of each variable's range), the bytes shared equally among the
        variables, or equally among all streams (each stream its own bound, as the SZ3 baseline
        is given its budget volume by volume); the last alone where the sample is part of the
        dataset."""
        cfg = self.settings
        k = self.shape[1]
        boxes = self._sample()
        originals = [np.stack([np.asarray(self.data[i, v, zs, ys, xs], dtype=np.float32) for v in range(k)])
                     for i, zs, ys, xs in boxes]  # fmt: skip
        fraction = sum(o.size for o in originals) / float(np.prod(self.shape))
        sampled = sorted({i for i, *_ in boxes})
        log.info("encode: the sample: %d pieces of %s voxels at %d of %d timesteps, %.1f %% of the dataset",
                 len(boxes), "x".join(map(str, originals[0].shape[1:])), len(sampled), self.shape[0],
                 100 * fraction)  # fmt: skip
        raw_bytes = 4 * float(np.prod(self.shape))
        n = len(originals)
        # SZ3 codes values in [0, 1], as the SZ3 baseline is given them; an error bound, the values themselves
        space = "original" if mode == "error_bound" else "unit"
        units = [np.stack([to_unit(o[v], self.vmin[v], self.span[v]) for v in range(k)]) for o in originals]
        cache: dict[tuple, bytes] = {}

        def key_of(i: int, v: int, bound: float) -> tuple:
            return (i, v, float(f"{bound:.12g}"))

        def stream(i: int, v: int, bound: float) -> bytes:
            key = key_of(i, v, bound)
            if key not in cache:
                cache[key] = (corrected.sz3_compress(originals[i][v], bound) if space == "original" else
                              corrected.sz3_compress(units[i][v], bound / span_of(v)))  # fmt: skip
            return cache[key]

        def fitted(i: int, v: int, budget: float) -> float:
            """A stream's bound (original units) for the largest stream within ``budget``, as the baseline."""
            blob, e = corrected.fit_best(units[i][v], budget, self.search)
            bound = e * span_of(v)
            cache[key_of(i, v, bound)] = blob
            return bound

        def nbytes(alloc: list[np.ndarray]) -> float:
            """Estimated bytes of the whole dataset's streams, per-block per-variable bounds."""
            return sum(len(stream(i, v, alloc[i][v])) for i in range(n) for v in range(k)) / fraction

        def decoded(alloc: list[np.ndarray]) -> list[np.ndarray]:
            """As the store's reader decodes: SZ3, then from [0, 1] to original units where coded so."""
            out = []
            for i, o in enumerate(originals):
                values = [corrected.sz3_decompress(stream(i, v, alloc[i][v]), o.shape[1:]) for v in range(k)]
                if space == "unit":
                    values = [from_unit(u, self.vmin[v], self.span[v]) for v, u in enumerate(values)]
                out.append(np.stack(values))
            return out

        def mean_psnr(volumes: list[np.ndarray]) -> float:
            values = [psnr(float(np.mean(((d[v].astype(np.float64) - o[v]) / float(self.span[v])) ** 2)))
                      for d, o in zip(volumes, originals, strict=True) for v in range(k)]  # fmt: skip
            return float(np.mean(np.minimum(values, 200.0)))

        def uniform(bound: np.ndarray) -> list[np.ndarray]:
            return [np.asarray(bound, dtype=np.float64)] * n

        def span_of(v: int) -> float:
            return float(self.span[v])

        def allocate(budget: float) -> dict:
            """The best of the three ways to spend ``budget`` (bytes of the whole dataset). Where the
            sample is part of the dataset, bytes per stream alone: a bound found on a part says
            little of the bytes it takes elsewhere (on 16 timesteps of 256^3, one sampled, one bound
            took 1.8 times the budget), while a budget per stream is met by every stream."""
            found = []
            if fraction < 1.0:
                log.info("encode: the sample is %.1f %% of the dataset, so SZ3's bytes are spent per stream",
                         100 * fraction)  # fmt: skip
            else:
                rel = corrected.bisect_bound(lambda e: nbytes(uniform(self._bound(e))), budget, lo, hi)
                found.append({"kind": "one", "bound": self._bound(rel)})
                if k > 1:
                    shared = [corrected.bisect_bound(
                        lambda e, v=v: sum(len(stream(i, v, e * span_of(v))) for i in range(n)), budget / k,
                        lo, hi) * span_of(v) for v in range(k)]  # fmt: skip
                    found.append({"kind": "shared", "bound": np.array(shared)})
            density = budget / float(np.prod(self.shape))  # bytes a voxel
            per_stream = [np.array([fitted(i, v, density * originals[i][v].size) for v in range(k)])
                          for i in range(n)]  # fmt: skip
            found.append({"kind": "stream", "bytes_per_voxel": density, "blocks": per_stream})
            for f in found:
                f["sample"] = f["blocks"] if f["kind"] == "stream" else uniform(f["bound"])
                f["psnr"] = mean_psnr(decoded(f["sample"]))
            # each stream its own bound is what the SZ3 baseline does: another way only where it wins clearly
            best = max(found, key=lambda f: f["psnr"])
            if best["psnr"] < found[-1]["psnr"] + PREFER_MARGIN_DB:
                best = found[-1]
            log.info("encode: SZ3's bytes spent %s (sample PSNR %s)", best["kind"],
                     ", ".join(f"{f['kind']} {f['psnr']:.2f} dB" for f in found))  # fmt: skip
            return {**best, "compared": {f["kind"]: float(f["psnr"]) for f in found}}

        def described(alloc: dict) -> dict:
            out = {"kind": alloc["kind"], **({"compared": alloc["compared"]} if "compared" in alloc else {})}
            if alloc["kind"] == "stream":
                out["bytes_per_voxel"] = float(alloc["bytes_per_voxel"])
            else:
                out["bound"] = [float(b) for b in alloc["bound"]]
            return out

        net_config = {"variables": k, "channels": cfg["channels"], "layers": cfg["layers"]}
        weights = corrected.weight_bytes(net_config)
        lo, hi = 1e-7, 1.0  # fractions of the range; the SZ3 baseline searches up to 1.0 too
        out: dict = {"codec": corrected.NAME, "slab": self.slab, "mode": mode, "target": target, "space": space,
                     "sample": {"blocks": n, "fraction": fraction, "timesteps": sampled,
                                                        "box": list(originals[0].shape[1:])}}  # fmt: skip
        with_net = None
        if mode == "error_bound":  # SZ3 decodes the same everywhere; the margin only covers its float32 check
            alloc0 = {"kind": "bound", "bound": self.bound * (1.0 - 1e-5)}
            alloc0["sample"] = uniform(alloc0["bound"])
        elif mode == "target_ratio":
            budget = raw_bytes / target
            alloc0 = allocate(budget)
            if budget > weights and cfg["enabled"]:
                with_net = allocate(budget - weights)
        else:  # target_psnr: the loosest bound that keeps it, then a looser one with the network
            rel0 = corrected.bisect_bound(lambda e: 0 if mean_psnr(decoded(uniform(self._bound(e)))) >= target else 1,
                                          0.5, lo, hi)  # fmt: skip
            alloc0 = {"kind": "one", "bound": self._bound(rel0)}
            alloc0["sample"] = uniform(alloc0["bound"])
            if cfg["enabled"]:
                with_net = {"kind": "one", "bound": self._bound(rel0 * 1.5)}
                with_net["sample"] = uniform(with_net["bound"])
        bytes0 = nbytes(alloc0["sample"])
        psnr0 = mean_psnr(decoded(alloc0["sample"]))
        out.update(allocation=described(alloc0), correction=None, sample_psnr=psnr0, sample_psnr_sz3=psnr0,
                   estimated_bytes=bytes0, estimated_ratio=raw_bytes / bytes0)  # fmt: skip
        log.info("encode: SZ3 alone: sample PSNR %.2f dB, estimated ratio %.2f:1", psnr0, raw_bytes / bytes0)
        if with_net is None:
            return out
        inputs = decoded(with_net["sample"])
        with progress(total=int(cfg["steps"]), desc="correction", unit="step") as bar:
            net, summary = corrected.train(inputs, originals, self.vmin.astype(np.float32),
                                           self.span.astype(np.float32), with_net["sample"], cfg, self.device,
                                           self.precision, seed=self.config["seed"],
                                           on_step=lambda _: bar.update(1))  # fmt: skip
        # as the writer does (format 6): the correction on the pieces' streams it brings nearer the data alone
        fixed, helped = [], 0
        for d, b, o in zip(inputs, with_net["sample"], originals, strict=True):
            c = self._corrected(net, d, b)
            better = [_nearer(c[v], d[v], o[v]) for v in range(k)]
            fixed.append(np.stack([c[v] if better[v] else d[v] for v in range(k)]))
            helped += sum(better)
        psnr1 = mean_psnr(fixed)
        log.info("encode: the correction brings %d of the sample's %d streams nearer the data", helped, n * k)
        bytes1 = nbytes(with_net["sample"]) + weights
        pays = (psnr1 > psnr0 + cfg["min_gain_db"]) if mode != "target_psnr" else (psnr1 >= target and bytes1 < bytes0)
        log.info("encode: SZ3 with the correction (%d steps, %.0f s): sample PSNR %.2f dB, estimated ratio %.2f:1; "
                 "%s", summary["steps"], summary["seconds"], psnr1, raw_bytes / bytes1,
                 "kept" if pays else "not kept: it does not pay for its weights")  # fmt: skip
        out["tried_correction"] = {"sample_psnr": psnr1, "estimated_ratio": raw_bytes / bytes1,
                                   "sample_streams_corrected": [helped, n * k],
                                   "allocation": described(with_net), "training": summary,
                                   "kept": bool(pays)}  # fmt: skip
        if pays:
            out.update(allocation=described(with_net), sample_psnr=psnr1, estimated_bytes=bytes1,
                       estimated_ratio=raw_bytes / bytes1,
                       correction={"network": net_config, "training": summary,
                                   "weights": {n: w.detach().cpu().float().numpy().tolist()
                                               for n, w in net.state_dict().items()}})  # fmt: skip
        return out

    def _corrected(self, net, volume: np.ndarray, bound: np.ndarray) -> np.ndarray:
        """A sample block corrected slab by slab, exactly as the store's reader will."""
        return corrected.correct(net.for_inference(), volume, self.vmin.astype(np.float32),
                                 self.span.astype(np.float32), bound, self.device, self.precision)  # fmt: skip

    def create(self, path: Path) -> zarr.Group:
        t, k = self.shape[:2]
        group = zarr.open_group(path, mode="w")
        group.create_group("sz3")
        group.create_array("sz3_bound", shape=(t, k, len(self.slabs)), chunks=(1, k, len(self.slabs)),
                           dtype="float64", compressors=self.zstd, dimension_names=("time", "variable", "slab"),
                           config=ARRAY_CONFIG)  # fmt: skip
        # 1 where the correction is added to the stream (it brought that stream nearer the data), 0 where not
        group.create_array(CORRECTED_ARRAY, shape=(t, k, len(self.slabs)), chunks=(1, k, len(self.slabs)),
                           dtype="uint8", compressors=self.zstd, dimension_names=("time", "variable", "slab"),
                           fill_value=0, config=ARRAY_CONFIG)  # fmt: skip
        self.create_mask(group)
        return group

    def _correction_net(self, plan: dict):
        """The plan's correction network as the store's reader will run it (float16-rounded weights), or None."""
        if plan["correction"] is None:
            return None
        net = corrected.CorrectionNet(**plan["correction"]["network"])
        net.load_state_dict({name: torch.tensor(np.array(values, dtype=np.float16).astype(np.float32))
                             for name, values in plan["correction"]["weights"].items()})  # fmt: skip
        return net.to(self.device).eval().for_inference()

    def _worth_correcting(self, net, volume: np.ndarray, blobs: dict, bounds: np.ndarray, space: str) -> np.ndarray:
        """(K, slabs) 1 where the correction brings a stream nearer the original ``volume``, as the
        reader decodes it (SZ3's values of the slab and its halo, the correction within the bound).

        The correction is trained on a sample; on the timesteps it did not see it can move values
        the wrong way (on the 4.3 GB run, trained on timestep 0: +5 to 6 dB there on two variables,
        -4 to -7.5 dB on them at timesteps 8 and 15). So each stream keeps it only where it helps,
        and no stream is farther from the data than SZ3's own values."""
        k, z = volume.shape[:2]
        coded = np.empty(volume.shape, dtype=np.float32)
        for (v, s), blob in blobs.items():
            a, b = self.slabs[s]
            coded[v, a:b] = corrected.sz3_decompress(blob, (b - a, *volume.shape[2:]))
        flags = np.zeros((k, len(self.slabs)), dtype=np.uint8)
        vmin, span = self.vmin.astype(np.float32), self.span.astype(np.float32)
        for s, (a, b) in enumerate(self.slabs):
            lo, hi = max(0, a - net.halo), min(z, b + net.halo)
            fixed = corrected.correct(net, coded[:, lo:hi], vmin, span, bounds[:, s], self.device, self.precision,
                                      unit=space == "unit")[:, a - lo : b - lo]  # fmt: skip
            for v in range(k):
                plain = from_unit(coded[v, a:b], vmin[v], span[v]) if space == "unit" else coded[v, a:b]
                flags[v, s] = _nearer(fixed[v], plain, volume[v, a:b])
        return flags

    def write(self, group: zarr.Group, plan: dict, timesteps) -> int:
        alloc = plan["allocation"]
        sz3 = group["sz3"]

        def code(volume: np.ndarray, v: int) -> tuple[bytes, float]:
            """The stream of one slab of variable v and its bound in original units."""
            if alloc["kind"] == "bound":  # error-bounded: only the bound matters, so SZ3's smallest stream
                return corrected.sz3_smallest(volume, alloc["bound"][v]), alloc["bound"][v]
            span = float(self.span[v])
            unit = to_unit(volume, self.vmin[v], self.span[v])
            if alloc["kind"] != "stream":
                return corrected.sz3_compress(unit, alloc["bound"][v] / span), alloc["bound"][v]
            blob, e = corrected.fit_best(unit, alloc["bytes_per_voxel"] * volume.size, self.search)
            return blob, e * span

        net = self._correction_net(plan)

        def encode_timestep(i: int) -> int:
            volume = np.asarray(self.data[i], dtype=np.float32)
            if self.mask is not None:
                group["mask"][i] = np.asarray(self.mask[i])
            bounds = np.zeros((self.shape[1], len(self.slabs)))
            blobs = {}
            for v in range(self.shape[1]):
                for s, (a, b) in enumerate(self.slabs):
                    blobs[v, s], bounds[v, s] = code(volume[v, a:b], v)
                    stream = np.frombuffer(blobs[v, s], dtype=np.uint8)
                    sz3.create_array(sz3_array_name(i, v, s).split("/", 1)[1], shape=stream.shape, dtype="uint8",
                                     chunks=stream.shape, compressors=with_checksum(),
                                     config=ARRAY_CONFIG)[...] = stream  # fmt: skip
            group["sz3_bound"][i] = bounds
            group[CORRECTED_ARRAY][i] = (np.zeros(bounds.shape, dtype=np.uint8) if net is None else
                                         self._worth_correcting(net, volume, blobs, bounds, plan["space"]))  # fmt: skip
            return 0

        return int(sum(map_timesteps(encode_timestep, list(timesteps), self.config, desc="encode")))

    def finish(self, path: Path, plan: dict, choice: dict, encode_seconds: float) -> dict:
        t, k, z, y, x = self.shape
        group = zarr.open_group(path, mode="r+")
        n_params = 0
        if plan["correction"] is not None:
            weights = group.create_group("correction")
            for name, values in plan["correction"]["weights"].items():
                arr = np.array(values, dtype=np.float16)
                weights.create_array(name, shape=arr.shape, dtype="float16", chunks=arr.shape or (1,),
                                     compressors=with_checksum(), config=ARRAY_CONFIG)[...] = arr  # fmt: skip
                n_params += arr.size
        raw_bytes = 4 * t * k * z * y * x
        stream_bytes = sum(_chunk_bytes(path / name) for name in ("sz3", "sz3_bound", CORRECTED_ARRAY))
        accounting = {
            "raw_bytes": raw_bytes, "latent_format": "sz3", "latent_bytes": stream_bytes,
            "decoder_parameters": n_params, "decoder_bytes": 2 * n_params, "total_bytes": stream_bytes + 2 * n_params,
            "ratio_with_decoder": raw_bytes / (stream_bytes + 2 * n_params),
            "ratio_without_decoder": raw_bytes / stream_bytes,
            "note": "latent_bytes: SZ3's streams, their bounds and where the correction is added, as stored "
                    "(CRC-32C included); decoder: the correction network's float16 weights",
        }  # fmt: skip
        self.count_mask(path, accounting)
        raw_attrs = self.raw.attrs.asdict()
        codec = {"name": corrected.NAME, "label": corrected.LABEL if plan["correction"] else corrected.PLAIN_LABEL,
                 "allocation": plan["allocation"], "slab": self.slab, "space": plan["space"],
                 "correction": None if plan["correction"] is None else {
                     "network": plan["correction"]["network"], "training": plan["correction"]["training"],
                     "precision": "bf16" if self.precision == torch.bfloat16 else "fp32",
                     "clamp": "each correction within its stream's SZ3 bound (array sz3_bound), so every value "
                              "within twice that bound",
                     "where": f"added to the streams where array {CORRECTED_ARRAY} holds 1: those it brought nearer "
                              "the data"},
                 "plan": {key: value for key, value in plan.items() if key not in ("correction", "allocation")},
                 "choice": choice}  # fmt: skip
        group.attrs.update(store_attrs(
            model=None, training={}, raw_attrs=raw_attrs, shape=self.shape, pad=None, stats=self.stats,
            span=self.span, accounting=accounting, rate=None, bound=self.bound_attrs(0), masked=self.mask is not None,
            codec=codec, timing={"encode_seconds": encode_seconds,
                                 "encode_mvox_s": t * k * z * y * x / encode_seconds / 1e6,
                                 "device": str(self.device), "dask_workers": self.workers},
        ))  # fmt: skip
        self.seal_and_verify(path)
        return accounting


def _log_written(out: Path, accounting: dict) -> None:
    log.info(
        "wrote %s: ratio %.2f:1 with the decoder's weights, %.2f:1 without",
        out, accounting["ratio_with_decoder"], accounting["ratio_without_decoder"],
    )  # fmt: skip


#: the ratio ``auto`` and ``corrected-sz3`` aim at where the config names no target (no
#: ``step``, ``target_ratio``, ``target_psnr`` nor ``max_abs_error``): a fixed one, so that one
#: config gives one target on every machine (the autoencoder's own rate control, which only
#: ``codec: autoencoder`` keeps, moves with how well the model trained: 64:1 on a CPU with AMX,
#: 103:1 on an AVX2-only one that trained a tenth as many steps in the same minutes)
DEFAULT_TARGET_RATIO = 64.0


def with_default_target(config: dict) -> dict:
    """``config`` with ``encode.target_ratio`` set to :data:`DEFAULT_TARGET_RATIO` where the codec
    is not the autoencoder alone and the config names no target."""
    ecfg = config["encode"]
    untargeted = all(ecfg[k] is None for k in ("step", "target_ratio", "target_psnr", "max_abs_error"))
    if ecfg["codec"] == AUTOENCODER_CODEC or not untargeted:
        return config
    return {**config, "encode": {**ecfg, "target_ratio": DEFAULT_TARGET_RATIO}}


def choose(config: dict, raw_path, stats_path, model_path) -> tuple[dict, _Base]:
    """The codec (``encode.codec``) and its plan: what every block of an encode shares.

    ``auto`` measures both candidates on a sample: at the requested ratio (``target_ratio``,
    else the one the autoencoder's rate control reaches) the higher mean PSNR; at
    ``target_psnr`` the higher ratio. In error-bounded mode SZ3 codes at the bound itself
    (the autoencoder's residual coding took 20 to 30 % more bytes, bench/error_bound.py).
    Without a target, ``auto`` and ``corrected-sz3`` aim at :data:`DEFAULT_TARGET_RATIO`.
    """
    config = with_default_target(config)
    ecfg = config["encode"]
    codec = ecfg["codec"]
    bounded = ecfg["max_abs_error"] is not None
    if codec == AUTOENCODER_CODEC:
        ae = _Encoder(config, raw_path, stats_path, model_path)
        return {"codec": AUTOENCODER_CODEC, "quantization": ae.plan(),
                "choice": {"mode": "encode.codec", "chosen": AUTOENCODER_CODEC}}, ae  # fmt: skip
    cor = _CorrectedEncoder(config, raw_path, stats_path)
    if bounded:
        plan = cor.plan("error_bound", None)
        return {"codec": corrected.NAME, "corrected": plan,
                "choice": {"mode": "encode.codec" if codec != "auto" else "auto, error-bounded",
                           "chosen": corrected.NAME}}, cor  # fmt: skip
    mode = quantize_mod.rate_mode(ecfg)
    if mode == "step":
        raise CvrError("encode.step sets the autoencoder's quantization step; with encode.codec "
                       f"{codec} give target_ratio or target_psnr instead, or set encode.codec: autoencoder.")
    ae = ae_rate = ae_figures = None
    if codec == "auto" or mode == "max_psnr_loss":
        ae = _Encoder(config, raw_path, stats_path, model_path)
        ae_rate = ae.plan()
        ae_figures = ae.figures(ae_rate)
    if mode == "target_psnr":
        plan = cor.plan("target_psnr", float(ecfg["target_psnr"]))
    else:
        target = float(ecfg["target_ratio"]) if mode == "target_ratio" else float(ae_figures["estimated_ratio"])
        plan = cor.plan("target_ratio", target)
    candidates = [{"codec": corrected.NAME, "label": corrected.LABEL if plan["correction"] else corrected.PLAIN_LABEL,
                   "sample_psnr": plan["sample_psnr"], "estimated_ratio": plan["estimated_ratio"],
                   "sample": plan["sample"]}]  # fmt: skip
    if ae_figures is not None:
        candidates.insert(0, {"codec": AUTOENCODER_CODEC, "label": "CNN autoencoder", **ae_figures})
    choice = {"mode": "auto" if codec == "auto" else "encode.codec", "rate": mode, "candidates": candidates,
              "note": "sample PSNR: mean over a sample of the dataset (MAX = 1); estimated ratio: weights counted"}
    if codec == "auto":
        if mode == "target_psnr":
            best = max(candidates, key=lambda c: c["estimated_ratio"])
        else:  # the best PSNR among those that reach the ratio (an autoencoder whose weights alone exceed
            # the bytes of a small dataset does not), else the nearest to it
            reach = [c for c in candidates if c["estimated_ratio"] >= 0.98 * target]
            best = max(reach, key=lambda c: c["sample_psnr"]) if reach else max(candidates,
                                                                                key=lambda c: c["estimated_ratio"])
            choice["target_ratio"] = target
        choice["chosen"] = best["codec"]
        log.info("encode: codec auto chose %s (%s)", best["label"], "; ".join(
            f"{c['label']}: {c['sample_psnr']:.2f} dB at {c['estimated_ratio']:.2f}:1" for c in candidates))
        if best["codec"] == AUTOENCODER_CODEC:
            return {"codec": AUTOENCODER_CODEC, "quantization": ae_rate, "choice": choice}, ae
    else:
        choice["chosen"] = corrected.NAME
    return {"codec": corrected.NAME, "corrected": plan, "choice": choice}, cor


def _encoder(config: dict, raw_path, stats_path, model_path, plan: dict) -> _Base:
    config = with_default_target(config)
    if plan.get("codec", AUTOENCODER_CODEC) == AUTOENCODER_CODEC:
        return _Encoder(config, raw_path, stats_path, model_path)
    return _CorrectedEncoder(config, raw_path, stats_path)


def _write(enc: _Base, plan: dict, tmp: Path, timesteps) -> tuple[np.dtype | None, int, float]:
    start = time.perf_counter()
    if isinstance(enc, _CorrectedEncoder):
        n_exact = enc.write(enc.create(tmp), plan["corrected"], timesteps)
        return None, n_exact, time.perf_counter() - start
    dtype, n_exact = enc.write_with_retry(tmp, plan["quantization"], timesteps)
    return dtype, n_exact, time.perf_counter() - start


def _finish(enc: _Base, plan: dict, tmp: Path, dtype, n_exact: int, seconds: float) -> dict:
    if isinstance(enc, _CorrectedEncoder):
        return enc.finish(tmp, plan["corrected"], plan["choice"], seconds)
    rate = plan["quantization"]
    if rate is not None:
        rate["dtype"] = dtype.name
    return enc.finish(tmp, rate, n_exact, seconds, plan.get("choice"))


@writes_stores
def encode(config: dict, raw_path, stats_path, model_path, out) -> dict:
    """Encode every slice of ``raw.zarr`` into ``out`` (latent.zarr); return the byte accounting."""
    out = claim(out, "latent", [raw_path, stats_path, model_path])
    plan, enc = choose(config, raw_path, stats_path, model_path)
    with atomic_path(out, "latent", [raw_path, stats_path, model_path]) as tmp:
        dtype, n_exact, seconds = _write(enc, plan, tmp, range(enc.shape[0]))
        accounting = _finish(enc, plan, tmp, dtype, n_exact, seconds)
    _log_written(out, accounting)
    return accounting


def encode_plan(config: dict, raw_path, stats_path, model_path, out) -> dict:
    """The codec and its rate control once for the whole dataset, to ``out`` (JSON) for the blocks to share."""
    claim(out, "encode-plan", [raw_path, stats_path, model_path])
    plan = choose(config, raw_path, stats_path, model_path)[0]
    write_json(out, plan, "encode-plan", [raw_path, stats_path, model_path])
    log.info("wrote %s", out)
    return plan


@writes_stores
def encode_block(config: dict, raw_path, stats_path, model_path, plan_path, block: int, out) -> Path:
    """One block of timesteps (``config['blocks']`` of them) into a store of its own chunks."""
    inputs = [raw_path, stats_path, model_path, plan_path]
    out = claim(out, "latent-block", inputs)
    plan = read_json(plan_path, "encode plan")
    enc = _encoder(config, raw_path, stats_path, model_path, plan)
    steps = block_timesteps(enc.shape[0], config["blocks"], block)
    with atomic_path(out, "latent-block", inputs) as tmp:
        dtype, n_exact, seconds = _write(enc, plan, tmp, steps)
        zarr.open_group(tmp, mode="r+").attrs.update({"cvr_output": "latent-block", "block": {
            "index": block, "timesteps": [steps.start, steps.stop], "dtype": None if dtype is None else dtype.name,
            "exact_values": n_exact, "seconds": seconds}})  # fmt: skip
    log.info("wrote %s: timesteps %d..%d", out, steps.start, steps.stop - 1)
    return out


def _link_tree(src: Path, dst: Path) -> None:
    """Hard-link (or copy, across file systems) every chunk file under ``src`` to ``dst``."""
    for path in src.rglob("*"):
        if path.is_file() and not (path.name == "zarr.json" and path.parent == src):
            target = dst / path.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(path, target)
            except OSError:
                shutil.copy2(path, target)


@writes_stores
def encode_gather(config: dict, raw_path, stats_path, model_path, plan_path, block_paths, out) -> dict:
    """latent.zarr from the blocks: their chunk files linked in, then the attrs of a complete store."""
    inputs = [raw_path, stats_path, model_path, plan_path, *block_paths]
    out = claim(out, "latent", inputs)
    plan = read_json(plan_path, "encode plan")
    enc = _encoder(config, raw_path, stats_path, model_path, plan)
    blocks = [open_group(p) for p in block_paths]
    infos = [b.attrs["block"] for b in blocks]
    covered = sorted(t for info in infos for t in range(*info["timesteps"]))
    if covered != list(range(enc.shape[0])):
        raise CvrError(f"{out}: the blocks cover timesteps {covered}, not 0..{enc.shape[0] - 1} once each.")
    seconds = sum(i["seconds"] for i in infos)
    if isinstance(enc, _CorrectedEncoder):
        with atomic_path(out, "latent", inputs) as tmp:
            enc.create(tmp)
            for path in map(Path, block_paths):
                _link_tree(path / "sz3", tmp / "sz3")
                _link_tree(path / "sz3_bound", tmp / "sz3_bound")
                _link_tree(path / CORRECTED_ARRAY, tmp / CORRECTED_ARRAY)
                if enc.mask is not None:
                    _link_tree(path / "mask", tmp / "mask")
            accounting = _finish(enc, plan, tmp, None, 0, seconds)
        _log_written(out, accounting)
        return accounting
    dtypes = [np.dtype(i["dtype"]) for i in infos if i["dtype"]]
    dtype = max(dtypes, key=lambda d: d.itemsize) if dtypes else None
    with atomic_path(out, "latent", inputs) as tmp:
        enc.create(tmp, dtype)
        for path, group, info in zip(block_paths, blocks, infos, strict=True):
            path = Path(path)
            if dtype is None or np.dtype(info["dtype"]) == dtype:
                _link_tree(path / "latent", tmp / "latent")
            else:  # a block that kept a narrower type than another needed: widen its latents
                final = zarr.open_group(tmp, mode="r+")["latent"]
                t0, t1 = info["timesteps"]
                final[t0:t1] = np.asarray(group["latent"][t0:t1]).astype(dtype)
            if enc.bound is not None:
                _link_tree(path / "residual", tmp / "residual")
                _link_tree(path / "outliers", tmp / "outliers")
            if enc.mask is not None:
                _link_tree(path / "mask", tmp / "mask")
        n_exact = sum(i["exact_values"] for i in infos)
        accounting = _finish(enc, plan, tmp, dtype, n_exact, seconds)
    _log_written(out, accounting)
    return accounting
