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
from cvr.device import resolve_device
from cvr.errors import CvrError
from cvr.formats.latent import JOINT_DIMENSIONS, LATENT_DIMENSIONS, LatentStore, byte_accounting, store_attrs
from cvr.formats.raw import open_raw
from cvr.formats.stats import load_stats, ranges, unit_to_original
from cvr.integrity import ARRAY_CONFIG, open_group, seal, with_checksum, writes_stores
from cvr.models.io import group_input, load_group, load_model
from cvr.outputs import atomic_path, claim, read_json, write_json
from cvr.parallel import available_cores, block_timesteps, dask_workers, map_timesteps
from cvr.progress import progress
from cvr.quality import psnr
from cvr.slices import groups, padding, predict_volume

log = logging.getLogger("cvr")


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


class _Encoder:
    """What every encode path shares: the data, the model, and the steps from plan to finish.

    ``encode`` runs them all in one process. On a cluster, ``encode_plan`` (rate control,
    once), ``encode_block`` (one job per block of timesteps, each its own store holding only
    its chunks) and ``encode_gather`` (links the blocks' chunk files into latent.zarr and
    writes its attrs) give the same arrays, value for value.
    """

    def __init__(self, config: dict, raw_path, stats_path, model_path):
        self.config, self.raw_path, self.model_path = config, raw_path, model_path
        self.raw = open_raw(raw_path)
        self.stats = load_stats(stats_path)
        self.data = self.raw["data"]
        t, k, z, y, x = self.data.shape
        self.shape = (t, k, z, y, x)
        if len(self.stats["variables"]) != k:
            raise CvrError(f"{stats_path}: has {len(self.stats['variables'])} variables, {raw_path} has {k}.")
        self.device = resolve_device(config["train"]["device"])
        model, self.saved = load_model(model_path, self.device)
        self.model = model.to(memory_format=torch.channels_last)
        self.f, self.c = self.model.downsample, self.model.latent_channels
        self.joint = self.model.channels > 1
        if self.model.channels not in (1, k):
            raise CvrError(f"{model_path}: codes {self.model.channels} variables jointly, but {raw_path} has {k}.")
        self.groups = groups(k, self.joint)
        self.pad = padding(y, x, self.f)
        self.latent_shape = (t, len(self.groups), z, self.c, (y + self.pad[0]) // self.f, (x + self.pad[1]) // self.f)
        self.vmin, self.span = ranges(self.stats)
        self.vmax = np.array([v["max"] for v in self.stats["variables"]], dtype=np.float32)
        self.workers = dask_workers(config, t)
        torch.set_num_threads(available_cores())  # map_timesteps shares them out among its workers
        self.batch = config["encode"]["batch_slices"]
        self.quantized = config["encode"]["latent"] == "quantized"
        self.n_params = sum(p.numel() for p in self.model.decoder.parameters())
        self.weight_dtype = np.dtype(config["encode"]["decoder_dtype"])
        if self.weight_dtype == np.float16:  # round once, so that everything predicts with the stored weights
            with torch.no_grad():
                for tensor in self.model.decoder.state_dict().values():
                    tensor.copy_(tensor.half().float())
        vmin_stats = np.array([v["min"] for v in self.stats["variables"]])
        self.requested_bound = error_bound.bounds(config["encode"], vmin_stats, self.vmax)
        self.rounding = source_rounding(self.raw.attrs.asdict(), self.stats)
        self.bound = error_bound.against_raw(self.requested_bound, self.rounding, raw_path)
        self.mask = self.raw.get("mask", None)
        self.zstd = with_checksum(ZstdCodec(level=config["encode"]["zstd_level"]))

    def plan(self) -> dict | None:
        """Rate control on a sample of the whole dataset: the quantization every block uses."""
        if not self.quantized:
            return None
        cfg = self.config["encode"]
        quantize_mod.rate_mode(cfg)  # a config error before any encoding
        t, k, z, y, x = self.shape
        sample = _sample(self.config, self.model, self.data, self.vmin, self.span, self.f, self.batch,
                         self.device, self.groups)  # fmt: skip
        rc = quantize_mod.RateControl(sample, self.model.decoder.eval(), self.device, y, x, cfg["zstd_level"])
        rate = quantize_mod.choose_step(cfg, rc, t * k * z * y * x * 4, self.weight_dtype.itemsize * self.n_params)
        log.info("encode: quantization step %.4g x channel std (%s), sample PSNR %.2f dB (float32 %.2f), "
                 "estimated ratio %.2f:1", rate["relative_step"], rate["mode"], rate["sample_psnr"],
                 rate["sample_psnr_float32"], rate["estimated_ratio"])  # fmt: skip
        return rate

    def create(self, path: Path, dtype: np.dtype | None) -> zarr.Group:
        """The store's arrays, empty: latents (and residuals, outliers in error-bounded mode)."""
        t, k, z, y, x = self.shape
        group = zarr.open_group(path, mode="w")
        if self.bound is not None:
            group.create_array("residual", shape=(t, k, z, y, x), chunks=(1, 1, z, y, x), dtype="int16",
                               compressors=self.zstd, dimension_names=("time", "variable", "z", "y", "x"),
                               config=ARRAY_CONFIG)  # fmt: skip
            group.create_group("outliers")
        if self.mask is not None:
            group.create_array("mask", shape=(t, k, z, y, x), chunks=(1, 1, z, y, x), dtype="uint8",
                               compressors=self.zstd, dimension_names=("time", "variable", "z", "y", "x"),
                               config=ARRAY_CONFIG)  # fmt: skip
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
                    pred = unit_to_original(predict_volume(model.decoder, floats, device, y, x, channel=ch),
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

    def finish(self, path: Path, rate: dict | None, n_exact: int, encode_seconds: float) -> dict:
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
        if self.mask is not None:  # needed to decode NaN and Inf where they were: counted
            accounting["mask_bytes"] = _chunk_bytes(path / "mask")
            accounting["total_bytes"] += accounting["mask_bytes"]
            accounting["ratio_with_decoder"] = accounting["raw_bytes"] / accounting["total_bytes"]
            accounting["ratio_without_decoder"] = accounting["raw_bytes"] / (
                accounting["total_bytes"] - accounting["decoder_bytes"])
        if rate is not None:
            rate["achieved_ratio"] = accounting["ratio_with_decoder"]
            rate["achieved_latent_bytes"] = accounting["latent_bytes"]
        raw_attrs = self.raw.attrs.asdict()
        ecfg = self.config["encode"]
        group.attrs.update(store_attrs(
            model=self.saved["model_config"], training=self.saved.get("summary", {}), raw_attrs=raw_attrs,
            shape=self.shape, pad=self.pad, stats=self.stats, span=self.span, accounting=accounting, rate=rate,
            bound=None if bound is None else {
                "mode": ecfg["error_bound"], "max_abs_error": ecfg["max_abs_error"], "per_variable": bound,
                "requested_per_variable": self.requested_bound, "source_rounding": self.rounding,
                "outliers": n_exact},
            masked=self.mask is not None,
            timing={"encode_seconds": encode_seconds, "encode_mvox_s": t * k * z * y * x / encode_seconds / 1e6,
                    "device": str(self.device), "dask_workers": self.workers},
        ))  # fmt: skip
        seal(path)  # read back as any reader will, then sealed again with what that found
        if ecfg["verify"] != "off":
            group.attrs["verified"] = self.verify_written(path, ecfg["verify"])
            seal(path)
        return accounting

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


def _log_written(out: Path, accounting: dict) -> None:
    log.info(
        "wrote %s: ratio %.2f:1 with the decoder's weights, %.2f:1 without",
        out, accounting["ratio_with_decoder"], accounting["ratio_without_decoder"],
    )  # fmt: skip


@writes_stores
def encode(config: dict, raw_path, stats_path, model_path, out) -> dict:
    """Encode every slice of ``raw.zarr`` into ``out`` (latent.zarr); return the byte accounting."""
    out = claim(out, "latent", [raw_path, stats_path, model_path])
    enc = _Encoder(config, raw_path, stats_path, model_path)
    rate = enc.plan()
    with atomic_path(out, "latent", [raw_path, stats_path, model_path]) as tmp:
        start = time.perf_counter()
        dtype, n_exact = enc.write_with_retry(tmp, rate, range(enc.shape[0]))
        if rate is not None:
            rate["dtype"] = dtype.name
        accounting = enc.finish(tmp, rate, n_exact, time.perf_counter() - start)
    _log_written(out, accounting)
    return accounting


def encode_plan(config: dict, raw_path, stats_path, model_path, out) -> dict:
    """Rate control once for the whole dataset, to ``out`` (JSON) for the blocks to share."""
    claim(out, "encode-plan", [raw_path, stats_path, model_path])
    plan = {"quantization": _Encoder(config, raw_path, stats_path, model_path).plan()}
    write_json(out, plan, "encode-plan", [raw_path, stats_path, model_path])
    log.info("wrote %s", out)
    return plan


@writes_stores
def encode_block(config: dict, raw_path, stats_path, model_path, plan_path, block: int, out) -> Path:
    """One block of timesteps (``config['blocks']`` of them) into a store of its own chunks."""
    inputs = [raw_path, stats_path, model_path, plan_path]
    out = claim(out, "latent-block", inputs)
    enc = _Encoder(config, raw_path, stats_path, model_path)
    rate = read_json(plan_path, "encode plan")["quantization"]
    steps = block_timesteps(enc.shape[0], config["blocks"], block)
    with atomic_path(out, "latent-block", inputs) as tmp:
        start = time.perf_counter()
        dtype, n_exact = enc.write_with_retry(tmp, rate, steps)
        zarr.open_group(tmp, mode="r+").attrs.update({"cvr_output": "latent-block", "block": {
            "index": block, "timesteps": [steps.start, steps.stop], "dtype": None if dtype is None else dtype.name,
            "exact_values": n_exact, "seconds": time.perf_counter() - start}})  # fmt: skip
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
    enc = _Encoder(config, raw_path, stats_path, model_path)
    rate = read_json(plan_path, "encode plan")["quantization"]
    blocks = [open_group(p) for p in block_paths]
    infos = [b.attrs["block"] for b in blocks]
    covered = sorted(t for info in infos for t in range(*info["timesteps"]))
    if covered != list(range(enc.shape[0])):
        raise CvrError(f"{out}: the blocks cover timesteps {covered}, not 0..{enc.shape[0] - 1} once each.")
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
        if rate is not None:
            rate["dtype"] = dtype.name
        n_exact = sum(i["exact_values"] for i in infos)
        accounting = enc.finish(tmp, rate, n_exact, sum(i["seconds"] for i in infos))
    _log_written(out, accounting)
    return accounting


