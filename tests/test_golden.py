"""Golden stores: every later cvr must decode each format version's fixture to its values."""

from pathlib import Path

import numpy as np
import pytest

from cvr.formats.latent import READABLE_VERSIONS, LatentStore
from cvr.integrity import verify

GOLDEN = Path(__file__).resolve().parent / "golden"
STORES = sorted(GOLDEN.glob("latent_v*.zarr"))


def test_there_is_a_golden_store_of_the_current_format():
    from cvr.formats.latent import FORMAT_VERSION

    assert GOLDEN / f"latent_v{FORMAT_VERSION}.zarr" in STORES


@pytest.mark.parametrize("path", STORES, ids=lambda p: p.name)
def test_a_golden_store_still_decodes_to_its_values(path):
    store = LatentStore(path, device="cpu")
    assert store.attrs["format_version"] in READABLE_VERSIONS
    expected = np.load(path.with_name(path.name.replace(".zarr", "_decoded.npy")))
    decoded = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
    assert decoded.shape == expected.shape
    # NaN and Inf where the source had them (format 4 on), in the same places
    for kind in (np.isnan, np.isposinf, np.isneginf):
        assert np.array_equal(kind(decoded), kind(expected))
    finite = np.isfinite(expected)
    # float32 convolutions may differ in the last bits between CPUs and torch builds; nothing more
    span = float(expected[finite].max() - expected[finite].min())
    assert np.abs(decoded[finite] - expected[finite]).max() <= 1e-5 * max(span, 1.0)
    assert verify(path)["arrays_without_checksum"] == 0


def test_the_current_formats_golden_store_holds_what_the_format_added():
    """Format 11's store has streams predicted from a moved history (its motions not all zero),
    format 12's streams predicted from timesteps after them (references with positive offsets),
    format 13's streams predicted from the next group's keyframe,
    so that the golden test guards the moving and the references."""
    store = LatentStore(GOLDEN / "latent_v11.zarr", device="cpu")
    pred, _, motion, refs = store.predictions()
    assert motion[pred > 0].any() and not motion[pred == 0].any()
    assert (refs[pred > 0][:, 0] == -1).all()  # format 11's: from the timestep before
    store = LatentStore(GOLDEN / "latent_v12.zarr", device="cpu")
    pred, _, motion, refs = store.predictions()
    assert (refs > 0).any() and motion[pred > 0].any()
    # format 13's: a group open to the next group's keyframe (coded on its own)
    store = LatentStore(GOLDEN / "latent_v13.zarr", device="cpu")
    pred, _, _, refs = store.predictions()
    assert store.keyframe_every == 4 and not pred[[0, 4, 8]].any()
    used = np.arange(refs.shape[-1]) < pred[..., None]
    assert any(((t + refs[t][used[t]]) == (t // 4 + 1) * 4).any() for t in range(8))


@pytest.mark.parametrize("path", STORES, ids=lambda p: p.name)
def test_a_store_is_opened_once_to_choose_its_reader_and_read_it(path, monkeypatch):
    """LatentStore(path) opens the folder's Zarr group once: the group read to choose the codec's
    reader is the one that reader checks and reads (each opening parses every array's metadata
    copied into the root zarr.json)."""
    import cvr.formats.latent as latent

    opened = []
    real = latent.open_group
    monkeypatch.setattr(latent, "open_group", lambda *a, **k: opened.append(a[0]) or real(*a, **k))
    store = LatentStore(path, device="cpu")
    assert opened == [path] and store.group is not None and getattr(store, "_opened", None) is None
    assert store.decode_timestep(0).shape == tuple(store.shape[1:])
