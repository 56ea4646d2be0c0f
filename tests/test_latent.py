import shutil

import numpy as np
import pytest
import torch
import zarr

from cvr.decode import decode
from cvr.errors import CvrError
from cvr.formats.latent import FORMAT_VERSION, LatentStore, byte_accounting
from cvr.formats.stats import load_stats, ranges, to_unit
from cvr.models import build_model
from cvr.models.io import load_model
from cvr.slices import pad


def test_ratio_without_decoder_is_exactly_16_on_multiples_of_8():
    model = build_model("jain2017")
    n = sum(p.numel() for p in model.decoder.parameters())
    shape = (5, 3, 12, 40, 64)
    latent_shape = (5, 3, 12, 4, 5, 8)
    b = byte_accounting(shape, latent_shape, n, 0)
    assert b["ratio_without_decoder"] == 16.0
    assert b["ratio_with_decoder"] == pytest.approx(b["raw_bytes"] / (b["latent_bytes"] + 4 * n))


def test_store_holds_latents_decoder_and_accounting(pipeline):
    store = zarr.open_group(pipeline["dir"] / "latent.zarr", mode="r")
    t, k, z, y, x = 3, 2, 16, 24, 32
    assert store["latent"].shape == (t, k, z, 4, y // 8, x // 8)
    b = store.attrs["bytes"]
    assert b == pipeline["bytes"]
    assert b["ratio_without_decoder"] == 16.0
    assert b["decoder_parameters"] == 135_961
    assert b["ratio_with_decoder"] == pytest.approx(t * k * z * y * x * 4 / (b["latent_bytes"] + 4 * 135_961))
    assert store.attrs["format_version"] == FORMAT_VERSION
    assert store.attrs["shape"] == [t, k, z, y, x]


def test_decode_needs_only_the_latent_store(pipeline, tmp_path):
    alone = tmp_path / "elsewhere" / "latent.zarr"
    shutil.copytree(pipeline["dir"] / "latent.zarr", alone)
    out = decode(alone, tmp_path / "t1.npy", timestep=1, device="cpu")
    volume = np.load(out)
    assert volume.shape == (2, 16, 24, 32)
    reference = LatentStore(pipeline["dir"] / "latent.zarr", device="cpu").decode_timestep(1)
    assert np.array_equal(volume, reference)
    everything = decode(alone, tmp_path / "all.zarr", device="cpu")
    data = zarr.open_group(everything, mode="r")["data"]
    assert data.shape == (3, 2, 16, 24, 32)
    assert np.array_equal(data[1], volume)


def test_decoded_values_are_in_original_units(pipeline):
    stats = load_stats(pipeline["dir"] / "stats.json")
    raw = zarr.open_group(pipeline["dir"] / "raw.zarr", mode="r")["data"]
    store = LatentStore(pipeline["dir"] / "latent.zarr", device="cpu")
    model, _ = load_model(pipeline["dir"] / "model" / "model.pt")
    vmin, span = ranges(stats)
    for k in range(2):
        decoded = store.decode_volume(2, k)
        assert decoded.min() >= vmin[k] - 1e-4 and decoded.max() <= vmin[k] + span[k] + 1e-4
        unit = store.decode_volume(2, k, "unit")
        assert np.allclose(to_unit(decoded, vmin[k], span[k]), unit, atol=1e-5)
        # decoding the store equals running the trained autoencoder on the padded slices
        truth = pad(to_unit(raw[2, k], vmin[k], span[k]), 8)
        with torch.no_grad():
            direct = model(torch.from_numpy(truth[:, None])).numpy()[:, 0, :24, :32]
        assert np.allclose(unit, direct, atol=1e-5)


def test_decode_errors(pipeline, tmp_path):
    with pytest.raises(CvrError, match="one timestep"):
        decode(pipeline["dir"] / "latent.zarr", tmp_path / "x.npy")
    with pytest.raises(CvrError, match="outside"):
        decode(pipeline["dir"] / "latent.zarr", tmp_path / "x.npy", timestep=7)
    with pytest.raises(CvrError, match=r"extension must name its format: npy \(\.npy\), zarr \(\.zarr\)"):
        decode(pipeline["dir"] / "latent.zarr", tmp_path / "x.h5", timestep=0)
    with pytest.raises(CvrError, match="not a cvr latent store"):
        LatentStore(pipeline["dir"] / "raw.zarr")


def test_unknown_format_version_is_refused(pipeline, tmp_path):
    copy = tmp_path / "latent.zarr"
    shutil.copytree(pipeline["dir"] / "latent.zarr", copy)
    group = zarr.open_group(copy, mode="r+")
    group.attrs["format_version"] = 99
    with pytest.raises(CvrError, match="format version 99"):
        LatentStore(copy)


def _encode(pipeline, out, **encode_keys):
    from cvr.config import load
    from cvr.encode import encode

    d = pipeline["dir"]
    cfg = load({**pipeline["config"], "encode": {**pipeline["config"]["encode"], "latent": "quantized",
                                                 **encode_keys}})  # fmt: skip
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", out)
    return LatentStore(out, device="cpu")


def _mean_psnr(store, pipeline):
    stats = load_stats(pipeline["dir"] / "stats.json")
    raw = zarr.open_group(pipeline["dir"] / "raw.zarr", mode="r")["data"]
    vmin, span = ranges(stats)
    values = []
    for t in range(3):
        for k in range(2):
            ref = to_unit(raw[t, k], vmin[k], span[k]).astype(np.float64)
            rec = store.decode_volume(t, k, "unit")
            values.append(10 * np.log10(1 / np.mean((rec - ref) ** 2)))
    return float(np.mean(values))


def test_quantized_latents_are_integers_far_smaller_at_nearly_the_same_psnr(pipeline, tmp_path):
    quantized = _encode(pipeline, tmp_path / "q.zarr")
    floats = LatentStore(pipeline["dir"] / "latent.zarr", device="cpu")
    assert np.issubdtype(quantized.latent.dtype, np.integer)
    b = quantized.bytes
    chunk_files = [p for p in (tmp_path / "q.zarr" / "latent").rglob("*") if p.is_file() and p.name != "zarr.json"]
    assert b["latent_bytes"] == sum(p.stat().st_size for p in chunk_files)  # what the store holds
    assert b["latent_format"] == "quantized"
    assert b["float32_latent_bytes"] >= 3 * b["latent_bytes"]
    assert _mean_psnr(quantized, pipeline) >= _mean_psnr(floats, pipeline) - 0.3
    q = quantized.attrs["quantization"]
    assert q["mode"] == "max_psnr_loss" and q["achieved_ratio"] == pytest.approx(b["ratio_with_decoder"])
    # decoding multiplies the integers back by the per-channel steps
    codes = np.asarray(quantized.latent[1, 0][:2]).astype(np.float32) * np.array(q["steps"])[None, :, None, None]
    with torch.no_grad():
        direct = quantized.decoder(torch.from_numpy(codes.astype(np.float32))).numpy()[:, 0, :24, :32]
    assert np.allclose(quantized.decode_slices(1, 0, slice(0, 2)), direct, atol=1e-6)


def test_rate_control_meets_a_target_ratio_and_a_target_psnr(pipeline, tmp_path):
    from cvr.codecs.autoencoder.encoder import _sample
    from cvr.config import load
    from cvr.quantize import S_MAX, RateControl, choose_step
    from cvr.slices import groups

    d = pipeline["dir"]
    model, _ = load_model(d / "model" / "model.pt")
    raw = zarr.open_group(d / "raw.zarr", mode="r")["data"]
    vmin, span = ranges(load_stats(d / "stats.json"))
    cfg = load({**pipeline["config"], "encode": {"codec": "autoencoder", "latent": "quantized"}})
    sample = _sample(cfg, model, raw, vmin, span, 8, 32, "cpu", groups(2, joint=False))
    # the tiny dataset's decoder outweighs its data; rate control is asked as if there were 100x more volumes
    sample.n_volumes_total *= 100
    rc = RateControl(sample, model.decoder.eval(), "cpu", 24, 32, 19)
    raw_bytes, decoder_bytes = 100 * 3 * 2 * 16 * 24 * 32 * 4, 4 * 135_961
    for target in (30.0, 45.0):  # the decoder alone caps it at 54:1
        chosen = choose_step({**cfg["encode"], "target_ratio": target}, rc, raw_bytes, decoder_bytes)
        assert chosen["estimated_ratio"] >= target
        finer = rc.measure(chosen["relative_step"] * 0.9)[0]  # a finer step would not fit
        assert raw_bytes / (finer + decoder_bytes) < target * 1.02
    floats = rc.float32_psnr()
    chosen = choose_step({**cfg["encode"], "target_psnr": floats - 1.0}, rc, raw_bytes, decoder_bytes)
    assert chosen["sample_psnr"] >= floats - 1.0
    if chosen["relative_step"] < S_MAX:  # as coarse as the target allows (a 12-step model may allow any)
        assert rc.measure(chosen["relative_step"] * 1.2)[1] < floats - 0.95
    # the store's bytes are those the estimate promised when every volume is in the sample
    store = _encode(pipeline, tmp_path / "s.zarr", step=0.3)
    q = store.attrs["quantization"]
    assert q["achieved_latent_bytes"] == pytest.approx(q["estimated_latent_bytes"], rel=0.02)
    coarse = _encode(pipeline, tmp_path / "c.zarr", step=1.0)
    assert coarse.bytes["latent_bytes"] < store.bytes["latent_bytes"]


def test_two_rate_targets_are_refused(pipeline, tmp_path):
    with pytest.raises(CvrError, match=r"encode\.step and encode\.target_ratio"):
        _encode(pipeline, tmp_path / "x.zarr", step=0.1, target_ratio=20)
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.bf16
def test_bf16_decoding_is_close_to_fp32(needs_bf16, pipeline):
    fp32 = LatentStore(pipeline["dir"] / "latent.zarr", device="cpu")
    bf16 = LatentStore(pipeline["dir"] / "latent.zarr", device="cpu", precision="bf16")
    a, b = fp32.decode_volume(1, 0, "unit"), bf16.decode_volume(1, 0, "unit")
    assert not np.array_equal(a, b)  # it did run in bf16
    assert np.abs(a - b).max() < 0.02


def test_float16_decoder_weights_halve_their_bytes(pipeline, tmp_path):
    half = _encode(pipeline, tmp_path / "h.zarr", decoder_dtype="float16", step=0.1)
    full = _encode(pipeline, tmp_path / "f.zarr", step=0.1, decoder_dtype="float32")
    assert half.bytes["decoder_bytes"] * 2 == full.bytes["decoder_bytes"] == 4 * 135_961
    assert zarr.open_group(tmp_path / "h.zarr", mode="r")["decoder"]["0.weight"].dtype == np.float16
    assert np.abs(half.decode_volume(0, 0, "unit") - full.decode_volume(0, 0, "unit")).max() < 0.02
