"""The base codecs of a corrected store (SZ3, SPERR, ZFP: cvr.codecs.bases), and a store that
codes each stream with the one nearest the data (format 8)."""

import numpy as np
import pytest
import zarr

from cvr import config as cvr_config
from cvr.codecs import bases
from cvr.codecs.corrected_sz3 import CorrectedSZ3Store
from cvr.codecs.corrected_sz3 import plan as plan_module
from cvr.encode import encode
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.ingest import ingest
from cvr.integrity import verify
from cvr.normalise import normalise
from tests.conftest import tiny_config

pytestmark = pytest.mark.xdist_group("bases")  # with pytest -n: the stores are built on one worker, once


def smooth(shape=(32, 32, 32), seed=0) -> np.ndarray:
    """A smooth random field in [0, 1] (a power-law spectrum): where SPERR's wavelets lead."""
    rng = np.random.default_rng(seed)
    k = np.sqrt(sum(f**2 for f in np.meshgrid(*[np.fft.fftfreq(n) for n in shape], indexing="ij", sparse=True)))
    field = np.real(np.fft.ifftn(np.fft.fftn(rng.normal(size=shape)) / np.maximum(k, 1 / 16) ** 2.5))
    return ((field - field.min()) / np.ptp(field)).astype(np.float32)


def sharp(shape=(32, 32, 32), seed=0) -> np.ndarray:
    """Mostly empty, with thin flat sheets and lines: where SZ3's prediction leads."""
    rng = np.random.default_rng(seed)
    out = np.zeros(shape, dtype=np.float32)
    for _ in range(4):
        z, y = int(rng.integers(shape[0])), int(rng.integers(shape[1]))
        out[z, :, : shape[2] // 2] = rng.uniform(0.3, 1.0)
        out[:, y, shape[2] // 3] = rng.uniform(0.3, 1.0)
    return out


def _sse(a, b) -> float:
    return float(np.sum(np.square(a.astype(np.float64) - b)))


@pytest.mark.parametrize("field", [smooth, sharp], ids=["smooth", "sharp"])
def test_the_nearest_base_fits_its_budget_and_is_nearest_of_all(field):
    volume = field()
    budget = volume.nbytes / 32
    chosen, stream, bound = bases.nearest_at_budget(volume, budget, bases.BASES, search=False)
    assert len(stream) <= budget
    decoded = bases.decode(chosen, stream, volume.shape)
    errors = {}
    for base in bases.BASES:
        found = bases.at_budget(base, volume, budget, search=False)
        if found is not None and len(found[0]) <= budget:
            errors[base] = _sse(bases.decode(base, found[0], volume.shape), volume)
    assert _sse(decoded, volume) == min(errors.values())
    # a bound is what the correction is clamped to: SZ3's as given, else the stream's own largest error
    assert np.abs(decoded.astype(np.float64) - volume).max() <= bound * (1 + 1e-6)


def test_each_base_leads_somewhere():
    """Neither base wins everywhere: SPERR on the smooth field, SZ3 on the sharp one."""
    assert bases.nearest_at_budget(smooth(), smooth().nbytes / 32, ("sz3", "sperr"), search=False)[0] == "sperr"
    assert bases.nearest_at_budget(sharp(), sharp().nbytes / 32, ("sz3", "sperr"), search=False)[0] == "sz3"


@pytest.mark.parametrize("bound", [1e-2, 1e-3])
@pytest.mark.parametrize("field", [smooth, sharp], ids=["smooth", "sharp"])
def test_the_smallest_stream_at_a_bound_holds_it_everywhere(field, bound):
    volume = field()
    chosen, stream = bases.smallest_at_bound(volume, bound, bases.BASES)
    assert np.abs(bases.decode(chosen, stream, volume.shape).astype(np.float64) - volume).max() <= bound
    sizes = [len(s) for b in bases.BASES if (s := bases.at_bound(b, volume, bound)) is not None]
    assert len(stream) == min(sizes)


def test_a_volume_sperr_refuses_is_left_to_the_others():
    volume = np.random.default_rng(0).random((1, 1, 8)).astype(np.float32)  # SPERR's filter refuses a line
    assert bases.at_budget("sperr", volume, volume.nbytes / 4) is None
    assert bases.nearest_at_budget(volume, volume.nbytes / 4, ("sperr", "sz3"), search=False)[0] == "sz3"
    with pytest.raises(CvrError, match="none of the base codecs sperr"):
        bases.nearest_at_budget(volume, volume.nbytes / 4, ("sperr",), search=False)


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """A dataset of a smooth and a sharp variable, ingested from .npy files, and two stores of
    it at 16:1 without the correction: every base, and SZ3 alone."""
    root = tmp_path_factory.mktemp("bases")
    folder = root / "input"
    folder.mkdir()
    data = np.stack([np.stack([smooth(seed=t), sharp(seed=t)]) for t in range(2)])
    for t, step in enumerate(data):
        np.save(folder / f"step{t:03d}.npy", step)
    cfg = tiny_config(root, synthetic={"enabled": False},
                      input={"format": "npy", "glob": str(folder / "step*.npy"), "axis_order": "vzyx"},
                      encode={"codec": "corrected-sz3", "target_ratio": 16, "sz3_search": False,
                              "correction": {"enabled": False}})  # fmt: skip
    d = cvr_config.dataset_dir(cfg)
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    stores = {}
    with pytest.MonkeyPatch.context() as patch:  # every stream its share of the bytes (see test_bytes_...)
        patch.setattr(plan_module, "FILL_SHORT", 1.0)
        for name, which in (("every", ["sz3", "sperr", "zfp"]), ("sz3", ["sz3"])):
            c = cvr_config.load({**cfg, "encode": {**cfg["encode"], "bases": which}})
            accounting = encode(c, d / "raw.zarr", d / "stats.json", None, root / f"{name}.zarr")
            stores[name] = (LatentStore(root / f"{name}.zarr", device="cpu"), accounting)
    return data, stores, cfg


def test_bytes_a_variable_cannot_use_go_to_the_others(mixed, tmp_path):
    """The sharp variable's SZ3 streams take a fraction of their share of the bytes at 16:1; the
    plan gives what they leave to the smooth variable's streams, so the store spends the bytes
    asked for and comes nearer the data (with every stream its own share, it fell short)."""
    data, stores, cfg = mixed
    shared, shared_bytes = stores["every"]
    encode(cfg, cvr_config.dataset_dir(cfg) / "raw.zarr", cvr_config.dataset_dir(cfg) / "stats.json", None,
           tmp_path / "filled.zarr")  # fmt: skip
    filled = LatentStore(tmp_path / "filled.zarr", device="cpu")
    target = data.nbytes / 16
    got = filled.attrs["bytes"]["total_bytes"]
    assert shared_bytes["total_bytes"] < 0.95 * target, shared_bytes
    assert 0.95 * target <= got <= 1.01 * target, (got, target)
    scale = filled.attrs["codec"]["allocation"]["variable_scale"]
    assert scale[0] > 1.0 and scale[1] == 1.0
    a, b = (np.stack([s.decode_timestep(t) for t in range(data.shape[0])]) for s in (filled, shared))
    assert _sse(a[:, 0], data[:, 0]) < 0.9 * _sse(b[:, 0], data[:, 0])
    assert _sse(a[:, 1], data[:, 1]) <= _sse(b[:, 1], data[:, 1]) * (1 + 1e-6) + 1e-9


def test_a_store_codes_each_stream_with_its_nearest_base_and_records_which(mixed):
    data, stores, _ = mixed
    store, accounting = stores["every"]
    assert isinstance(store, CorrectedSZ3Store) and store.attrs["format_version"] >= 8
    assert store.bases == ["sz3", "sperr", "zfp"]
    which = np.array([store.stream_bases(t) for t in range(data.shape[0])])
    # the smooth variable's streams in SPERR, the sharp one's in SZ3
    assert (which[:, 0] == "sperr").all() and (which[:, 1] == "sz3").all()
    assert store.attrs["codec"]["streams_by_base"] == {"sz3": 2, "sperr": 2, "zfp": 0}
    assert "2 with SPERR" in store.codec_line() and "SPERR" in store.label
    decoded = np.stack([store.decode_timestep(t) for t in range(data.shape[0])])
    alone = np.stack([stores["sz3"][0].decode_timestep(t) for t in range(data.shape[0])])
    # at no more bytes, nearer the data than SZ3 alone on the smooth variable and as near on the sharp one
    assert accounting["total_bytes"] <= stores["sz3"][1]["total_bytes"] * 1.02
    assert _sse(decoded[:, 0], data[:, 0]) < 0.8 * _sse(alone[:, 0], data[:, 0])  # SPERR 1.6 dB ahead here
    assert _sse(decoded[:, 1], data[:, 1]) == pytest.approx(_sse(alone[:, 1], data[:, 1]), rel=1e-6, abs=1e-9)
    assert verify(store.path)["arrays_without_checksum"] == 0


def test_a_store_of_sz3_alone_names_sz3_for_every_stream(mixed):
    store = mixed[1]["sz3"][0]
    assert store.bases == ["sz3"] and store.label == "SZ3 (cvr store)"
    assert (np.array([store.stream_bases(t) for t in range(store.shape[0])]) == "sz3").all()


def test_a_stream_base_rewritten_is_refused(mixed, tmp_path):
    """The bases are sealed: a stream's base rewritten (with a valid CRC) would decode SPERR's
    bytes as SZ3's, so the store is refused."""
    import shutil

    src = mixed[1]["every"][0].path
    copy = tmp_path / "copy.zarr"
    shutil.copytree(src, copy)
    array = zarr.open_array(copy / "stream_base", mode="r+")
    values = array[...]
    values[0, 0, 0] = 0  # SPERR's stream named SZ3's
    array[...] = values
    with pytest.raises(CvrError, match="stream_base"):
        store = LatentStore(copy, device="cpu")
        store.decode_timestep(0)


def test_the_correction_is_tried_on_sz3_and_on_the_nearest_bases_and_the_better_kept(mixed, tmp_path,
                                                                                                monkeypatch):
    monkeypatch.setattr(plan_module, "FILL_SHORT", 1.0)  # the smooth variable's streams in SPERR, as in `mixed`
    store = mixed[1]["every"][0]
    d = store.path.parent
    cfg = tiny_config(d, synthetic={"enabled": False},
                      input={"format": "npy", "glob": str(d / "input" / "step*.npy"), "axis_order": "vzyx"},
                      encode={"codec": "corrected-sz3", "target_ratio": 16, "sz3_search": False,
                              "correction": {"steps": 8, "crop": 16, "channels": 4, "layers": 2, "min_gain_db": -100,
                                             "min_decode_share": 0,
                                             "precision": "fp32"}})  # fmt: skip
    data_dir = cvr_config.dataset_dir(cfg)
    encode(cfg, data_dir / "raw.zarr", data_dir / "stats.json", None, tmp_path / "corrected.zarr")
    plan = zarr.open_group(tmp_path / "corrected.zarr", mode="r").attrs["codec"]["plan"]
    tried = plan["tried_corrections"]
    assert tried[0]["allocation"]["bases"] == ["sz3"]
    # the nearest bases are not SZ3 on every stream: the correction is tried on them too, whatever SZ3's gave
    assert len(tried) == 2 and tried[1]["allocation"]["bases"] == ["sz3", "sperr", "zfp"]
    # the nearest bases are not all SZ3 here: the two tries share correction.minutes
    assert set(plan["sample_streams_by_base"]) != {"sz3"}
    assert [t["training"]["minutes"] for t in tried] == [cfg["encode"]["correction"]["minutes"] / 2] * len(tried)
    kept = max(tried, key=lambda t: t["sample_psnr"])
    assert [t["kept"] for t in tried] == [t is kept for t in tried]
    assert plan["sample_psnr"] == kept["sample_psnr"]
    codec = zarr.open_group(tmp_path / "corrected.zarr", mode="r").attrs["codec"]
    assert codec["allocation"]["bases"] == kept["allocation"]["bases"]


def test_where_the_nearest_bases_are_sz3_for_every_stream_the_correction_is_trained_once(tmp_path):
    """The second try (the correction on the nearest bases' streams) would train on the very
    streams the first did: it is not run (on the default run's data it cost a second 2 minutes)."""
    folder = tmp_path / "input"
    folder.mkdir()
    for t in range(2):  # sheets and lines alone: SZ3 nearest on every stream
        np.save(folder / f"step{t:03d}.npy", sharp(seed=t)[None])
    never_pays = {"steps": 8, "crop": 16, "precision": "fp32", "min_gain_db": 100,
                  "min_decode_share": 0}  # so a second try is due, whatever the decode speed
    cfg = tiny_config(tmp_path, synthetic={"enabled": False},
                      input={"format": "npy", "glob": str(folder / "step*.npy"), "axis_order": "vzyx"},
                      encode={"codec": "corrected-sz3", "target_ratio": 12, "sz3_search": False,
                              "correction": never_pays})  # fmt: skip
    d = cvr_config.dataset_dir(cfg)
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    encode(cfg, d / "raw.zarr", d / "stats.json", None, tmp_path / "c.zarr")
    plan = zarr.open_group(tmp_path / "c.zarr", mode="r").attrs["codec"]["plan"]
    assert list(plan["sample_streams_by_base"]) == ["sz3"]
    assert [t["allocation"]["bases"] for t in plan["tried_corrections"]] == [["sz3"]]
    assert plan["tried_corrections"][0]["training"]["minutes"] == cfg["encode"]["correction"]["minutes"]


def test_every_reader_path_decodes_a_store_of_several_bases(mixed, tmp_path):
    """The xarray engine, `cvr decode` and the slices the viewer asks for give the store's values."""
    import xarray as xr

    from cvr.cli import main

    store = mixed[1]["every"][0]
    whole = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
    ds = xr.open_dataset(store.path, engine="cvr")
    for k, name in enumerate(store.variables):
        assert np.array_equal(ds[name].values, whole[:, k])
    assert main(["decode", str(store.path), "--timestep", "1", "--out", str(tmp_path / "t1.npy")]) == 0
    assert np.array_equal(np.load(tmp_path / "t1.npy"), whole[1])
    picked = [0, 13, 31]
    unit = (whole[1, 0, picked] - store.vmin[0]) / store.span[0]
    assert np.allclose(store.decode_slices(1, 0, picked), unit, atol=1e-6)


def test_sperr_streams_decode_side_by_side_in_order_and_a_bad_one_is_named():
    """SPERR's decoder runs outside Python's lock: a reader decodes several of its streams at
    once, on the decoding threads and its own; the values come back in order, and an error is
    the stream's."""
    import threading

    volumes = [smooth(shape=(8, 16, 24), seed=i) for i in range(4)] + [sharp(shape=(8, 16, 24))]
    which = ["sperr"] * 4 + ["sz3"]
    streams = [bases.at_bound(b, v, 1e-3) for b, v in zip(which, volumes, strict=True)]
    threads = []

    def one(base, stream):
        threads.append((base, threading.current_thread().name))
        return bases.decode(base, stream, (8, 16, 24))

    got = bases.decode_each(one, list(zip(which, streams, strict=True)), which)
    for values, volume in zip(got, volumes, strict=True):
        assert np.abs(values.astype(np.float64) - volume).max() <= 1e-3
    several = bases._pool()._max_workers > 1
    # SZ3's on the caller's thread (pysz holds Python's lock), SPERR's on the decoding threads and,
    # once it is done with the rest, the caller's
    assert not any(name.startswith("cvr-decode") for base, name in threads if base != "sperr")
    assert any(name.startswith("cvr-decode") for base, name in threads if base == "sperr") == several

    def fails(base, stream):
        if stream is streams[2]:
            raise CvrError("array sz3/t0_v2_s0 does not decode as SPERR")
        return bases.decode(base, stream, (8, 16, 24))

    with pytest.raises(CvrError, match="t0_v2_s0"):
        bases.decode_each(fails, list(zip(which, streams, strict=True)), which)


@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded:DeprecationWarning")  # Python 3.12 on
def test_a_forked_child_decodes_on_threads_of_its_own():
    """The decoding threads are the parent's: a child forked after they started (Dask's or
    multiprocessing's fork) makes its own, rather than waiting on threads it does not have."""
    import multiprocessing

    volumes = [smooth(shape=(8, 16, 24), seed=i) for i in range(3)]
    streams = [bases.at_bound("sperr", v, 1e-3) for v in volumes]
    items = [("sperr", s, (8, 16, 24)) for s in streams]
    parent = bases.decode_each(bases.decode, items, ["sperr"] * 3)  # the pool exists from here on
    with multiprocessing.get_context("fork").Pool(1) as pool:
        child = pool.apply_async(bases.decode_each, (bases.decode, items, ["sperr"] * 3)).get(timeout=60)
    assert all(np.array_equal(a, b) for a, b in zip(parent, child, strict=True))


def test_work_side_by_side_comes_back_in_order_and_an_error_is_raised():
    """The predictions of a timestep's streams run side by side on the decoding threads (where
    there are two cores): in the order given, and a failing item's exception raised."""
    import threading

    names = []

    def square(i, v):
        names.append(threading.current_thread().name)
        return v * v

    items = [(i, np.full(4, float(i))) for i in range(5)]
    got = bases.side_by_side(square, items)
    assert [float(g[0]) for g in got] == [0.0, 1.0, 4.0, 9.0, 16.0]
    assert (bases._pool()._max_workers > 1) == any(n.startswith("cvr-decode") for n in names)
    assert bases.side_by_side(square, items[:1])[0][0] == 0.0 and bases.side_by_side(square, []) == []

    def fails(i, v):
        if i == 3:
            raise CvrError("stream 3")
        return v

    with pytest.raises(CvrError, match="stream 3"):
        bases.side_by_side(fails, items)
