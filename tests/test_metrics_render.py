import csv
import json
import math

import numpy as np
import pytest
import zarr
from PIL import Image

from cvr.codecs import AUTOENCODER
from cvr.formats.stats import load_stats, ranges, to_unit
from cvr.metrics import compute_curve, compute_metrics
from cvr.quality import PSNR_CEILING
from cvr.render import comparison, previews
from cvr.report import write_report


def test_metrics_render_and_report(pipeline):
    cfg, d = pipeline["config"], pipeline["dir"]
    summary = compute_metrics(cfg, d / "raw.zarr", d / "stats.json", d / "latent.zarr", d / "metrics")
    with open(d / "metrics" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    methods = {r["method"] for r in rows}
    wavelets = ["db1", "db2", "db3", "dmey", "bior2.4"]
    assert methods == {AUTOENCODER, "sz3", "sperr", "zfp", *wavelets, *[f"{w}-paper" for w in wavelets]}
    assert len(rows) == 3 * 2 * 14
    budget = summary["budget_bytes_per_volume"]
    n = 16 * 24 * 32
    every_coefficient = 4 * n + (n + 7) // 8  # values + a bitmap of positions
    for r in rows:
        assert float(r["bytes"]) <= budget + 1
        if r["method"] in ("sz3", "sperr", "zfp"):  # the search fills the budget, unless near-lossless needs less
            assert float(r["bytes"]) >= 0.95 * budget or float(r["psnr"]) > 100, r
        elif r["method"].endswith("-paper"):  # values only: 4 bytes per kept coefficient
            assert float(r["bytes"]) == 4 * min(budget // 4, n)
        elif r["method"] != AUTOENCODER:  # a wavelet fills the budget unless it keeps every coefficient
            assert float(r["bytes"]) >= min(budget - 64, every_coefficient - 64)
        if float(r["mse"]) == 0:  # lossless at this budget
            assert float(r["psnr"]) == math.inf
        else:
            assert math.isclose(float(r["psnr"]), 10 * math.log10(1 / float(r["mse"])), rel_tol=1e-9)
        assert 0 < float(r["ssim"]) <= 1 and float(r["decompress_mvox_s"]) > 0
        assert math.isclose(float(r["bits_per_value"]), 8 * float(r["bytes"]) / n, rel_tol=1e-9)
    # the autoencoder's row agrees with an independent decode
    stats = load_stats(d / "stats.json")
    vmin, span = ranges(stats)
    raw = zarr.open_group(d / "raw.zarr", mode="r")["data"]
    from cvr.formats.latent import LatentStore

    store = LatentStore(d / "latent.zarr", device="cpu")
    truth = to_unit(raw[1, 0], vmin[0], span[0])
    mine = to_unit(store.decode_volume(1, 0), vmin[0], span[0])
    row = next(r for r in rows if r["method"] == AUTOENCODER and r["timestep"] == "1"
               and r["variable"] == stats["variables"][0]["name"])  # fmt: skip
    assert math.isclose(float(row["mse"]), float(np.mean((mine.astype(np.float64) - truth) ** 2)), rel_tol=1e-6)
    saved = json.loads((d / "metrics" / "summary.json").read_text())
    assert saved["best_wavelet"] in wavelets and saved["best_baseline"] in ["sz3", "sperr", "zfp", *wavelets]
    for m in saved["methods"]:
        per_volume = [float(r["psnr"]) for r in rows if r["method"] == m["method"]]
        if all(map(math.isinf, per_volume)):
            assert m["mean_psnr"] is None  # exact everywhere
            continue
        # an exact volume counts at the ceiling, not left out (cvr.quality.mean_psnr)
        assert m["mean_psnr"] == pytest.approx(np.mean(np.minimum(per_volume, PSNR_CEILING)))
        means = list(m["mean_psnr_per_variable"].values())
        if None not in means:  # as many volumes a variable: the mean of the variables' means
            assert np.mean(means) == pytest.approx(m["mean_psnr"])

    written = previews(cfg, d / "latent.zarr", d / "previews")
    assert [p.name for p in written] == ["t0000_C3S.png", "t0002_C3S.png"]
    with Image.open(written[0]) as png:
        image = np.asarray(png)
    assert image.shape == (48, 48, 3)
    assert image.std() > 1  # something was drawn
    comparison(cfg, d / "raw.zarr", d / "stats.json", d / "latent.zarr",
               d / "metrics" / "summary.json", d / "comparison.png")  # fmt: skip
    with Image.open(d / "comparison.png") as png:
        assert png.size[0] > 600
    curve = compute_curve(cfg, d / "raw.zarr", d / "stats.json", d / "latent.zarr", d / "metrics")
    assert curve["timesteps"] == [0, 1, 2]
    for method in ["sz3", "sperr", "zfp", *wavelets]:
        pts = sorted((p["target_ratio"], p["ratio"], p["mean_psnr"]) for p in curve["points"] if p["method"] == method)
        assert [p[0] for p in pts] == [8, 16, 32, 64, 128, 256]
        # the target is met where the volume (12,288 voxels) is not too small for the codec's own overhead
        assert all(p[1] >= 0.95 * p[0] for p in pts if p[0] <= 32)
        assert [p[1] for p in pts] == sorted(p[1] for p in pts)
        assert pts[0][2] > pts[-1][2]  # fewer bytes, lower PSNR
    assert [p["method"] for p in curve["points"]].count(AUTOENCODER) == 1
    assert (d / "metrics" / "rate_distortion.png").stat().st_size > 10_000
    report = write_report(d, d / "report.html").read_text()
    assert "Daubechies1" in report and "ratio without them" in report and "per variable" in report
    assert "SZ3" in report and "ZFP" in report and "paper's count" in report and "Rate-distortion" in report
    assert report.count("<img") >= 6
    # every figure's data, linked for re-plotting, relative to the report
    for data in ("metrics/metrics.csv", "metrics/summary.json", "metrics/rate_distortion.csv", "model/train_log.csv"):
        assert f"href='{data}'" in report and (d / data).is_file()
    # a baseline given the bytes it left unspent (cvr.metrics._rebalanced) is said so, by its label
    from cvr.report import _quality_tables

    given = {**saved, "unspent_bytes_given": {"sz3": {"volumes": 3, "budget": 1234}}}
    text = "".join(_quality_tables(given))
    assert "left unspent" in text and "SZ3 (3 volumes at 1,234 B)" in text
    assert "left unspent" not in "".join(_quality_tables({**saved, "unspent_bytes_given": {}}))


def test_a_mean_psnr_counts_an_exact_volume_at_the_ceiling_not_leaving_it_out():
    """A method exact on a variable (a mostly empty one) beside another's errors is scored on both:
    left out, its mean was its noisy variable's alone, below a method with errors on both that it
    is nearer the data than on each (the case that had ranked the Haar wavelet first)."""
    from cvr.quality import mean_psnr

    exact_and_noisy, haar = [math.inf, 53.7], [183.8, 41.0]
    assert mean_psnr(exact_and_noisy) == pytest.approx((PSNR_CEILING + 53.7) / 2)
    assert mean_psnr(exact_and_noisy) > mean_psnr(haar)
    assert mean_psnr([250.0, 50.0]) == pytest.approx((PSNR_CEILING + 50.0) / 2)  # at most the ceiling
    assert mean_psnr([math.inf, math.inf]) is None and mean_psnr([]) is None  # exact everywhere: no figure



def test_errors_are_of_the_voxels_the_source_had_a_value_at():
    """A masked region (land) whose stand-in came back far off does not count, the known voxels'
    errors are numpy's; no known voxel, no error; every voxel known is the plain figure."""
    from cvr.quality import error_metrics

    rng = np.random.default_rng(1)
    ref = rng.random((4, 6, 8))
    rec = ref + 0.01 * rng.standard_normal(ref.shape)
    known = np.ones(ref.shape, bool)
    known[:, :2] = False
    rec[~known] = 5.0  # the land's stand-in, far off
    got = error_metrics(ref, rec, 2.0, None, known)
    diff = (rec - ref)[known]
    assert got["mse"] == pytest.approx(np.mean(diff**2)) and got["max_abs_error"] == pytest.approx(np.abs(diff).max())
    assert got["max_abs_error_original"] == pytest.approx(2 * np.abs(diff).max())
    assert error_metrics(ref, rec)["max_abs_error"] > 3.9  # unmasked: the land counted
    assert error_metrics(ref, rec, known=np.zeros(ref.shape, bool))["mse"] == 0.0
    assert error_metrics(ref, rec, known=np.ones(ref.shape, bool)) == error_metrics(ref, rec)
