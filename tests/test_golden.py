"""Golden stores: every later cvr must decode each format version's fixture to its values."""

from pathlib import Path

import numpy as np
import pytest

from cvr.integrity import verify
from cvr.latent import READABLE_VERSIONS, LatentStore

GOLDEN = Path(__file__).resolve().parent / "golden"
STORES = sorted(GOLDEN.glob("latent_v*.zarr"))


def test_there_is_a_golden_store_of_the_current_format():
    from cvr.latent import FORMAT_VERSION

    assert GOLDEN / f"latent_v{FORMAT_VERSION}.zarr" in STORES


@pytest.mark.parametrize("path", STORES, ids=lambda p: p.name)
def test_a_golden_store_still_decodes_to_its_values(path):
    store = LatentStore(path, device="cpu")
    assert store.attrs["format_version"] in READABLE_VERSIONS
    expected = np.load(path.with_name(path.name.replace(".zarr", "_decoded.npy")))
    decoded = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
    assert decoded.shape == expected.shape
    # float32 convolutions may differ in the last bits between CPUs and torch builds; nothing more
    span = (expected.max(axis=(0, 2, 3, 4)) - expected.min(axis=(0, 2, 3, 4)))[None, :, None, None, None]
    assert np.abs(decoded - expected).max() <= 1e-5 * max(float(span.max()), 1.0)
    assert verify(path)["arrays_without_checksum"] == 0
