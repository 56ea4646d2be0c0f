"""Quantized, entropy-coded latents, and the rate control that picks their step.

Each latent channel c is rounded to a step ``s * std_c``, ``std_c`` its standard deviation
over a sample of the dataset's latents and ``s`` one relative step for all channels. The
integers are stored as the smallest integer type that holds them and zstd-coded in
``latent.zarr``; decoding multiplies back. Measured on the default run's model: s = 0.05
gives 6.3x fewer bytes than float32 latents at 0.06 dB lower PSNR.

Rate control picks ``s`` by bisection on a sample of whole (t, k) volumes (for the bytes,
which zstd makes depend on the data) and of their slices (for PSNR, decoded with the
store's decoder):

* ``encode.step``: that s;
* ``encode.target_ratio``: the largest quality (smallest s) whose estimated ratio, decoder
  weights included, reaches the target;
* ``encode.target_psnr``: the largest s whose sample PSNR keeps the target;
* otherwise ``encode.max_psnr_loss``: the largest s within that many dB of float32 latents.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numcodecs
import numpy as np

from cvr.errors import CvrError
from cvr.quality import psnr
from cvr.slices import predict_slices

log = logging.getLogger("cvr")

S_MIN, S_MAX = 1e-3, 4.0


def int_dtype(max_abs: int) -> np.dtype:
    """The smallest signed integer type for values up to ``max_abs`` in magnitude, with headroom.

    Only a sample of the latents is seen before the type is chosen; a value beyond the type
    is caught when it is written, and encode then writes again one size up.
    """
    if max_abs <= 127:
        return np.dtype(np.int8)
    if max_abs <= 16383:
        return np.dtype(np.int16)
    return np.dtype(np.int32)


def quantize(latent: np.ndarray, steps: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """(N, C, h, w) float32 to integers of ``dtype``; raises OverflowError if one does not fit."""
    q = np.rint(latent / steps[None, :, None, None])
    info = np.iinfo(dtype)
    if q.size and (q.min() < info.min or q.max() > info.max):
        raise OverflowError(f"a quantized latent is outside {dtype} ({q.min():.0f}..{q.max():.0f})")
    return q.astype(dtype)


def dequantize(q: np.ndarray, steps: np.ndarray) -> np.ndarray:
    return (q.astype(np.float32) * steps[None, :, None, None].astype(np.float32)).astype(np.float32)


@dataclass
class Sample:
    """Latents of a few whole (t, group) volumes, and some of their slices with the truth."""

    volume_latents: list[np.ndarray]  # each (Z, C, h, w) float32
    slice_latents: list[np.ndarray]  # per volume, (n, C, h, w)
    slice_truth: list[np.ndarray]  # per volume, (n, V, Y, X) in [0, 1]
    n_volumes_total: int


class RateControl:
    """Bytes and PSNR of the sample at a relative step, for the bisection."""

    def __init__(self, sample: Sample, decoder, device, y: int, x: int, zstd_level: int):
        self.sample = sample
        self.decoder, self.device, self.y, self.x = decoder, device, y, x
        self.codec = numcodecs.Zstd(level=zstd_level)
        every = np.concatenate(sample.volume_latents)
        self.std = every.std(axis=(0, 2, 3)).astype(np.float64)
        self.std[self.std == 0] = 1.0
        self.max_abs = np.abs(every).max(axis=(0, 2, 3))  # per channel: what the integer type must hold
        self._cache: dict[float, tuple[int, float]] = {}

    def steps(self, s: float) -> np.ndarray:
        return (s * self.std).astype(np.float32)

    def dtype(self, s: float) -> np.dtype:
        return int_dtype(int(np.ceil(np.max(self.max_abs / self.steps(s)))))

    def _psnr(self, latents_of) -> float:
        values = []
        for lat, truth in zip(self.sample.slice_latents, self.sample.slice_truth, strict=True):
            rec = predict_slices(self.decoder, latents_of(lat), self.device, self.y, self.x)
            mse = float(np.mean((rec.astype(np.float64) - truth) ** 2))
            values.append(psnr(mse))
        finite = [v for v in values if math.isfinite(v)]
        return float(np.mean(finite)) if finite else math.inf

    def float32_psnr(self) -> float:
        return self._psnr(lambda lat: lat)

    def measure(self, s: float) -> tuple[int, float]:
        """(estimated stored latent bytes of the whole dataset, sample PSNR) at relative step s."""
        if s not in self._cache:
            steps, dtype = self.steps(s), self.dtype(s)
            nbytes = sum(len(self.codec.encode(quantize(v, steps, dtype).tobytes()))
                         for v in self.sample.volume_latents)  # fmt: skip
            scale = self.sample.n_volumes_total / len(self.sample.volume_latents)
            psnr = self._psnr(lambda lat: dequantize(quantize(lat, steps, dtype), steps))
            self._cache[s] = (int(nbytes * scale), psnr)
        return self._cache[s]


def _bisect(ok, lo: float = S_MIN, hi: float = S_MAX, iterations: int = 14) -> float:
    """The largest s in [lo, hi] with ok(s), assuming ok holds below some s and fails above."""
    if ok(hi):
        return hi
    if not ok(lo):
        return lo
    a, b = math.log(lo), math.log(hi)
    for _ in range(iterations):
        mid = (a + b) / 2
        a, b = (mid, b) if ok(math.exp(mid)) else (a, mid)
    return math.exp(a)


def rate_mode(encode_config: dict) -> str:
    """step, target_ratio, target_psnr or max_psnr_loss; refuses two of the first three."""
    given = [k for k in ("step", "target_ratio", "target_psnr") if encode_config[k] is not None]
    if len(given) > 1:
        raise CvrError(f"config keys encode.{' and encode.'.join(given)} are both set; give one of them.")
    return given[0] if given else "max_psnr_loss"


def choose_step(encode_config: dict, rc: RateControl, raw_bytes: int, decoder_bytes: int) -> dict:
    """The relative step and what rate control expects of it."""
    cfg = encode_config
    mode = rate_mode(cfg)
    float_psnr = rc.float32_psnr()
    if mode == "step":
        s = float(cfg["step"])
    elif mode == "target_ratio":
        budget = raw_bytes / cfg["target_ratio"] - decoder_bytes
        s = 1 / _bisect(lambda inv: rc.measure(1 / inv)[0] <= budget, 1 / S_MAX, 1 / S_MIN)
        if rc.measure(s)[0] > budget:
            log.warning("encode: ratio %.1f:1 is out of reach (the decoder's weights alone are %d bytes); "
                        "using the largest step", cfg["target_ratio"], decoder_bytes)  # fmt: skip
    else:
        floor = cfg["target_psnr"] if mode == "target_psnr" else float_psnr - cfg["max_psnr_loss"]
        s = _bisect(lambda s: rc.measure(s)[1] >= floor)
        if rc.measure(s)[1] < floor:
            log.warning("encode: PSNR %.2f dB is out of reach (float32 latents give %.2f on the sample); "
                        "using the smallest step", floor, float_psnr)  # fmt: skip
    est_bytes, psnr = rc.measure(s)
    return {
        "mode": mode,
        "target": None if mode == "step" else (cfg[mode] if mode != "max_psnr_loss" else cfg["max_psnr_loss"]),
        "relative_step": s,
        "steps": [float(v) for v in rc.steps(s)],
        "channel_std": [float(v) for v in rc.std],
        "dtype": rc.dtype(s).name,
        "sample_psnr": psnr,
        "sample_psnr_float32": float_psnr,
        "estimated_latent_bytes": est_bytes,
        "estimated_ratio": raw_bytes / (est_bytes + decoder_bytes),
    }
