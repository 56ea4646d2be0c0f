"""Fault and abuse: a careless or hostile user never loses a file and never gets a wrong number.

One test (or more) per finding of the safety review, numbered as there:
1 outputs that would replace a user's file, 2 dataset names that reach outside results,
3 shell quoting (in tests/test_workflow.py: the CI DAG runs under a results path with a
space, a quote and a ';'), 4 atomic replacement, 5 metadata integrity, 6 NaN and Inf
positions, 7 precision, 8 one sentence instead of a traceback, 9 the viewer under hostile
requests, 10 a misleading message; and a bounded fuzz loop over the golden store.
"""

from __future__ import annotations

import csv
import http.client
import json
import os
import random
import shutil
import socket
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cvr import config as cvr_config
from cvr import outputs
from cvr.cli import main
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore

GOLDEN = Path(__file__).resolve().parent / "golden"
GOLDEN_V4 = GOLDEN / "latent_v4.zarr"
EXPECTED_V4 = np.load(GOLDEN / "latent_v4_decoded.npy")


def one_sentence_exit_2(argv, capsys) -> str:
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    return lines[0]


def precious_folder(tmp_path) -> Path:
    folder = tmp_path / "precious"
    folder.mkdir()
    (folder / "thesis.txt").write_text("four years of work\n")
    return folder


def assert_untouched(folder: Path) -> None:
    assert (folder / "thesis.txt").read_text() == "four years of work\n"
    assert sorted(p.name for p in folder.iterdir()) == ["thesis.txt"]


def user_config(tmp_path, pipeline) -> Path:
    cfg = dict(pipeline["config"])
    path = tmp_path / "c.yaml"
    path.write_text(json.dumps(cfg))
    return path


def decoded_equals_golden(decoded: np.ndarray) -> bool:
    for kind in (np.isnan, np.isposinf, np.isneginf):
        if not np.array_equal(kind(decoded), kind(EXPECTED_V4)):
            return False
    finite = np.isfinite(EXPECTED_V4)
    return bool(np.abs(decoded[finite] - EXPECTED_V4[finite]).max() <= 1e-4)


@pytest.fixture
def golden(tmp_path) -> Path:
    copy = tmp_path / "latent.zarr"
    shutil.copytree(GOLDEN_V4, copy)
    return copy


# --- 1: an output never replaces what cvr did not make -----------------------------------


@pytest.mark.parametrize("stage", ["ingest", "synth"])
def test_out_naming_a_users_folder_is_refused_and_the_folder_kept(stage, tmp_path, pipeline, capsys):
    folder = precious_folder(tmp_path)
    line = one_sentence_exit_2([stage, "--config", user_config(tmp_path, pipeline), "--out", folder], capsys)
    assert "precious" in line and "--force" in line
    assert_untouched(folder)


def test_every_stage_refuses_a_users_folder_or_file(tmp_path, pipeline, capsys):
    d = pipeline["dir"]
    cfg = user_config(tmp_path, pipeline)
    folder = precious_folder(tmp_path)
    note = tmp_path / "notes.json"
    note.write_text('{"mine": true}\n')
    picture = tmp_path / "holiday.png"
    from PIL import Image

    Image.new("RGB", (4, 4)).save(picture)
    cases = [
        ["normalise", "--config", cfg, "--raw", d / "raw.zarr", "--out", note],
        ["train", "--config", cfg, "--raw", d / "raw.zarr", "--stats", d / "stats.json", "--out", folder],
        ["encode", "--config", cfg, "--raw", d / "raw.zarr", "--stats", d / "stats.json", "--model",
         d / "model" / "model.pt", "--out", folder],
        ["metrics", "--config", cfg, "--raw", d / "raw.zarr", "--stats", d / "stats.json", "--latent",
         d / "latent.zarr", "--out", folder],
        ["render", "--no-comparison", "--config", cfg, "--latent", d / "latent.zarr", "--out", folder],
        ["render", "--image", "--config", cfg, "--latent", d / "latent.zarr", "--out", picture],
        ["filters", "--config", cfg, "--model", d / "model" / "model.pt", "--out", folder],
        ["report", "--config", cfg, "--out", note],
        ["decode", d / "latent.zarr", "--out", folder],
        ["pack", d / "latent.zarr", "--out", tmp_path / "notes.zip"],
        ["tf", "viridis", "--save", note],
    ]  # fmt: skip
    (tmp_path / "notes.zip").write_bytes(b"PK\x05\x06" + bytes(18))  # an empty zip of the user's
    for argv in cases:
        line = one_sentence_exit_2(argv, capsys)
        assert "exists" in line or "output" in line, (argv, line)
    assert_untouched(folder)
    assert note.read_text() == '{"mine": true}\n'
    with Image.open(picture) as im:
        assert im.size == (4, 4)
    assert (tmp_path / "notes.zip").read_bytes() == b"PK\x05\x06" + bytes(18)


def test_an_output_is_never_its_own_input(pipeline, tmp_path, capsys):
    d = pipeline["dir"]
    line = one_sentence_exit_2(["decode", d / "latent.zarr", "--out", d / "latent.zarr"], capsys)
    assert "its own input" in line
    line = one_sentence_exit_2(["decode", d / "latent.zarr", "--out", d / "latent.zarr" / "inner.zarr"], capsys)
    assert "inside its own input" in line
    line = one_sentence_exit_2(["pack", d / "latent.zarr", "--out", d / "latent.zarr" / "x.zip"], capsys)
    assert LatentStore(d / "latent.zarr", device="cpu").shape[0] == 3


def test_an_input_file_named_as_out_is_refused(tmp_path, pipeline, capsys):
    cfg = pipeline["config"]
    src = tmp_path / "in"
    src.mkdir()
    np.save(src / "t0.npy", np.ones((2, 4, 5, 6), np.float32))
    user = {**cfg, "synthetic": {**cfg["synthetic"], "enabled": False},
            "input": {**cfg["input"], "glob": str(src / "t*.npy"), "format": "npy"}}  # fmt: skip
    path = tmp_path / "c.yaml"
    path.write_text(json.dumps(user))
    line = one_sentence_exit_2(["ingest", "--config", path, "--out", src / "t0.npy"], capsys)
    assert "its own input" in line
    assert np.load(src / "t0.npy").shape == (2, 4, 5, 6)


def test_cvrs_own_outputs_are_replaced_and_force_replaces_the_rest(tmp_path, pipeline, capsys):
    d = pipeline["dir"]
    out = tmp_path / "decoded.zarr"
    assert main(["decode", str(d / "latent.zarr"), "--out", str(out), "--timestep", "0"]) == 0
    assert main(["decode", str(d / "latent.zarr"), "--out", str(out), "--timestep", "1"]) == 0  # its own: fine
    folder = tmp_path / "precious.zarr"
    folder.mkdir()
    (folder / "thesis.txt").write_text("mine")
    assert main(["decode", str(d / "latent.zarr"), "--out", str(folder), "--timestep", "0"]) == 2
    assert (folder / "thesis.txt").read_text() == "mine"
    assert main(["decode", str(d / "latent.zarr"), "--out", str(folder), "--timestep", "0", "--force"]) == 0
    assert not (folder / "thesis.txt").exists() and (folder / "zarr.json").is_file()
    capsys.readouterr()


def test_an_empty_folder_may_receive_an_output(tmp_path, pipeline):
    d = pipeline["dir"]
    empty = tmp_path / "empty.zarr"
    empty.mkdir()
    assert main(["decode", str(d / "latent.zarr"), "--out", str(empty), "--timestep", "0"]) == 0
    assert (empty / "zarr.json").is_file()


# --- 2: dataset names and results ---------------------------------------------------------


@pytest.mark.parametrize("name", ["..", ".", ".hidden", "a/b", "", "x" * 200])
def test_a_dataset_name_that_could_leave_results_is_refused(name):
    with pytest.raises(CvrError, match="dataset"):
        cvr_config.load({"dataset": name, "results": "/x/res"})


@pytest.mark.parametrize("results", ["res/{wildcard}", "a\nb"])
def test_a_results_path_that_snakemake_or_a_shell_would_misread_is_refused(results):
    with pytest.raises(CvrError, match="results"):
        cvr_config.load({"results": results})


def test_dataset_dir_refuses_a_name_that_slipped_past_the_schema():
    with pytest.raises(CvrError, match="plain folder name"):
        cvr_config.dataset_dir({"results": "/x/res", "dataset": ".."})


# --- 4: replacing is atomic ---------------------------------------------------------------


def test_an_interrupted_replacement_keeps_the_old_output_whole(tmp_path):
    path = tmp_path / "out"
    with outputs.atomic_path(path, "previews", folder_kind="previews") as tmp:
        tmp.mkdir()
        (tmp / "a.png").write_text("old")
    with pytest.raises(KeyboardInterrupt), outputs.atomic_path(path, "previews", folder_kind="previews") as tmp:
        tmp.mkdir()
        (tmp / "a.png").write_text("half")
        raise KeyboardInterrupt
    assert (path / "a.png").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
    with outputs.atomic_path(path, "previews", folder_kind="previews") as tmp:
        tmp.mkdir()
        (tmp / "a.png").write_text("new")
    assert (path / "a.png").read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_a_kill_between_the_two_renames_is_undone_on_the_next_run(tmp_path, monkeypatch):
    path = tmp_path / "out"
    with outputs.atomic_path(path, "previews", folder_kind="previews") as tmp:
        tmp.mkdir()
        (tmp / "a.png").write_text("old")
    monkeypatch.setattr(outputs, "_exchange", lambda a, b: False)  # a file system without RENAME_EXCHANGE
    real = os.replace
    calls = []

    def killed_after_the_first(src, dst):
        calls.append(src)
        if Path(dst) == path:  # the old is set aside; the kill lands before the new takes its place
            raise SystemExit("killed")
        real(src, dst)

    monkeypatch.setattr(os, "replace", killed_after_the_first)
    with pytest.raises(SystemExit), outputs.atomic_path(path, "previews", folder_kind="previews") as tmp:
        tmp.mkdir()
        (tmp / "a.png").write_text("new")
    monkeypatch.setattr(os, "replace", real)
    assert not path.exists()
    old = next(tmp_path.glob(".out.old-*"))
    real(old, tmp_path / ".out.old-999999999")  # as a process that is gone left it
    outputs.recover(path)
    assert (path / "a.png").read_text() == "old"


def test_the_exchange_is_used_where_the_system_has_it(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("a")
    (b / "x").write_text("b")
    assert outputs._exchange(a, b)
    assert (a / "x").read_text() == "b" and (b / "x").read_text() == "a"


def test_encode_interrupted_over_an_old_store_leaves_the_old_store_sound(pipeline, tmp_path, monkeypatch):
    from cvr import encode
    from cvr.integrity import verify

    d = pipeline["dir"]
    out = tmp_path / "latent.zarr"
    shutil.copytree(d / "latent.zarr", out)
    before = LatentStore(out, device="cpu").decode_timestep(0)

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    from cvr.codecs.autoencoder import AutoencoderCodec

    monkeypatch.setattr(AutoencoderCodec, "finish", interrupted)
    with pytest.raises(KeyboardInterrupt):
        encode.encode(pipeline["config"], d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", out)
    verify(out)
    assert np.array_equal(LatentStore(out, device="cpu").decode_timestep(0), before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latent.zarr"]


# --- 5: metadata integrity ----------------------------------------------------------------


def edit_attrs(store: Path, edit) -> None:
    meta = json.loads((store / "zarr.json").read_text())
    edit(meta["attributes"])
    (store / "zarr.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(
    ("what", "edit"),
    [
        ("normalisation", lambda a: a["normalisation"]["min"].__setitem__(0, a["normalisation"]["min"][0] - 5)),
        ("quantization", lambda a: a["quantization"]["steps"].__setitem__(0, a["quantization"]["steps"][0] * 2)),
        ("shape", lambda a: a.__setitem__("shape", [2, 2, 8, 16, 23])),
        ("spacing", lambda a: a.__setitem__("spacing", [9.0, 9.0, 9.0])),
        ("added", lambda a: a.__setitem__("added", 1)),
        ("integrity", lambda a: a["integrity"]["attrs"].__setitem__("shape", "0" * 64)),
    ],
)
def test_an_edited_attribute_is_refused_by_decode_and_verify(golden, what, edit, capsys):
    edit_attrs(golden, edit)
    with pytest.raises(CvrError, match=r"altered|added"):
        LatentStore(golden, device="cpu")
    one_sentence_exit_2(["verify", golden], capsys)
    one_sentence_exit_2(["decode", golden, "--out", golden.parent / "d.zarr"], capsys)


def test_an_edited_array_type_or_a_removed_checksum_is_refused(golden):
    meta_path = golden / "latent" / "zarr.json"
    meta = json.loads(meta_path.read_text())
    meta["data_type"] = "int16"
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(CvrError, match="array latent has dtype int16"):
        LatentStore(golden, device="cpu")
    meta["data_type"] = "int8"
    meta["codecs"] = [c for c in meta["codecs"] if c["name"] != "crc32c"]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(CvrError, match="array latent has codecs"):
        LatentStore(golden, device="cpu")


def test_verify_refuses_a_store_with_a_required_array_deleted(golden, capsys):
    shutil.rmtree(golden / "latent")
    assert "array latent is missing" in one_sentence_exit_2(["verify", golden], capsys)
    shutil.copytree(GOLDEN_V4, golden, dirs_exist_ok=True)
    shutil.rmtree(golden / "decoder" / "0.weight")
    assert "decoder/0.weight is missing" in one_sentence_exit_2(["verify", golden], capsys)


def test_a_store_before_seals_still_refuses_a_missing_array_by_name(tmp_path, capsys):
    old = tmp_path / "v3.zarr"
    shutil.copytree(GOLDEN / "latent_v3.zarr", old)
    shutil.rmtree(old / "latent")
    assert "array latent is missing" in one_sentence_exit_2(["verify", old], capsys)
    shutil.copytree(GOLDEN / "latent_v3.zarr", old, dirs_exist_ok=True)
    shutil.rmtree(old / "decoder" / "0.weight")
    assert "0.weight is missing" in one_sentence_exit_2(["decode", old, "--out", tmp_path / "d.zarr"], capsys)
    shutil.copytree(GOLDEN / "latent_v3.zarr", old, dirs_exist_ok=True)
    edit_attrs(old, lambda a: a.__setitem__("shape", "abc"))
    assert "damaged" in one_sentence_exit_2(["decode", old, "--out", tmp_path / "d.zarr"], capsys)


def test_a_packed_zip_with_zarr_json_edited_to_the_same_size_is_refused(golden, tmp_path, capsys):
    packed = tmp_path / "s.zip"
    assert main(["pack", str(golden), "--out", str(packed)]) == 0
    edited = tmp_path / "edited.zip"
    with zipfile.ZipFile(packed) as src, zipfile.ZipFile(edited, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == "zarr.json":
                text = data.decode()
                data = text.replace('"span_used": [', '"span_used": [9', 1).replace('"slice_axis": "z"',
                                                                               '"slice_axis":"z"', 1).encode()
                assert len(data) == len(text.encode())
            dst.writestr(info, data)
    line = one_sentence_exit_2(["decode", edited, "--out", tmp_path / "d.zarr"], capsys)
    assert "altered" in line
    flipped = tmp_path / "flipped.zip"
    raw = bytearray(packed.read_bytes())
    start = raw.find(b'"format": "cvr-latent"')
    raw[start + 3] ^= 0x01
    flipped.write_bytes(bytes(raw))
    one_sentence_exit_2(["decode", flipped, "--out", tmp_path / "d.zarr"], capsys)


# --- 6: NaN and Inf come back where they were -------------------------------------------


def test_nan_and_inf_positions_travel_and_fill_gives_numbers(tmp_path):
    store = LatentStore(GOLDEN_V4, device="cpu")
    assert np.isnan(store.decode_timestep(0)[0, 0, 0, 0])
    filled = LatentStore(GOLDEN_V4, device="cpu", nonfinite="fill").decode_timestep(0)
    assert np.isfinite(filled).all()
    assert main(["decode", str(GOLDEN_V4), "--out", str(tmp_path / "t.npy"), "--timestep", "0"]) == 0
    assert np.isnan(np.load(tmp_path / "t.npy")).sum() == 1
    assert main(["decode", str(GOLDEN_V4), "--out", str(tmp_path / "f.npy"), "--timestep", "0", "--fill"]) == 0
    assert np.isfinite(np.load(tmp_path / "f.npy")).all()


def test_the_mask_travels_through_the_pipeline(pipeline, tmp_path):
    from cvr.encode import encode
    from cvr.ingest import ingest
    from cvr.normalise import normalise

    cfg, d = pipeline["config"], pipeline["dir"]
    src = tmp_path / "in"
    src.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        vol = rng.random((2, 16, 24, 32)).astype(np.float32)
        vol[1, 3, 4, 5 + i] = [np.nan, np.inf, -np.inf][i]
        vol[0, 0, 0, 0] = -9999.0 if i == 2 else vol[0, 0, 0, 0]  # a mark of missing data the config names
        if i == 1:  # and one it does not: warned of, and kept in the store for the report and cvr info
            vol[1, 0, :4, :4] = 1e30
        np.save(src / f"t{i}.npy", vol)
    user = cvr_config.load({**cfg, "synthetic": {**cfg["synthetic"], "enabled": False},
                            "input": {**cfg["input"], "glob": str(src / "t*.npy"), "format": "npy",
                                      "axis_order": "vzyx", "nonfinite": "fill", "missing_value": -9999}})  # fmt: skip
    ingest(user, tmp_path / "raw.zarr")
    normalise(user, tmp_path / "raw.zarr", tmp_path / "stats.json")
    encode(user, tmp_path / "raw.zarr", tmp_path / "stats.json", d / "model" / "model.pt", tmp_path / "latent.zarr")
    store = LatentStore(tmp_path / "latent.zarr", device="cpu")
    decoded = np.stack([store.decode_timestep(t) for t in range(3)])
    assert np.isnan(decoded[0, 1, 3, 4, 5]) and np.isposinf(decoded[1, 1, 3, 4, 6])
    assert np.isneginf(decoded[2, 1, 3, 4, 7]) and np.isnan(decoded[2, 0, 0, 0, 0])
    assert np.isfinite(decoded).sum() == decoded.size - 4
    assert store.bytes["mask_bytes"] > 0
    from cvr.info import describe, text
    from cvr.report import _suspected_missing

    found = store.attrs["provenance"]["suspected_missing_value"]
    assert list(found) == ["var1"] and found["var1"]["voxels"] == 16 and found["var1"]["timestep"] == "t1"
    assert "var1 holds 1e+30 in 16 voxels" in text(describe(tmp_path / "latent.zarr"))
    assert "input.missing_value" in _suspected_missing(store.attrs)[0]
    from cvr.report import _missing_data

    assert "input.missing_value -9999" in _missing_data(store.attrs)[0]
    assert _suspected_missing({"provenance": {}}) == []
    # the metrics score the voxels the source had a value at: the missing one of timestep 2 is left out
    import zarr

    from cvr.formats.stats import load_stats, ranges
    from cvr.metrics import compute_metrics
    from cvr.quality import error_metrics

    scored = cvr_config.load({**user, "metrics": {"wavelets": ["db1"], "baselines": ["sz3"], "candidates": False,
                                                  "paper_wavelet_rows": False}})  # fmt: skip
    compute_metrics(scored, tmp_path / "raw.zarr", tmp_path / "stats.json", tmp_path / "latent.zarr", tmp_path / "m")
    with open(tmp_path / "m" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    mine = next(r for r in rows if r["method"] == store.method and r["timestep"] == "2" and r["variable"] == "var0")
    vmin, span = ranges(load_stats(tmp_path / "stats.json"))
    ref = (zarr.open_group(tmp_path / "raw.zarr", mode="r")["data"][2, 0] - vmin[0]) / span[0]
    filled = LatentStore(tmp_path / "latent.zarr", device="cpu", nonfinite="fill").decode_volume(2, 0, "unit")
    known = np.ones(ref.shape, bool)
    known[0, 0, 0] = False
    assert float(mine["mse"]) == pytest.approx(error_metrics(ref, filled, known=known)["mse"], rel=1e-6)
    assert float(mine["mse"]) != pytest.approx(error_metrics(ref, filled)["mse"], rel=1e-6)  # not every voxel's
    with open(tmp_path / "m" / "summary.json") as f:  # the encode's own check scores the same voxels
        summary = json.load(f)
    ours = next(m for m in summary["methods"] if m["method"] == store.method)
    assert store.attrs["verified"]["mean_psnr"] == pytest.approx(ours["mean_psnr"], abs=1e-6)



def test_a_netcdf_files_own_fill_decodes_as_nan_under_the_default_config(pipeline, tmp_path):
    """A CF NetCDF file whose land is its _FillValue, with nothing in the config about it (nonfinite:
    error, no missing_value): ingested, encoded and decoded NaN exactly at the land, every other voxel
    finite, and cvr info says so."""
    xr = pytest.importorskip("xarray")
    pytest.importorskip("netCDF4")
    from cvr.encode import encode
    from cvr.info import describe, text
    from cvr.ingest import ingest
    from cvr.normalise import normalise

    cfg, d = pipeline["config"], pipeline["dir"]
    rng = np.random.default_rng(1)
    theta = (300 + rng.random((3, 16, 24, 32))).astype(np.float32)
    land = np.zeros(theta.shape[1:], bool)
    land[:, :6, :9] = True
    theta[:, land] = np.nan
    xr.Dataset({"theta": (("time", "z", "y", "x"), theta)}).to_netcdf(
        tmp_path / "out.nc", encoding={"theta": {"_FillValue": np.float32(-9999)}})  # fmt: skip
    user = cvr_config.load({**cfg, "synthetic": {**cfg["synthetic"], "enabled": False},
                            "input": {**{k: v for k, v in cfg["input"].items() if k != "glob"},
                                      "files": [str(tmp_path / "out.nc")], "format": "netcdf", "axis_order": "tzyx",
                                      "nonfinite": "error"}})  # fmt: skip
    ingest(user, tmp_path / "raw.zarr")
    normalise(user, tmp_path / "raw.zarr", tmp_path / "stats.json")
    encode(user, tmp_path / "raw.zarr", tmp_path / "stats.json", d / "model" / "model.pt", tmp_path / "latent.zarr")
    store = LatentStore(tmp_path / "latent.zarr", device="cpu")
    decoded = np.stack([store.decode_timestep(t)[0] for t in range(3)])
    assert np.array_equal(np.isnan(decoded), np.broadcast_to(land, decoded.shape)) and not np.isinf(decoded).any()
    assert "the voxels its files declare missing (theta: _FillValue -9999) as NaN" in text(
        describe(tmp_path / "latent.zarr"))  # fmt: skip
    from cvr.report import _missing_data

    assert "theta: the files&#x27; _FillValue -9999" in _missing_data(store.attrs)[0]
    import zarr

    from cvr.cli import main  # decoded to NetCDF: NaN is declared its _FillValue, and ingested again as missing

    assert main(["decode", str(tmp_path / "latent.zarr"), "--out", str(tmp_path / "back.nc")]) == 0
    with xr.open_dataset(tmp_path / "back.nc") as back:
        assert np.isnan(back.theta.encoding["_FillValue"])
        assert np.array_equal(back.theta.isnull().values, np.broadcast_to(land, decoded.shape))
    again = cvr_config.load({**user, "input": {**user["input"], "files": [str(tmp_path / "back.nc")]}})
    ingest(again, tmp_path / "again.zarr")
    assert np.array_equal(zarr.open_group(tmp_path / "again.zarr")["mask"][:, 0] == 1,
                          np.broadcast_to(land, decoded.shape))  # fmt: skip
    assert _missing_data({"nonfinite": {"mask": "mask"}}) == [] and _missing_data({}) == []


# --- 7: precision ---------------------------------------------------------------------------


def test_values_float32_cannot_hold_are_refused(tmp_path, pipeline, capsys):
    cfg = pipeline["config"]
    src = tmp_path / "in"
    src.mkdir()
    np.save(src / "t0.npy", np.full((1, 4, 5, 6), 1e-50) * np.arange(1, 121).reshape(1, 4, 5, 6))
    user = {**cfg, "synthetic": {**cfg["synthetic"], "enabled": False},
            "input": {**cfg["input"], "glob": str(src / "t*.npy"), "format": "npy", "axis_order": "vzyx"}}  # fmt: skip
    path = tmp_path / "c.yaml"
    path.write_text(json.dumps(user))
    line = one_sentence_exit_2(["ingest", "--config", path, "--out", tmp_path / "raw.zarr"], capsys)
    assert "float32 cannot hold" in line
    assert not (tmp_path / "raw.zarr").exists()


def test_rounding_is_counted_exactly_for_wide_integers():
    from cvr.ingest import _rounding

    top = np.array([2**64 - 1, 2**24, 2**24 + 1], dtype=np.uint64)
    count, err = _rounding(top, top.astype(np.float32))
    assert count == 2 and err >= 1.0
    base = 15258789 * 65536  # near 1e12, where float32's spacing is 65536: this one is exact
    big = np.array([base + 1, base], dtype=np.int64)
    count, err = _rounding(big, big.astype(np.float32))
    assert count == 1 and err == 1.0
    assert _rounding(np.arange(10, dtype=np.int32), np.arange(10, dtype=np.float32)) == (0, 0.0)


def test_an_error_bound_holds_against_integer_source_files(pipeline, tmp_path):
    from cvr.encode import encode
    from cvr.ingest import ingest
    from cvr.normalise import normalise

    cfg, d = pipeline["config"], pipeline["dir"]
    src = tmp_path / "in"
    src.mkdir()
    rng = np.random.default_rng(1)
    sources = [10**12 + rng.integers(0, 10**6, size=(2, 16, 24, 32), dtype=np.int64) for _ in range(3)]
    for i, vol in enumerate(sources):
        np.save(src / f"t{i}.npy", vol)
    bound = 2e5
    user = cvr_config.load({**cfg, "synthetic": {**cfg["synthetic"], "enabled": False},
                            "input": {**cfg["input"], "glob": str(src / "t*.npy"), "format": "npy",
                                      "axis_order": "vzyx"},
                            "encode": {**cfg["encode"], "max_abs_error": bound,
                                       "error_bound": "absolute"}})  # fmt: skip
    ingest(user, tmp_path / "raw.zarr")
    normalise(user, tmp_path / "raw.zarr", tmp_path / "stats.json")
    encode(user, tmp_path / "raw.zarr", tmp_path / "stats.json", d / "model" / "model.pt", tmp_path / "latent.zarr")
    store = LatentStore(tmp_path / "latent.zarr", device="cpu")
    eb = store.attrs["error_bound"]
    assert all(r > 0 for r in eb["source_rounding"]) and eb["requested_per_variable"] == [bound, bound]
    for t, vol in enumerate(sources):
        assert np.abs(store.decode_timestep(t).astype(np.float64) - vol.astype(np.float64)).max() <= bound
    tight = cvr_config.load({**user, "encode": {**user["encode"], "max_abs_error": 1000.0}})
    with pytest.raises(CvrError, match="cannot hold against the source"):
        encode(tight, tmp_path / "raw.zarr", tmp_path / "stats.json", d / "model" / "model.pt",
               tmp_path / "tight.zarr")  # fmt: skip


# --- 8: one sentence, never a traceback -------------------------------------------------------


def test_an_empty_axis_is_refused_at_ingest(tmp_path, pipeline, capsys):
    cfg = pipeline["config"]
    src = tmp_path / "in"
    src.mkdir()
    np.save(src / "t0.npy", np.zeros((0, 16, 16), np.float32))
    user = {**cfg, "synthetic": {**cfg["synthetic"], "enabled": False},
            "input": {**cfg["input"], "glob": str(src / "t*.npy"), "format": "npy"}}  # fmt: skip
    path = tmp_path / "c.yaml"
    path.write_text(json.dumps(user))
    assert "at least one voxel" in one_sentence_exit_2(["ingest", "--config", path, "--out", tmp_path / "r.zarr"],
                                                        capsys)  # fmt: skip


def test_a_volume_one_voxel_thin_renders_shaded():
    from cvr.raycast import render
    from cvr.transfer_function import TransferFunction

    image = render(np.random.default_rng(0).random((1, 8, 8)).astype(np.float32),
                   TransferFunction.load("viridis"), size=(16, 16), shading=True)  # fmt: skip
    assert image.shape[:2] == (16, 16) and np.isfinite(image).all()


def test_bad_command_line_values_are_one_sentence(tmp_path, capsys):
    assert "65535" in one_sentence_exit_2(["view", GOLDEN_V4, "--port", "70000"], capsys)
    assert "bogus" in one_sentence_exit_2(["decode", GOLDEN_V4, "--out", tmp_path / "d.zarr", "--device", "bogus"],
                                          capsys)  # fmt: skip
    binary = tmp_path / "tf.json"
    binary.write_bytes(bytes(range(256)))
    assert "not a text file" in one_sentence_exit_2(["tf", binary, "--save", tmp_path / "o.json"], capsys)


# --- 9: the viewer under hostile requests -----------------------------------------------------


@pytest.fixture
def viewer(monkeypatch):
    from cvr import viewer as viewer_mod

    monkeypatch.setattr(viewer_mod, "REQUEST_SECONDS", 1)
    server = viewer_mod.serve(GOLDEN_V4, cvr_config.load(None), port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server.server_address[1]
    server.shutdown()
    server.server_close()


def request(port, method, path, body=None, headers=None):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=20)
    conn.request(method, path, body=body, headers=headers or {})
    response = conn.getresponse()
    data = response.read()
    conn.close()
    return response.status, data


def test_the_viewer_answers_hostile_requests_with_4xx_and_stays_up(viewer):
    port = viewer
    for query in ["size=inf", "size=nan", "size=1e999", "az=inf", "zoom=-1", "t=99999999999", "k=abc", "t=5"]:
        status, _ = request(port, "GET", f"/frame?{query}")
        assert status == 400, query
    deep = "[" * 100_000 + "]" * 100_000
    assert request(port, "POST", "/tf", body=deep, headers={"Content-Type": "application/json"})[0] == 400
    assert request(port, "POST", "/tf", body=b"\xff\xfe", headers={"Content-Type": "application/json"})[0] == 400
    assert request(port, "POST", "/tf", body=b'{"points": 5}')[0] == 400
    assert request(port, "GET", "/info", headers={"Host": "evil.example:80"})[0] == 403
    assert request(port, "GET", "/", headers={"Host": f"attacker.example:{port}"})[0] == 403
    with socket.create_connection(("127.0.0.1", port), timeout=20) as s:
        s.sendall(f"POST /tf HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: -5\r\n\r\n".encode())
        assert b" 411 " in s.recv(4096).split(b"\r\n")[0] + b" "
    with socket.create_connection(("127.0.0.1", port), timeout=20) as s:
        s.sendall(f"POST /tf HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: 99999999\r\n\r\n".encode())
        assert b"413" in s.recv(4096)
    with socket.create_connection(("127.0.0.1", port), timeout=20) as s:  # a stalled client is dropped
        s.sendall(b"GET /info HTTP/1.1\r\n")
        start = time.monotonic()
        assert s.recv(4096) == b""
        assert time.monotonic() - start < 15
    status, body = request(port, "GET", "/info")
    assert status == 200 and json.loads(body)["variables"]
    assert request(port, "GET", "/frame?size=32")[0] == 200


# --- 10: a message names the file that lacks the variable -------------------------------------


def test_a_missing_hdf5_variable_is_reported_with_that_files_contents(tmp_path, pipeline, capsys):
    import h5py

    cfg = pipeline["config"]
    for i, names in enumerate([("a", "b"), ("a", "c")]):
        with h5py.File(tmp_path / f"t{i}.h5", "w") as f:
            for n in names:
                f[n] = np.zeros((4, 5, 6), np.float32)
    user = {**cfg, "synthetic": {**cfg["synthetic"], "enabled": False},
            "input": {**cfg["input"], "glob": str(tmp_path / "t*.h5"), "format": "hdf5", "dataset": "{variable}",
                      "variables": ["a", "b"]}}  # fmt: skip
    path = tmp_path / "c.yaml"
    path.write_text(json.dumps(user))
    line = one_sentence_exit_2(["ingest", "--config", path, "--out", tmp_path / "r.zarr"], capsys)
    assert "t1.h5" in line and "'c'" in line and "'b'" in line.split("holds")[0]


# --- the fuzz loop: random damage to a copy of the golden store --------------------------------


def mutations(store: Path, rng: random.Random):
    """Yield (description, undo) after applying one random edit to a file of the store."""
    files = sorted(p for p in store.rglob("*") if p.is_file())
    metadata = [p for p in files if p.name == "zarr.json"]
    while True:
        kind = rng.choice(["flip-metadata", "flip-metadata", "flip-chunk", "attr", "truncate"])
        path = rng.choice(metadata if kind in ("flip-metadata", "attr") else files)
        original = path.read_bytes()
        if kind == "attr":
            meta = json.loads(original)
            attrs = meta.get("attributes") or {}
            leaves = list(_leaves(attrs))
            if not leaves:
                continue
            where, value = rng.choice(leaves)
            new = _perturb(value, rng)
            _set(attrs, where, new)
            path.write_text(json.dumps(meta))
            what = f"{path.relative_to(store)} attr {'.'.join(map(str, where))}: {value!r} -> {new!r}"
        elif kind == "truncate":
            path.write_bytes(original[: rng.randrange(len(original) + 1)])
            what = f"{path.relative_to(store)} truncated"
        else:
            data = bytearray(original)
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
            path.write_bytes(bytes(data))
            what = f"{path.relative_to(store)} byte {i} flipped"
        yield what
        path.write_bytes(original)


def _leaves(obj, where=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, (*where, k))
    elif isinstance(obj, list) and obj:
        for i, v in enumerate(obj):
            yield from _leaves(v, (*where, i))
    else:
        yield where, obj


def _perturb(value, rng):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int | float):
        return value + rng.choice([1, -1, 0.5, 1e-3]) * (abs(value) or 1)
    if isinstance(value, str):
        return value + "x"
    return rng.choice([0, "x", [1]])


def _set(obj, where, value):
    for key in where[:-1]:
        obj = obj[key]
    obj[where[-1]] = value


def test_fuzzed_damage_is_refused_or_harmless_never_a_silent_wrong_value(golden):
    rng = random.Random(20261214)
    budget_s, limit = 60.0, 160
    start, tried, refused = time.monotonic(), 0, 0
    for what in mutations(golden, rng):
        try:
            store = LatentStore(golden, device="cpu")
            decoded = np.stack([store.decode_timestep(t) for t in range(store.shape[0])])
        except CvrError:
            refused += 1
        else:
            assert decoded_equals_golden(decoded), f"silent wrong value after: {what}"
        tried += 1
        if tried >= limit or time.monotonic() - start > budget_s:
            break
    assert tried >= 40 and refused >= tried // 2, (tried, refused)
