"""SZ3 with a learned correction (encode.codec: corrected-sz3, and auto's choice of it)."""

from pathlib import Path

import numpy as np
import pytest
import zarr

from cvr.codecs import corrected
from cvr.codecs.corrected_sz3 import CorrectedSZ3Store
from cvr.codecs.corrected_sz3 import plan as plan_module
from cvr.codecs.sz3 import AT_BOUND, DIRECTIONS, LEVELWISE, sz3_compress, sz3_decompress, sz3_smallest
from cvr.config import dataset_dir, load
from cvr.encode import encode
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.formats.stats import load_stats, ranges, to_unit
from tests.conftest import skip_without_bf16


def _encode(pipeline, out, **keys):
    d = pipeline["dir"]
    # the correction kept wherever it pays (its decode speed: test_a_correction_that_would_decode_too_slowly_...)
    correction = {"steps": 60, "precision": "fp32", "min_decode_share": 0, **keys.pop("correction", {})}
    cfg = load({**pipeline["config"], "encode": {"codec": "corrected-sz3", "correction": correction, **keys}})
    accounting = encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", out)
    return LatentStore(out, device="cpu"), accounting


@pytest.fixture(scope="module")
def kept(pipeline, tmp_path_factory):
    """A store whose correction is kept whatever it gains, in two slabs of z-slices."""
    out = tmp_path_factory.mktemp("corrected") / "latent.zarr"
    return _encode(pipeline, out, target_ratio=8, slab_voxels=8 * 24 * 32,
                   correction={"min_gain_db": -100, "channels": 4, "layers": 2})  # fmt: skip


def _raw(pipeline):
    return zarr.open_group(pipeline["dir"] / "raw.zarr", mode="r")["data"][:]


@pytest.mark.xdist_group("kept")  # with pytest -n: the store is built on one worker, once
def test_a_kept_correction_moves_no_value_beyond_twice_the_sz3_bound(pipeline, kept):
    store, accounting = kept
    assert isinstance(store, CorrectedSZ3Store) and store.joint and len(store.slabs) == 2
    raw = _raw(pipeline)
    for t in range(raw.shape[0]):
        err = np.abs(store.decode_timestep(t).astype(np.float64) - raw[t])
        for s, (a, b) in enumerate(store.slabs):  # each stream within twice its own bound
            assert (err[:, a:b].max(axis=(1, 2, 3)) <= 2 * store.sz3_bounds(t)[:, s] * (1 + 1e-5) + 1e-6).all()
    # every byte counted: the streams, and the network's float16 weights
    weights = corrected.weight_bytes(store.attrs["codec"]["correction"]["network"])
    assert accounting["decoder_bytes"] == weights
    assert accounting["total_bytes"] == accounting["latent_bytes"] + weights
    assert accounting["ratio_with_decoder"] == pytest.approx(raw.size * 4 / accounting["total_bytes"])


@pytest.mark.xdist_group("kept")  # with pytest -n: the store is built on one worker, once
def test_slices_and_slabs_decode_as_the_whole_volume(pipeline, kept):
    """A slab decodes with its neighbours' halo: the same values as the network over the whole volume."""
    store, _ = kept
    vmin, span = ranges(load_stats(pipeline["dir"] / "stats.json"))
    whole = np.concatenate([np.stack([store._sz3(1, v, s) for v in range(store.shape[1])], axis=0)
                            for s in range(len(store.slabs))], axis=1)  # fmt: skip
    bounds = store.sz3_bounds(1) * store.corrected_streams(1)  # the correction where each stream keeps it
    reference = np.concatenate([corrected.correct(store.net, whole, store.vmin, store.span,
                                                  bounds[:, s], store.device, store.autocast)[:, a:b]
                                for s, (a, b) in enumerate(store.slabs)], axis=1)  # fmt: skip
    for v in range(store.shape[1]):
        volume = store.decode_volume(1, v)
        assert np.allclose(volume, reference[v], atol=1e-5 * float(span[v]))
        picked = [0, 7, 8, 15]  # both sides of the slab boundary
        assert np.allclose(store.decode_slices(1, v, picked), to_unit(volume[picked], vmin[v], span[v]), atol=1e-6)


@pytest.mark.xdist_group("kept")  # with pytest -n: the store is built on one worker, once
def test_the_correction_is_added_only_to_the_streams_it_brings_nearer_the_data(pipeline, kept, tmp_path):
    """A correction trained for two steps (kept whatever it gains) moves some streams away from
    the data; each stream keeps it only where it brings that stream nearer, so no stream of the
    store is farther from the data than SZ3's own values, and where it is not kept the store
    decodes to SZ3's values. (On the 4.3 GB run a correction trained on timestep 0 gained 5 to 6 dB
    there and lost 4 to 7.5 at timesteps 8 and 15.)"""
    raw = _raw(pipeline)
    barely, _ = _encode(pipeline, tmp_path / "barely.zarr", target_ratio=8, slab_voxels=8 * 24 * 32,
                        correction={"min_gain_db": -100, "channels": 4, "layers": 2, "steps": 2})  # fmt: skip
    flags = {}
    for name, store in (("barely", barely), ("kept", kept[0])):
        assert store.joint and len(store.slabs) == 2
        flags[name] = np.stack([store.corrected_streams(t) for t in range(raw.shape[0])])
        for t in range(raw.shape[0]):
            decoded = store.decode_timestep(t).astype(np.float64)
            for k in range(raw.shape[1]):
                for s, (a, b) in enumerate(store.slabs):
                    alone = store._sz3(t, k, s).astype(np.float64)
                    err = np.sum(np.square(decoded[k, a:b] - raw[t, k, a:b]))
                    assert err <= np.sum(np.square(alone - raw[t, k, a:b])) * (1 + 1e-6) + 1e-12, (name, t, k, s)
                    if not flags[name][t, k, s]:
                        assert np.allclose(decoded[k, a:b], alone, rtol=0, atol=1e-6 * float(store.span[k]))
    # both cases are seen: the two-step correction is dropped somewhere, the trained one kept somewhere
    assert not flags["barely"].all() and flags["kept"].any()


@pytest.mark.parametrize("within_db", [100.0, 0.0])
def test_a_smaller_network_as_good_on_the_sample_is_kept_instead(pipeline, tmp_path, within_db):
    """After the correction of channels x layers is kept, the smaller sizes are tried on the same
    bases, each with its own weights counted; the first within smaller_within_db of its sample
    PSNR is kept (it decodes faster). With 100 dB of slack the smaller one is kept whatever it
    gains; with none, only where it is at least as near the data on the sample."""
    store, accounting = _encode(pipeline, tmp_path / "latent.zarr", target_ratio=8,
                                correction={"min_gain_db": -100, "channels": 6, "layers": 3,
                                            "smaller": [[8, 3], [3, 2]], "smaller_within_db": within_db})  # fmt: skip
    plan = store.attrs["codec"]["plan"]
    tried = plan["tried_corrections"]
    sizes = [(t["network"]["channels"], t["network"]["layers"]) for t in tried]
    # 8 x 3 is not smaller than 6 x 3: never tried; 3 x 2 tried last, on the bases the first kept was
    assert (3, 2) in sizes and (8, 3) not in sizes and sizes[-1] == (3, 2) and set(sizes[:-1]) == {(6, 3)}
    first = max((t for t in tried[:-1] if t["pays"]), key=lambda t: t["sample_psnr"])
    assert tried[-1]["allocation"]["bases"] == first["allocation"]["bases"]
    # half a try's training minutes (the safety net): a smaller network takes fewer seconds a step
    assert tried[-1]["training"]["minutes"] == pytest.approx(0.5 * tried[0]["training"]["minutes"])
    smaller_kept = within_db > 50 or tried[-1]["sample_psnr"] >= first["sample_psnr"]
    kept = tried[-1] if smaller_kept else first
    assert [t["kept"] for t in tried] == [t is kept for t in tried]
    network = store.attrs["codec"]["correction"]["network"]
    assert (network["channels"], network["layers"]) == ((3, 2) if smaller_kept else (6, 3))
    assert plan["sample_psnr"] == kept["sample_psnr"]
    # its own weights counted, and the store decodes with the network it holds
    assert accounting["decoder_bytes"] == corrected.weight_bytes(network)
    assert f"{network['channels']} channels x {network['layers']} layers" in store.codec_line()
    assert store.net is not None and store.decode_timestep(0).shape == _raw(pipeline).shape[1:]


@pytest.mark.parametrize("floor", [1e-9, 100.0])
def test_a_correction_that_would_decode_too_slowly_is_not_kept(pipeline, tmp_path, floor):
    """correction.min_decode_share: the plan estimates on the sample how fast the store would
    decode with the correction, as a share of SZ3's speed at the same bytes; where below the
    share (100: never, no store is 100 times as fast as SZ3) neither the network nor a smaller
    one is kept, and the store is the bases alone (none trained: the smallest, on a network made
    anew, is estimated first); a share any store meets keeps it as before."""
    store, accounting = _encode(pipeline, tmp_path / "latent.zarr", target_ratio=8,
                                correction={"min_gain_db": -100, "channels": 4, "layers": 2, "smaller": [[2, 2]],
                                            "min_decode_share": floor})  # fmt: skip
    plan = store.attrs["codec"]["plan"]
    estimate = plan["decode_estimate"]
    assert estimate["min_share"] == floor and estimate["sz3_seconds"] > 0
    assert 0 < estimate["share_without_correction"] < 100 and 0 < estimate["share_untrained"] < 100
    tried = plan.get("tried_corrections", [])
    assert all(t["pays"] and 0 < t["decode_share"] < 100 for t in tried)
    if floor < 1:
        assert store.net is not None and accounting["decoder_bytes"] > 0 and any(t["kept"] for t in tried)
        assert estimate["share_with_correction"] == next(t for t in tried if t["kept"])["decode_share"]
    else:  # even the smallest slower than the share: the bases alone, no weights, no network trained
        assert store.net is None and accounting["decoder_bytes"] == 0 and not tried
        # the bases as they were: a sample this small times noise (plan.SLOWER_MIN_VOXELS)
        assert "faster_bases" not in estimate and "slower_margin_db" not in store.attrs["codec"]["allocation"]
        slow = estimate["not_kept"]  # the smallest the plan could have kept: 2 x 2
        assert estimate["share_with_correction"] is None and (slow["channels"], slow["layers"]) == (2, 2)
        assert plan["sample_psnr"] == plan["sample_psnr_alone"]
        assert "learned correction" not in store.codec_line()
        assert (f"the correction ({slow['channels']} x {slow['layers']}) not kept: with it the store would decode "
                "below 10000 % of SZ3's") in store.codec_line()
    assert store.decode_timestep(0).shape == _raw(pipeline).shape[1:]


def _three_kinds(root: Path) -> dict:
    """The settings of a dataset of 2 timesteps of 40^3 written as a user's .npy files: a smooth
    variable (SPERR far nearer the data at 32:1), a sparse one of thin sharp shells (SZ3 exact)
    and a noisy one (SPERR 2.7 dB nearer)."""
    rng = np.random.default_rng(1)
    z, y, x = np.meshgrid(*[np.linspace(0, 1, 40)] * 3, indexing="ij")
    r = np.sqrt((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2)
    for t in range(2):
        smooth = np.sin(2 * np.pi * (x + 0.1 * t)) * np.sin(3 * np.pi * y) * np.cos(2 * np.pi * z)
        sparse = (np.abs(r - 0.3 - 0.02 * t) < 0.02) + (np.abs(x - 0.2) < 0.015) * (y > 0.5)
        noisy = smooth + 0.05 * rng.normal(size=x.shape)
        np.save(root / f"s{t}.npy", np.stack([smooth, sparse, noisy]).astype(np.float32))
    return {"dataset": "three", "results": str(root), "dask": {"workers": 2}, "synthetic": {"enabled": False},
            "input": {"glob": str(root / "s*.npy"), "format": "npy", "axis_order": "vzyx"}}  # fmt: skip


def _bases_store(settings: dict, out: Path, floor: float) -> LatentStore:
    """``settings``' dataset at 32:1 with SZ3 and SPERR as bases, no correction, no time, the
    decode floor ``floor`` (correction.min_decode_share)."""
    from cvr.ingest import ingest
    from cvr.normalise import normalise

    cfg = load({**settings, "encode": {"codec": "corrected-sz3", "target_ratio": 32, "bases": ["sz3", "sperr"],
                                       "temporal": {"keyframe_every": 1},
                                       "correction": {"enabled": False, "min_decode_share": floor}}})  # fmt: skip
    d = dataset_dir(cfg)
    if not (d / "stats.json").exists():
        ingest(cfg, d / "raw.zarr")
        normalise(cfg, d / "raw.zarr", d / "stats.json")
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model.pt", out)
    return LatentStore(out, device="cpu")


def test_the_bases_alone_below_the_decode_floor_keep_sperr_only_where_well_ahead(tmp_path, monkeypatch):
    """correction.min_decode_share holds for the bases too: where the store of the nearest bases
    would decode below the share, each stream is SPERR's (which decodes several times slower
    than SZ3's) only where it is a margin of dB nearer the data, the margins tried in turn up to
    leaving SPERR out, while the sample's PSNR stays at least each base's alone at the same
    bytes. 100 (no store decodes so fast): every margin tried, SPERR left out; the plan records
    it, the writer codes no SPERR stream, the codec line says so. 0: SPERR wherever nearest."""
    settings = _three_kinds(tmp_path)
    nearest = _bases_store(settings, tmp_path / "nearest.zarr", 0.0)
    assert nearest.attrs["codec"]["streams_by_base"]["sperr"] == 4  # the smooth and the noisy variables'
    assert "decode_estimate" not in nearest.attrs["codec"]["plan"]
    # a margin of 0 first: the nearest bases' streams again, not timed again (an estimate of the same
    # store that reads the floor by its noise would keep it)
    margins = (0.0, *plan_module.SLOWER_MARGINS_DB)
    monkeypatch.setattr(plan_module, "SLOWER_MARGINS_DB", margins)
    store = _bases_store(settings, tmp_path / "fast.zarr", 100.0)
    faster = store.attrs["codec"]["plan"]["decode_estimate"]["faster_bases"]
    assert faster["margin_db"] is None and store.attrs["codec"]["allocation"]["bases"] == ["sz3"]
    assert [t["margin_db"] for t in faster["tried"]] == [*margins[:-1], None]
    assert faster["tried"][0] == {"margin_db": 0.0, "same_streams": True}
    assert all("share" in t for t in faster["tried"][1:] if not t.get("same_streams"))
    assert faster["share"] > faster["share_all_bases"]
    assert faster["sample_psnr"] >= max(faster["sample_psnr_each_base_alone"].values())
    assert faster["sample_psnr"] < faster["sample_psnr_all_bases"]
    assert store.attrs["codec"]["streams_by_base"].get("sperr", 0) == 0
    assert all(set(store.stream_bases(t)[k]) == {"sz3"} for t in range(2) for k in range(3))
    assert "SPERR not used: with it wherever nearest the store would decode below 10000 %" in store.codec_line()
    # the same budget, and every value decodes
    assert store.bytes["ratio_with_decoder"] == pytest.approx(nearest.bytes["ratio_with_decoder"], rel=0.15)
    assert np.isfinite(store.decode_timestep(1)).all()


def test_no_smaller_network_is_tried_where_none_is_asked_for(pipeline, tmp_path):
    store, _ = _encode(pipeline, tmp_path / "latent.zarr", target_ratio=8,
                       correction={"min_gain_db": -100, "channels": 4, "layers": 2, "smaller": []})  # fmt: skip
    tried = store.attrs["codec"]["plan"]["tried_corrections"]
    assert {(t["network"]["channels"], t["network"]["layers"]) for t in tried} == {(4, 2)}


def striping(volume: np.ndarray) -> float:
    """The mean jump between neighbouring z-slices over the mean in-plane jump: where each slice
    is coded on its own, the errors of neighbouring slices are independent and this grows."""
    dz = np.abs(np.diff(volume, axis=0)).mean()
    plane = 0.5 * (np.abs(np.diff(volume, axis=1)).mean() + np.abs(np.diff(volume, axis=2)).mean())
    return float(dz / plane)


@pytest.mark.xdist_group("kept")  # with pytest -n: the store is built on one worker, once
@pytest.mark.parametrize("slabs", [1, 2])
def test_decoded_volumes_show_no_inter_slice_striping(pipeline, kept, tmp_path, slabs):
    """The inter-slice statistics of a decoded volume are the original's, within 10 %, in one
    slab or across a slab boundary."""
    store = kept[0] if slabs == 2 else _encode(pipeline, tmp_path / "one.zarr", target_ratio=8)[0]
    assert len(store.slabs) == slabs
    raw = _raw(pipeline)
    for t in range(raw.shape[0]):
        for v in range(raw.shape[1]):
            original = striping(raw[t, v].astype(np.float64))
            assert striping(store.decode_volume(t, v).astype(np.float64)) <= 1.1 * original


def test_error_bounded_sz3_holds_the_bound_on_every_voxel(pipeline, tmp_path):
    raw = _raw(pipeline)
    stats = load_stats(pipeline["dir"] / "stats.json")
    spans = np.array([v["max"] - v["min"] for v in stats["variables"]])
    store, _ = _encode(pipeline, tmp_path / "eb.zarr", codec="auto", max_abs_error=1e-3, error_bound="relative")
    assert isinstance(store, CorrectedSZ3Store) and store.attrs["codec"]["correction"] is None
    for t in range(raw.shape[0]):
        err = np.abs(store.decode_timestep(t).astype(np.float64) - raw[t]).max(axis=(1, 2, 3))
        assert (err <= 1e-3 * spans).all()
    assert store.attrs["error_bound"]["verified"]


def test_auto_records_both_candidates_and_keeps_the_better(pipeline, tmp_path):
    store, _ = _encode(pipeline, tmp_path / "auto.zarr", codec="auto", target_ratio=12, latent="float32",
                       decoder_dtype="float16")  # fmt: skip
    choice = store.attrs["codec"]["choice"]
    names = [c["codec"] for c in choice["candidates"]]
    assert names == ["autoencoder", "corrected-sz3"]
    best = max(choice["candidates"], key=lambda c: c["sample_psnr"])
    assert choice["chosen"] == best["codec"] == store.method


def test_metrics_score_the_candidate_auto_did_not_keep(pipeline, tmp_path):
    """With encode.codec auto, `cvr metrics` puts the candidate encode did not keep beside the
    kept store and the baselines: encoded whole with the same config into the metrics folder,
    scored on every volume at its own bytes, never counted as a baseline. Without the model,
    or with metrics.candidates false, no such rows."""
    import json

    from cvr.cli import main
    from cvr.quality import error_metrics

    d = pipeline["dir"]
    correction = {"steps": 60, "precision": "fp32"}
    cfg = load({**pipeline["config"], "encode": {"codec": "auto", "target_ratio": 12, "latent": "float32",
                                                  "decoder_dtype": "float16", "correction": correction}})  # fmt: skip
    model = d / "model" / "model.pt"
    encode(cfg, d / "raw.zarr", d / "stats.json", model, tmp_path / "latent.zarr")
    kept = LatentStore(tmp_path / "latent.zarr", device="cpu")
    other = next(c["codec"] for c in kept.attrs["codec"]["choice"]["candidates"] if c["codec"] != kept.method)

    def metrics(out, model, **keys):
        config = {**cfg, "metrics": {**cfg["metrics"], **keys}}
        assert main(["metrics", "--config", json.dumps(config), "--raw", str(d / "raw.zarr"), "--stats",
                     str(d / "stats.json"), "--latent", str(tmp_path / "latent.zarr"), "--model", str(model),
                     "--out", str(out)]) == 0  # fmt: skip
        return json.loads((out / "summary.json").read_text())

    summary = metrics(tmp_path / "m", model)
    method = "candidate-" + other
    assert summary["candidates"] == [method]
    assert summary["methods"][0]["method"] == kept.method
    row = next(m for m in summary["methods"] if m["method"] == method)
    assert row["label"].endswith("(candidate, not kept)")
    assert summary["best_baseline"] != method
    candidate = LatentStore(tmp_path / "m" / "candidates" / f"{other}.zarr", device="cpu")
    assert candidate.method == other
    raw = _raw(pipeline)
    vmin, span = ranges(load_stats(d / "stats.json"))
    values = [error_metrics(to_unit(raw[t, v], vmin[v], span[v]),
                            to_unit(candidate.decode_volume(t, v, "original"), vmin[v], span[v]), span[v])["psnr"]
              for t in range(raw.shape[0]) for v in range(raw.shape[1])]  # fmt: skip
    assert row["mean_psnr"] == pytest.approx(float(np.mean(values)), abs=1e-6)
    assert row["bytes"] == pytest.approx(candidate.bytes["total_bytes"])
    no_model = metrics(tmp_path / "m2", tmp_path / "no.pt")
    for plain in (no_model, metrics(tmp_path / "m3", model, candidates=False)):
        assert plain["candidates"] == [] and all(not m["method"].startswith("candidate-") for m in plain["methods"])
    assert not (tmp_path / "m3" / "candidates").exists()


#: the tables' damage: (array, how), each table's chunks read from their files and decoded there
#: (cvr.integrity.read_tables), zstd-coded or stored as they are (the small ones)
TABLE_DAMAGE = {"bounds missing": ("sz3_bound", "missing"), "bounds flipped": ("sz3_bound", "flipped"),
                "bases flipped": ("stream_base", "flipped"), "coefficients truncated": ("stream_coef", "truncated"),
                "references flipped": ("stream_refs", "flipped")}  # fmt: skip


@pytest.mark.xdist_group("kept")  # with pytest -n: the store is built on one worker, once
@pytest.mark.parametrize("damage", ["flipped", "truncated", "missing", *TABLE_DAMAGE])
def test_a_damaged_stream_is_named(pipeline, kept, tmp_path, damage):
    """Streams are read from their files directly (cvr.integrity.read_whole), and so are the
    tables: each damage refused by name, as zarr's own read refuses it."""
    import shutil

    store, _ = kept
    copy = tmp_path / "copy.zarr"
    shutil.copytree(store.path, copy)
    array, how = TABLE_DAMAGE.get(damage, ("sz3/t0_v0_s0", damage))
    chunk = next(p for p in sorted((copy / array).rglob("*")) if p.is_file() and p.name != "zarr.json")
    data = bytearray(chunk.read_bytes())
    if how == "flipped":
        data[len(data) // 2] ^= 0xFF
        chunk.write_bytes(bytes(data))
    elif how == "truncated":
        chunk.write_bytes(bytes(data[: len(data) // 2]))
    else:
        chunk.unlink()
    message = {"flipped": "is corrupt", "truncated": "is corrupt", "missing": "is missing"}[how]
    name = array.split("/")[-1]
    reader = LatentStore(copy, device="cpu")
    with pytest.raises(CvrError, match=rf"{name}.*{message}"):
        reader.decode_volume(0, 0)
    with pytest.raises(CvrError, match=rf"{name}.*{message}"):  # and again: nothing half-read was kept
        reader.decode_volume(0, 0)
    if damage not in TABLE_DAMAGE:
        reader.decode_volume(1, 1)  # the rest decodes


@pytest.mark.xdist_group("kept")
def test_the_tables_read_at_once_are_what_zarr_reads(pipeline, kept):
    """The small tables (bounds, flags, bases, predictions), read and decoded by cvr from their
    chunk files, zstd-coded or stored as they are: the values zarr reads, chunk by chunk."""
    import zarr

    store, _ = kept
    reader = LatentStore(store.path, device="cpu")
    reader.check_tables()
    codecs = set()
    for name, values in reader._tables.items():
        array = zarr.open_array(store.path / name, mode="r")
        codecs.add(len(array.metadata.codecs))
        np.testing.assert_array_equal(values, array[...])
        assert values.dtype == array.dtype
    assert codecs == {2, 3}  # a table stored as it is, and one zstd-coded


def test_the_striping_measure_sees_slice_by_slice_errors(pipeline):
    """What the striping test would see of a slice-by-slice codec: errors smooth within each
    slice and independent between slices (as the autoencoder's: 1.5 to 1.7 on its renders' data)."""
    volume = _raw(pipeline)[0, 0].astype(np.float64)
    rng = np.random.default_rng(0)
    error = rng.normal(size=volume.shape)
    for _ in range(4):  # smooth in y and x only
        error = (error + sum(np.roll(error, d, axis) for d in (1, -1) for axis in (1, 2))) / 5
    error *= 0.3 * volume.std() / error.std()
    assert striping(volume + error) > 1.1 * striping(volume)


@pytest.mark.parametrize("precision", ["fp32", pytest.param("bf16", marks=pytest.mark.bf16)])
def test_the_network_in_runs_of_slices_gives_what_one_pass_gives(monkeypatch, precision):
    """correct() runs the network over runs of z-slices with a halo (memory bounded on large
    slabs): the values of one pass over the whole slab."""
    import torch

    if precision == "bf16":
        skip_without_bf16()
    torch.manual_seed(0)
    net = corrected.CorrectionNet(3, 8, 3).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0, 0.3)
    decoded = np.random.default_rng(0).random((3, 41, 30, 20), dtype=np.float32)
    bound = np.array([0.1, 0.2, 0.3])
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    args = (np.zeros(3), np.ones(3), bound, torch.device("cpu"), dtype)
    whole = corrected.correct(net.for_inference(), decoded, *args, unit=True)
    monkeypatch.setattr(corrected, "PASS_VOXELS", 30 * 20 * 7)  # runs of 7 slices, 3 of halo each side
    runs = corrected.correct(net.for_inference(), decoded, *args, unit=True)
    tolerance = 0.0 if precision == "fp32" else 0.02 * bound.max()
    assert np.abs(whole - runs).max() <= tolerance
    assert np.abs(whole - decoded).max() > 0.1 * bound.min()  # the network did correct something


def _field(shape=(24, 32, 32), seed=0):
    """A smooth field with sharp features, in [0, 1]."""
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n) for n in shape), indexing="ij")
    v = np.sin(7 * x + 3 * y) * np.cos(5 * z) + 0.5 * (x + y > 1) + 0.02 * rng.standard_normal(shape)
    return ((v - v.min()) / (v.max() - v.min())).astype(np.float32)


@pytest.mark.parametrize("ratio", [16, 64, 200])
def test_the_searched_stream_fits_and_is_never_farther_than_the_bisections(ratio):
    """fit_best keeps, within the budget, the stream nearest the data among SZ3's predictors at
    bounds around the bisection's; never one farther than the bisection's own, and the bound it
    returns is the one the stream was coded at (every value within it)."""
    unit = _field()
    budget = unit.size * 4 / ratio
    plain, plain_bound = corrected.fit_best(unit, budget, search=False)
    assert (plain, plain_bound) == corrected.fit(lambda e: sz3_compress(unit, e), budget)
    blob, bound = corrected.fit_best(unit, budget)
    assert len(blob) <= budget
    back = sz3_decompress(blob, unit.shape)
    err = float(np.sum(np.square(back - unit, dtype=np.float64)))
    plain_err = float(np.sum(np.square(sz3_decompress(plain, unit.shape) - unit, dtype=np.float64)))
    assert err <= plain_err
    assert np.abs(back - unit).max() <= bound * (1 + 1e-6)


def test_the_search_finds_a_nearer_stream_somewhere():
    """SZ3's size and error are not smooth in its bound: over a few budgets, the search finds a
    stream nearer the data than the bisection's at least once (else it costs and buys nothing)."""
    unit = _field(seed=1)
    gains = []
    for ratio in (24, 48, 96, 160):
        budget = unit.size * 4 / ratio
        errs = [float(np.sum(np.square(sz3_decompress(b, unit.shape) - unit, dtype=np.float64)))
                for b, _ in (corrected.fit_best(unit, budget, search=s) for s in (False, True))]  # fmt: skip
        gains.append(errs[0] / errs[1])
    assert max(gains) > 1.01


@pytest.mark.parametrize("name", list(LEVELWISE))
def test_a_levelwise_stream_keeps_the_bound_and_decodes_without_its_settings(name):
    """SZ3's interpolation at level-wise bounds: its settings (read from the package's INI file)
    take effect, so at the same bound it is nearer the data than SZ3's own interpolation; every
    value stays within the bound; and the stream carries its settings, so the plain decoder reads it."""
    unit = _field()
    stream = sz3_compress(unit, 1e-3, name)
    plain = sz3_compress(unit, 1e-3, "INTERP")
    back = sz3_decompress(stream, unit.shape)
    assert np.abs(back - unit).max() <= 1e-3
    err = float(np.sum(np.square(back - unit, dtype=np.float64)))
    assert err < 0.97 * float(np.sum(np.square(sz3_decompress(plain, unit.shape) - unit, dtype=np.float64)))


@pytest.mark.parametrize("bound", [1e-2, 1e-4])
def test_the_smallest_stream_at_a_bound_is_the_smallest_of_every_predictor(bound):
    """Under an error bound SZ3's stream is the smallest of every predictor of AT_BOUND, the
    level-wise ones among them, each with its settings in effect (none is another's stream),
    and every value is within the bound."""
    unit = _field((64, 64, 64))
    streams = {a: sz3_compress(unit, bound, a) for a in AT_BOUND}
    assert set(LEVELWISE) <= set(AT_BOUND)
    assert len({streams[a] for a in ("INTERP", *LEVELWISE)}) == 1 + len(LEVELWISE)
    kept = sz3_smallest(unit, bound)
    assert len(kept) <= min(map(len, streams.values()))
    assert np.abs(sz3_decompress(kept, unit.shape) - unit).max() <= bound


def _front(shape=(32, 32, 32), seed=0):
    """A sharp front across x, rippled in y and z, with 1 % noise, in [0, 1]."""
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n) for n in shape), indexing="ij")
    v = np.tanh(40 * (x - 0.5 - 0.1 * np.sin(6 * y) - 0.1 * np.cos(5 * z))) + 0.01 * rng.standard_normal(shape)
    return ((v - v.min()) / (v.max() - v.min())).astype(np.float32)


@pytest.mark.parametrize("bound", [1e-2, 1e-3])
def test_under_a_bound_the_stream_interpolates_in_the_order_of_the_axes_that_is_smallest(bound):
    """Across a front the order in which SZ3 interpolates the axes matters: some order other than
    SZ3's own gives a stream over 5 % smaller (10 to 20 % when measured). Each order's stream
    carries it, so the plain decoder reads every one within the bound, and under a bound cvr
    keeps the smallest of them."""
    unit = _front()
    plain = sz3_compress(unit, bound, "INTERP")
    ordered = [sz3_compress(unit, bound, "INTERP", d) for d in range(DIRECTIONS)]
    assert ordered[0] == plain
    for stream in ordered:
        assert np.abs(sz3_decompress(stream, unit.shape) - unit).max() <= bound
    assert min(map(len, ordered)) < 0.95 * len(plain)
    kept = sz3_smallest(unit, bound)
    assert len(kept) <= min(map(len, ordered))
    assert np.abs(sz3_decompress(kept, unit.shape) - unit).max() <= bound
    with pytest.raises(ValueError, match="does not interpolate"):
        sz3_compress(unit, bound, "LORENZO_REG", 1)


def test_the_search_keeps_a_levelwise_stream_where_it_is_nearer():
    """At 128:1 the level-wise predictors, each bisected to a bound of its own, give a stream
    over 1 dB nearer the data than the best of SZ3's predictors around the bisection's bound
    (3.4 dB when measured); it fits the budget and its bound holds."""
    assert _search_gain_db(_field(), 128, levelwise=()) > 1.0


def _search_gain_db(unit: np.ndarray, ratio: float, **without) -> float:
    """dB by which cvr's search at ``ratio`` is nearer the data than the search with ``without``
    of fit_best's options, having checked that its stream fits and keeps its bound."""
    budget = unit.size * 4 / ratio
    blob, bound = corrected.fit_best(unit, budget)
    other, _ = corrected.fit_best(unit, budget, **without)
    assert len(blob) <= budget
    back = sz3_decompress(blob, unit.shape)
    assert np.abs(back - unit).max() <= bound * (1 + 1e-6)
    err = float(np.sum(np.square(back - unit, dtype=np.float64)))
    err_other = float(np.sum(np.square(sz3_decompress(other, unit.shape) - unit, dtype=np.float64)))
    return 10 * np.log10(err_other / err)


def test_at_a_budget_the_search_tries_the_order_of_the_axes_whose_stream_is_smallest():
    """Across a front, at 64:1, the search in the order of the axes whose interpolation gives
    the smallest stream finds a stream over 0.5 dB nearer the data than the search in SZ3's own
    order alone (1.3 to 2.9 dB at 48 to 128:1 when measured); it fits the budget, its bound
    holds, and the plain decoder reads it."""
    assert _search_gain_db(_front(), 64, orders=False) > 0.5


def test_a_sample_of_part_of_the_dataset_spends_the_bytes_per_stream(pipeline, tmp_path):
    """Where the sample is one timestep of several, a bound found on it would not say what the
    others take: the bytes are given per stream, and the store lands at the requested ratio."""
    raw = _raw(pipeline)
    per_timestep = raw[0].size
    assert raw.shape[0] >= 3
    # crops of 8: the sample's pieces may be small enough to be spread over the timesteps
    store, accounting = _encode(pipeline, tmp_path / "part.zarr", target_ratio=10,
                                correction={"sample_voxels": per_timestep, "enabled": False, "crop": 8})  # fmt: skip
    codec = store.attrs["codec"]
    assert codec["plan"]["sample"]["fraction"] <= 1.0 / raw.shape[0] + 1e-9
    assert codec["plan"]["sample"]["timesteps"] == list(range(raw.shape[0]))  # every timestep, not the first
    assert codec["allocation"]["kind"] == "stream"
    assert list(codec["allocation"]["compared"]) == ["stream"]  # one bound for all was not tried
    assert accounting["ratio_with_decoder"] == pytest.approx(10, rel=0.05)


def _voxels(boxes, k: int) -> int:
    return sum(k * (z.stop - z.start) * (y.stop - y.start) * (x.stop - x.start) for _, z, y, x in boxes)


def test_a_sample_that_holds_the_whole_dataset_is_every_slab():
    shape = (3, 2, 20, 16, 16)
    boxes = corrected.sample_boxes(shape, slab=8, voxels=10**9, side=32)
    assert [(i, z.start, z.stop) for i, z, _, _ in boxes] == [(i, a, b) for i in range(3)
                                                             for a, b in ((0, 8), (8, 16), (16, 20))]  # fmt: skip
    assert all((y.start, y.stop, x.start, x.stop) == (0, 16, 0, 16) for _, _, y, x in boxes)


def test_a_sample_of_a_dataset_whose_timestep_is_larger_spans_its_timesteps_and_space():
    """16 timesteps of 4 x 256^3 with the default sample (2^24 voxels, a quarter of a timestep):
    whole slabs would be timestep 0 alone; the boxes are one a timestep, each at its own place."""
    shape = (16, 4, 256, 256, 256)
    voxels = 1 << 24
    boxes = corrected.sample_boxes(shape, slab=256, voxels=voxels, side=32)
    assert sorted(i for i, *_ in boxes) == list(range(16))
    assert voxels // 2 < _voxels(boxes, 4) <= voxels
    assert len({(z.start, y.start, x.start) for _, z, y, x in boxes}) == len(boxes)
    for _, *box in boxes:
        for r, extent in zip(box, shape[2:], strict=True):
            assert r.start >= 0 and r.stop <= extent and r.stop - r.start >= 32


@pytest.mark.parametrize("shape, slab", [((1, 1, 1024, 1024, 1024), 16), ((2, 3, 8, 2048, 2048), 8),
                                         ((5, 1, 40, 40, 40), 40), ((1000, 2, 64, 64, 64), 64)])  # fmt: skip
def test_a_sample_is_within_its_voxels_and_the_dataset(shape, slab):
    voxels = 1 << 20
    boxes = corrected.sample_boxes(shape, slab=slab, voxels=voxels, side=32)
    assert boxes and all(0 <= i < shape[0] for i, *_ in boxes)
    for _, *box in boxes:
        for r, extent, most in zip(box, shape[2:], (slab, *shape[3:]), strict=True):
            assert 0 <= r.start < r.stop <= extent and r.stop - r.start <= most
    smallest = shape[1] * min(slab, shape[2], 32) * min(shape[3], 32) * min(shape[4], 32)
    assert _voxels(boxes, shape[1]) <= max(voxels, smallest)  # one piece of the smallest size where none fits
