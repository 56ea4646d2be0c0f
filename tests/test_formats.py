"""Each example config of config/examples (linked from docs/inputs.md) runs the whole DAG on a
user's data of its format, and raw.zarr holds the source values exactly."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
import zarr

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted(p.stem for p in (ROOT / "config" / "examples").glob("*.yaml"))
SHAPE = (16, 16, 24)  # (Z, Y, X)
T = 2


def fields(k: int, seed: int = 0) -> np.ndarray:
    """(T, K, Z, Y, X) smooth float32 fields with a little noise."""
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n) for n in SHAPE), indexing="ij")
    out = np.empty((T, k, *SHAPE), np.float32)
    for t in range(T):
        for v in range(k):
            phase = 0.3 * t + v
            out[t, v] = np.sin(6 * x + phase) * np.cos(4 * y - phase) + z * (v + 1) + 0.05 * rng.normal(size=SHAPE)
    return out


def write_npy(root: Path, inp: dict) -> np.ndarray:
    data = fields(2)
    data[:, 1] = 101325.0  # a constant variable: must decode back exactly
    folder = root / "data" / "my_run"
    folder.mkdir(parents=True)
    for t in range(T):
        np.save(folder / f"step_{t + 1}.npy", data[t])
    return data


def write_raw(root: Path, inp: dict) -> np.ndarray:
    """Isabel's layout, its land 1e35 (the example's input.missing_value): stored as missing (NaN
    in what is returned: raw.zarr holds input.fill_value's there)."""
    data = fields(3)
    data[:, :, :4, :5, :6] = np.float32(1e35)
    folder = root / "data" / "hurricane"
    folder.mkdir(parents=True)
    for t in range(T):
        for v, name in enumerate(inp["variables"]):
            data[t, v].tofile(folder / f"{name}f{t + 1:02d}.bin.f32")
    inp["raw"]["shape"] = list(SHAPE)
    return np.where(data == np.float32(1e35), np.float32(np.nan), data)


def write_hdf5(root: Path, inp: dict) -> np.ndarray:
    import h5py

    data = fields(3)
    folder = root / "data" / "combustion"
    folder.mkdir(parents=True)
    for t in range(T):
        with h5py.File(folder / f"plt{t:05d}.h5", "w") as f:
            for v, name in enumerate(["temperature", "YH2", "YOH"]):
                f[f"fields/{name}"] = data[t, v].transpose(2, 1, 0)  # indexed [x, y, z]
    return data[:, [0, 2]]


def write_netcdf(root: Path, inp: dict) -> np.ndarray:
    import xarray as xr

    data = fields(3)
    data[1, 0, 0, 0, :4] = np.nan  # missing: in the file theta's _FillValue, stored as missing, masked
    folder = root / "data" / "supercell"
    folder.mkdir(parents=True)
    dims = ("time", "z", "y", "x")
    ds = xr.Dataset({name: (dims, data[:, v]) for v, name in enumerate(["theta", "qv", "prs"])},
                    coords={"time": np.arange(T) * 60.0})  # fmt: skip
    ds.to_netcdf(folder / "cm1out.nc", encoding={"theta": {"_FillValue": -9999.0}})
    return data[:, :2].copy()


def write_zarr(root: Path, inp: dict) -> np.ndarray:
    data = fields(2)
    folder = root / "data" / "ocean"
    folder.mkdir(parents=True)
    zarr.create_array(folder / "fields.zarr", shape=data.shape, dtype="float32")[:] = data
    return data


WRITERS = {"npy": write_npy, "raw": write_raw, "hdf5": write_hdf5, "netcdf": write_netcdf, "zarr": write_zarr}


def test_every_example_has_a_writer_and_is_in_the_inputs_page():
    assert sorted(WRITERS) == EXAMPLES
    page = (ROOT / "docs" / "inputs.md").read_text()
    for name in EXAMPLES:
        assert f"](../config/examples/{name}.yaml)" in page, f"docs/inputs.md does not link config/examples/{name}.yaml"


def assert_holds(values: np.ndarray, expected: np.ndarray) -> None:
    """raw.zarr's ``values`` are ``expected`` exactly where it has a value; where it has NaN (missing),
    input.fill_value: auto's, inside the range of the variable's known values in that volume."""
    known = ~np.isnan(expected)
    assert np.array_equal(values[known], expected[known])
    for t, k in zip(*np.nonzero((~known).any(axis=(2, 3, 4))), strict=True):
        held = expected[t, k][known[t, k]]
        assert held.min() <= values[t, k][~known[t, k]].min() and values[t, k][~known[t, k]].max() <= held.max()


def example(tmp_path: Path, name: str) -> tuple[dict, np.ndarray]:
    """config/examples/<name>.yaml with its relative paths under ``tmp_path``, where its data is
    written; the values raw.zarr must hold."""
    cfg = yaml.safe_load((ROOT / "config" / "examples" / f"{name}.yaml").read_text())
    inp = cfg["input"]
    expected = WRITERS[name](tmp_path, inp)
    if inp.get("glob"):
        inp["glob"] = str(tmp_path / inp["glob"])
    inp["files"] = [str(tmp_path / f) for f in inp.get("files", [])]
    cfg["results"] = str(tmp_path / "results")
    return cfg, expected


@pytest.mark.parametrize("name", [n for n in EXAMPLES if n != "npy"])
def test_the_example_config_ingests_its_format(tmp_path, name):
    """Every other format through `cvr ingest` and `cvr normalise` (what differs between formats),
    with config/ci.yaml under the example as the DAG has it, and the files the ingest rule
    waits for (cvr.inputs.input_paths) are the files written. The stages' shell commands and
    the rest of the DAG are the same for every format: the npy example runs them."""
    from snakemake.utils import update_config

    from cvr import config as cvr_config
    from cvr.cli import main
    from cvr.inputs import input_paths

    cfg, expected = example(tmp_path, name)
    merged = yaml.safe_load((ROOT / "config" / "ci.yaml").read_text())
    update_config(merged, cfg)  # as Snakemake merges its --configfile files
    merged = cvr_config.load(merged)
    listed = input_paths(merged)
    written = [p for p in (tmp_path / "data").rglob("*") if p.is_file()]
    assert listed and all(Path(f).exists() for f in listed)
    assert all(any(p == Path(f) or Path(f) in p.parents for f in listed) for p in written), (listed, written)
    d = cvr_config.dataset_dir(merged)
    text = json.dumps(merged)
    assert main(["ingest", "--config", text, "--out", str(d / "raw.zarr")]) == 0
    assert main(["normalise", "--config", text, "--raw", str(d / "raw.zarr"), "--out", str(d / "stats.json")]) == 0
    raw = zarr.open_group(d / "raw.zarr", mode="r")
    assert_holds(raw["data"][:], expected)
    assert raw.attrs["reader"]["format"] == name
    assert (d / "stats.json").is_file()
    if name == "raw":  # the land, masked as NaN is
        assert np.count_nonzero(raw["mask"][:]) == T * 3 * 4 * 5 * 6 and raw.attrs["suspected_missing_value"] == {}
    if name == "netcdf":  # theta's _FillValue, missing under the default nonfinite: error
        assert np.count_nonzero(raw["mask"][:]) == 4 and raw.attrs["nonfinite_policy"] == "error"
        assert raw.attrs["declared_missing"] == {"theta": {"_FillValue": [-9999.0]}, "qv": {"_FillValue": ["NaN"]}}


@pytest.mark.slow
def test_the_npy_example_runs_through_the_dag(tmp_path):
    """The npy example through Snakemake's ingest, normalise, training, encoding and the metrics,
    each one job (blocks: 1), and decoded back (the stages after encode read latent.zarr alone,
    whatever the input's format: the CI DAG test runs them to the report, over blocks)."""
    cfg, expected = example(tmp_path, "npy")
    # training's few steps are enough to have a model to encode with
    cfg["train"] = {"max_steps": 6, "eval_every": 3, "checkpoint_every": 3}
    # the candidate encode did not keep is scored by the CI DAG's test; here it would be encoded again
    cfg["metrics"] = {"candidates": False}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    d = tmp_path / "results" / cfg["dataset"]
    target = d / "metrics/summary.json"
    exe = Path(sys.executable).with_name("snakemake")
    proc = subprocess.run([str(exe), str(target), "--nolock", "--cores", "2", "--configfile", "config/ci.yaml",
                           str(tmp_path / "config.yaml")], cwd=ROOT, capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert target.exists()
    raw = zarr.open_group(d / "raw.zarr", mode="r")
    assert np.array_equal(raw["data"][:], expected)
    assert raw.attrs["reader"]["format"] == "npy"
    table = proc.stdout + proc.stderr
    assert all(re.search(rf"^{rule}\s+1$", table, re.M) for rule in ("ingest", "normalise", "train", "encode",
                                                                      "metrics")), table[-3000:]  # fmt: skip
    # the constant variable's volumes cost every baseline next to nothing: the bytes they leave unspent are
    # given to its other volumes (cvr.metrics._rebalanced), so each is scored at the store's bytes, not half.
    # SZ3's bound and SPERR's rate fill any budget; ZFP's size moves in steps of up to 2x (its tolerance a
    # power of two, its slabs 4 planes), which on these volumes of about 250 bytes it may not fill at all
    summary = json.loads(target.read_text())
    spent = {m["method"]: m["bytes"] for m in summary["methods"]}
    for base in ("sz3", "sperr"):
        assert spent[base] >= 0.9 * spent[summary["store_method"]], (base, spent)
        assert base in summary["unspent_bytes_given"]
    out = tmp_path / "decoded.npy"
    subprocess.run([sys.executable, "-m", "cvr", "decode", str(d / "latent.zarr"), "--out", str(out),
                    "--timestep", "1"], check=True, capture_output=True)  # fmt: skip
    decoded = np.load(out)
    assert np.array_equal(decoded[1], expected[1, 1])  # the constant variable comes back exactly
    assert raw.attrs["variables"] == ["density", "pressure"]
    # the previews with config/config.yaml's render section under the example (not ci.yaml's): the
    # default names no variable of the synthetic set (its C3S had stopped every user's DAG here)
    from snakemake.utils import update_config

    from cvr import config as cvr_config

    merged = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    update_config(merged, cfg)
    merged["render"]["image_size"] = 32
    stage = dict(cvr_config.for_stage(cvr_config.load(merged), "render"))
    previews = tmp_path / "previews"
    proc = subprocess.run([sys.executable, "-m", "cvr", "render", "--no-comparison", "--config", json.dumps(stage),
                           "--latent", str(d / "latent.zarr"), "--out", str(previews)],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert {p.name for p in previews.glob("*.png")} >= {"t0000_density.png", "t0001_density.png"}
