"""Stores as xarray Datasets and Dask arrays (engine="cvr"): lazy, exact, bounded in memory."""

import tracemalloc

import dask.array as da
import numpy as np
import pytest
import xarray as xr

import cvr
from cvr import config as cvr_config
from cvr.codecs.autoencoder import reader as latent
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.integrity import pack
from tests.conftest import sz3_store


def test_the_engine_gives_every_variable_in_original_units_as_cvr_decode(pipeline):
    path = pipeline["dir"] / "latent.zarr"
    store = LatentStore(path, device="cpu")
    ds = xr.open_dataset(path, engine="cvr")
    assert list(ds.data_vars) == store.variables
    assert ds[store.variables[0]].dims == ("time", "z", "y", "x")
    assert list(ds["time"].values) == store.timesteps
    assert ds.attrs["compression_ratio"] == pytest.approx(store.bytes["ratio_with_decoder"])
    for t in range(store.shape[0]):
        expected = store.decode_timestep(t)
        for k, name in enumerate(store.variables):
            assert np.array_equal(ds[name].isel(time=t).values, expected[k])


def test_a_packed_store_opens_the_same(pipeline, tmp_path):
    path = pipeline["dir"] / "latent.zarr"
    zipped = pack(path, tmp_path / "latent.zip")
    a, b = xr.open_dataset(path, engine="cvr"), xr.open_dataset(zipped, engine="cvr")
    name = next(iter(a.data_vars))
    assert np.array_equal(a[name].values, b[name].values)


def test_a_selection_reads_and_decodes_only_what_it_needs(pipeline, monkeypatch):
    path = pipeline["dir"] / "latent.zarr"
    ds = cvr.open_dataset(path)  # Dask-backed
    name = list(ds.data_vars)[1]
    chunks, decoded = [], []
    read, decode_slices = latent.read, latent.AutoencoderStore.decode_slices

    def counting_read(array, chunk, *args):
        chunks.append((array.path, chunk))
        return read(array, chunk, *args)

    def counting_decode(self, t, k, z):
        decoded.append((t, k, list(np.arange(self.shape[2])[z]) if isinstance(z, slice) else list(z)))
        return decode_slices(self, t, k, z)

    monkeypatch.setattr(latent, "read", counting_read)
    monkeypatch.setattr(latent.AutoencoderStore, "decode_slices", counting_decode)
    part = ds[name].isel(time=2, z=slice(5, 8)).compute()
    assert part.shape == (3, *ds[name].shape[2:])
    assert decoded == [(2, 1, [5, 6, 7])]  # those slices of that timestep and variable only
    assert {c for _, c in chunks} == {(2, 1, 0, 0, 0, 0)}  # one chunk of the latents: (t, k)
    whole = LatentStore(path, device="cpu").decode_volume(2, 1)
    assert np.allclose(part.values, whole[5:8], atol=1e-5 * float(np.ptp(whole)))


@pytest.fixture(scope="module")
def long_store(tmp_path_factory):
    """A store of 96 timesteps of a drifting smooth field, SZ3-coded within 2e-3 of its range (no
    model needed)."""
    root = tmp_path_factory.mktemp("long")
    rng = np.random.default_rng(0)
    z, y, x = np.meshgrid(*[np.linspace(0, 2 * np.pi, n) for n in (16, 24, 32)], indexing="ij")
    for t in range(96):
        field = np.sin(z + 0.2 * t) * np.cos(y) + 0.5 * np.sin(2 * x - 0.1 * t) + 0.01 * rng.normal(size=z.shape)
        np.save(root / f"s{t:02d}.npy", field.astype(np.float32)[None])
    return sz3_store({"dataset": "long", "results": str(root), "dask": {"workers": 2},
                      "input": {"glob": str(root / "s*.npy"), "format": "npy", "axis_order": "vzyx"}},
                     bound=2e-3)  # fmt: skip


def _peak_bytes(array: xr.DataArray) -> int:
    """The most memory Python held while ``array``'s mean over time was computed on 2 threads."""
    tracemalloc.start()
    try:
        array.mean("time").compute(scheduler="threads", num_workers=2)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.xdist_group("long_store")  # with pytest -n: the store is built on one worker, once
def test_a_mean_over_time_streams_under_a_memory_cap(long_store):
    from cvr.codecs import temporal

    ds = cvr.open_dataset(long_store)
    name = next(iter(ds.data_vars))
    decoded_bytes = ds[name].size * 4
    store = LatentStore(long_store, device="cpu")
    expected = np.mean([store.decode_volume(t, 0).astype(np.float64) for t in range(96)], axis=0)
    ds[name].isel(time=slice(0, 2)).mean("time").compute()  # first calls' one-off allocations, left out
    mean = ds[name].mean("time").compute(scheduler="threads", num_workers=2)
    assert np.allclose(mean.values, expected, atol=1e-5)
    # the peer: the same reduction over volumes made from nothing, with the same chunks. What Dask
    # holds itself (its partial sums and counts: 42 to 47 % of the variable, 53 to 63 % with cvr's
    # reader, measured on 2 threads) moves with the threads' timing; what cvr adds is its reader's:
    # the decoded timesteps a prediction needs (a group and the next keyframe), x(t-1)'s smoothed
    # copies, and a decode's working set on each thread (the base's decoded values and
    # temporal.predict's five slabs)
    peer = xr.DataArray(da.map_blocks(lambda b: np.full(b.shape, 0.5, np.float32), da.zeros_like(ds[name].data)),
                        dims=ds[name].dims)  # fmt: skip
    volume = decoded_bytes // ds.sizes["time"]
    allowed = volume * (store._history_kept() + temporal.KEPT_SMOOTHED + 2 * 6)
    peaks = [(_peak_bytes(ds[name]), _peak_bytes(peer)) for _ in range(3)]
    cvr_peak, dask_peak = min(p for p, _ in peaks), min(q for _, q in peaks)  # the quietest of three runs each
    assert cvr_peak - dask_peak < allowed, (
        f"cvr's reader held {cvr_peak - dask_peak} bytes beside Dask's {dask_peak}, against {allowed} "
        f"(the variable decoded is {decoded_bytes})")
    assert cvr_peak < 3 * decoded_bytes // 4, "the whole variable was held"


@pytest.mark.xdist_group("long_store")
def test_open_array_is_the_dataset_stacked(long_store):
    arr = cvr.open_array(long_store)
    assert arr.shape == LatentStore(long_store, device="cpu").shape and arr.chunksize[:2] == (1, 1)
    assert np.array_equal(arr[5, 0].compute(), LatentStore(long_store, device="cpu").decode_volume(5, 0))


def _same_as_decode(path):
    store = LatentStore(path, device="cpu")
    ds = xr.open_dataset(path, engine="cvr")
    for t in range(store.shape[0]):
        expected = store.decode_timestep(t)
        for k, name in enumerate(store.variables):
            assert np.array_equal(ds[name].isel(time=t).values, expected[k], equal_nan=True), (t, name)
    return ds


def test_quantized_error_bounded_stores_read_as_cvr_decode(pipeline, tmp_path):
    d = pipeline["dir"]
    cfg = cvr_config.load({**pipeline["config"], "encode": {"codec": "autoencoder", "latent": "quantized",
                                                            "max_abs_error": 0.01, "error_bound": "relative"}})
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", tmp_path / "eb.zarr")
    ds = _same_as_decode(tmp_path / "eb.zarr")
    assert ds.attrs["error_bound_mode"] == "relative" and ds.attrs["error_bound_max_abs_error"] == 0.01


@pytest.mark.xdist_group("long_store")
def test_a_corrupt_chunk_raises_the_sentence_cvr_decode_raises(long_store, tmp_path):
    import shutil

    from cvr.errors import CvrError

    copy = tmp_path / "copy.zarr"
    shutil.copytree(long_store, copy)
    chunk = next(p for p in (copy / "sz3" / "t7_v0_s0").rglob("*") if p.is_file() and p.name != "zarr.json")
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))
    ds = cvr.open_dataset(copy)
    name = next(iter(ds.data_vars))
    # the others decode (the keyframe, coded on its own: timesteps of 7's group may be predicted from it)
    assert np.isfinite(ds[name].isel(time=0).values).all()
    with pytest.raises(CvrError, match=r"t7_v0_s0, chunk \(0,\) is corrupt"):
        ds[name].isel(time=7).load()
