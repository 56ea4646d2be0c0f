"""Error metrics of a reconstruction against its reference: MSE, PSNR (the paper's, MAX = 1,
and SZ's over the volume's own range), max error, SSIM. Every stage and bench uses these."""

from __future__ import annotations

import math

import numpy as np

#: a volume's PSNR counts in a mean over volumes as at most this many dB, and an exact volume (MSE 0,
#: PSNR infinite) as this: a mean that left exact volumes out scored a method that was exact on a
#: variable by its other variables alone (a mostly empty variable coded exactly beside a noisy one:
#: the store's mean 53.69 dB, the Haar wavelet's 112.37 with errors on both, the store nearer the
#: data on each). The plan's sample PSNR counted them so already.
PSNR_CEILING = 200.0


def mean_psnr(values) -> float | None:
    """The mean of per-volume PSNRs (dB), each at most :data:`PSNR_CEILING` (an exact volume's
    infinite one counted as the ceiling); None where there are none, or every volume is exact."""
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if not v.size or np.isinf(v).all():
        return None
    return float(np.minimum(v, PSNR_CEILING).mean())


def psnr(mse: float, peak: float = 1.0) -> float:
    """10 log10(peak^2 / MSE) in dB; infinite for an exact reconstruction."""
    return math.inf if mse <= 0 else 10.0 * math.log10(peak**2 / mse)


def ssim(reference: np.ndarray, reconstruction: np.ndarray, window: int = 7, data_range: float = 1.0,
         known: np.ndarray | None = None) -> float:  # fmt: skip
    """Mean SSIM of the z-slices (Wang et al. 2004, as scikit-image: uniform window, sample covariance).

    Each (Y, X) slice is scored over every full ``window`` x ``window`` window and the
    slices' means are averaged. Slices smaller than the window use the largest odd window
    that fits. ``known``: where given, the voxels the source had a value at; the mean is then
    over the windows whose centre is one of them (a land mask's stand-ins are not scored as
    data; windows across a coast still see them), 1 where no window's is (nothing to score: no
    error, as :func:`error_metrics` has none).
    """
    ref, rec = np.asarray(reference), np.asarray(reconstruction)
    if ref.ndim == 2:
        ref, rec = ref[None], rec[None]
        known = None if known is None else np.asarray(known)[None]
    w = min(window, ref.shape[-2], ref.shape[-1])
    w -= 1 - w % 2
    # runs of slices, each slice scored on its own: the same means, in memory of a run, not the volume
    run = max(1, SSIM_RUN_VOXELS // max(1, ref.shape[-2] * ref.shape[-1]))
    if known is None or np.all(known):
        means = [_ssim_slices(ref[i : i + run], rec[i : i + run], w, data_range).mean(axis=(-2, -1))
                 for i in range(0, len(ref), run)]  # fmt: skip
        return float(np.concatenate(means).mean())
    h = w // 2  # a valid window's centre, from its corner
    centres = np.asarray(known, dtype=bool)[:, h : ref.shape[-2] - h, h : ref.shape[-1] - h]
    total, count = 0.0, int(centres.sum())
    if not count:
        return 1.0
    for i in range(0, len(ref), run):
        total += float(_ssim_slices(ref[i : i + run], rec[i : i + run], w, data_range)[centres[i : i + run]].sum())
    return total / count


#: voxels of the slices SSIM scores at once (its float64 temporaries: about ten of them)
SSIM_RUN_VOXELS = 1 << 20


def _ssim_slices(reference: np.ndarray, reconstruction: np.ndarray, w: int, data_range: float) -> np.ndarray:
    """The SSIM of every full window of each of the (n, Y, X) slices, window w: (n, Y - w + 1, X - w + 1)."""
    a = np.asarray(reference, dtype=np.float64)
    b = np.asarray(reconstruction, dtype=np.float64)
    n = w * w
    mean_a, mean_b = _box_sum(a, w) / n, _box_sum(b, w) / n
    cov = n / (n - 1) if n > 1 else 1.0
    var_a = cov * (_box_sum(a * a, w) / n - mean_a**2)
    var_b = cov * (_box_sum(b * b, w) / n - mean_b**2)
    cov_ab = cov * (_box_sum(a * b, w) / n - mean_a * mean_b)
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    return ((2 * mean_a * mean_b + c1) * (2 * cov_ab + c2)) / ((mean_a**2 + mean_b**2 + c1) * (var_a + var_b + c2))


def error_metrics(reference: np.ndarray, reconstruction: np.ndarray, span: float = 1.0,
                  ssim_window: int | None = None, known: np.ndarray | None = None) -> dict:  # fmt: skip
    """Errors of ``reconstruction`` against ``reference``, both normalised to [0, 1].

    ``span`` (the variable's max - min) gives the largest error in original units. ``known``:
    where given, the voxels the source had a value at (raw.zarr's mask 0): the errors are of
    those alone (a missing voxel's stored stand-in decodes as NaN, not as data; SSIM's mean is over
    the windows centred on one, :func:`ssim`); a volume with none known has no error.
    """
    ref = reference.astype(np.float64)
    diff = reconstruction.astype(np.float64) - ref
    if known is not None and not known.all():
        ref, diff = (ref[known], diff[known]) if known.any() else (np.zeros(1), np.zeros(1))
    mse = float(np.mean(diff**2))
    value_range = float(ref.max() - ref.min())
    max_abs = float(np.max(np.abs(diff)))
    out = {
        "mse": mse,
        "psnr": psnr(mse),
        "psnr_range": None if value_range == 0 else (math.inf if mse == 0 else
                                                     20 * math.log10(value_range) - 10 * math.log10(mse)),
        "nrmse": None if value_range == 0 else math.sqrt(mse) / value_range,
        "max_abs_error": max_abs,
        "max_abs_error_original": max_abs * float(span),
    }  # fmt: skip
    if ssim_window:
        out["ssim"] = ssim(reference, reconstruction, ssim_window, known=known)
    return out




def _box_sum(a: np.ndarray, w: int) -> np.ndarray:
    """Sums over every w x w window of the last two axes ('valid' windows only)."""
    c = np.cumsum(np.cumsum(a, axis=-2), axis=-1)
    c = np.pad(c, [(0, 0)] * (a.ndim - 2) + [(1, 0), (1, 0)])
    return c[..., w:, w:] - c[..., :-w, w:] - c[..., w:, :-w] + c[..., :-w, :-w]
