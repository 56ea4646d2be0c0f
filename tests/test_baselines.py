"""SZ3, ZFP and the wavelets behind one interface: bytes matched, errors measured right."""

import math

import numpy as np
import pytest

from cvr.codecs import SZ3Codec, WaveletCodec, ZFPCodec, build_baselines
from cvr.config import load
from cvr.metrics import score_codec
from cvr.quality import error_metrics, ssim

SHAPE = (32, 40, 48)


def analytic_volume() -> np.ndarray:
    """A smooth wave, a sharp-edged ball and a ramp, in [0, 1]."""
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n) for n in SHAPE), indexing="ij")
    ball = ((x - 0.4) ** 2 + (y - 0.5) ** 2 + (z - 0.6) ** 2 < 0.08).astype(np.float64)
    v = 0.35 + 0.25 * np.sin(7 * x) * np.cos(5 * y) + 0.3 * ball + 0.1 * z
    return v.astype(np.float32)


CODECS = [SZ3Codec(), ZFPCodec(), *[WaveletCodec(w, 3) for w in ["db1", "db2", "db3", "dmey", "bior2.4"]]]


@pytest.mark.parametrize("ratio", [16, 64])
@pytest.mark.parametrize("codec", CODECS, ids=lambda c: c.name)
def test_each_baseline_meets_the_bytes_and_its_psnr_is_what_numpy_says(codec, ratio):
    vol = analytic_volume()
    target = vol.nbytes // ratio
    blob = codec.compress(vol, target)
    assert 0.95 * target <= len(blob) <= target  # within 5 %, never over
    assert codec.counted_bytes(blob) == len(blob)
    rec = codec.decompress(blob)
    assert rec.shape == vol.shape and rec.dtype == np.float32
    mse = np.mean((rec.astype(np.float64) - vol.astype(np.float64)) ** 2)
    expected_psnr = 10 * np.log10(1.0 / mse)  # MAX = 1
    scored = score_codec(codec, vol, target, span=1.0, ssim_window=7)
    assert scored["psnr"] == pytest.approx(expected_psnr, rel=1e-9)
    assert scored["bytes"] == len(blob)
    assert 15 < expected_psnr < 150  # lossy, and not nonsense
    if ratio == 16:
        assert expected_psnr > 25


def test_sz3_and_zfp_keep_their_error_bound():
    vol = analytic_volume()
    for bound in (1e-2, 1e-3):
        rec = SZ3Codec().decompress(SZ3Codec().encode(vol, bound))
        assert np.abs(rec - vol).max() <= bound * (1 + 1e-6)
    zfp = ZFPCodec()
    rec = zfp.decompress(zfp.encode(vol, -7))  # tolerance 2**-7
    assert np.abs(rec - vol).max() <= 2**-7


def test_zfp_mixes_two_tolerances_to_fill_the_budget():
    vol = analytic_volume()
    zfp = ZFPCodec()
    coarse, fine = len(zfp.encode(vol, -6)), len(zfp.encode(vol, -7))
    target = (coarse + fine) // 2
    blob = zfp.compress(vol, target)
    assert coarse < len(blob) <= target
    assert np.abs(zfp.decompress(blob) - vol).max() <= 2**-6


def test_the_papers_wavelet_count_leaves_positions_out():
    vol = analytic_volume()
    target = vol.nbytes // 16
    paper = WaveletCodec("bior2.4", 3, count_positions=False)
    blob = paper.compress(vol, target)
    kept = target // 4
    assert paper.counted_bytes(blob) == 4 * kept  # values only: "6.25 % of coefficients"
    assert len(blob) > target  # the real file holds the positions too
    real = WaveletCodec("bior2.4", 3)
    assert error_metrics(vol, paper.decompress(blob))["psnr"] > error_metrics(vol, real.decompress(
        real.compress(vol, target)))["psnr"]  # fmt: skip


def test_metrics_definitions():
    rng = np.random.default_rng(0)
    ref = rng.uniform(0.2, 0.7, size=(4, 16, 16)).astype(np.float32)
    rec = (ref + rng.normal(0, 0.01, ref.shape)).astype(np.float32)
    m = error_metrics(ref, rec, span=250.0, ssim_window=7)
    mse = np.mean((rec.astype(np.float64) - ref) ** 2)
    value_range = float(ref.max() - ref.min())
    assert m["psnr_range"] == pytest.approx(20 * math.log10(value_range) - 10 * math.log10(mse))
    # SZ's PSNR in original units is the same number: the span cancels
    orig_ref, orig_rec = ref.astype(np.float64) * 250 + 3, rec.astype(np.float64) * 250 + 3
    orig_mse = np.mean((orig_rec - orig_ref) ** 2)
    assert m["psnr_range"] == pytest.approx(20 * math.log10(orig_ref.max() - orig_ref.min())
                                            - 10 * math.log10(orig_mse))  # fmt: skip
    assert m["nrmse"] == pytest.approx(math.sqrt(mse) / value_range)
    assert m["max_abs_error_original"] == pytest.approx(250 * np.abs(rec.astype(np.float64) - ref).max())


def _ssim_by_loops(a, b, w=7):
    """SSIM of one 2D image, window by window, the textbook way."""
    c1, c2 = 0.01**2, 0.03**2
    values = []
    for i in range(a.shape[0] - w + 1):
        for j in range(a.shape[1] - w + 1):
            x, y = a[i : i + w, j : j + w].ravel(), b[i : i + w, j : j + w].ravel()
            mx, my = x.mean(), y.mean()
            vx, vy = x.var(ddof=1), y.var(ddof=1)
            cxy = ((x - mx) * (y - my)).sum() / (x.size - 1)
            values.append(((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2)))
    return np.mean(values)


def test_ssim_matches_a_window_by_window_computation():
    rng = np.random.default_rng(1)
    a = rng.uniform(size=(3, 12, 15))
    b = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1)
    expected = np.mean([_ssim_by_loops(a[s], b[s]) for s in range(3)])
    assert ssim(a, b) == pytest.approx(expected, rel=1e-10)
    assert ssim(a, a) == pytest.approx(1.0)



def _windows_by_loops(a, b, w=7):
    """Every window's SSIM of one 2D image, by its centre, the textbook way."""
    h = w // 2
    return {(i + h, j + h): _ssim_by_loops(a[i : i + w, j : j + w], b[i : i + w, j : j + w], w)
            for i in range(a.shape[0] - w + 1) for j in range(a.shape[1] - w + 1)}  # fmt: skip


def test_ssim_of_a_masked_volume_is_the_mean_over_the_windows_centred_on_known_voxels():
    """A land block whose stand-ins decode badly: SSIM over the known voxels' windows alone (the
    textbook mean of those windows, pooled over slices), not dragged down by the land's own, nor
    by a run boundary; every voxel known is the unmasked SSIM; none known scores 1, no error."""
    from cvr import quality

    rng = np.random.default_rng(3)
    a = rng.uniform(size=(3, 14, 16))
    b = np.clip(a + rng.normal(0, 0.05, a.shape), 0, 1)
    known = np.ones(a.shape, bool)
    known[:, :8, :9] = False
    b[~known] = rng.uniform(size=int((~known).sum()))  # the land's stand-ins, nothing like the data
    found = [v for s in range(3) for (i, j), v in _windows_by_loops(a[s], b[s]).items() if known[s, i, j]]
    assert ssim(a, b, known=known) == pytest.approx(np.mean(found), rel=1e-10)
    assert ssim(a, b, known=known) > ssim(a, b) + 0.05
    assert ssim(a, b, known=np.ones(a.shape, bool)) == ssim(a, b)
    assert ssim(a, b, known=np.zeros(a.shape, bool)) == 1.0
    old = quality.SSIM_RUN_VOXELS
    try:
        quality.SSIM_RUN_VOXELS = 14 * 16  # one slice a run
        assert ssim(a, b, known=known) == pytest.approx(np.mean(found), rel=1e-10)
    finally:
        quality.SSIM_RUN_VOXELS = old
    scored = quality.error_metrics(a, b, ssim_window=7, known=known)
    assert scored["ssim"] == ssim(a, b, known=known)

def test_ssim_in_runs_of_slices_is_the_whole_volume_s_and_holds_one_run_in_memory(monkeypatch):
    """SSIM scores runs of slices (bounded float64 temporaries: the 4 GB run's metrics peaked at
    4.7 GB when it scored whole 256^3 volumes at once), each slice on its own: the same value."""
    import tracemalloc

    from cvr import quality

    rng = np.random.default_rng(2)
    a = rng.uniform(size=(24, 40, 48)).astype(np.float32)
    b = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1).astype(np.float32)
    whole = ssim(a, b)
    monkeypatch.setattr(quality, "SSIM_RUN_VOXELS", 40 * 48 * 3)
    tracemalloc.start()
    try:
        runs = ssim(a, b)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert runs == whole
    assert peak < 3 * a.nbytes  # a run's temporaries, not ten float64 copies of the volume


def test_the_config_names_the_baselines():
    cfg = load({"metrics": {"baselines": ["zfp"], "wavelets": ["db2"], "paper_wavelet_rows": False}})
    assert [c.name for c in build_baselines(cfg["metrics"])] == ["zfp", "db2"]
    default = load({})
    names = [c.name for c in build_baselines(default["metrics"])]
    assert names[:3] == ["sz3", "sperr", "zfp"] and "bior2.4-paper" in names


def test_sperr_fills_its_budget_and_its_point_wise_mode_keeps_the_bound():
    from cvr.codecs.sperr import SPERRCodec, sperr_compress, sperr_decompress

    vol = analytic_volume()
    sperr = SPERRCodec()
    for ratio in (8, 64):
        budget = vol.nbytes // ratio
        blob = sperr.compress(vol, budget)
        assert 0.97 * budget <= len(blob) <= budget
        back = sperr.decompress(blob)
        assert back.shape == vol.shape and back.dtype == np.float32
        # a wavelet coder: the sharp ball rings
        assert 10 * np.log10(1 / np.mean((back - vol) ** 2)) > {8: 45, 64: 20}[ratio]
    # SPERR keeps the bound in float64, then rounds its values to float32 (half a unit in the last
    # place more, at most); cvr's stores check every stream against the bound itself (cvr.codecs.bases)
    rounding = float(np.spacing(np.float32(np.abs(vol).max()))) / 2
    for bound in (1e-2, 1e-4):
        back = sperr_decompress(sperr_compress(vol, absolute=bound), vol.shape)
        assert np.abs(back.astype(np.float64) - vol).max() <= bound + rounding


def _sperr_stream(volume: np.ndarray, swap: bool, **mode) -> bytes:
    """The filter's chunk of ``volume``, with or without its rank order swap (cvr's before it swapped)."""
    import io

    import h5py
    import hdf5plugin

    with h5py.File(io.BytesIO(), "w") as f:
        dset = f.create_dataset("v", data=volume, chunks=volume.shape, **hdf5plugin.Sperr(**mode, swap=swap))
        return bytes(dset.id.read_direct_chunk((0,) * volume.ndim)[1])


def test_sperr_codes_a_volume_that_is_not_a_cube_as_well_in_any_axis_order():
    """SPERR's first dimension is its fastest: without the filter's swap, a 16 x 48 x 64 volume
    was coded scrambled (22.3 to 27.2 dB here by axis order, against 33.7 to 34.1)."""
    from cvr.codecs.sperr import sperr_compress, sperr_decompress
    from tests.test_bases import smooth

    field = smooth(shape=(16, 48, 64))
    psnrs = []
    for order in [(0, 1, 2), (2, 1, 0), (1, 2, 0)]:
        vol = np.ascontiguousarray(field.transpose(order))
        back = sperr_decompress(sperr_compress(vol, rate=0.5), vol.shape)
        psnrs.append(10 * np.log10(1 / np.mean((back.astype(np.float64) - vol) ** 2)))
    assert max(psnrs) - min(psnrs) < 1.0 and min(psnrs) > 30, psnrs


def test_sperr_streams_decode_as_hdf5_reads_them_with_and_without_the_swap():
    """cvr decodes SPERR's stream with SPERR's C function (no HDF5 file, no lock); the values are
    the filter's own, for streams coded in either axis order, and a stream of another shape is refused."""
    import io

    import h5py
    import hdf5plugin

    from cvr.codecs import sperr

    rng = np.random.default_rng(3)
    vol = np.cumsum(np.cumsum(rng.normal(size=(6, 20, 36)), 0), 2).astype(np.float32)
    for swap in (False, True):
        stream = _sperr_stream(vol, swap, rate=3.0)
        with h5py.File(io.BytesIO(), "w") as f:
            dset = f.create_dataset("v", shape=vol.shape, dtype="float32", chunks=vol.shape,
                                    **hdf5plugin.Sperr(rate=1.0, swap=swap))  # fmt: skip
            dset.id.write_direct_chunk((0, 0, 0), stream)
            hdf5 = dset[...]
        assert sperr._api() is not None
        assert np.array_equal(sperr.sperr_decompress(stream, vol.shape), hdf5)
        with pytest.raises(ValueError, match="shape"):
            sperr.sperr_decompress(stream, (6, 36, 21))
