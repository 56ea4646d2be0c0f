"""Scatter over blocks of timesteps: encode as one job per block, then a gather, gives the
same latent.zarr as one job, value for value."""

import numpy as np
import pytest
import zarr

from cvr.encode import encode, encode_block, encode_gather, encode_plan
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.parallel import block_timesteps
from tests.conftest import tiny_config


def arrays(path):
    """Every array of a store, by path, as NumPy."""
    group = zarr.open_group(path, mode="r")
    out = {}

    def walk(g, prefix):
        for name, member in g.members():
            if isinstance(member, zarr.Group):
                walk(member, f"{prefix}{name}/")
            else:
                out[f"{prefix}{name}"] = (member.dtype, np.asarray(member[...]))

    walk(group, "")
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_blocks_cover_every_timestep_once_in_order(n):
    parts = [block_timesteps(10, n, b) for b in range(n)]
    assert [t for p in parts for t in p] == list(range(10))
    sizes = [len(p) for p in parts if len(p)]
    assert max(sizes) - min(sizes) <= 1


@pytest.mark.parametrize("encode_section", [
    {"latent": "quantized"},
    {"latent": "quantized", "max_abs_error": 0.002, "error_bound": "relative"},
    {"latent": "float32"},
], ids=["quantized", "error-bounded", "float32"])  # fmt: skip
def test_four_blocks_give_the_arrays_of_one_job(pipeline, tmp_path, encode_section):
    d = pipeline["dir"]
    cfg = tiny_config(tmp_path, encode=encode_section, blocks=4)
    inputs = (d / "raw.zarr", d / "stats.json", d / "model" / "model.pt")
    encode(cfg, *inputs, tmp_path / "one.zarr")
    encode_plan(cfg, *inputs, tmp_path / "plan.json")
    parts = [encode_block(cfg, *inputs, tmp_path / "plan.json", b, tmp_path / f"block{b}.zarr") for b in range(4)]
    encode_gather(cfg, *inputs, tmp_path / "plan.json", parts, tmp_path / "gathered.zarr")
    one, gathered = arrays(tmp_path / "one.zarr"), arrays(tmp_path / "gathered.zarr")
    assert one.keys() == gathered.keys()
    for name, (dtype, values) in one.items():
        assert gathered[name][0] == dtype, name
        assert np.array_equal(gathered[name][1], values), name
    a, b = (zarr.open_group(tmp_path / p, mode="r").attrs.asdict() for p in ("one.zarr", "gathered.zarr"))
    assert a["bytes"] == b["bytes"] and a["quantization"] == b["quantization"]
    # and the gathered store decodes as a store of its own
    store, reference = (LatentStore(tmp_path / p, device="cpu") for p in ("gathered.zarr", "one.zarr"))
    assert np.array_equal(store.decode_volume(2, 1), reference.decode_volume(2, 1))


def test_a_gather_refuses_blocks_that_do_not_cover_the_timesteps(pipeline, tmp_path):
    d = pipeline["dir"]
    cfg = tiny_config(tmp_path, encode={"latent": "quantized"}, blocks=2)
    inputs = (d / "raw.zarr", d / "stats.json", d / "model" / "model.pt")
    encode_plan(cfg, *inputs, tmp_path / "plan.json")
    first = encode_block(cfg, *inputs, tmp_path / "plan.json", 0, tmp_path / "block0.zarr")
    with pytest.raises(CvrError, match=r"cover timesteps \[0, 1\], not 0\.\.2"):
        encode_gather(cfg, *inputs, tmp_path / "plan.json", [first], tmp_path / "latent.zarr")
    assert not (tmp_path / "latent.zarr").exists()
