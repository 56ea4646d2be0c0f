"""The paper's autoencoder as a store codec: rate control, the encoder's writer, its finish.

Every z-slice of a (timestep, group of variables) is encoded by the trained model's encoder;
the latents are stored as float32 (the paper's store) or quantized to integers of a step per
channel chosen on a sample (:mod:`cvr.quantize`), with the decoder's weights; in error-bounded
mode the residual of the decoded prediction is quantized too (:mod:`cvr.error_bound`). The
reader is :class:`cvr.codecs.autoencoder.reader.AutoencoderStore`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
import zarr

from cvr import error_bound
from cvr import quantize as quantize_mod
from cvr.codecs.abc import StoreCodec, Target, register_codec
from cvr.codecs.autoencoder.reader import AutoencoderStore
from cvr.codecs.context import EncodeContext, chunk_bytes
from cvr.errors import CvrError
from cvr.formats.latent import (
    AUTOENCODER_CODEC,
    AUTOENCODER_LABEL,
    JOINT_DIMENSIONS,
    LATENT_DIMENSIONS,
    byte_accounting,
    store_attrs,
)
from cvr.formats.stats import unit_to_original
from cvr.integrity import ARRAY_CONFIG, with_checksum
from cvr.models.fold import for_inference
from cvr.models.io import group_input, load_group, load_model
from cvr.parallel import map_timesteps
from cvr.slices import groups, padding, predict_volume, slices_per_batch

log = logging.getLogger("cvr")


def _named(dtype: np.dtype | None) -> dict:
    return {"dtype": None if dtype is None else dtype.name}


@torch.no_grad()
def _encode_volume(model, volume: np.ndarray, batch: int, device) -> np.ndarray:
    """(Z, V, Yp, Xp) in [0, 1] to (Z, C, h, w) float32, ``batch`` slices at a time (fewer where
    the slices are large: :func:`cvr.slices.slices_per_batch`)."""
    out = []
    batch = slices_per_batch(batch, volume.shape[-2], volume.shape[-1])
    for i in range(0, volume.shape[0], batch):
        x = torch.from_numpy(np.ascontiguousarray(volume[i : i + batch])).to(device)
        out.append(model.encode(x.contiguous(memory_format=torch.channels_last)).float().cpu())
    return torch.cat(out).numpy()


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


@register_codec
class AutoencoderCodec(EncodeContext, StoreCodec):
    """The autoencoder's encoder: what every encode path shares: the data, the model, and the steps from plan to finish.

    ``encode`` runs them all in one process. On a cluster, ``encode_plan`` (rate control,
    once), ``encode_block`` (one job per block of timesteps, each its own store holding only
    its chunks) and ``encode_gather`` (links the blocks' chunk files into latent.zarr and
    writes its attrs) give the same arrays, value for value.
    """

    name = AUTOENCODER_CODEC
    label = AUTOENCODER_LABEL
    reader = AutoencoderStore
    own_rate_control = True  # quantize's max_psnr_loss: the step within that many dB of float32 latents

    def __init__(self, config: dict, raw_path, stats_path, model_path=None):
        if model_path is None:
            raise CvrError("the autoencoder codec needs the trained model (model.pt); run `cvr train` first.")
        EncodeContext.__init__(self, config, raw_path, stats_path)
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

    def plan(self, target: Target | None = None) -> dict | None:
        """Rate control on a sample of the whole dataset: the quantization every block uses (the
        config's step, target_ratio, target_psnr or max_psnr_loss; float32 latents: None)."""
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

    def figures(self, rate: dict | None, measure: bool = True) -> dict | None:
        """Sample PSNR and estimated ratio (weights counted) of the plan ``rate``, or of float32
        latents (measured on a sample, unless ``measure`` is off: then None)."""
        if rate is not None:
            return {"label": self.label, "sample_psnr": rate["sample_psnr"], "estimated_ratio": rate["estimated_ratio"]}
        if not measure:
            return None
        t, k, z, y, x = self.shape
        sample = _sample(self.config, self.model, self.data, self.vmin, self.span, self.f, self.batch,
                         self.device, self.groups)  # fmt: skip
        rc = quantize_mod.RateControl(sample, self.decoder, self.device, y, x, 1)
        stored = 4 * int(np.prod(self.latent_shape)) + self.weight_dtype.itemsize * self.n_params
        return {"label": self.label, "sample_psnr": rc.float32_psnr(),
                "estimated_ratio": 4 * t * k * z * y * x / stored}  # fmt: skip

    def create(self, path: Path, rate: dict | None, written: dict) -> zarr.Group:
        """The store's arrays, empty: latents (and residuals, outliers in error-bounded mode)."""
        dtype = np.dtype(written["dtype"]) if written.get("dtype") else None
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

    def block_arrays(self, rate: dict | None, written: dict) -> list[str]:
        return ["latent", "residual", "outliers"] if self.bound is not None else ["latent"]

    def merge(self, written: list[dict]) -> dict:
        """The widest integer type any block needed, and every block's exact values."""
        dtypes = [np.dtype(w["dtype"]) for w in written if w.get("dtype")]
        dtype = max(dtypes, key=lambda d: d.itemsize) if dtypes else None
        return {"dtype": None if dtype is None else dtype.name, "exact_values": sum(w["exact_values"] for w in written)}

    def gather_block(self, block: Path, store: Path, written: dict, merged: dict) -> bool:
        """A block that kept a narrower integer type than another needed: its latents widened."""
        if merged["dtype"] is None or written["dtype"] == merged["dtype"]:
            return False
        final = zarr.open_group(store, mode="r+")["latent"]
        t0, t1 = written["timesteps"]
        final[t0:t1] = np.asarray(zarr.open_group(block, mode="r")["latent"][t0:t1]).astype(merged["dtype"])
        return True

    def _write_arrays(self, group: zarr.Group, rate: dict | None, dtype: np.dtype | None, timesteps) -> int:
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

    def write(self, path: Path, rate: dict | None, timesteps) -> dict:
        """Create and write; if a latent overflows the planned integer type, again one size up."""
        dtype = np.dtype(rate["dtype"]) if rate is not None else None
        try:
            n_exact = self._write_arrays(self.create(path, rate, _named(dtype)), rate, dtype, timesteps)
        except OverflowError as e:  # the sample did not see the largest latents
            dtype = np.dtype(np.int16) if dtype == np.int8 else np.dtype(np.int32)
            log.info("encode: %s; writing again as %s", e, dtype)
            n_exact = self._write_arrays(self.create(path, rate, _named(dtype)), rate, dtype, timesteps)
        return {**_named(dtype), "exact_values": n_exact}

    def finish(self, path: Path, rate: dict | None, written: dict, encode_seconds: float,
               choice: dict | None = None) -> dict:  # fmt: skip
        """Decoder weights, byte accounting and attrs: what makes ``path`` a complete store."""
        if rate is not None:
            rate["dtype"] = written["dtype"]
        n_exact = written["exact_values"]
        t, k, z, y, x = self.shape
        group = zarr.open_group(path, mode="r+")
        decoder = group.create_group("decoder")
        for name, tensor in self.model.decoder.state_dict().items():
            arr = tensor.detach().cpu().float().numpy().astype(self.weight_dtype)
            decoder.create_array(name, shape=arr.shape, dtype=self.weight_dtype, chunks=arr.shape,
                                 compressors=with_checksum(), config=ARRAY_CONFIG)[...] = arr  # fmt: skip
        accounting = byte_accounting(self.shape, self.latent_shape, self.n_params, chunk_bytes(path / "latent"),
                                     self.quantized, self.weight_dtype.itemsize)  # fmt: skip
        bound = self.bound
        if bound is not None:
            extra = chunk_bytes(path / "residual") + chunk_bytes(path / "outliers")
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
            bound=self.bound_attrs(n_exact), codec={"name": AUTOENCODER_CODEC, "label": self.label,
                                                      "choice": choice},
            masked=self.mask is not None,
            timing={"encode_seconds": encode_seconds, "encode_mvox_s": t * k * z * y * x / encode_seconds / 1e6,
                    "device": str(self.device), "dask_workers": self.workers},
        ))  # fmt: skip
        self.seal_and_verify(path)
        return accounting

