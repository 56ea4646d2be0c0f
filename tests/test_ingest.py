import json

import numpy as np
import pytest
import zarr

from cvr.errors import CvrError
from cvr.ingest import ingest, natural_key
from cvr.normalise import from_unit, normalise, ranges, to_unit
from tests.conftest import tiny_config


def user_config(tmp_path, pattern, **input_keys):
    return tiny_config(tmp_path, synthetic={"enabled": False},
                       input={"glob": str(pattern), **input_keys})  # fmt: skip


def write_steps(folder, arrays, names=None):
    folder.mkdir(parents=True, exist_ok=True)
    for i, a in enumerate(arrays):
        np.save(folder / (names[i] if names else f"step{i}.npy"), a)


def test_natural_sort():
    files = ["t10.npy", "t2.npy", "t1.npy"]
    assert sorted(files, key=natural_key) == ["t1.npy", "t2.npy", "t10.npy"]


def test_round_trip_is_bit_exact_and_naturally_ordered(tmp_path):
    rng = np.random.default_rng(0)
    arrays = [rng.normal(size=(2, 5, 6, 7)).astype(np.float32) for _ in range(11)]
    write_steps(tmp_path / "in", arrays, [f"t{i}.npy" for i in range(11)])
    cfg = user_config(tmp_path, tmp_path / "in" / "t*.npy", variables=["u", "v"])
    out = ingest(cfg, tmp_path / "raw.zarr")
    group = zarr.open_group(out, mode="r")
    data = group["data"]
    assert data.shape == (11, 2, 5, 6, 7)
    assert data.metadata.dimension_names == ("time", "variable", "z", "y", "x")
    for i, a in enumerate(arrays):
        assert np.array_equal(data[i], a)
    attrs = group.attrs.asdict()
    assert attrs["variables"] == ["u", "v"]
    assert attrs["timesteps"] == [f"t{i}" for i in range(11)]
    assert len(attrs["source_files"][0]["sha256"]) == 64


def test_three_dimensional_files_are_one_variable(tmp_path):
    write_steps(tmp_path / "in", [np.ones((4, 4, 4), np.float32)] * 2)
    cfg = user_config(tmp_path, tmp_path / "in" / "*.npy")
    group = zarr.open_group(ingest(cfg, tmp_path / "raw.zarr"), mode="r")
    assert group["data"].shape == (2, 1, 4, 4, 4)
    assert group.attrs["variables"] == ["var0"]


@pytest.mark.parametrize(
    ("arrays", "message"),
    [
        ([np.ones((2, 4, 4, 4)), np.ones((2, 4, 4, 5))], "shape"),
        ([np.ones((4, 4, 4), np.float32), np.ones((4, 4, 4), np.float64)], "dtype"),
        ([np.ones((4, 4, 4)), np.full((4, 4, 4), np.nan)], "NaN or Inf"),
        ([np.ones((4, 4)), np.ones((4, 4))], "expected"),
    ],
)
def test_bad_input_is_refused_and_leaves_no_store(tmp_path, arrays, message):
    write_steps(tmp_path / "in", arrays)
    cfg = user_config(tmp_path, tmp_path / "in" / "*.npy")
    with pytest.raises(CvrError, match=message) as err:
        ingest(cfg, tmp_path / "raw.zarr")
    assert "step" in str(err.value)  # names the file
    assert not (tmp_path / "raw.zarr").exists()
    assert not list(tmp_path.glob(".raw.zarr*"))


def test_empty_glob_and_unreadable_file(tmp_path):
    cfg = user_config(tmp_path, tmp_path / "none" / "*.npy")
    with pytest.raises(CvrError, match="no input files"):
        ingest(cfg, tmp_path / "raw.zarr")
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "t0.npy").write_bytes(b"not numpy")
    cfg = user_config(tmp_path, tmp_path / "in" / "*.npy")
    with pytest.raises(CvrError, match=r"t0\.npy: not a readable"):
        ingest(cfg, tmp_path / "raw.zarr")


def test_variable_names_must_match_the_files(tmp_path):
    write_steps(tmp_path / "in", [np.ones((2, 4, 4, 4), np.float32)])
    cfg = user_config(tmp_path, tmp_path / "in" / "*.npy", variables=["a", "b", "c"])
    with pytest.raises(CvrError, match="3 variables"):
        ingest(cfg, tmp_path / "raw.zarr")


def test_normalise_matches_numpy_and_handles_a_constant_variable(tmp_path):
    rng = np.random.default_rng(1)
    arrays = [np.stack([rng.normal(3, 2, (4, 5, 6)), np.full((4, 5, 6), 7.5)]).astype(np.float32)
              for _ in range(3)]  # fmt: skip
    write_steps(tmp_path / "in", arrays)
    cfg = user_config(tmp_path, tmp_path / "in" / "*.npy")
    ingest(cfg, tmp_path / "raw.zarr")
    stats = normalise(cfg, tmp_path / "raw.zarr", tmp_path / "stats.json")
    assert json.loads((tmp_path / "stats.json").read_text()) == stats
    every = np.stack(arrays)
    v0 = stats["variables"][0]
    assert v0["min"] == pytest.approx(float(every[:, 0].min()))
    assert v0["max"] == pytest.approx(float(every[:, 0].max()))
    assert v0["mean"] == pytest.approx(float(every[:, 0].mean()), rel=1e-5)
    assert v0["std"] == pytest.approx(float(every[:, 0].std()), rel=1e-5)
    assert v0["nan"] == 0 and v0["inf"] == 0
    vmin, span = ranges(stats)
    unit = to_unit(every[:, 1], vmin[1], span[1])
    assert np.all(unit == 0)
    assert np.array_equal(from_unit(unit, vmin[1], span[1]), every[:, 1])
    unit0 = to_unit(every[:, 0], vmin[0], span[0])
    assert unit0.min() == 0 and unit0.max() == pytest.approx(1)


def test_a_killed_writers_temporary_output_is_cleaned_up(tmp_path):
    import subprocess

    from cvr.store import atomic_path

    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".out.json.tmp-{dead.pid}"
    stale.write_text("half")
    with atomic_path(tmp_path / "out.json") as tmp:
        tmp.write_text("{}")
    assert not stale.exists()
    assert (tmp_path / "out.json").read_text() == "{}"
