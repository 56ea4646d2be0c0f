"""Joint coding: the K variables as the channels of one slice, one latent for all of them."""

import numpy as np
import pytest
import torch
import zarr

from cvr.encode import encode
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.formats.stats import load_stats, ranges, to_unit
from cvr.models import build_model
from cvr.models.io import load_model
from cvr.slices import pad
from cvr.train import train
from tests.conftest import tiny_config


@pytest.fixture(scope="module")
def joint(pipeline, tmp_path_factory):
    """A jointly coded model (8 latent channels for the 2 variables) trained on the session's data."""
    d = pipeline["dir"]
    root = tmp_path_factory.mktemp("joint")
    cfg = tiny_config(root, model={"preset": "shuffle", "joint": True, "latent_channels": 8})
    summary = train(cfg, d / "raw.zarr", d / "stats.json", root / "model")
    return {"config": cfg, "dir": d, "root": root, "train": summary}


@pytest.mark.parametrize("preset", ["jain2017", "shuffle", "block8", "shuffle4"])
def test_every_preset_codes_k_variables_as_channels(preset):
    model = build_model(preset, channels=3, latent_channels=6).eval()
    x = torch.rand(2, 3, 32, 48)
    latent = model.encode(x)
    assert latent.shape == (2, 6, 32 // model.downsample, 48 // model.downsample)
    assert model(x).shape == x.shape
    assert model.model_config() == {"preset": preset, "channels": 3, "latent_channels": 6}
    again = build_model(**model.model_config())
    assert [p.shape for p in again.parameters()] == [p.shape for p in model.parameters()]


def test_the_defaults_are_still_the_papers_table_1():
    paper = build_model("jain2017")
    assert paper.model_config() == {"preset": "jain2017"}
    assert sum(p.numel() for p in paper.decoder.parameters()) == 135_961
    assert sum(p.numel() for p in paper.encoder.parameters()) == 99_036


@pytest.mark.xdist_group("joint")  # with pytest -n: the model is trained on one worker, once
def test_a_joint_store_has_one_latent_group_and_decodes_every_variable(joint):
    out = joint["root"] / "latent.zarr"
    accounting = encode(joint["config"], joint["dir"] / "raw.zarr", joint["dir"] / "stats.json",
                        joint["root"] / "model" / "model.pt", out)  # fmt: skip
    group = zarr.open_group(out, mode="r")
    t, k, z, y, x = 3, 2, 16, 24, 32
    assert group["latent"].shape == (t, 1, z, 8, y // 8, x // 8)
    assert group["latent"].metadata.dimension_names[1] == "variable_group"
    # 8 latent channels for 2 variables: the values of 4 per variable, as the paper's
    assert accounting["ratio_without_decoder"] == 16.0
    store = LatentStore(out, device="cpu")
    model, _ = load_model(joint["root"] / "model" / "model.pt")
    stats = load_stats(joint["dir"] / "stats.json")
    vmin, span = ranges(stats)
    raw = zarr.open_group(joint["dir"] / "raw.zarr", mode="r")["data"]
    both = store.decode_timestep(1)
    assert both.shape == (k, z, y, x)
    inputs = np.stack([to_unit(raw[1, v], vmin[v], span[v]) for v in range(k)], axis=1)
    with torch.no_grad():
        direct = model(torch.from_numpy(pad(inputs, 8))).numpy()[..., :y, :x]
    for v in range(k):
        one = store.decode_volume(1, v)
        assert np.array_equal(one, both[v])  # one pass for all, or one variable at a time: the same
        expected = direct[:, v] * span[v] + vmin[v]
        np.testing.assert_allclose(one, expected, rtol=1e-5, atol=1e-5 * float(span[v]))
        assert np.array_equal(store.decode_slices(1, v, [3, 7]), store.decode_volume(1, v, units="unit")[[3, 7]])


@pytest.mark.xdist_group("joint")  # with pytest -n: the model is trained on one worker, once
def test_a_joint_store_keeps_an_error_bound_on_every_variable(joint):
    cfg = tiny_config(joint["root"], model=joint["config"]["model"],
                      encode={"latent": "quantized", "max_abs_error": 0.01, "error_bound": "relative"})  # fmt: skip
    out = joint["root"] / "bounded.zarr"
    encode(cfg, joint["dir"] / "raw.zarr", joint["dir"] / "stats.json", joint["root"] / "model" / "model.pt", out)
    store = LatentStore(out, device="cpu")
    raw = zarr.open_group(joint["dir"] / "raw.zarr", mode="r")["data"]
    stats = load_stats(joint["dir"] / "stats.json")
    for t in range(3):
        decoded = store.decode_timestep(t)
        for v in range(2):
            bound = 0.01 * (stats["variables"][v]["max"] - stats["variables"][v]["min"])
            assert np.abs(decoded[v].astype(np.float64) - raw[t, v]).max() <= bound


@pytest.mark.xdist_group("joint")  # with pytest -n: the model is trained on one worker, once
def test_a_joint_model_cannot_encode_data_with_another_number_of_variables(joint, tmp_path):
    model = build_model("shuffle", channels=3)
    path = tmp_path / "model.pt"
    torch.save({"model_config": model.model_config(), "state_dict": model.state_dict()}, path)
    with pytest.raises(CvrError, match=r"codes 3 variables jointly, but .*raw\.zarr has 2"):
        encode(joint["config"], joint["dir"] / "raw.zarr", joint["dir"] / "stats.json", path, tmp_path / "x.zarr")
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.xdist_group("joint")  # with pytest -n: the model is trained on one worker, once
def test_a_joint_store_reads_through_the_xarray_engine_as_cvr_decode(joint, tmp_path):
    import xarray as xr

    out = tmp_path / "joint.zarr"
    encode(joint["config"], joint["dir"] / "raw.zarr", joint["dir"] / "stats.json",
           joint["root"] / "model" / "model.pt", out)  # fmt: skip
    store = LatentStore(out, device="cpu")
    assert store.joint
    ds = xr.open_dataset(out, engine="cvr")
    for t in range(store.shape[0]):
        expected = store.decode_timestep(t)
        for k, name in enumerate(store.variables):
            assert np.array_equal(ds[name].isel(time=t).values, expected[k])
