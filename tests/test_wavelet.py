import warnings

import numpy as np
import pytest
import pywt

from cvr.codecs import WaveletCodec
from cvr.codecs.wavelet import PAPER_WAVELETS
from cvr.errors import CvrError


def analytic_volume(shape=(16, 24, 32)):
    z, y, x = np.meshgrid(*[np.linspace(0, 1, n) for n in shape], indexing="ij")
    ball = ((x - 0.5) ** 2 + (y - 0.4) ** 2 + (z - 0.6) ** 2 < 0.09).astype(np.float32)
    return (0.5 * ball + 0.3 * np.sin(6 * x) * np.cos(4 * y) + 0.25).astype(np.float32)


@pytest.mark.parametrize("wavelet", list(PAPER_WAVELETS))
def test_keeping_every_coefficient_reconstructs(wavelet):
    vol = analytic_volume()
    codec = WaveletCodec(wavelet, level=2)
    blob = codec.compress(vol, budget_bytes=10 * vol.nbytes)
    rec = codec.decompress(blob)
    if wavelet == "dmey":
        # 62-tap filters on 16-voxel axes wrap around: not exactly invertible, but the
        # floor this sets is far above any compressed PSNR
        assert 10 * np.log10(1 / np.mean((rec - vol) ** 2)) > 50
    else:
        assert np.allclose(rec, vol, atol=1e-5)


@pytest.mark.parametrize("wavelet", list(PAPER_WAVELETS))
@pytest.mark.parametrize("ratio", [8, 14.28, 40])
def test_bytes_meet_the_budget_and_psnr_is_what_it_says(wavelet, ratio):
    vol = analytic_volume()
    budget = int(vol.nbytes / ratio)
    codec = WaveletCodec(wavelet, level=3)
    blob = codec.compress(vol, budget)
    assert budget - 12 <= len(blob) <= budget
    rec = codec.decompress(blob)
    # independently: keep the same number of largest coefficients by hand
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        coeffs = pywt.wavedecn(vol.astype(np.float64), wavelet, mode="periodization", level=3)
    arr, slices, shapes = pywt.ravel_coeffs(coeffs)
    n_total = arr.size
    header = 2 + int.from_bytes(blob[:2], "little")
    payload = len(blob) - header
    n_kept = next(n for n in range(n_total, -1, -1) if 4 * n + min(4 * n, (n_total + 7) // 8) == payload)
    keep = np.argsort(-np.abs(arr), kind="stable")[:n_kept]
    sparse = np.zeros_like(arr)
    sparse[keep] = arr[keep].astype(np.float32)
    expected = pywt.waverecn(
        pywt.unravel_coeffs(sparse, slices, shapes, output_format="wavedecn"), wavelet, mode="periodization"
    )
    mse = np.mean((rec.astype(np.float64) - vol) ** 2)
    assert mse == pytest.approx(np.mean((expected - vol) ** 2), rel=1e-4)
    assert 0 < mse < np.var(vol)


def test_bior24_is_the_9_3_pair():
    w = pywt.Wavelet("bior2.4")
    assert np.count_nonzero(w.dec_lo) == 9
    assert np.count_nonzero(w.rec_lo) == 3


def test_positions_are_paid_for():
    vol = analytic_volume()
    codec = WaveletCodec("db2", level=3)
    small = codec.compress(vol, 2000)
    # fewer than 2000 / 4 values fit: positions take their share of the bytes
    assert codec.kept_for_budget(vol.shape, vol.size, 2000) < 2000 // 4 - 20
    assert len(small) <= 2000


def test_unknown_wavelet():
    with pytest.raises(CvrError, match="unknown discrete wavelet"):
        WaveletCodec("db99")
