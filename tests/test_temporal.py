"""Time in the default codec (format 9 on): streams coded from the timesteps before them, keyframes
that bound random access, blocks that each start at one, and a store whose predictions are
damaged refused."""

import shutil

import numpy as np
import pytest
import zarr

from cvr import config as cvr_config
from cvr.codecs import temporal
from cvr.codecs.corrected_sz3.reader import CorrectedSZ3Store
from cvr.encode import encode, encode_block, encode_gather, encode_plan
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.ingest import ingest
from cvr.normalise import normalise
from tests.conftest import tiny_config

T = 12
pytestmark = pytest.mark.xdist_group("temporal")  # with pytest -n: the module's stores are written once, on one worker


@pytest.fixture(scope="module")
def dense(tmp_path_factory):
    """12 timesteps of two fields drifting a little from one dump to the next (time-dense output),
    ingested and normalised; the config of an SZ3/SPERR store without a network."""
    root = tmp_path_factory.mktemp("dense")
    rng = np.random.default_rng(0)
    z, y, x = np.meshgrid(*[np.linspace(0, 2 * np.pi, n) for n in (16, 24, 32)], indexing="ij")
    data = np.empty((T, 2, *z.shape), dtype=np.float32)
    grains = rng.normal(size=z.shape)  # a fixed fine structure the spatial predictors cannot guess
    for t in range(T):
        data[t, 0] = np.sin(z + 0.05 * t) * np.cos(y - 0.03 * t) + 0.3 * grains
        data[t, 1] = np.where(np.sin(2 * x + 0.04 * t) > 0.3, 1.0, 0.0) + 0.2 * grains * (1 + 0.01 * t)
    folder = root / "input"
    folder.mkdir()
    for t in range(T):
        np.save(folder / f"step{t:03d}.npy", data[t])
    cfg = tiny_config(root, synthetic={"enabled": False},
                      input={"format": "npy", "glob": str(folder / "step*.npy"), "axis_order": "vzyx"},
                      encode={"codec": "corrected-sz3", "sz3_search": False, "bases": ["sz3", "sperr"],
                              "correction": {"enabled": False}})  # fmt: skip
    d = cvr_config.dataset_dir(cfg)
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    return data, cfg, d


def _bound(data):
    return 1e-2 * float(data[:, 0].max() - data[:, 0].min())


STORES = {"bound_alone": lambda data: {"max_abs_error": _bound(data), "temporal": {"keyframe_every": 1}},
          "bound_timed": lambda data: {"max_abs_error": _bound(data), "temporal": {"keyframe_every": 4}},
          "ratio_alone": lambda data: {"target_ratio": 16, "temporal": {"keyframe_every": 1}},
          "ratio_timed": lambda data: {"target_ratio": 16, "temporal": {"keyframe_every": 4}},
          "bound_one_chain": lambda data: {"max_abs_error": _bound(data), "temporal": {"keyframe_every": T}}}


def _store(dense, name):
    data, cfg, d = dense
    encode_settings = STORES[name](data)
    out = d / f"{name}.zarr"
    if not out.exists():
        c = cvr_config.load({**cfg, "encode": {**cfg["encode"], **encode_settings}})
        encode(c, d / "raw.zarr", d / "stats.json", None, out)
    return LatentStore(out, device="cpu")


def _decoded(store):
    return np.stack([store.decode_timestep(t) for t in range(store.shape[0])])


def _psnr(decoded, data):
    span = data.max(axis=(0, 2, 3, 4)) - data.min(axis=(0, 2, 3, 4))
    mse = np.mean((decoded.astype(np.float64) - data) ** 2, axis=(0, 2, 3, 4))
    return 10 * np.log10(span**2 / mse)


def test_under_a_bound_time_takes_fewer_bytes_and_every_value_stays_within_it(dense):
    data = dense[0]
    bound = _bound(data)
    alone, timed = _store(dense, "bound_alone"), _store(dense, "bound_timed")
    assert not alone.predictions()[0].any() and timed.predictions()[0].any()
    for store in (alone, timed):
        assert np.abs(_decoded(store) - data).max() <= bound
    ratio = timed.attrs["bytes"]["ratio_with_decoder"] / alone.attrs["bytes"]["ratio_with_decoder"]
    assert ratio > 1.2, ratio
    saved = timed.attrs["codec"]["temporal"]["per_variable"]
    assert sum(v["bytes"] for v in saved.values()) < sum(v["bytes_without_time"] for v in saved.values())


def test_at_a_ratio_time_brings_the_store_nearer_the_data_at_the_same_bytes(dense):
    data = dense[0]
    alone, timed = _store(dense, "ratio_alone"), _store(dense, "ratio_timed")
    a, b = (s.attrs["bytes"]["total_bytes"] for s in (alone, timed))
    assert abs(a - b) <= 0.02 * a
    gain = _psnr(_decoded(timed), data) - _psnr(_decoded(alone), data)
    assert (gain > 0.5).all(), gain
    reported = timed.attrs["codec"]["temporal"]["per_variable"]
    assert all(v["db_gained"] > 0.5 for v in reported.values()), reported
    assert "from the timesteps before" in timed.codec_line()


def test_a_keyframe_that_time_pays_on_takes_twice_its_share_and_its_chain_the_rest(dense):
    """At equal bytes per stream, a group's keyframe whose next timestep the probe finds nearer
    the data predicted from it is coded at KEY_WEIGHT times its share, the rest of its group at
    (n - KEY_WEIGHT) / (n - 1) of theirs (keyframe_every 4: 2 and 2/3), the store's bytes the
    same (test above)."""
    timed = _store(dense, "ratio_timed")
    pred = timed.predictions()[0]
    size = np.array([[(timed.path / "sz3" / f"t{t}_v{v}_s0" / "c" / "0" / "0" / "0").stat().st_size
                      for v in range(2)] for t in range(T)])  # fmt: skip
    weighted = 0
    for v in range(2):
        for key in range(0, T, 4):
            if pred[key + 1 : key + 4, v, 0].all():  # a chain time paid on
                others = size[key + 1 : key + 4, v].mean()
                assert 2.0 < size[key, v] / others < 4.0, (v, key, size[key : key + 4, v])
                weighted += 1
    assert weighted >= 3, pred[..., 0]


def test_a_chain_that_the_weighed_keyframe_leaves_worse_off_is_coded_without_time(tmp_path):
    """Where the probe weighs a keyframe (its next timestep is predicted well) but the rest of the
    chain gains less from time than the keyframe's bytes cost it, the chain is coded without time:
    every variable at least as near the data as in the store without time, at the same bytes.
    (Format 12's golden store, before: its second variable 2.9 dB farther than without time.) The
    data are the golden stores' five timesteps, each a drift of the first."""
    from cvr import synth

    cfg = cvr_config.load({"dataset": "golden", "results": str(tmp_path),
                           "synthetic": {"shape": [8, 16, 24], "variables": 2, "seed": 1, "timesteps": 5},
                           "encode": {"codec": "corrected-sz3", "target_ratio": 6, "correction": {"enabled": False}}})
    d = cvr_config.dataset_dir(cfg)
    synth.write(cfg, d / "input")
    first = np.load(d / "input" / "t0000.npy")
    for t in range(1, 5):
        step = np.load(d / "input" / f"t{t:04d}.npy")
        drifted = (1 + 0.02 * t) * first + 0.05 * t * (step - first) + 0.01 * t
        drifted = np.take(drifted, np.clip(np.arange(drifted.shape[-1]) - t, 0, drifted.shape[-1] - 1), -1)
        np.save(d / "input" / f"t{t:04d}.npy", drifted.astype(np.float32))
    cfg = cvr_config.load({**cfg, "synthetic": {**cfg["synthetic"], "enabled": False}, "input": {
        **cfg["input"], "format": "npy", "glob": str(d / "input" / "t*.npy"), "axis_order": "vzyx"}})  # fmt: skip
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    data = np.stack([np.load(d / "input" / f"t{t:04d}.npy") for t in range(5)]).astype(np.float64)
    stores = {}
    for every in (8, 1):
        c = cvr_config.load({**cfg, "encode": {**cfg["encode"], "temporal": {"keyframe_every": every}}})
        encode(c, d / "raw.zarr", d / "stats.json", None, tmp_path / f"every{every}.zarr")
        stores[every] = LatentStore(tmp_path / f"every{every}.zarr", device="cpu")
    timed, alone = (_psnr(_decoded(stores[e]), data) for e in (8, 1))
    assert (timed >= alone - 1e-6).all(), (timed, alone)
    assert (timed > alone + 1.0).any(), (timed, alone)  # time still pays on the other variable
    pred = stores[8].predictions()[0]
    assert pred.any() and not pred.all(), pred[..., 0]
    b = [stores[e].attrs["bytes"]["total_bytes"] for e in (8, 1)]
    assert abs(b[0] - b[1]) <= 0.02 * b[1], b
    reported = stores[8].attrs["codec"]["temporal"]["per_variable"]
    assert all(v["db_gained"] >= 0 for v in reported.values()), reported


def _decoding_one(store, t: int, monkeypatch) -> tuple[np.ndarray, list[int]]:
    """Timestep t decoded from a freshly opened copy of ``store``, and the timesteps whose streams
    that read."""
    fresh = LatentStore(store.path, device="cpu")
    seen = []
    real = CorrectedSZ3Store._decoded

    def counting(self, t, streams):
        seen.append(t)
        return real(self, t, streams)

    monkeypatch.setattr(CorrectedSZ3Store, "_decoded", counting)
    return fresh.decode_timestep(t), seen


def test_decoding_one_timestep_decodes_only_its_group(dense, monkeypatch):
    """keyframe_every 4: timestep 7 needs timesteps 4 to 6 and the next group's keyframe 8 at most
    (keyframe_every others: an open group, format 13), the last group's 11 only 8 to 10 (no
    keyframe after it), and each gives what decoding every timestep in order gives."""
    store = _store(dense, "bound_timed")
    expected = _decoded(store)
    values, seen = _decoding_one(store, 7, monkeypatch)
    assert np.array_equal(values, expected[7])
    assert set(seen) <= {4, 5, 6, 7, 8} and 7 in seen
    values, seen = _decoding_one(store, 11, monkeypatch)
    assert np.array_equal(values, expected[11])
    assert set(seen) <= {8, 9, 10, 11} and 11 in seen
    pred, _, _, refs = store.predictions()
    assert not pred[[0, 4, 8]].any()  # the keyframes
    used = np.arange(temporal.MAX_ORDER) < pred[..., None]
    # a stream of the first two groups refers to the next group's keyframe
    assert any(((t + refs[t][used[t]]) == (t // 4 + 1) * 4).any() for t in range(8))


def test_the_last_timestep_of_a_long_chain_decodes_each_stream_before_it_once(dense, monkeypatch):
    """One keyframe for all 12 timesteps: decoding the last from a fresh store decodes each
    stream of its chain once, not again for each timestep after it (the reader's history kept
    the least recently used and lost t - 1 first: the work grew exponentially with the chain,
    75 s for the last of 16 timesteps of 64^3), and gives what a pass in order gives."""
    store = _store(dense, "bound_one_chain")
    pred = store.predictions()[0]
    assert pred[1:].any() and pred.max() > 1  # predicted streams, some from two timesteps back or more
    expected = _decoded(store)
    fresh = LatentStore(store.path, device="cpu")
    seen = []
    real = CorrectedSZ3Store._decoded

    def counting(self, t, streams):
        seen.extend((t, *st) for st in streams)
        return real(self, t, streams)

    monkeypatch.setattr(CorrectedSZ3Store, "_decoded", counting)
    assert np.array_equal(fresh.decode_timestep(T - 1), expected[T - 1])
    assert len(seen) == len(set(seen))
    # and a pass backwards, as a viewer stepping back: each timestep's streams decoded once more at most
    seen.clear()
    for t in range(T - 1, -1, -1):
        assert np.array_equal(fresh.decode_timestep(t), expected[t])
    assert len(seen) <= 2 * T * 2 * len(store.slabs)


def test_each_block_starts_at_a_keyframe_and_the_gathered_store_decodes_as_one_encode(dense, tmp_path):
    _, cfg, d = dense
    c = cvr_config.load({**cfg, "blocks": 2, "encode": {**cfg["encode"], "target_ratio": 16,
                                                       "temporal": {"keyframe_every": 4}}})  # fmt: skip
    plan = tmp_path / "plan.json"
    encode_plan(c, d / "raw.zarr", d / "stats.json", None, plan)
    blocks = [encode_block(c, d / "raw.zarr", d / "stats.json", None, plan, b, tmp_path / f"b{b}.zarr") for b in (0, 1)]
    encode_gather(c, d / "raw.zarr", d / "stats.json", None, plan, blocks, tmp_path / "latent.zarr")
    store = LatentStore(tmp_path / "latent.zarr", device="cpu")
    pred = store.predictions()[0]
    assert not pred[[0, 4, 6, 8]].any() and pred.any()  # the blocks are timesteps 0-5 and 6-11
    assert store.attrs["codec"]["temporal"]["per_variable"]
    fresh = LatentStore(tmp_path / "latent.zarr", device="cpu")
    assert np.array_equal(fresh.decode_timestep(11), _decoded(store)[11])


def test_no_time_when_every_timestep_is_a_keyframe(dense):
    store = _store(dense, "ratio_alone")
    assert store.attrs["codec"]["temporal"]["predicted_streams"] == 0
    assert "from the timesteps before" not in store.codec_line()


@pytest.mark.parametrize("edit", ["at_timestep_0", "chain_too_long", "not_a_mode"])
def test_damaged_predictions_are_refused(dense, tmp_path, edit):
    """Beyond the seal (a rewritten chunk is refused by its SHA-256 first), the reader checks the
    predictions themselves: one at timestep 0, a chain longer than the keyframes allow, a mode
    that is none."""
    src = _store(dense, "bound_timed").path
    copy = tmp_path / "copy.zarr"
    shutil.copytree(src, copy)
    array = zarr.open_array(copy / temporal.PRED_ARRAY, mode="r+")
    values = array[...]
    if edit == "at_timestep_0":
        values[0, 0, 0] = 1
    elif edit == "chain_too_long":
        values[1:8, 0, 0] = 1
    else:
        values[3, 1, 0] = 7
    array[...] = values
    with pytest.raises(CvrError, match=temporal.PRED_ARRAY):
        LatentStore(copy, device="cpu").decode_timestep(5)


def test_the_check_of_predictions_names_what_is_wrong():
    pred = np.zeros((6, 1, 2), dtype=np.uint8)
    coef = np.zeros((6, 1, 2, 3), dtype=np.float32)
    assert temporal.check_predictions(pred, coef, 4) is None
    pred[1], pred[2], pred[3] = 1, 2, 2
    assert temporal.check_predictions(pred, coef, 4) is None  # depths 1, 2, 3
    pred[4] = 1
    assert "more than 3 timesteps" in temporal.check_predictions(pred, coef, 4)
    pred[4] = 0
    pred[2, 0, 1] = 0  # t-1 coded on its own: t=3 still needs t=1 through its t-2
    assert temporal.check_predictions(pred, coef, 4) is None
    coef[3, 0, 0, 0] = np.nan
    assert "non-finite" in temporal.check_predictions(pred, coef, 4)
    coef[3, 0, 0, 0] = 0
    assert temporal.groups(range(3, 13), 4) == [[3], [4, 5, 6, 7], [8, 9, 10, 11], [12]]
    # from format 10 a prediction reaches up to four timesteps back; format 9's two
    pred[:] = 0
    pred[1], pred[2], pred[3] = 1, 2, 3
    assert temporal.check_predictions(pred, coef, 4) is None
    assert "other than 0 to 2" in temporal.check_predictions(pred, coef, 4, temporal.max_order_of(9))
    pred[4] = 4
    assert temporal.check_predictions(pred, coef, 5) is None  # timestep 4 from 0 to 3: depth 4
    assert "more than 3 timesteps" in temporal.check_predictions(pred, coef, 4)
    pred[4] = 5
    assert "other than 0 to 4" in temporal.check_predictions(pred, coef, 8)


def test_the_prediction_is_the_fit_the_encoder_made():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 6, 7, 8)).astype(np.float32)
    moved = np.concatenate([a[:, 1:], a[:, -1:]], axis=1)  # a one voxel on along y, the edge repeated
    twice = temporal.smooth(temporal.smooth(b))
    target = (0.7 * a + 0.3 * moved + 0.5 * temporal.smooth(a) + 0.2 * b - 0.4 * twice + 0.1).astype(np.float32)
    coef = temporal.fit([a, b], target)
    want = dict.fromkeys(temporal.TERMS, 0.0) | {"x1": 0.7, "x1[y+1]": 0.3, "B x1": 0.5, "x2": 0.2, "B2 x2": -0.4,
                                                  "1": 0.1}  # fmt: skip
    assert np.allclose(coef, list(want.values()), atol=1e-4)
    assert np.abs(temporal.predict([a, b], coef) - target).max() < 1e-5
    one = temporal.fit([a], target)  # from t-1 alone: x(t-2)'s terms 0
    assert not one[temporal.TERMS.index("x2"):-1].any() and np.isfinite(one).all()
    # a constant slab: every term the same, the smallest coefficients that fit
    flat = np.ones((4, 5, 6), dtype=np.float32)
    assert np.allclose(temporal.predict([flat, flat], temporal.fit([flat, flat], 2 * flat)), 2.0)


def test_the_writer_fits_all_the_terms_and_format_9s_alone_and_keeps_the_cheaper():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(2, 6, 7, 8)).astype(np.float32)
    simple = temporal.fit([a, b], (0.6 * a + 0.3 * b).astype(np.float32), only=temporal.SIMPLE)
    assert all(c == 0 for name, c in zip(temporal.TERMS, simple, strict=True) if name not in temporal.SIMPLE)
    moved = np.concatenate([a[:, 1:], a[:, -1:]], axis=1)  # needs a term format 9 had not
    target = (0.5 * a + 0.5 * moved).astype(np.float32)
    c, motion, guess, size = temporal.fitted([a, b], target, 0.0)
    assert c[temporal.TERMS.index("x1[y+1]")] > 0.4 and np.abs(guess - target).max() < 1e-4 and size is None
    assert motion == (0, 0, 0)  # half a voxel's drift of noise: no whole-voxel motion is nearer
    c, motion, guess, size = temporal.fitted([a, b], target, 1e-3)  # by SZ3's stream of the residual at the bound
    assert c[temporal.TERMS.index("x1[y+1]")] > 0.4
    from cvr.codecs.sz3 import sz3_compress

    assert size == len(sz3_compress(target - guess, 1e-3))  # what promising would compress again



def test_a_lean_prediction_leaves_out_the_terms_that_do_not_pay_for_their_passes():
    """A field that is x(t-1), its smoothing and a little noise: the lean fit keeps what carries
    it, leaves out most of the rest (fewer passes over the slab for the reader), and its squared
    error stays within LEAN_ERROR of the fit of every term; the writer takes it where all the
    terms would have won."""
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(2, 12, 14, 16)).astype(np.float32)
    target = (0.6 * a + 0.4 * temporal.smooth(a) + 0.05 * b + 0.01 * rng.normal(size=a.shape)).astype(np.float32)

    def error(c):
        return float(np.sum((temporal.predict([a, b], c) - target).astype(np.float64) ** 2))

    full, lean, simple = temporal.fits([a, b], target)
    assert np.array_equal(full, temporal.fit([a, b], target))
    assert np.array_equal(lean, temporal.lean_fit([a, b], target))
    assert error(full) <= error(lean) <= (1 + temporal.LEAN_ERROR) * error(full)
    assert temporal.passes_of(lean) < temporal.passes_of(full) / 2
    kept = {name for name, c in zip(temporal.TERMS, lean, strict=True) if c != 0}
    assert {"x1", "B x1", "1"} <= kept and len(kept) < len(temporal.TERMS) // 2
    assert all(c == 0 for name, c in zip(temporal.TERMS, simple, strict=True) if name not in temporal.SIMPLE)
    c, _, guess, _ = temporal.fitted([a, b], target, 0.0)
    assert temporal.passes_of(c) <= temporal.passes_of(lean) and np.allclose(guess, temporal.predict([a, b], c))

def test_format_9s_prediction_is_still_computed_as_it_was():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 4, 5, 6)).astype(np.float32)
    c = np.array([0.7, 0.2, 0.5, 0.1], dtype=np.float32)
    want = a * c[0]
    want += b * c[1]
    want += temporal.smooth(a) * c[2]
    want += c[3]
    assert np.array_equal(temporal.predict([a, b], c), want)
    assert temporal.coefs_of(9) == 4 and temporal.coefs_of(10) == temporal.COEFS


def _format_10_prediction(history, c):
    """Format 10's prediction as its spec writes it: each axis padded by its edge and summed
    ((a + b) + c) x third, every term times its coefficient added in TERMS' order, 0 or not."""
    def smooth(v):
        out = v
        for axis in range(3):
            if out.shape[axis] == 1:
                continue
            p = np.concatenate([np.take(out, [0], axis), out, np.take(out, [-1], axis)], axis=axis)
            n = out.shape[axis]
            out = (np.take(p, range(n), axis) + np.take(p, range(1, n + 1), axis)) + np.take(p, range(2, n + 2), axis)
            out = out * np.float32(1.0 / 3.0)
        return out

    def moved(v, axis, d):
        idx = np.clip(np.arange(v.shape[axis]) + d, 0, v.shape[axis] - 1)
        return np.take(v, idx, axis)

    x1 = history[0]
    b1 = smooth(x1)
    b2 = smooth(b1)
    terms = [x1, *(moved(x1, a, d) for a in range(3) for d in (-1, 1)), b1, b2, smooth(b2)]
    if len(history) > 1:
        terms += [history[1], smooth(history[1]), smooth(smooth(history[1]))]
    else:
        terms += [None] * 3
    terms += [history[j] if len(history) > j else None for j in (2, 3)]
    out = None
    for term, w in zip(terms, c[:-1], strict=True):
        if term is not None:
            out = term * w if out is None else out + term * w
    return out + c[-1]


@pytest.mark.parametrize("shape", [(6, 7, 8), (1, 5, 9), (2, 1, 3), (5, 6, 1), (9, 8, 7, "strided")])
def test_the_prediction_has_format_10s_bits_whichever_terms_are_zero(shape):
    """The reader skips a term whose coefficient is 0, smooths and shifts over flat runs into
    buffers it reuses, with no padded copy: the same bits as the spec's sum of every term (the
    encoder's residual was taken from those), a history that is a strided view included."""
    rng = np.random.default_rng(3)
    strided = shape[-1] == "strided"
    shape = shape[:3]
    history = list(rng.normal(size=(4, *shape)).astype(np.float32))
    if strided:  # every other x of a wider slab: not contiguous
        history = [h[..., ::2] for h in rng.normal(size=(4, *shape[:2], 2 * shape[2])).astype(np.float32)]
    for order in (1, 2, 4):
        for zeros in (0.0, 0.5, 1.0):
            c = rng.normal(size=temporal.COEFS).astype(np.float32)
            c[:-1][rng.random(temporal.COEFS - 1) < zeros] = 0
            got, want = temporal.predict(history[:order], c), _format_10_prediction(history[:order], c)
            assert got.dtype == np.float32 and np.array_equal(got, want)
    simple = temporal.fit(history[:2], history[2], only=temporal.SIMPLE)
    assert np.array_equal(temporal.predict(history[:2], simple), _format_10_prediction(history[:2], simple))


@pytest.mark.parametrize("shape", [(8, 9, 10), (1, 6, 7)])
def test_the_smoothed_copies_one_prediction_hands_back_give_the_next_the_same_bits(shape):
    """In a pass over time, t's x(t-1) is t+1's x(t-2): the copies of it smoothed once and twice
    that t's prediction keeps are taken by t+1's in place of smoothing it again, with the spec's
    bits, whichever terms are zero; the copies kept are arrays of their own, left unchanged."""
    rng = np.random.default_rng(11)
    steps = list(rng.normal(size=(6, *shape)).astype(np.float32))
    for zeros in (0.0, 0.5):
        carried: tuple = ()
        for t in range(4, 6):
            history = [steps[t - j] for j in range(1, 5)]
            c = rng.normal(size=temporal.COEFS).astype(np.float32)
            c[:-1][rng.random(temporal.COEFS - 1) < zeros] = 0
            keep: list = []
            got = temporal.predict(history, c, [(), carried], keep)
            assert np.array_equal(got, _format_10_prediction(history, c))
            smoothed = [temporal.smooth(history[0])]
            smoothed.append(temporal.smooth(smoothed[0]))
            assert len(keep) <= temporal.KEPT_SMOOTHED
            assert all(np.array_equal(k, want) for k, want in zip(keep, smoothed, strict=False))
            snapshot = [k.copy() for k in keep]
            got += 1.0  # as the reader adds a residual to it
            assert all(np.array_equal(k, before) for k, before in zip(keep, snapshot, strict=True))
            carried = tuple(keep)


def test_a_pass_over_time_decodes_the_same_bits_with_the_smoothed_copies_kept_or_not(dense, monkeypatch):
    """The reader keeps each stream's last smoothed copies for the next timestep's prediction:
    a pass over a store coded from the timesteps before gives the bits of a pass that keeps none."""
    store = _store(dense, "ratio_timed")
    assert store.predictions()[0].any()
    kept = _decoded(store)
    assert store._smoothed  # the copies were kept
    monkeypatch.setattr(temporal, "KEPT_SMOOTHED", 0)
    fresh = LatentStore(store.path, device="cpu")
    assert np.array_equal(_decoded(fresh), kept) and not fresh._smoothed


def test_predictions_keep_no_memory_of_each_other_on_any_thread():
    """A prediction's result is the caller's own (the reader adds the residual to it in place and
    keeps it as history), and threads predicting side by side, slabs of two shapes in turn, get
    the spec's bits: nothing is carried from one call to the next."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(5)
    cases = []
    for shape in ((6, 7, 8), (3, 9, 5)) * 4:
        history = list(rng.normal(size=(4, *shape)).astype(np.float32))
        c = rng.normal(size=temporal.COEFS).astype(np.float32)
        cases.append((history, c, _format_10_prediction(history, c)))
    first = temporal.predict(cases[0][0], cases[0][1])
    first += 1.0  # as the reader adds a residual
    again = temporal.predict(cases[0][0], cases[0][1])
    assert np.array_equal(again, cases[0][2]) and not np.shares_memory(first, again)
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda case: temporal.predict(case[0], case[1]), cases * 8))
    assert all(np.array_equal(g, case[2]) for g, case in zip(got, cases * 8, strict=True))
    assert len({id(g) for g in got}) == len(got)


def test_the_smoothing_is_a_box_mean_with_its_edges_repeated():
    v = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4)
    padded = np.pad(v.astype(np.float64), 1, mode="edge")
    box = sum(padded[i:i + 2, j:j + 3, k:k + 4] for i in range(3) for j in range(3) for k in range(3)) / 27
    assert np.allclose(temporal.smooth(v), box, atol=1e-5)
    assert temporal.smooth(v).dtype == np.float32 and temporal.smooth(v[:1]).shape == (1, 3, 4)
    buffers = [np.full_like(v, np.nan), np.full_like(v, np.nan)]  # written whole: none of the NaN left
    into = temporal.smooth(v, buffers)
    assert any(into is b for b in buffers) and np.array_equal(into, temporal.smooth(v))
    with pytest.raises(ValueError, match="C-contiguous"):
        temporal.smooth(v, [np.empty((2, 3, 8), np.float32)[..., ::2], buffers[0]])


@pytest.mark.parametrize("keyframe_every", [1, 4])
def test_at_a_ratio_under_one_bound_for_all_time_keeps_the_plans_bytes(dense, tmp_path, keyframe_every):
    """Where the plan spends a target ratio's bytes as one bound for all streams (a dataset its
    sample covers whole), a predicted stream is given its own stream's bytes and kept where it
    is nearer the data: time raised the ratio past the target (the hydration dataset at 32:1
    came out 37.4:1, 0.5 dB below the store without time) instead of the quality."""
    import json

    data, cfg, d = dense
    c = cvr_config.load({**cfg, "encode": {**cfg["encode"], "target_ratio": 16,
                                           "temporal": {"keyframe_every": keyframe_every}}})  # fmt: skip
    plan_path = tmp_path / "plan.json"
    encode_plan(c, d / "raw.zarr", d / "stats.json", None, plan_path)
    plan = json.loads(plan_path.read_text())
    spans = data.max(axis=(0, 2, 3, 4)) - data.min(axis=(0, 2, 3, 4))
    plan["body"]["allocation"] = {"kind": "one", "bound": [float(3e-3 * s) for s in spans], "bases": ["sz3"]}
    plan_path.write_text(json.dumps(plan))
    out = encode_block(c, d / "raw.zarr", d / "stats.json", None, plan_path, 0, tmp_path / "block.zarr")
    group = zarr.open_group(out, mode="r")
    written = group.attrs["block"]["written"]["temporal"]
    total = [sum(v[key] for v in written) for key in ("bytes", "bytes_without_time")]
    sse = [sum(v[key] for v in written) for key in ("sse", "sse_without_time")]
    if keyframe_every == 1:
        assert total[0] == total[1] and sse[0] == sse[1]
        return
    assert total[1] * 0.97 <= total[0] <= total[1], total
    assert sse[0] < 0.7 * sse[1], sse


@pytest.mark.parametrize("edit", [{"variable_scale": [1.5]}, {"variable_scale": ["x", 1.0]},
                                  {"variable_scale": [1.0, -1.0]}, {"bytes_per_voxel": "0.25"},
                                  {"slower_margin_db": -1.0}, {"slower_margin_db": "1"}])
def test_a_plan_whose_allocation_the_writer_cannot_use_is_refused_in_one_sentence(dense, tmp_path, edit):
    """A plan file (``encode --plan``) with allocation numbers the writer multiplies by, edited
    wrong: refused naming the file, before anything is written (it was a TypeError)."""
    import json

    _, cfg, d = dense
    c = cvr_config.load({**cfg, "encode": {**cfg["encode"], "target_ratio": 16}})
    plan_path = tmp_path / "plan.json"
    encode_plan(c, d / "raw.zarr", d / "stats.json", None, plan_path)
    plan = json.loads(plan_path.read_text())
    assert plan["body"]["allocation"]["kind"] == "stream"
    plan["body"]["allocation"].update(edit)
    plan_path.write_text(json.dumps(plan))
    with pytest.raises(CvrError, match=rf"^{plan_path}: the encode plan does not fit this dataset: its allocation's"):
        encode_block(c, d / "raw.zarr", d / "stats.json", None, plan_path, 0, tmp_path / "block.zarr")
    assert not (tmp_path / "block.zarr").exists()


def _smooth_field(shape, seed=0):
    """A smooth random field (noise box-smoothed four times): its shifts are told apart."""
    v = np.random.default_rng(seed).normal(size=shape).astype(np.float32)
    for _ in range(4):
        v = temporal.smooth(v)
    return v / v.std()


def test_the_history_moves_by_its_distance_in_time_times_the_motion():
    """x(t-j) at voxel i - j m is put at i, its edges repeated: copies, the same bits."""
    rng = np.random.default_rng(4)
    history = list(rng.normal(size=(3, 6, 7, 8)).astype(np.float32))
    m = (1, 0, -2)
    out = temporal.moved(history, m)
    for j, (h, o) in enumerate(zip(history, out, strict=True), start=1):
        want = h
        for axis, d in enumerate(m):
            want = np.take(want, np.clip(np.arange(h.shape[axis]) - j * d, 0, h.shape[axis] - 1), axis=axis)
        assert np.array_equal(o, want) and o.flags.c_contiguous
    assert out[0][3, 2, 1] == history[0][2, 2, 3] and out[1][3, 2, 1] == history[1][1, 2, 5]
    assert all(a is b for a, b in zip(temporal.moved(history, (0, 0, 0)), history, strict=True))


def test_the_motion_of_a_travelling_field_is_found():
    field = _smooth_field((20, 24, 28))
    for m in [(1, 0, 0), (0, -2, 0), (1, 0, -3), (0, 0, 0)]:
        past = field[4:-4, 4:-4, 4:-4]
        now = np.roll(field, m, axis=(0, 1, 2))[4:-4, 4:-4, 4:-4]  # now[i] = field[i - m]
        assert temporal.motion_of(past, now) == m
    assert temporal.motion_of(field, field + 0.01) == (0, 0, 0)  # still: no motion


def test_a_travelling_field_is_predicted_from_its_history_moved(monkeypatch):
    """A front one voxel further along z each timestep: the prediction from the history moved is
    nearer than the best without motion, and fitted keeps it (and the motion) at a bound too."""
    field = _smooth_field((40, 24, 28), seed=1)
    steps = [np.ascontiguousarray(field[12 - t : 32 - t]) for t in range(3)]  # steps[t][i] = field[i + 12 - t]
    now, history = steps[2], [steps[1], steps[0]]  # t, then t-1 and t-2: now[i] = x(t-1)[i - 1]
    c, motion, guess, size = temporal.fitted(history, now, 1e-3)
    assert motion == (1, 0, 0)
    assert np.array_equal(guess, temporal.predict(temporal.moved(history, motion), c))
    monkeypatch.setattr(temporal, "MAX_MOTION", 0)
    _, still, guess0, size0 = temporal.fitted(history, now, 1e-3)
    assert still == (0, 0, 0) and size < size0
    interior = (slice(4, -4),) * 3  # away from the repeated edge
    assert np.mean((guess - now)[interior] ** 2) < 0.1 * np.mean((guess0 - now)[interior] ** 2)


@pytest.fixture(scope="module")
def travelling(tmp_path_factory):
    """8 timesteps of a smooth field travelling one voxel along z a timestep, ingested: the
    config of an SZ3 store without a network, within a bound."""
    root = tmp_path_factory.mktemp("travelling")
    field = _smooth_field((16 + 8, 16, 20), seed=2)
    data = np.stack([field[8 - t : 24 - t][None] for t in range(8)]).astype(np.float32)  # (T, 1, 16, 16, 20)
    folder = root / "input"
    folder.mkdir()
    for t in range(data.shape[0]):
        np.save(folder / f"step{t:03d}.npy", data[t])
    bound = 1e-3 * float(data.max() - data.min())
    cfg = tiny_config(root, synthetic={"enabled": False},
                      input={"format": "npy", "glob": str(folder / "step*.npy"), "axis_order": "vzyx"},
                      encode={"codec": "corrected-sz3", "sz3_search": False, "bases": ["sz3"], "max_abs_error": bound,
                              "correction": {"enabled": False}, "temporal": {"keyframe_every": 8}})  # fmt: skip
    d = cvr_config.dataset_dir(cfg)
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    return data, cfg, d, bound


def test_a_store_of_a_travelling_field_records_its_motion_and_decodes_within_the_bound(travelling, monkeypatch):
    data, cfg, d, bound = travelling
    encode(cfg, d / "raw.zarr", d / "stats.json", None, d / "moved.zarr")
    store = LatentStore(d / "moved.zarr", device="cpu")
    pred, _, motion, _ = store.predictions()
    assert pred[1:].all() and (motion[pred > 0] == (1, 0, 0)).all() and not motion[pred == 0].any()
    decoded = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
    assert np.abs(decoded.astype(np.float64) - data).max() <= bound
    monkeypatch.setattr(temporal, "MAX_MOTION", 0)  # the same store without motion: more bytes
    encode(cfg, d / "raw.zarr", d / "stats.json", None, d / "still.zarr")
    still = LatentStore(d / "still.zarr", device="cpu")
    assert not still.predictions()[2].any()
    assert store.bytes["total_bytes"] < still.bytes["total_bytes"]


def test_a_motion_beyond_the_largest_is_refused_even_resealed(travelling, tmp_path):
    """The seal refuses a rewritten chunk; rewritten and sealed again, the reader refuses a
    motion larger than any the writer looks for (it would read the history from past its edge)."""
    from cvr.integrity import consolidate, seal

    _, cfg, d, _ = travelling
    src = d / "moved.zarr"
    if not src.exists():
        encode(cfg, d / "raw.zarr", d / "stats.json", None, src)
    copy = tmp_path / "copy.zarr"
    shutil.copytree(src, copy)
    array = zarr.open_array(copy / temporal.MOTION_ARRAY, mode="r+")
    values = array[3]  # timestep 3's chunk alone rewritten (zarr drops a chunk it writes all zeros)
    values[0, 0, 2] = temporal.MAX_MOTION + 1
    array[3] = values
    consolidate(copy)
    seal(copy)
    consolidate(copy)
    with pytest.raises(CvrError, match=f"array {temporal.MOTION_ARRAY} holds a motion of more than "
                                       f"{temporal.MAX_MOTION} voxels a timestep at timestep 3"):  # fmt: skip
        LatentStore(copy, device="cpu").decode_timestep(5)


def test_a_weighed_keyframe_takes_its_share_from_the_rest_of_its_chain():
    """At equal bytes per stream the keyframe of a chain that time pays on gets KEY_WEIGHT times
    its share; the chain's other streams split what is left: equally in time order, in a pyramid
    LEVEL_WEIGHT times more a level nearer the keyframe (an open one's next keyframe, written by
    its own group, gets none)."""
    closed, opened = temporal.coding_order(range(8, 16)), temporal.open_coding_order(range(8), 8)
    for order, after in (([0, 1, 2, 3, 4, 5, 6, 7], None), (closed, None), ([3, 4, 5], None), (opened, 8)):
        share = temporal.shares(order, after)
        written = [t for t in order if t != after]
        assert sorted(share) == sorted(written)
        assert share[order[0]] == temporal.KEY_WEIGHT
        assert sum(share.values()) == pytest.approx(len(written))
        assert share[written[-1]] == min(share.values()) < 1
    assert len({temporal.shares(list(range(8)))[t] for t in range(1, 8)}) == 1
    assert temporal.levels(range(3, 8)) == {3: 0, 4: 1, 5: 2, 6: 3, 7: 4}
    assert temporal.levels(closed) == {8: 0, 15: 1, 11: 2, 9: 3, 13: 3, 10: 4, 12: 4, 14: 4}
    assert temporal.levels(opened, 8) == {0: 0, 8: 0, 4: 1, 2: 2, 6: 2, 1: 3, 3: 3, 5: 3, 7: 3}
    share = temporal.shares(closed)
    assert share[15] / share[11] == pytest.approx(temporal.LEVEL_WEIGHT)
    assert share[11] / share[9] == pytest.approx(temporal.LEVEL_WEIGHT) and share[9] == share[13]
    share = temporal.shares(opened, 8)
    assert share[4] / share[2] == pytest.approx(temporal.LEVEL_WEIGHT) and share[1] == share[7]
    assert temporal.shares([5]) == {5: 1.0} and temporal.shares([0, 4], 4) == {0: 1.0}


def test_a_group_is_coded_in_a_pyramid_each_timestep_from_the_nearest_coded_before_it():
    """Format 12: the keyframe, the group's last, then halfway between, the earlier half first;
    each timestep's references the four nearest coded before it, nearest first, the earlier of
    two as near."""
    assert temporal.coding_order(range(8)) == [0, 7, 3, 1, 2, 5, 4, 6]
    assert temporal.coding_order([5]) == [5] and temporal.coding_order([4, 5]) == [4, 5]
    for steps in (range(3, 15), range(16), range(2, 9)):
        order = temporal.coding_order(steps)
        assert sorted(order) == list(steps) and order[:2] == [steps[0], steps[-1]]
    refs = temporal.references(temporal.coding_order(range(8)))
    assert refs[0] == [] and refs[7] == [0] and refs[3] == [0, 7] and refs[2] == [1, 3, 0, 7]
    assert refs[4] == [3, 5, 2, 1]  # 1 and 7 both three away: the earlier
    assert temporal.implied_refs(np.array([0, 2, 4])).tolist() == [[0, 0, 0, 0], [-1, -2, 0, 0], [-1, -2, -3, -4]]


def test_the_history_moves_by_each_references_own_distance_the_one_after_backwards():
    rng = np.random.default_rng(5)
    history = list(rng.normal(size=(2, 6, 7, 8)).astype(np.float32))
    before, after = temporal.moved(history, (0, 1, 0), [2, -1])  # t-2 and t+1
    assert np.array_equal(before[:, 2:], history[0][:, :-2]) and np.array_equal(after[:, :-1], history[1][:, 1:])


def test_the_check_of_references_names_what_is_wrong():
    order = temporal.coding_order(range(8))
    pred = np.zeros((8, 1, 2), dtype=np.uint8)
    refs = np.zeros((8, 1, 2, temporal.MAX_ORDER), dtype=np.int16)
    for t, rs in temporal.references(order).items():
        pred[t], refs[t, :, :, : len(rs)] = len(rs), [r - t for r in rs]
    coef = np.zeros((8, 1, 2, temporal.COEFS), dtype=np.float32)
    assert temporal.check_references(pred, refs, coef, 8) is None
    assert "more than 6 other timesteps" in temporal.check_references(pred, refs, coef, 7)
    bad = refs.copy()
    bad[3, 0, 1, 1] = 0
    assert "from timestep 3 (array stream_refs), its own" in temporal.check_references(pred, bad, coef, 8)
    bad[3, 0, 1, 1] = 5
    assert "slab 1) of timestep 3 from timestep 8" in temporal.check_references(pred, bad, coef, 8)
    bad = refs.copy()
    bad[0, 0, 0, 0], p = 7, pred.copy()
    p[0, 0, 0] = 1  # the keyframe from the group's last, which is from the keyframe
    assert "timesteps 0 and 7 each need the other" in temporal.check_references(p, bad, coef, 8)
    p[0, 0, 0] = 5
    assert "other than 0 to 4" in temporal.check_references(p, refs, coef, 8)
    coef[2, 0, 0, 3] = np.inf
    assert "non-finite" in temporal.check_references(pred, refs, coef, 8)


def test_an_open_group_refers_to_the_next_keyframe_and_needs_at_most_keyframe_every_others():
    """Format 13: the group 0 to 7 coded between its keyframe and the next one (8, coded on its
    own), each timestep from the nearest coded before it; none needs more than 8 others (the
    group's seven and the next keyframe), so a store of format 13 passes the check at a keyframe
    every 8 and one of format 12's closed groups would not."""
    order = temporal.open_coding_order(range(8), 8)
    assert order[:3] == [0, 8, 4] and sorted(order) == list(range(9))
    pred = np.zeros((9, 1, 1), dtype=np.uint8)
    refs = np.zeros((9, 1, 1, temporal.MAX_ORDER), dtype=np.int16)
    for t, rs in temporal.references(order).items():
        if t not in (0, 8):  # the keyframes coded on their own
            pred[t], refs[t, :, :, : len(rs)] = len(rs), [r - t for r in rs]
    assert refs[4, 0, 0, :2].tolist() == [-4, 4]  # the middle from both keyframes
    coef = np.zeros((9, 1, 1, temporal.COEFS), dtype=np.float32)
    assert temporal.check_references(pred, refs, coef, 8, open_groups=True) is None
    assert "more than 7 other timesteps" in temporal.check_references(pred, refs, coef, 8)
    assert "more than 7 other timesteps" in temporal.check_references(pred, refs, coef, 7, open_groups=True)


def test_a_store_predicts_streams_from_either_side_and_one_timestep_decodes_only_what_it_refers_to(
        dense, monkeypatch):  # fmt: skip
    """keyframe_every 4: a chain of the group 4 to 7 coded in an open pyramid, 4, 8 (the next
    group's keyframe, format 13), 6, 5, 7, or in time order; timestep 5 from 4 and 6 in the
    pyramid, so decoding it decodes what its references (and theirs) name and nothing of 7; the
    values those of a pass in order."""
    store = _store(dense, "bound_timed")
    pred, _, _, refs = store.predictions()
    assert (refs[pred > 0] > 0).any()  # from a timestep after
    expected = _decoded(store)
    values, seen = _decoding_one(store, 5, monkeypatch)
    assert np.array_equal(values, expected[5])
    wants = {5} | {5 + int(o) for o in refs[5][pred[5] > 0].ravel() if o}
    wants |= {r + int(o) for r in list(wants) for o in refs[r][pred[r] > 0].ravel() if o}
    assert set(seen) <= wants and 7 not in seen


def test_references_that_make_streams_need_each_other_are_refused_even_resealed(dense, tmp_path):
    from cvr.integrity import consolidate, seal

    src = _store(dense, "bound_timed").path
    copy = tmp_path / "copy.zarr"
    shutil.copytree(src, copy)
    pred = zarr.open_array(copy / temporal.PRED_ARRAY, mode="r")[...]
    array = zarr.open_array(copy / temporal.REFS_ARRAY, mode="r+")
    t = int(np.flatnonzero((pred[:, :, 0] > 0).any(axis=1) & (np.arange(T) % 4 == 3))[0])  # a group's last
    values = array[t - 3]  # its keyframe made to refer to it (a cycle: 3 after it refers back)
    values[..., 0] = 3
    array[t - 3] = values
    p = zarr.open_array(copy / temporal.PRED_ARRAY, mode="r+")
    keyed = p[t - 3]
    keyed[...] = 1
    p[t - 3] = keyed
    consolidate(copy)
    seal(copy)
    consolidate(copy)
    with pytest.raises(CvrError, match=f"array {temporal.PRED_ARRAY} makes the streams of timesteps .* each need "
                                       "the other"):  # fmt: skip
        LatentStore(copy, device="cpu").decode_timestep(t)


@pytest.mark.parametrize("name", ["bound_timed", "ratio_timed"])
def test_each_chain_keeps_the_better_of_time_order_and_the_pyramid(dense, tmp_path, monkeypatch, name):
    """Every chain is coded both ways and keeps the better, so the store is never worse than
    time order alone: within the bound, no more stream bytes; at a ratio, no farther from the
    data (the squared error summed over the streams, as the writer compares chains)."""
    data, cfg, d = dense
    both = _store(dense, name)  # before the pyramid is taken away below
    c = cvr_config.load({**cfg, "encode": {**cfg["encode"], **STORES[name](data)}})
    monkeypatch.setattr(temporal, "coding_order", lambda steps: [int(t) for t in steps])
    encode(c, d / "raw.zarr", d / "stats.json", None, tmp_path / "in_order.zarr")
    in_order = LatentStore(tmp_path / "in_order.zarr", device="cpu")
    assert not (in_order.predictions()[3] > 0).any()
    kept, alone = (s.attrs["codec"]["temporal"]["per_variable"] for s in (both, in_order))
    if name == "bound_timed":
        assert (both.predictions()[3] > 0).any()  # here the pyramid is kept on some chains
        assert sum(v["bytes"] for v in kept.values()) <= sum(v["bytes"] for v in alone.values())
    else:
        sse = [float(np.sum((_decoded(s).astype(np.float64) - data) ** 2 / (data.max(axis=(0, 2, 3, 4)) -
               data.min(axis=(0, 2, 3, 4)))[None, :, None, None, None] ** 2)) for s in (both, in_order)]  # fmt: skip
        assert sse[0] <= sse[1] * (1 + 1e-9), sse


def test_an_open_groups_reference_unlike_the_keyframe_written_stops_the_encode(dense, tmp_path, monkeypatch):
    """An open group's streams are predicted from the next group's keyframe as its own chain codes
    it again; were that stream to come out otherwise than the one the keyframe's group writes (a
    base codec that is not deterministic), the store would decode to other values: the encode
    stops with one sentence naming the keyframe, and writes nothing."""
    import collections

    from cvr.codecs import bases

    data, cfg, d = dense
    c = cvr_config.load({**cfg, "encode": {**cfg["encode"], **STORES["bound_timed"](data)}})
    real, calls = bases.smallest_at_bound, collections.Counter()

    def drifting(volume, bound, *args):  # each volume's second coding at another bound
        key = hash(np.ascontiguousarray(volume).tobytes())
        calls[key] += 1
        return real(volume, bound * (0.5 if calls[key] == 2 else 1.0), *args)

    monkeypatch.setattr(bases, "smallest_at_bound", drifting)
    out = tmp_path / "latent.zarr"
    with pytest.raises(CvrError, match=r"the keyframe of variable \d, slab 0 at timestep [48] came out differently "
                                       r"when coded again for the group before it .* nothing is written"):  # fmt: skip
        encode(c, d / "raw.zarr", d / "stats.json", None, out)
    assert not out.exists()
