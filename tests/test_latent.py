import shutil

import numpy as np
import pytest
import torch
import zarr

from cvr.errors import CvrError
from cvr.latent import LatentStore, byte_accounting, decode
from cvr.models import build_model
from cvr.normalise import load_stats, ranges, to_unit
from cvr.slices import pad
from cvr.train import load_model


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
    assert store.attrs["format_version"] == 1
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
    with pytest.raises(CvrError, match=r"\.npy .* or \.zarr"):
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
