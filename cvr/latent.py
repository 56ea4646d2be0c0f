"""The latent store: encode every slice (``cvr encode``), decode it back (``cvr decode``).

``latent.zarr`` is a Zarr v3 group that holds everything decoding needs:

- ``latent``: (T, G, Z, C, h, w), the encoder's output for every z-slice of every group of
  variables and timestep, h = (Y + pad_y) / f and w = (X + pad_x) / f, one chunk per
  (t, g): G = K groups of one variable (the paper's way), or one group of all K when they
  are coded jointly (``model.joint``; the axis is then named ``variable_group``). float32,
  or integers of a quantization step per channel, zstd-coded;
- ``decoder/<parameter>``: the decoder's weights, one array per tensor;
- attrs: format version, model config, per-variable min and max (normalisation), the
  original (T, K, Z, Y, X) shape and the padding, and the byte accounting.

Decoding runs slice by slice and needs only this store.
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
from tqdm.auto import tqdm
from zarr.codecs import ZstdCodec

from cvr import __version__, error_bound
from cvr import quantize as quantize_mod
from cvr.device import resolve_device, resolve_precision
from cvr.errors import CvrError
from cvr.ingest import MASK_CODES, open_raw
from cvr.integrity import ARRAY_CONFIG, check_seal, open_group, read, seal, with_checksum
from cvr.models import build_model
from cvr.normalise import load_stats, ranges, to_unit
from cvr.outputs import atomic_path, claim, read_json, write_json
from cvr.parallel import available_cores, dask_workers, map_timesteps
from cvr.slices import group_of, groups, padding, predict_slices, predict_volume
from cvr.train import group_input, load_group, load_model

log = logging.getLogger("cvr")

FORMAT_VERSION = 4
# 1: float32 latents only; 2: no checksums; 3: a CRC-32C on every chunk; 4: the metadata sealed
# (integrity.seal) and the source's NaN/Inf positions kept (``mask``)
READABLE_VERSIONS = (1, 2, 3, 4)
LATENT_DIMENSIONS = ("time", "variable", "z", "channel", "latent_y", "latent_x")
JOINT_DIMENSIONS = ("time", "variable_group", "z", "channel", "latent_y", "latent_x")


@torch.no_grad()
def _encode_volume(model, volume: np.ndarray, batch: int, device) -> np.ndarray:
    """(Z, V, Yp, Xp) in [0, 1] to (Z, C, h, w) float32."""
    out = []
    for i in range(0, volume.shape[0], batch):
        x = torch.from_numpy(np.ascontiguousarray(volume[i : i + batch])).to(device)
        out.append(model.encode(x.contiguous(memory_format=torch.channels_last)).float().cpu())
    return torch.cat(out).numpy()


def byte_accounting(shape, latent_shape, decoder_parameters: int, stored_latent_bytes: int,
                    quantized: bool = False, weight_bytes: int = 4) -> dict:  # fmt: skip
    """Sizes against the raw float32 volume, with and without the decoder's weights.

    Float32 latents count 4 bytes a value, as the paper; quantized latents count the bytes
    their zstd-coded chunks take in the store.
    """
    raw_bytes = int(np.prod(shape)) * 4
    float32_bytes = int(np.prod(latent_shape)) * 4
    latent_bytes = stored_latent_bytes if quantized else float32_bytes
    decoder_bytes = decoder_parameters * weight_bytes
    return {
        "raw_bytes": raw_bytes,
        "latent_values": int(np.prod(latent_shape)),
        "latent_format": "quantized" if quantized else "float32",
        "latent_bytes": latent_bytes,
        "float32_latent_bytes": float32_bytes,
        "decoder_parameters": decoder_parameters,
        "decoder_bytes": decoder_bytes,
        "total_bytes": latent_bytes + decoder_bytes,
        "ratio_without_decoder": raw_bytes / latent_bytes,
        "ratio_with_decoder": raw_bytes / (latent_bytes + decoder_bytes),
        "latent_stored_bytes": stored_latent_bytes,
        "note": "quantized: latent_bytes are the zstd-coded chunks on disk; float32: 4 bytes a value, as "
        "the paper (latent_stored_bytes is then what zstd makes of them)",
    }


def unit_to_original(unit: np.ndarray, vmin: np.float32, vmax: np.float32, span: np.float32) -> np.ndarray:
    """[0, 1] to original units in float32; a constant variable comes back exactly."""
    if vmax == vmin:
        return np.full(unit.shape, vmin, dtype=np.float32)
    return (unit * span + vmin).astype(np.float32)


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
        config = self.config
        group.attrs.update(
            {
                "cvr_output": "latent",
                "format": "cvr-latent",
                "format_version": FORMAT_VERSION,
                "cvr_version": __version__,
                "model": self.saved["model_config"],
                "training": self.saved.get("summary", {}),
                "variables": raw_attrs["variables"],
                "timesteps": raw_attrs["timesteps"],
                "spacing": raw_attrs.get("spacing", [1.0, 1.0, 1.0]),
                "shape": [t, k, z, y, x],
                "padding": {"y": [0, self.pad[0]], "x": [0, self.pad[1]]},
                "slice_axis": "z",
                "normalisation": {
                    "min": [v["min"] for v in self.stats["variables"]],
                    "max": [v["max"] for v in self.stats["variables"]],
                    "span_used": [float(s) for s in self.span],
                },
                "bytes": accounting,
                "quantization": rate,
                "error_bound": None
                if bound is None
                else {
                    "mode": config["encode"]["error_bound"],
                    "max_abs_error": config["encode"]["max_abs_error"],
                    "per_variable": [float(b) for b in bound],
                    "requested_per_variable": [float(b) for b in self.requested_bound],
                    "source_rounding": [float(r) for r in self.rounding],
                    "margin": error_bound.MARGIN,
                    "outliers": n_exact,
                    "verified": True,
                    "note": "every value was checked within per_variable x (1 - margin) of raw.zarr before "
                    "writing; per_variable is the requested bound less source_rounding, the most float32 "
                    "rounding moved a value of the source files, so the requested bound holds against them",
                },
                "nonfinite": None
                if self.mask is None
                else {
                    "mask": "mask",
                    "codes": MASK_CODES,
                    "fill_value": raw_attrs.get("fill_value"),
                    "note": "mask marks where the source had NaN or Inf; decoding puts them back there "
                    "(cvr decode --fill gives fill_value's decoded stand-in instead)",
                },
                "timing": {
                    "encode_seconds": encode_seconds,
                    "encode_mvox_s": t * k * z * y * x / encode_seconds / 1e6,
                    "device": str(self.device),
                    "dask_workers": self.workers,
                    "note": "wall time of reading, normalising, encoding and writing every slice",
                },
            }
        )
        seal(path)  # read back as any reader will, then sealed again with what that found
        if config["encode"]["verify"] != "off":
            group.attrs["verified"] = self.verify_written(path, config["encode"]["verify"])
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
        for i, v in tqdm(pairs, desc="verify", unit="volume"):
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
            psnrs.append(float("inf") if mse == 0 else 10 * np.log10(1 / mse))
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


def block_timesteps(n_timesteps: int, blocks: int, block: int) -> range:
    """The timesteps of block ``block`` of ``blocks``: contiguous, sizes differing by at most one."""
    if not 0 <= block < blocks:
        raise CvrError(f"block {block} is outside 0..{blocks - 1}.")
    edges = np.linspace(0, n_timesteps, min(blocks, n_timesteps) + 1).round().astype(int)
    if block >= len(edges) - 1:
        return range(0)
    return range(int(edges[block]), int(edges[block + 1]))


def encode_plan(config: dict, raw_path, stats_path, model_path, out) -> dict:
    """Rate control once for the whole dataset, to ``out`` (JSON) for the blocks to share."""
    claim(out, "encode-plan", [raw_path, stats_path, model_path])
    plan = {"quantization": _Encoder(config, raw_path, stats_path, model_path).plan()}
    write_json(out, plan, "encode-plan", [raw_path, stats_path, model_path])
    log.info("wrote %s", out)
    return plan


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


def encode_gather(config: dict, raw_path, stats_path, model_path, plan_path, block_paths, out) -> dict:
    """latent.zarr from the blocks: their chunk files linked in, then the attrs of a complete store."""
    inputs = [raw_path, stats_path, model_path, plan_path, *block_paths]
    out = claim(out, "latent", inputs)
    enc = _Encoder(config, raw_path, stats_path, model_path)
    rate = read_json(plan_path, "encode plan")["quantization"]
    blocks = [zarr.open_group(p, mode="r") for p in block_paths]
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


class LatentStore:
    """Read access to latent.zarr: decode slices, volumes or timesteps on the fly."""

    def __init__(self, path: str | Path, device: str = "auto", precision: str = "fp32", nonfinite: str = "restore"):
        """``precision``: fp32 (default), bf16, or auto (bf16 where the device has fast bf16).

        bf16 decodes the paper's model about 4x faster on a CPU with AMX and cost 0.004 dB
        on the default run; an error-bounded store always decodes in fp32, the precision
        its residuals were computed against.

        ``nonfinite``: where the source had NaN or Inf (a store of data ingested with
        ``input.nonfinite: fill``), ``restore`` puts them back in original units; ``fill``
        gives the decoded stand-in, as metrics and rendering compare and draw.
        """
        self.path = Path(path)
        if nonfinite not in ("restore", "fill"):
            raise CvrError(f"nonfinite must be restore or fill, got {nonfinite!r}.")
        self.restore = nonfinite == "restore"
        if not self.path.exists():
            raise CvrError(f"{self.path}: latent store not found; run `cvr encode` first.")
        self.group = open_group(self.path, check=False)  # the version first: a newer format is named as such
        attrs = self.group.attrs.asdict()
        if attrs.get("format") != "cvr-latent":
            raise CvrError(f"{self.path}: not a cvr latent store (no cvr-latent format attribute).")
        if attrs.get("format_version") not in READABLE_VERSIONS:
            raise CvrError(
                f"{self.path}: latent format version {attrs.get('format_version')} is not "
                f"supported by cvr {__version__} (it reads versions {', '.join(map(str, READABLE_VERSIONS))})."
            )
        check_seal(self.group, str(self.path), required=attrs["format_version"] >= 4)
        self.attrs = attrs
        self.device = resolve_device(device)
        try:
            model = self._read_attrs(attrs)
            state = self._check_arrays(model)
        except CvrError:
            raise
        except Exception as e:  # attrs of the wrong shape or type, in a store before seals
            raise CvrError(f"{self.path}: the store's attributes are damaged ({type(e).__name__}: {e}).") from None
        self.autocast = resolve_precision(precision, self.device) if self.bounds is None else torch.float32
        model.decoder.load_state_dict(state)
        self.decoder = model.decoder.to(self.device).eval().to(memory_format=torch.channels_last)
        self._recent: dict[str, tuple] = {}

    def _read_attrs(self, attrs: dict):
        """What decoding needs from the attrs, each checked for type and size; the model."""
        self.shape = tuple(int(n) for n in attrs["shape"])
        if len(self.shape) != 5 or min(self.shape) < 1:
            raise CvrError(f"{self.path}: attribute shape {list(self.shape)} is not five positive sizes "
                           "(T, K, Z, Y, X).")  # fmt: skip
        t, k = self.shape[:2]
        self.variables = [str(v) for v in attrs["variables"]]
        self.timesteps = list(attrs["timesteps"])
        if len(self.variables) != k or len(self.timesteps) != t:
            raise CvrError(f"{self.path}: the attributes name {len(self.variables)} variables and "
                           f"{len(self.timesteps)} timesteps, the shape {k} and {t}.")  # fmt: skip
        norm = attrs["normalisation"]
        self.vmin, self.vmax, self.span = (self._per_variable(norm[key], f"normalisation.{key}", np.float32)
                                           for key in ("min", "max", "span_used"))  # fmt: skip
        q = attrs.get("quantization")
        self.steps = None if not q else np.array(q["steps"], dtype=np.float32)
        eb = attrs.get("error_bound")
        self.bounds = None if not eb else self._per_variable(eb["per_variable"], "error_bound.per_variable", np.float64)
        model = build_model(**attrs["model"])
        self.joint = model.channels > 1
        nf = attrs.get("nonfinite")
        self.mask = self.group["mask"] if nf else None
        return model

    def _per_variable(self, values, name: str, dtype) -> np.ndarray:
        out = np.array(values, dtype=dtype)
        if out.shape != (self.shape[1],) or not np.isfinite(out).all():
            raise CvrError(f"{self.path}: attribute {name} is not {self.shape[1]} finite numbers.")
        return out

    def _check_arrays(self, model) -> dict:
        """Every array the format requires, with the shape and type the attrs imply; the weights."""
        t, k, z, y, x = self.shape
        f, c = model.downsample, model.latent_channels
        pad = padding(y, x, f)
        n_groups = len(groups(k, self.joint))
        wanted = {"latent": ((t, n_groups, z, c, (y + pad[0]) // f, (x + pad[1]) // f), None)}
        if self.bounds is not None:
            wanted["residual"] = ((t, k, z, y, x), np.dtype("int16"))
        if self.mask is not None:
            wanted["mask"] = ((t, k, z, y, x), np.dtype("uint8"))
        for name, (shape, dtype) in wanted.items():
            if name not in self.group:
                raise CvrError(f"{self.path}: array {name} is missing; the store is damaged.")
            array = self.group[name]
            if tuple(array.shape) != shape or (dtype is not None and array.dtype != dtype):
                raise CvrError(f"{self.path}: array {name} is {array.dtype} {tuple(array.shape)}, the attrs need "
                               f"{dtype or 'shape'} {shape}; the store is damaged.")  # fmt: skip
        self.latent = self.group["latent"]
        expect = np.dtype((self.steps is None and "float32") or self.attrs["quantization"]["dtype"])
        if self.latent.dtype != expect:
            raise CvrError(f"{self.path}: array latent is {self.latent.dtype}, the attrs say {expect}.")
        if "decoder" not in self.group:
            raise CvrError(f"{self.path}: the decoder's weights (group decoder) are missing; the store is damaged.")
        weights = self.group["decoder"]
        state = {}
        for name, tensor in model.decoder.state_dict().items():
            if name not in weights:
                raise CvrError(f"{self.path}: decoder weight {name} is missing; the store is damaged.")
            if tuple(weights[name].shape) != tuple(tensor.shape):
                raise CvrError(f"{self.path}: decoder weight {name} has shape {tuple(weights[name].shape)}, the model "
                               f"needs {tuple(tensor.shape)}; the store is damaged.")  # fmt: skip
            values = read(weights[name], (0,) * weights[name].ndim, ..., str(self.path)).astype(np.float32)
            if not np.isfinite(values).all():
                raise CvrError(f"{self.path}: decoder weight {name} holds non-finite values; the store is damaged.")
            state[name] = torch.from_numpy(values)
        return state

    @property
    def bytes(self) -> dict:
        return self.attrs["bytes"]

    def variable_index(self, variable: int | str) -> int:
        if isinstance(variable, int) or str(variable).lstrip("-").isdigit():
            i = int(variable)
            if not -len(self.variables) <= i < len(self.variables):
                raise CvrError(f"{self.path}: variable index {i} is out of range.")
            return i % len(self.variables)
        if variable not in self.variables:
            raise CvrError(f"{self.path}: no variable {variable!r}; it has {', '.join(self.variables)}.")
        return self.variables.index(variable)

    def timestep_index(self, t: int) -> int:
        if not -self.shape[0] <= t < self.shape[0]:
            raise CvrError(f"{self.path}: timestep {t} is outside 0..{self.shape[0] - 1}.")
        return t % self.shape[0]

    def _precision(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.autocast == torch.bfloat16)

    def _chunk(self, name: str, key: tuple[int, int], load):
        """The last chunk read of an array, kept: slice-by-slice reads of one (t, k), as the
        progressive and reduced-resolution decodes make, read and decompress it once."""
        cached = self._recent.get(name)
        if cached is None or cached[0] != key:
            cached = (key, load())
            self._recent[name] = cached  # one assignment: threads decoding other volumes only miss
        return cached[1]

    def _latents(self, t: int, k: int, z) -> np.ndarray:
        """The latents of the slices z of variable k's group (one decode gives all its variables)."""
        g = group_of(k, self.joint)[0]

        def load():
            codes = read(self.latent, (t, g, 0, 0, 0, 0), (t, g), str(self.path))
            return codes if self.steps is None else quantize_mod.dequantize(codes, self.steps)

        return self._chunk("latent", (t, g), load)[z]

    def _correct(self, t: int, k: int, z: slice | list | np.ndarray, prediction: np.ndarray) -> np.ndarray:
        """Error-bounded stores: the prediction (original units) plus the quantized residual."""

        def load():
            codes = read(self.group["residual"], (t, k, 0, 0, 0), (t, k), str(self.path))
            exact = np.zeros(0, np.float32)
            if f"{t}_{k}" in self.group["outliers"]:
                exact = read(self.group["outliers"][f"{t}_{k}"], (0,), ..., str(self.path))
            # the exact values are in C order over the volume: where each slice's begin
            per_slice = (codes == error_bound.ESCAPE).sum(axis=(1, 2))
            return codes, exact, np.concatenate([[0], np.cumsum(per_slice)])

        codes_all, exact_all, offsets = self._chunk("residual", (t, k), load)
        chosen = np.arange(codes_all.shape[0])[z]
        exact = (np.concatenate([exact_all[offsets[i] : offsets[i + 1]] for i in chosen]) if exact_all.size
                 else exact_all)  # fmt: skip
        return error_bound.reconstruct(prediction, codes_all[z], error_bound.step_of(float(self.bounds[k])), exact)

    def decode_slices(self, t: int, k: int, z: slice | list | np.ndarray) -> np.ndarray:
        """Slices ``z`` of variable k at timestep t as (n, Y, X) in [0, 1]."""
        _, _, _, y, x = self.shape
        with self._precision():
            unit = predict_slices(self.decoder, self._latents(t, k, z), self.device, y, x)
        unit = unit[:, group_of(k, self.joint)[1]]
        if self.bounds is None:
            return unit
        orig = self._correct(t, k, z, unit_to_original(unit, self.vmin[k], self.vmax[k], self.span[k]))
        return to_unit(orig, self.vmin[k], self.span[k])

    def decode_volume(self, t: int, k: int, units: str = "original", batch: int = 16) -> np.ndarray:
        """The (Z, Y, X) volume of variable k at timestep t, decoded ``batch`` slices at a time."""
        t, k = self.timestep_index(t), self.variable_index(k)
        y, x = self.shape[3:]
        with self._precision():
            unit = predict_volume(self.decoder, self._latents(t, k, slice(None)), self.device, y, x, batch,
                                  channel=group_of(k, self.joint)[1])  # fmt: skip
        return self._finish(t, k, unit, units)

    def _finish(self, t: int, k: int, unit: np.ndarray, units: str) -> np.ndarray:
        """A decoded (Z, Y, X) volume in [0, 1] to ``units``, its residual added where bounded."""
        if self.bounds is None and units == "unit":
            return unit
        orig = unit_to_original(unit, self.vmin[k], self.vmax[k], self.span[k])
        if self.bounds is not None:
            orig = self._correct(t, k, slice(None), orig)
            if units == "unit":
                return to_unit(orig, self.vmin[k], self.span[k])
        if self.mask is not None and self.restore:
            orig = self._restore(t, k, orig)
        return orig

    def _restore(self, t: int, k: int, volume: np.ndarray) -> np.ndarray:
        """NaN, +Inf and -Inf put back where the source had them."""
        codes = read(self.mask, (t, k, 0, 0, 0), (t, k), str(self.path))
        if codes.any():
            for name, value in (("nan", np.nan), ("posinf", np.inf), ("neginf", -np.inf)):
                volume[codes == MASK_CODES[name]] = value
        return volume

    def decode_progressive(self, t: int, k: int, strides=(8, 4, 2, 1), units: str = "unit"):
        """Yield (stride, volume) passes: every stride-th z-slice decoded, the rest linear between.

        Each pass decodes only the slices the passes before it lacked, so the last (stride 1)
        is the full decode, value for value. The one (Z, Y, X) buffer is refined in place
        and yielded each time: copy it to keep a pass.
        """
        t, k = self.timestep_index(t), self.variable_index(k)
        z = self.shape[2]
        volume = np.empty(self.shape[2:], dtype=np.float32)
        known = np.zeros(z, dtype=bool)
        for stride in sorted({max(1, int(s)) for s in strides}, reverse=True):
            wanted = np.zeros(z, dtype=bool)
            wanted[::stride] = True
            wanted[-1] = True  # the last slice too, so that nothing is extrapolated
            new = np.flatnonzero(wanted & ~known)
            for i in range(0, new.size, 16):
                volume[new[i : i + 16]] = self.decode_slices(t, k, new[i : i + 16])
            known |= wanted
            have = np.flatnonzero(known)
            missing = np.flatnonzero(~known)
            if missing.size:  # linear along z between the nearest decoded slices
                hi = have[np.searchsorted(have, missing)]
                lo = have[np.searchsorted(have, missing) - 1]
                w = ((missing - lo) / (hi - lo)).astype(np.float32)[:, None, None]
                volume[missing] = (1 - w) * volume[lo] + w * volume[hi]
            if units == "unit":
                yield stride, volume
            else:
                yield stride, unit_to_original(volume, self.vmin[k], self.vmax[k], self.span[k])

    def decode_at(self, t: int, k: int, factor: int, units: str = "unit") -> np.ndarray:
        """The volume at 1/factor resolution (the paper's Fig. 4): every factor-th z-slice,
        each decoded at full resolution and averaged over factor x factor blocks in y and x.

        Only 1/factor of the slices are decoded; memory beyond the result is the decoder's
        work on one slice. Its voxels are ``factor`` times the store's spacing.
        """
        t, k = self.timestep_index(t), self.variable_index(k)
        z, y, x = self.shape[2:]
        f = max(1, int(factor))
        idx = np.arange(0, z, f)
        ny, nx = -(-y // f), -(-x // f)
        out = np.empty((idx.size, ny, nx), dtype=np.float32)
        for j, zi in enumerate(idx):
            unit = self.decode_slices(t, k, [int(zi)])[0]
            padded = np.pad(unit, ((0, ny * f - y), (0, nx * f - x)), mode="edge")
            out[j] = padded.reshape(ny, f, nx, f).mean(axis=(1, 3))
        if units == "unit":
            return out
        return unit_to_original(out, self.vmin[k], self.vmax[k], self.span[k])

    def decode_timestep(self, t: int, units: str = "original") -> np.ndarray:
        """(K, Z, Y, X) of timestep t; jointly coded variables come from one pass of the decoder."""
        if not self.joint:
            return np.stack([self.decode_volume(t, k, units) for k in range(self.shape[1])])
        t = self.timestep_index(t)
        y, x = self.shape[3:]
        with self._precision():
            unit = predict_volume(self.decoder, self._latents(t, 0, slice(None)), self.device, y, x)
        return np.stack([self._finish(t, k, np.ascontiguousarray(unit[:, k]), units) for k in range(self.shape[1])])


def decode(path, out, timestep: int | None = None, device: str = "auto", precision: str = "fp32",
           fill: bool = False) -> Path:  # fmt: skip
    """Decode one timestep to ``.npy`` (K, Z, Y, X), or all (or one) to a Zarr store.

    NaN and Inf come back where the source had them, unless ``fill``."""
    out = Path(out)
    if out.suffix not in (".npy", ".zarr"):
        raise CvrError(f"{out}: output must end in .npy (one timestep) or .zarr.")
    claim(out, "decoded-npy" if out.suffix == ".npy" else "decoded", [path])
    store = LatentStore(path, device, precision, nonfinite="fill" if fill else "restore")
    if out.suffix == ".npy":
        if timestep is None:
            raise CvrError(f"{out}: a .npy output holds one timestep; give --timestep or a .zarr output.")
        t = store.timestep_index(timestep)
        with atomic_path(out, "decoded-npy", [path]) as tmp, open(tmp, "wb") as f:
            np.save(f, store.decode_timestep(t))
        log.info("wrote %s: timestep %s decoded to (K, Z, Y, X) %s", out, store.timesteps[t], store.shape[1:])
        return out
    if out.suffix != ".zarr":
        raise CvrError(f"{out}: output must end in .npy (one timestep) or .zarr.")
    steps = range(store.shape[0]) if timestep is None else [store.timestep_index(timestep)]
    with atomic_path(out, "decoded", [path]) as tmp:
        group = zarr.open_group(tmp, mode="w")
        _, k, z, y, x = store.shape
        data = group.create_array(
            "data", shape=(len(steps), k, z, y, x), chunks=(1, 1, z, y, x), dtype="float32",
            dimension_names=("time", "variable", "z", "y", "x"), compressors=with_checksum(ZstdCodec(level=3)),
            config=ARRAY_CONFIG,
        )  # fmt: skip
        for j, t in enumerate(steps):
            data[j] = store.decode_timestep(t)
        group.attrs.update(
            {"cvr_output": "decoded", "variables": store.variables, "timesteps": [store.timesteps[t] for t in steps],
             "decoded_from": str(path), "cvr_version": __version__}
        )  # fmt: skip
        seal(tmp)
    log.info("wrote %s: %d decoded timesteps", out, len(steps))
    return out
