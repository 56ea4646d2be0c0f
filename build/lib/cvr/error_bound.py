"""Error-bounded mode: the autoencoder predicts, an SZ-style quantizer bounds the residual.

For a bound e (original units) the residual r = x - p of the original x against the
decoded prediction p is quantized to q = round(r / 2e'), e' = e (1 - margin), so that
p + 2e' q is within e' of x. Every voxel is then checked, in the float32 arithmetic the
decoder uses: where the check fails, or q does not fit int16, the voxel is marked with the
code -32768 and its exact value stored (the "unpredictable" data of SZ). So every decoded
value is within e' of the original by construction, and the encoder verifies it before it
writes. The margin covers the last bits by which a decoder on another device or thread
count may compute p differently.
"""

from __future__ import annotations

import numpy as np

from cvr.errors import CvrError

ESCAPE = int(np.iinfo(np.int16).min)
LIMIT = int(np.iinfo(np.int16).max)
MARGIN = 0.01


def bounds(encode_config: dict, vmin: np.ndarray, vmax: np.ndarray) -> np.ndarray | None:
    """Per-variable bound in original units, or None outside error-bounded mode."""
    e = encode_config["max_abs_error"]
    if e is None:
        return None
    if encode_config["error_bound"] == "relative":
        return (float(e) * (vmax.astype(np.float64) - vmin.astype(np.float64))).astype(np.float64)
    return np.full(len(vmin), float(e), dtype=np.float64)


def against_raw(requested: np.ndarray | None, rounding: np.ndarray, where) -> np.ndarray | None:
    """The bound to hold against raw.zarr so that ``requested`` holds against the source files:
    the requested bound less what float32 rounding already moved a value. Refused where the
    rounding alone reaches the bound."""
    if requested is None:
        return None
    for v, (b, r) in enumerate(zip(requested, rounding, strict=True)):
        if r >= b:
            raise CvrError(f"{where}: variable {v} lost up to {r:.6g} when its source values were rounded to "
                           f"float32, which reaches the error bound {b:.6g}; the bound cannot hold against the "
                           "source files: loosen encode.max_abs_error, or shift the data nearer zero before "
                           "ingest.")  # fmt: skip
    return requested - rounding


def reconstruct(prediction: np.ndarray, codes: np.ndarray, step: float, outliers: np.ndarray) -> np.ndarray:
    """prediction + step * codes in float32, the marked voxels replaced by their exact values."""
    out = (prediction + codes.astype(np.float32) * np.float32(step)).astype(np.float32)
    marked = codes == ESCAPE
    if marked.any():
        out[marked] = outliers
    return out


def step_of(bound: float) -> float:
    return 2.0 * bound * (1.0 - MARGIN)


def encode_residual(original: np.ndarray, prediction: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """(int16 codes, exact values of the marked voxels in C order) for one volume, verified."""
    x = original.astype(np.float64)
    step = step_of(bound)
    inner = bound * (1.0 - MARGIN)
    r = x - prediction.astype(np.float64)
    q = np.rint(r / step) if step > 0 else np.zeros_like(r)
    fits = np.abs(q) <= LIMIT
    codes = np.where(fits, q, 0).astype(np.int16)
    recon = (prediction + codes.astype(np.float32) * np.float32(step)).astype(np.float32)
    bad = ~fits | (np.abs(x - recon.astype(np.float64)) > inner)
    codes[bad] = ESCAPE
    outliers = original[bad].astype(np.float32)
    final = reconstruct(prediction, codes, step, outliers)
    worst = float(np.max(np.abs(final.astype(np.float64) - x))) if x.size else 0.0
    if worst > inner:  # cannot happen by construction; the check is the guarantee
        raise CvrError(f"error-bounded encode: a value is {worst:.3g} off, beyond the bound {inner:.3g}.")
    return codes, outliers
