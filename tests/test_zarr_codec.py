"""A store's streams through Zarr alone (format 10): each is a float32 array whose codec names
its base (cvr.codecs.zarr_codec), registered through cvr's entry points, so that ``zarr`` with
cvr installed, and not imported, decodes a store without a network to cvr's values."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.integrity import consolidate, seal, verify

GOLDEN = Path(__file__).resolve().parent / "golden"
V10 = GOLDEN / "latent_v10.zarr"

#: a plain Zarr reader, in a process of its own that imports zarr and numpy alone: every stream
#: array of the store, put back into (T, K, Z, Y, X) by the z-range its attrs give
PLAIN_READER = """
import sys, numpy as np, zarr
store = zarr.open_group(sys.argv[1], mode="r")
t, k, z, y, x = store.attrs["shape"]
out = np.full((t, k, z, y, x), np.nan, dtype=np.float32)
names = store.attrs["variables"]
for name, array in store["sz3"].arrays():
    a = array.attrs
    out[a["timestep"], names.index(a["variable"]), a["z"][0]:a["z"][1]] = array[...]
assert "cvr.codecs.bases" in sys.modules  # zarr loaded cvr's codec through its entry point, on first use
np.save(sys.argv[2], out)
"""


@pytest.fixture(scope="module")
def plain_store(tmp_path_factory):
    """A store of a smooth and a sharp variable, 4 timesteps, streams of SZ3, SPERR and ZFP each,
    no correction and no time, in slabs of 8, 8 and 4 z-slices: what a plain reader decodes is
    the data as cvr decodes it."""
    root = tmp_path_factory.mktemp("plain")
    rng = np.random.default_rng(3)
    z, y, x = np.meshgrid(*[np.linspace(0, 2 * np.pi, n) for n in (20, 24, 28)], indexing="ij")
    for t in range(4):
        smooth = np.sin(z + 0.3 * t) * np.cos(y) + 0.01 * rng.normal(size=z.shape)
        sharp = 300.0 + 40.0 * (np.sin(x - 0.2 * t) > 0.3) + rng.normal(size=z.shape)
        np.save(root / f"s{t}.npy", np.stack([smooth, sharp]).astype(np.float32))
    settings = {"dataset": "plain", "results": str(root), "dask": {"workers": 1},
                "input": {"glob": str(root / "s*.npy"), "format": "npy", "axis_order": "vzyx"}}  # fmt: skip
    stores = {}
    for base in ("sz3", "sperr", "zfp"):
        from cvr import config as cvr_config
        from cvr.encode import encode
        from cvr.ingest import ingest
        from cvr.normalise import normalise

        cfg = cvr_config.load({**settings, "results": str(root / base), "synthetic": {"enabled": False},
                               "encode": {"codec": "corrected-sz3", "target_ratio": 12, "bases": [base],
                                          "correction": {"enabled": False}, "sz3_search": False,
                                          "slab_voxels": 8 * 24 * 28,
                                          "temporal": {"keyframe_every": 1}}})  # fmt: skip
        d = cvr_config.dataset_dir(cfg)
        ingest(cfg, d / "raw.zarr")
        normalise(cfg, d / "raw.zarr", d / "stats.json")
        encode(cfg, d / "raw.zarr", d / "stats.json", d / "model.pt", d / "latent.zarr")
        stores[base] = d / "latent.zarr"
    return stores


@pytest.mark.xdist_group("plain_store")
@pytest.mark.parametrize("base", ["sz3", "sperr", "zfp"])
def test_a_plain_zarr_reader_decodes_a_store_without_a_network_to_cvrs_values(plain_store, base, tmp_path):
    store = plain_store[base]
    assert LatentStore(store).attrs["codec"]["streams_by_base"][base] > 0
    out = tmp_path / "plain.npy"
    proc = subprocess.run([sys.executable, "-c", PLAIN_READER, str(store), str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = LatentStore(store, device="cpu")
    cvr_values = np.stack([s.decode_timestep(t) for t in range(s.shape[0])])
    assert np.array_equal(np.load(out), cvr_values)  # bit for bit: scaled back as cvr's reader scales
    # and zarr reports each stream as what it is; xarray opens them, a dimension a slab
    array = zarr.open_group(store, mode="r")["sz3/t1_v1_s2"]
    assert array.metadata.codecs[0].to_dict()["name"] == f"cvr.{base}" and array.dtype == np.float32
    ds = xr.open_zarr(store, group="sz3")
    assert ds["t1_v1_s2"].dims == ("z_slab2", "y", "x") and ds.sizes["z_slab2"] == 4 and ds.sizes["z_slab0"] == 8
    assert np.array_equal(ds["t1_v1_s2"].values, cvr_values[1, 1, 16:20])


@pytest.mark.xdist_group("plain_store")
def test_a_plain_reader_is_told_what_a_predicted_stream_holds(tmp_path):
    """The golden store of format 10 has streams predicted from the timesteps before: their
    arrays say they hold the residual, in the data's units (offset 0), and decode to it."""
    from cvr.codecs import bases
    from cvr.integrity import read_whole

    s = LatentStore(V10, device="cpu")
    pred = s.predictions()[0]
    group = zarr.open_group(V10, mode="r")
    for t, k in [(0, 0), (1, 0)]:
        name = f"sz3/t{t}_v{k}_s0"
        array = group[name]
        assert array.attrs["holds"] == ("residual" if pred[t, k, 0] else "values")
        stream = read_whole(group, [name], str(V10), payload=True)[0]
        base = s.stream_bases(t)[k][0]
        want = bases.decode(base, stream, array.shape) * s.span[k] + (0 if pred[t, k, 0] else s.vmin[k])
        assert np.array_equal(array[...], want.astype(np.float32))


def resealed(store: Path, edit) -> None:
    """``edit`` the metadata of stream t0_v0_s0, then seal and consolidate again, as cvr's writer
    does: the seal cannot see it, so cvr's reader must."""
    path = store / "sz3" / "t0_v0_s0" / "zarr.json"
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))
    consolidate(store)  # the root's copy of the arrays' metadata, which the seal reads
    seal(store)
    consolidate(store)


def test_a_stream_whose_codec_is_not_its_base_is_refused_even_resealed(tmp_path):
    store = tmp_path / "latent.zarr"
    shutil.copytree(V10, store)
    named = json.loads((store / "sz3" / "t0_v0_s0" / "zarr.json").read_text())["codecs"][0]["name"]
    other = "cvr.sz3" if named != "cvr.sz3" else "cvr.sperr"
    resealed(store, lambda m: m["codecs"][0].update(name=other))
    with pytest.raises(CvrError, match=r"array sz3/t0_v0_s0 is float32 .* coded " + other.split(".")[1]
                       + r", where stream_base and the slab say"):  # fmt: skip
        LatentStore(store, device="cpu").decode_timestep(0)


def test_an_edited_scale_is_refused_by_the_seal(tmp_path):
    store = tmp_path / "latent.zarr"
    shutil.copytree(V10, store)
    path = store / "sz3" / "t0_v0_s0" / "zarr.json"
    meta = json.loads(path.read_text())
    meta["codecs"][0]["configuration"]["scale"] *= 2
    path.write_text(json.dumps(meta))
    with pytest.raises(CvrError, match=r"differs from its copy|was altered"):
        verify(store)


def test_the_codecs_refuse_to_encode_and_refuse_a_bad_configuration():
    from cvr.codecs.zarr_codec import SZ3Stream

    with pytest.raises(ValueError, match=r"cvr\.sz3: scale nan is not a finite number"):
        SZ3Stream.from_dict({"name": "cvr.sz3", "configuration": {"scale": float("nan")}})
    assert SZ3Stream.from_dict(SZ3Stream(scale=2.0, offset=-1.0).to_dict()) == SZ3Stream(scale=2.0, offset=-1.0)
    g = zarr.open_group(zarr.storage.MemoryStore(), mode="w")
    a = g.create_array("s", shape=(2, 3, 4), chunks=(2, 3, 4), dtype="float32", serializer=SZ3Stream())
    with pytest.raises(NotImplementedError, match="written by cvr encode"):
        a[...] = np.ones((2, 3, 4), dtype=np.float32)
