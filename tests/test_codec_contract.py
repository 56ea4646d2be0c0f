"""What every store codec of the registry must do, checked on each (numcodecs' tests/common.py).

On a tiny dataset made here (no training fixture: the autoencoder's model is untrained), in
seconds: plan, write, finish, open, decode; the plan round-trips through JSON; an error bound
holds on every voxel; the codec's golden stores decode to their values; a damaged array of
the codec is refused. Only the public interface (:mod:`cvr.codecs.abc`) is used.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from cvr.codecs.abc import Plan, Target, get_codec, registered
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.integrity import verify, writing
from tests.conftest import tiny_config

pytestmark = pytest.mark.xdist_group("contract")  # with pytest -n: the dataset is built on one worker, once

GOLDEN = Path(__file__).resolve().parent / "golden"
CODECS = sorted(registered())


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """raw.zarr and stats.json of a tiny synthetic dataset, and an untrained model.pt."""
    from cvr import synth
    from cvr.ingest import ingest
    from cvr.models import build_model
    from cvr.normalise import normalise

    root = tmp_path_factory.mktemp("contract")
    cfg = tiny_config(root, synthetic={"shape": [8, 16, 24], "timesteps": 2},
                      encode={"correction": {"steps": 4, "channels": 4, "layers": 2}})  # fmt: skip
    d = root / "tiny"
    synth.write(cfg, d / "input")
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    torch.manual_seed(0)
    model = build_model("jain2017")
    (d / "model").mkdir()
    torch.save({"model_config": model.model_config(), "state_dict": model.state_dict(), "summary": {}},
               d / "model" / "model.pt")  # fmt: skip
    return cfg, d


def encoded(dataset, name: str, out: Path, **encode) -> tuple[Plan, dict]:
    cfg, d = dataset
    cfg = {**cfg, "encode": {**cfg["encode"], "codec": name, "latent": "quantized", "target_ratio": 8, **encode}}
    codec = get_codec(name)(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt")
    target = Target("error_bound") if encode.get("max_abs_error") else Target("target_ratio", 8.0)
    plan = Plan(name, codec.plan(target), {"mode": "contract test", "chosen": name})
    with writing():
        written = codec.write(out, plan.body, range(codec.shape[0]))
        accounting = codec.finish(out, plan.body, written, 1.0, plan.choice)
    return plan, accounting


@pytest.mark.parametrize("name", CODECS)
def test_a_codec_plans_writes_and_its_store_decodes(dataset, name, tmp_path):
    start = time.monotonic()
    plan, accounting = encoded(dataset, name, tmp_path / "s.zarr")
    again = Plan.from_json(json.loads(json.dumps(plan.to_json())))
    assert again == plan  # the plan is JSON: cluster jobs share it
    store = LatentStore(tmp_path / "s.zarr", device="cpu")
    assert isinstance(store, get_codec(name).reader) and store.method == name
    assert store.attrs["codec"]["name"] == name and accounting["total_bytes"] > 0
    raw = np.asarray(zarr.open_group(dataset[1] / "raw.zarr", mode="r")["data"][...])
    decoded = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
    assert decoded.shape == raw.shape and np.isfinite(decoded).all()
    assert np.array_equal(decoded[1, 0], store.decode_volume(1, 0))
    assert np.allclose(store.decode_slices(1, 0, [2, 3]), store.decode_volume(1, 0, "unit")[2:4], atol=1e-6)
    verify(tmp_path / "s.zarr")
    assert time.monotonic() - start < 120


@pytest.mark.parametrize("name", CODECS)
def test_an_error_bound_holds_on_every_voxel(dataset, name, tmp_path):
    bound = 0.02
    encoded(dataset, name, tmp_path / "b.zarr", max_abs_error=bound, error_bound="absolute")
    store = LatentStore(tmp_path / "b.zarr", device="cpu")
    raw = np.asarray(zarr.open_group(dataset[1] / "raw.zarr", mode="r")["data"][...])
    decoded = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
    assert np.abs(decoded.astype(np.float64) - raw).max() <= bound


@pytest.mark.parametrize("name", CODECS)
def test_the_golden_stores_of_a_codec_decode_to_their_values(name):
    stores = [p for p in sorted(GOLDEN.glob("latent_v*.zarr"))
              if (json.loads((p / "zarr.json").read_text())["attributes"].get("codec") or {}).get("name",
                                                                                               "autoencoder") == name]
    assert stores, f"no golden store of {name}"
    for path in stores:
        store = LatentStore(path, device="cpu")
        want = np.load(path.with_name(path.name.replace(".zarr", "_decoded.npy")))
        got = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
        finite = np.isfinite(want)
        assert np.array_equal(np.isfinite(got), finite)
        assert np.abs(got[finite] - want[finite]).max() <= 1e-4 * max(1.0, float(np.abs(want[finite]).max()))


@pytest.mark.parametrize("name", CODECS)
def test_a_damaged_array_of_the_codec_is_refused(dataset, name, tmp_path):
    encoded(dataset, name, tmp_path / "s.zarr")
    owned = [a.rstrip("/") for a in get_codec(name).reader.ARRAYS]
    chunks = [p for p in sorted((tmp_path / "s.zarr").rglob("*")) if p.is_file() and p.name != "zarr.json"
              and p.relative_to(tmp_path / "s.zarr").parts[0] in owned]  # fmt: skip
    assert chunks
    data = bytearray(chunks[0].read_bytes())
    data[len(data) // 2] ^= 0x10
    chunks[0].write_bytes(bytes(data))
    with pytest.raises(CvrError, match=r"corrupt|not the chunk written there"):
        store = LatentStore(tmp_path / "s.zarr", device="cpu")
        [store.decode_timestep(t) for t in range(store.shape[0])]
