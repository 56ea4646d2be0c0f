"""Error-bounded mode: every decoded voxel within the bound, whatever the data and the bound."""

import json
import subprocess
import sys

import numpy as np
import pytest
import zarr

from cvr import error_bound
from cvr.config import load
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.formats.stats import load_stats


def _encode(pipeline, out, **keys):
    d = pipeline["dir"]
    cfg = load({**pipeline["config"], "encode": {"codec": "autoencoder", "latent": "quantized", **keys}})
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", out)
    return LatentStore(out, device="cpu")


def _worst(store, raw, bounds):
    """The largest error over every voxel, as a fraction of each variable's bound."""
    t, k = raw.shape[:2]
    return max(float(np.max(np.abs(store.decode_volume(i, v).astype(np.float64) - raw[i, v]))) / bounds[v]
               for i in range(t) for v in range(k))  # fmt: skip


@pytest.mark.parametrize(("mode", "e"), [("relative", 1e-1), ("relative", 1e-2), ("relative", 1e-4),
                                         ("absolute", 0.05)])  # fmt: skip
def test_every_voxel_is_within_the_bound(pipeline, tmp_path, mode, e):
    raw = zarr.open_group(pipeline["dir"] / "raw.zarr", mode="r")["data"][:]
    store = _encode(pipeline, tmp_path / "eb.zarr", max_abs_error=e, error_bound=mode)
    stats = load_stats(pipeline["dir"] / "stats.json")
    spans = np.array([v["max"] - v["min"] for v in stats["variables"]])
    bounds = e * spans if mode == "relative" else np.full(len(spans), e)
    assert store.attrs["error_bound"]["per_variable"] == pytest.approx(list(bounds))
    assert _worst(store, raw, bounds) <= 1.0
    # slice by slice (as rendering decodes) gives the same values as the whole volume
    vol = store.decode_volume(1, 1)
    sl = store.decode_slices(1, 1, [3, 7, 8])
    assert np.allclose(sl, (vol[[3, 7, 8]] - stats["variables"][1]["min"]) / spans[1], atol=1e-6)
    b = store.bytes
    assert b["total_bytes"] == b["latent_bytes"] + b["residual_bytes"] + b["decoder_bytes"]


def test_a_bound_finer_than_the_model_stores_outliers_exactly(pipeline, tmp_path):
    raw = zarr.open_group(pipeline["dir"] / "raw.zarr", mode="r")["data"][:]
    # the synthetic fields hold values up to about 1: 1e-9 is below float32's resolution there
    store = _encode(pipeline, tmp_path / "fine.zarr", max_abs_error=1e-9)
    assert store.attrs["error_bound"]["outliers"] > 0
    for i in range(raw.shape[0]):
        for v in range(raw.shape[1]):
            assert np.abs(store.decode_volume(i, v).astype(np.float64) - raw[i, v]).max() <= 1e-9
    # slices in any order, progressive passes and reduced resolution find the same exact values
    full = store.decode_volume(1, 0, units="unit")
    assert np.array_equal(store.decode_slices(1, 0, [9, 2, 5]), full[[9, 2, 5]])
    *_, (stride, last) = store.decode_progressive(1, 0)
    assert stride == 1 and np.array_equal(last, full)
    np.testing.assert_allclose(store.decode_at(1, 0, 2), full[::2].reshape(8, 12, 2, 16, 2).mean(axis=(2, 4)),
                               atol=1e-6)  # fmt: skip


def test_the_bound_holds_when_another_process_decodes_with_other_threads(pipeline, tmp_path):
    e = 1e-3
    _encode(pipeline, tmp_path / "eb.zarr", max_abs_error=e, error_bound="relative")
    out = tmp_path / "decoded.zarr"
    env = {"OMP_NUM_THREADS": "2", "PATH": "/usr/bin:/bin"}
    subprocess.run([sys.executable, "-c", "import torch, sys; torch.set_num_threads(2); from cvr.cli import main; "
                    f"sys.exit(main(['decode', {str(tmp_path / 'eb.zarr')!r}, '--out', {str(out)!r}]))"],
                   check=True, capture_output=True, env=env)  # fmt: skip
    decoded = zarr.open_group(out, mode="r")["data"][:]
    raw = zarr.open_group(pipeline["dir"] / "raw.zarr", mode="r")["data"][:]
    stats = json.loads((pipeline["dir"] / "stats.json").read_text())
    for v, s in enumerate(stats["variables"]):
        assert np.abs(decoded[:, v].astype(np.float64) - raw[:, v]).max() <= e * (s["max"] - s["min"])


@pytest.mark.parametrize("bound", [1e-6, 1e-3, 0.3, 0.0])
def test_the_residual_quantizer_on_sharp_edges(bound):
    rng = np.random.default_rng(3)
    x = np.where(rng.random((8, 16, 16)) > 0.5, 1.0, 0.0).astype(np.float32)  # edges everywhere
    x += rng.normal(0, 1e-3, x.shape).astype(np.float32)
    prediction = np.clip(x + rng.normal(0, 0.2, x.shape), 0, 1).astype(np.float32)  # a poor predictor
    prediction[0] = 1e6  # one far from everything: codes beyond int16 become exact values
    codes, exact = error_bound.encode_residual(x, prediction, bound)
    out = error_bound.reconstruct(prediction, codes, error_bound.step_of(bound), exact)
    assert np.abs(out.astype(np.float64) - x).max() <= bound
    assert (codes == error_bound.ESCAPE).sum() == exact.size >= x[0].size * (bound < 1e5)


def test_an_error_bounded_store_decodes_in_fp32_whatever_is_asked(pipeline, tmp_path):
    import torch

    _encode(pipeline, tmp_path / "eb.zarr", max_abs_error=1e-3, error_bound="relative")
    store = LatentStore(tmp_path / "eb.zarr", device="cpu", precision="bf16")
    assert store.autocast == torch.float32
    raw = zarr.open_group(pipeline["dir"] / "raw.zarr", mode="r")["data"]
    spans = [v["max"] - v["min"] for v in load_stats(pipeline["dir"] / "stats.json")["variables"]]
    assert np.abs(store.decode_volume(0, 1).astype(np.float64) - raw[0, 1]).max() <= 1e-3 * spans[1]


def test_the_bound_holds_with_float16_decoder_weights(pipeline, tmp_path):
    raw = zarr.open_group(pipeline["dir"] / "raw.zarr", mode="r")["data"][:]
    store = _encode(pipeline, tmp_path / "eb16.zarr", max_abs_error=1e-3, error_bound="relative",
                    decoder_dtype="float16")  # fmt: skip
    spans = np.array([v["max"] - v["min"] for v in load_stats(pipeline["dir"] / "stats.json")["variables"]])
    assert _worst(store, raw, 1e-3 * spans) <= 1.0
    assert store.attrs["error_bound"]["outliers"] < raw.size // 100  # the prediction is the stored one
