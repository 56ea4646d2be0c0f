"""Stores, files and bounds that could be altered so as to decode wrong values, each refused.

One test per finding of the abuse run of issue 26 (most severe first), then a bounded fuzz
of the format-7 golden stores over the edits a checksum per chunk cannot see: codec
settings, chunks swapped within and across arrays, chunks rewritten with a valid CRC-32C,
and format downgrades; and of their packed zips, read by decode and by xarray. Every edit must be refused in one
sentence, or decode to the golden values exactly: never a silent wrong value.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import zarr

from cvr.cli import main
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.integrity import verify
from tests.test_safety import one_sentence_exit_2 as one_sentence
from tests.test_workflow import snakemake

GOLDEN = Path(__file__).resolve().parent / "golden"
V7 = {"corrected-sz3": GOLDEN / "latent_v7.zarr", "autoencoder": GOLDEN / "latent_v7_autoencoder.zarr"}


def expected(store: Path) -> np.ndarray:
    return np.load(store.with_name(store.name.replace(".zarr", "_decoded.npy")))


def same_values(decoded: np.ndarray, want: np.ndarray) -> bool:
    for kind in (np.isnan, np.isposinf, np.isneginf):
        if not np.array_equal(kind(decoded), kind(want)):
            return False
    finite = np.isfinite(want)
    return bool(np.array_equal(decoded[finite], want[finite]))


def decode_all(path: Path) -> np.ndarray:
    store = LatentStore(path, device="cpu")
    return np.stack([store.decode_timestep(t) for t in range(store.shape[0])])


@pytest.fixture(params=sorted(V7))
def store(request, tmp_path) -> Path:
    copy = tmp_path / "latent.zarr"
    shutil.copytree(V7[request.param], copy)
    return copy


def edit_json(path: Path, edit) -> None:
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))


# --- 1: the DAG never deletes a user's file at an output path ----------------------------


@pytest.mark.parametrize("what", ["stats.json", "raw.zarr"])
def test_the_dag_refuses_a_users_file_at_an_output_path_and_keeps_it(tmp_path, what):
    folder = tmp_path / "ci"
    folder.mkdir()
    target = folder / what
    if what.endswith(".zarr"):
        target.mkdir()
        (target / "notes.txt").write_text("mine\n")
    else:
        target.write_text('{"my": "own statistics"}\n')
    old = time.time() - 10 * 86400  # older than any input: Snakemake would rerun the job and delete it
    os.utime(target, (old, old))
    proc = snakemake("-n", "--config", f"results={tmp_path}")
    assert proc.returncode != 0
    err = proc.stderr + proc.stdout
    assert f"cvr: error: {target}: exists and is a {'folder' if target.is_dir() else 'file'} that cvr did not " \
           "write" in err  # fmt: skip
    assert "Traceback" not in err
    assert (target / "notes.txt").read_text() == "mine\n" if target.is_dir() else \
        target.read_text() == '{"my": "own statistics"}\n'  # fmt: skip
    if what == "raw.zarr":  # overwrite: true lets the DAG replace it (one dry run says so for both)
        forced = snakemake("-n", "--config", f"results={tmp_path}", "overwrite=True")
        assert forced.returncode == 0, forced.stderr[-2000:]


# --- 2: --log-file truncates only a log cvr wrote ----------------------------------------


def test_the_log_file_never_destroys_what_is_not_a_cvr_log(store, tmp_path, capsys):
    meta = (store / "zarr.json").read_bytes()
    assert "inside the Zarr store" in one_sentence(["--log-file", store / "zarr.json", "verify", store], capsys)
    assert (store / "zarr.json").read_bytes() == meta
    assert "is a folder" in one_sentence(["--log-file", tmp_path, "verify", store], capsys)
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    assert "is not a log cvr wrote" in one_sentence(["--log-file", notes, "verify", store], capsys)
    assert notes.read_text() == "my notes\n"
    log = tmp_path / "verify.log"
    assert main(["--log-file", str(log), "verify", str(store)]) == 0
    first = log.read_text()
    assert main(["--log-file", str(log), "verify", str(store)]) == 0  # cvr's own log is written anew
    assert log.read_text().count("every chunk is sound") == first.count("every chunk is sound") == 1


# --- 3: a codec's configuration is sealed ------------------------------------------------


def test_an_edited_codec_setting_is_refused(store, capsys):
    array = next(p for p in sorted(store.rglob("zarr.json")) if p.parent != store
                 and json.loads(p.read_text()).get("data_type") in ("float32", "float64", "float16"))  # fmt: skip
    edit_json(array, lambda m: m["codecs"][0]["configuration"].__setitem__("endian", "big"))
    with pytest.raises(CvrError, match="has codecs"):
        LatentStore(store, device="cpu")
    one_sentence(["verify", store], capsys)


def test_an_older_store_refuses_a_byte_order_cvr_never_writes(tmp_path, capsys):
    old = tmp_path / "v4.zarr"
    shutil.copytree(GOLDEN / "latent_v4.zarr", old)
    edit_json(old / "decoder" / "0.weight" / "zarr.json",
              lambda m: m["codecs"][0].setdefault("configuration", {}).__setitem__("endian", "big"))
    assert "which cvr never writes" in one_sentence(["decode", old, "--out", tmp_path / "d.npy", "--timestep", 0],
                                                    capsys)  # fmt: skip


# --- 4: a chunk is bound to its array and place -----------------------------------------


def chunk_files(store: Path) -> list[Path]:
    return sorted(p for p in store.rglob("*") if p.is_file() and p.name != "zarr.json")


def swap(a: Path, b: Path) -> None:
    da, db = a.read_bytes(), b.read_bytes()
    a.write_bytes(db)
    b.write_bytes(da)


def test_chunks_swapped_within_an_array_are_refused(store, capsys):
    name = "latent" if (store / "latent").exists() else "mask"
    a, b = (p for p in chunk_files(store) if p.relative_to(store).parts[0] == name and
            p.relative_to(store).parts[2] in ("0", "1") and p.relative_to(store).parts[3] == "0")  # fmt: skip
    swap(a, b)
    with pytest.raises(CvrError, match="is not the chunk written there"):
        decode_all(store)
    assert "is not the chunk written there" in one_sentence(["verify", store], capsys)


def test_arrays_of_one_shape_swapped_are_refused(store):
    group = zarr.open_group(store, mode="r")
    by_shape: dict = {}
    weights = "decoder" if "decoder" in group else "correction"
    for name, array in sorted(group[weights].arrays(), key=lambda m: m[0]):
        by_shape.setdefault((array.shape, str(array.dtype)), []).append(f"{weights}/{name}")
    if "sz3" in group:
        for name, array in sorted(group["sz3"].arrays(), key=lambda m: m[0]):
            by_shape.setdefault((array.shape, str(array.dtype)), []).append(f"sz3/{name}")
    pairs = [names[:2] for names in by_shape.values() if len(names) >= 2]
    if not pairs:  # a corrected-SZ3 store's streams: of a size each
        pairs = [[n for names in by_shape.values() for n in names if n.startswith("sz3/")][:2]]
    assert all(len(p) == 2 for p in pairs)
    a, b = pairs[0]
    swap(*(next(p for p in chunk_files(store) if str(p.relative_to(store)).startswith(f"{n}/c")) for n in (a, b)))
    with pytest.raises(CvrError, match="is not the chunk written there"):
        decode_all(store)


def test_a_mask_or_flag_rewritten_with_a_valid_checksum_is_refused(store):
    name = "sz3_corrected" if (store / "sz3_corrected").exists() else "mask"
    with zarr.config.set({"array.write_empty_chunks": True}):
        array = zarr.open_array(store / name, mode="r+")
        index = (0,) * array.ndim
        array[index] = 1 - int(array[index])  # zarr writes the chunk anew, its CRC-32C valid
    with pytest.raises(CvrError, match=rf"array {name}, chunk .* is not the chunk written there"):
        decode_all(store)


def test_an_older_store_says_its_chunks_are_not_bound(tmp_path, caplog):
    old = tmp_path / "v6.zarr"
    shutil.copytree(GOLDEN / "latent_v6.zarr", old)
    with caplog.at_level("WARNING", logger="cvr"):
        LatentStore(old, device="cpu")
    assert "not bound to their place" in caplog.text


# --- 5: a packed zip is checked whole by every reader -------------------------------------


def edited_zip(store: Path, tmp_path: Path) -> Path:
    """The store packed, then two same-size chunks swapped in the zip (each entry's CRC-32 valid)."""
    packed = tmp_path / "s.zip"
    assert main(["pack", str(store), "--out", str(packed)]) == 0
    with zipfile.ZipFile(packed) as src:
        infos = [i for i in src.infolist() if not i.filename.endswith(("zarr.json", ".json"))]
        sizes: dict = {}
        for info in infos:
            sizes.setdefault(info.file_size, []).append(info.filename)
        a, b = next(names[:2] for names in sizes.values() if len(names) >= 2)
        edited = tmp_path / "edited.zip"
        with zipfile.ZipFile(edited, "w") as dst:
            for info in src.infolist():
                name = {a: b, b: a}.get(info.filename, info.filename)
                dst.writestr(info.filename, src.read(name))  # a new entry: its CRC-32 that of the bytes
    return edited


def test_decode_and_xarray_refuse_a_zip_edited_after_packing(store, tmp_path, capsys):
    import xarray as xr

    edited = edited_zip(store, tmp_path)
    assert "differs from what was packed" in one_sentence(["decode", edited, "--out", tmp_path / "d.npy",
                                                           "--timestep", 0], capsys)  # fmt: skip
    with pytest.raises(CvrError, match="differs from what was packed"):
        xr.open_dataset(edited, engine="cvr")


# --- 6: a seal cannot be removed by a downgrade -------------------------------------------


@pytest.mark.parametrize("golden", ["latent_v4.zarr", "latent_v6.zarr", "latent_v7.zarr",
                                    "latent_v7_autoencoder.zarr"])  # fmt: skip
def test_a_store_downgraded_to_a_format_before_seals_is_refused(golden, tmp_path, capsys):
    old = tmp_path / "s.zarr"
    shutil.copytree(GOLDEN / golden, old)

    def downgrade(meta):
        meta["attributes"]["format_version"] = 3
        del meta["attributes"]["integrity"]
        meta["attributes"]["normalisation"]["min"][0] -= 1  # the edit the seal would have caught

    edit_json(old / "zarr.json", downgrade)
    line = one_sentence(["decode", old, "--out", tmp_path / "d.npy", "--timestep", 0], capsys)
    assert "which that format never had; the store was altered" in line


def test_a_format_7_store_with_an_older_seal_is_refused(tmp_path):
    store = tmp_path / "s.zarr"
    shutil.copytree(V7["autoencoder"], store)
    from cvr.integrity import _digest

    def older(meta):
        record = meta["attributes"]["integrity"]
        record.pop("version")
        record.pop("chunks")
        record["sha256"] = _digest({"attrs": record["attrs"], "arrays": record["arrays"]})

    edit_json(store / "zarr.json", older)
    with pytest.raises(CvrError, match="older than its format allows"):
        LatentStore(store, device="cpu")


# --- 7: stats.json belongs to its raw.zarr ------------------------------------------------


def test_an_edited_or_stale_stats_json_is_refused(pipeline, tmp_path, capsys):
    from cvr.formats.raw import open_raw
    from cvr.formats.stats import load_stats

    d = pipeline["dir"]
    raw = open_raw(d / "raw.zarr")
    assert load_stats(d / "stats.json", raw)["variables"]
    edited = tmp_path / "stats.json"
    stats = json.loads((d / "stats.json").read_text())
    stats["variables"][0]["max"] *= 100  # a relative bound of 1e-3 would come out at 0.1 of the range
    edited.write_text(json.dumps(stats))
    with pytest.raises(CvrError, match="its checksum does not match"):
        load_stats(edited, raw)
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({**pipeline["config"], "encode": {**pipeline["config"]["encode"],
                                                                  "max_abs_error": 1e-3}}))  # fmt: skip
    line = one_sentence(["encode", "--config", cfg, "--raw", d / "raw.zarr", "--stats", edited, "--model",
                         d / "model" / "model.pt", "--out", tmp_path / "l.zarr"], capsys)  # fmt: skip
    assert "checksum does not match" in line and not (tmp_path / "l.zarr").exists()
    # stale: the statistics of another raw store (the golden's data, say), checksum intact
    from cvr.formats.stats import bind

    other = bind({k: v for k, v in json.loads((d / "stats.json").read_text()).items()
                  if k not in ("raw_seal", "sha256")}, "0" * 64)  # fmt: skip
    edited.write_text(json.dumps(other))
    with pytest.raises(CvrError, match="computed from another raw store"):
        load_stats(edited, raw)
    for bad, match in ((float("nan"), "not a finite number"), ("x", "not a finite number")):
        body = {k: v for k, v in other.items() if k != "sha256"}
        body["variables"] = [{**body["variables"][0], "min": bad}, *body["variables"][1:]]
        edited.write_text(json.dumps(bind({k: v for k, v in body.items() if k != "raw_seal"}, other["raw_seal"])))
        with pytest.raises(CvrError, match=match):
            load_stats(edited, raw)


# --- the fuzz: edits no per-chunk checksum sees --------------------------------------------


def _codec_edits(meta: dict, rng: random.Random) -> str:
    codecs = meta["codecs"]
    choice = rng.choice(["endian", "drop", "transpose", "level", "order"])
    if choice == "endian" and codecs[0]["name"] == "bytes":
        codecs[0].setdefault("configuration", {})["endian"] = "big"
    elif choice == "drop" and len(codecs) > 1:
        codecs.pop(rng.randrange(len(codecs)))
    elif choice == "transpose":
        codecs.insert(0, {"name": "transpose", "configuration": {"order": list(range(len(meta["shape"])))[::-1]}})
    elif choice == "level":
        for c in codecs:
            if c["name"] in ("zstd", "blosc"):
                c["configuration"]["level" if c["name"] == "zstd" else "clevel"] = 1
    else:
        codecs.reverse()
    return choice


def tamper(store: Path, rng: random.Random):
    """Yield a description after each random edit of ``store``, then undo it."""
    chunks = chunk_files(store)
    arrays = sorted(p for p in store.rglob("zarr.json") if json.loads(p.read_text())["node_type"] == "array")
    while True:
        kind = rng.choice(["codec", "swap-within", "swap-across", "rewrite", "downgrade"])
        backup = {p: p.read_bytes() for p in store.rglob("*") if p.is_file()}
        if kind == "codec":
            path = rng.choice(arrays)
            meta = json.loads(backup[path])
            what = f"{path.relative_to(store)}: codecs {_codec_edits(meta, rng)}"
            path.write_text(json.dumps(meta))
        elif kind in ("swap-within", "swap-across"):
            a = rng.choice(chunks)
            same = [p for p in chunks if p != a and (p.relative_to(store).parts[0] == a.relative_to(store).parts[0])
                    == (kind == "swap-within")]  # fmt: skip
            if not same:
                continue
            b = rng.choice(same)
            swap(a, b)
            what = f"{kind}: {a.relative_to(store)} <-> {b.relative_to(store)}"
        elif kind == "rewrite":
            path = rng.choice(arrays).parent
            with zarr.config.set({"array.write_empty_chunks": True}):
                array = zarr.open_array(path, mode="r+")
                index = tuple(rng.randrange(n) for n in array.shape)
                value = array[index]
                array[index] = value + 1 if array.dtype.kind in "iuf" else value
            what = f"rewrite: {path.relative_to(store)}{list(index)} {value} -> {value + 1}"
        else:
            version = rng.choice([1, 2, 3, 4, 5, 6])
            meta = json.loads(backup[store / "zarr.json"])
            meta["attributes"]["format_version"] = version
            if rng.random() < 0.5:
                meta["attributes"].pop("integrity", None)
            else:
                meta["attributes"]["normalisation"]["min"][0] -= 1
            what = f"downgrade to {version}"
            (store / "zarr.json").write_text(json.dumps(meta))
        yield what
        for p in list(store.rglob("*")):  # back as it was: every file, and nothing else
            if p.is_file() and p not in backup:
                p.unlink()
        for p, data in backup.items():
            p.write_bytes(data)


def zip_tamper(store: Path, tmp_path: Path, rng: random.Random):
    """Yield (description, zip) after each random edit of the store packed: entries swapped,
    a byte flipped, the root metadata edited (each entry's own CRC-32 valid)."""
    packed = tmp_path / "packed.zip"
    assert main(["pack", str(store), "--out", str(packed)]) == 0
    with zipfile.ZipFile(packed) as z:
        entries = {i.filename: z.read(i.filename) for i in z.infolist()}
    names = [n for n in entries if n != "cvr-manifest.json"]
    for i in range(10_000):
        edited = dict(entries)
        kind = rng.choice(["swap", "flip", "attr"])
        if kind == "swap":
            a, b = rng.sample(names, 2)
            if entries[a] == entries[b]:  # two identical chunks (of an all-zero mask, say): no edit at all
                continue
            edited[a], edited[b] = entries[b], entries[a]
            what = f"zip: {a} <-> {b}"
        elif kind == "flip":
            name = rng.choice(names)
            data = bytearray(entries[name])
            j = rng.randrange(len(data))
            data[j] ^= 1 << rng.randrange(8)
            edited[name] = bytes(data)
            what = f"zip: {name} byte {j} flipped"
        else:
            meta = json.loads(entries["zarr.json"])
            meta["attributes"]["normalisation"]["min"][0] -= 1
            edited["zarr.json"] = json.dumps(meta).encode()
            what = "zip: zarr.json's normalisation edited"
        out = tmp_path / f"edited{i}.zip"
        with zipfile.ZipFile(out, "w") as z:
            for name, data in edited.items():
                z.writestr(name, data)
        yield what, out
        out.unlink()


@pytest.mark.parametrize("codec", sorted(V7))
def test_fuzzed_zip_edits_are_refused_by_decode_and_xarray(codec, tmp_path):
    import xarray as xr

    rng = random.Random(27)
    for n, (what, edited) in enumerate(zip_tamper(V7[codec], tmp_path, rng)):
        with pytest.raises(CvrError):
            decode_all(edited)
            pytest.fail(f"decoded after: {what}")
        with pytest.raises(CvrError):
            xr.open_dataset(edited, engine="cvr").load()
            pytest.fail(f"xarray read after: {what}")
        if n >= 15:
            break


@pytest.mark.parametrize("codec", sorted(V7))
def test_fuzzed_tampering_is_refused_or_harmless_never_a_silent_wrong_value(codec, tmp_path):
    store = tmp_path / "latent.zarr"
    shutil.copytree(V7[codec], store)
    want = expected(V7[codec])
    rng = random.Random(26)
    budget_s, limit = 12.0, 120
    start, tried, refused = time.monotonic(), 0, 0
    for what in tamper(store, rng):
        try:
            decoded = decode_all(store)
            verify(store)
        except CvrError:
            refused += 1
        else:
            assert same_values(decoded, want), f"silent wrong value after: {what}"
        tried += 1
        if tried >= limit or time.monotonic() - start > budget_s:
            break
    assert tried >= 20 and refused >= tried // 2, (tried, refused)


# --- one sentence, never a traceback ----------------------------------------------------------


def test_bad_configs_and_files_are_one_sentence(tmp_path, capsys):
    config = tmp_path / "c.yaml"
    config.write_text("encode:\n  step: .nan\n")
    assert "config key encode.step is nan, not a finite number" in one_sentence(["encode", "--config", config],
                                                                                capsys)  # fmt: skip
    config.write_text("encode:\n  max_abs_error: .inf\n")
    assert "encode.max_abs_error is inf" in one_sentence(["encode", "--config", config], capsys)
    config.write_bytes(b"dataset: \xff\xfe\n")
    assert "not UTF-8 text" in one_sentence(["encode", "--config", config], capsys)
    tf = tmp_path / "tf.json"
    for points in ("5", '{"a": 1}', '"abcd"', "[0, 0, 0.5, 0, 1, NaN, 0.5, 0]"):
        tf.write_text(f'[{{"RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1], "Points": {points}}}]')
        assert "Points must be numbers" in one_sentence(["tf", tf, "--save", tmp_path / "o.json"], capsys)


def test_a_corrupt_chunk_of_raw_zarr_is_one_sentence_in_every_stage(pipeline, tmp_path, capsys):
    raw = tmp_path / "raw.zarr"
    shutil.copytree(pipeline["dir"] / "raw.zarr", raw)
    chunk = next(p for p in sorted((raw / "data").rglob("*")) if p.is_file() and p.name != "zarr.json")
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps(pipeline["config"]))
    line = one_sentence(["normalise", "--config", cfg, "--raw", raw, "--out", tmp_path / "s.json"], capsys)
    assert "corrupt" in line and str(raw) in line and not (tmp_path / "s.json").exists()
    # train and encode read it with the statistics of the sound store (bound to its seal, which is the same)
    d = pipeline["dir"]
    for argv in (["train", "--config", cfg, "--raw", raw, "--stats", d / "stats.json", "--out", tmp_path / "m"],
                 ["encode", "--config", cfg, "--raw", raw, "--stats", d / "stats.json", "--model",
                  d / "model" / "model.pt", "--out", tmp_path / "l.zarr"]):  # fmt: skip
        line = one_sentence(argv, capsys)
        assert "corrupt" in line and str(raw) in line, argv[0]
    assert not (tmp_path / "l.zarr").exists() and not (tmp_path / "m" / "model.pt").exists()


def test_an_endian_edited_residual_is_refused(pipeline, tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({**pipeline["config"], "encode": {**pipeline["config"]["encode"],
                                                                  "max_abs_error": 1e-2}}))  # fmt: skip
    d = pipeline["dir"]
    assert main(["encode", "--config", str(cfg), "--raw", str(d / "raw.zarr"), "--stats", str(d / "stats.json"),
                 "--model", str(d / "model" / "model.pt"), "--out", str(tmp_path / "eb.zarr")]) == 0  # fmt: skip
    capsys.readouterr()
    store = tmp_path / "eb.zarr"
    want = decode_all(store)

    def big_endian(m):
        m["codecs"][0].setdefault("configuration", {})["endian"] = "big"

    # the array's own zarr.json alone: cvr reads the consolidated copy in the root zarr.json, so decode gives
    # the values written, and verify refuses the store, whose two copies now differ
    edit_json(store / "residual" / "zarr.json", big_endian)
    assert same_values(decode_all(store), want)
    with pytest.raises(CvrError, match=r"the metadata of array residual differs from its copy in the root zarr\.json"):
        verify(store)
    # both copies: the codec configuration is not the one sealed
    edit_json(store / "zarr.json", lambda m: big_endian(m["consolidated_metadata"]["metadata"]["residual"]))
    assert "residual has codecs" in one_sentence(["decode", store, "--out", tmp_path / "d.npy", "--timestep", 0],
                                                 capsys)  # fmt: skip


def test_a_full_disk_names_the_file(tmp_path, monkeypatch, capsys):
    import errno

    from cvr import export

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(export, "write_netcdf", full)
    out = tmp_path / "run.nc"
    line = one_sentence(["decode", V7["autoencoder"], "--out", out], capsys)
    assert f"{out}: while writing it, no space left on device" in line
    assert not out.exists() and not list(tmp_path.iterdir())


def test_netcdf_errors_from_the_library_are_one_sentence(tmp_path, monkeypatch, capsys):
    from cvr import export

    def broken(*args, **kwargs):
        raise RuntimeError("NetCDF: HDF error")

    monkeypatch.setattr(export, "_write_netcdf", broken)
    line = one_sentence(["decode", V7["autoencoder"], "--out", tmp_path / "run.nc"], capsys)
    assert "the NetCDF library could not write the file (NetCDF: HDF error)" in line


# --- smaller ----------------------------------------------------------------------------------


def test_decode_to_npy_twice_replaces_its_own_file(tmp_path):
    out = tmp_path / "t.npy"
    assert main(["decode", str(V7["autoencoder"]), "--timestep", "0", "--out", str(out)]) == 0
    assert main(["decode", str(V7["autoencoder"]), "--timestep", "1", "--out", str(out)]) == 0
    assert np.array_equal(np.load(out), expected(V7["autoencoder"])[1])
    np.save(out, np.zeros(3))  # a user's own .npy of that name is not cvr's
    assert main(["decode", str(V7["autoencoder"]), "--timestep", "0", "--out", str(out)]) == 2
    assert np.array_equal(np.load(out), np.zeros(3))


def test_decode_pvd_with_force_never_replaces_a_users_folder(tmp_path, capsys):
    mine = tmp_path / "run"
    mine.mkdir()
    (mine / "thesis.txt").write_text("four years\n")
    assert "run: exists and is a folder that cvr did not write" in one_sentence(
        ["decode", V7["autoencoder"], "--out", tmp_path / "run.pvd", "--force"], capsys)  # fmt: skip
    assert (mine / "thesis.txt").read_text() == "four years\n"


def test_verify_refuses_what_decode_refuses_and_a_store_cvr_did_not_write(tmp_path, capsys):
    other = tmp_path / "other.zarr"
    group = zarr.open_group(other, mode="w")
    group.create_array("x", shape=(4,), dtype="f4")[:] = 1
    assert "not a store cvr wrote" in one_sentence(["verify", other], capsys)
    store = tmp_path / "s.zarr"
    shutil.copytree(V7["corrected-sz3"], store)
    with zarr.config.set({"array.write_empty_chunks": True}):
        zarr.open_array(store / "sz3_bound", mode="r+")[0, 0, 0] = -1.0
    from cvr.integrity import seal

    seal(store)  # sealed again: its chunks are what was "written", but a bound of -1 is no bound
    assert "holds values that are not bounds" in one_sentence(["verify", store], capsys)


def test_a_folder_of_hidden_files_is_not_claimed(tmp_path):
    from cvr import outputs

    folder = tmp_path / "metrics"
    folder.mkdir()
    (folder / ".my_secrets").write_text("x")
    with pytest.raises(CvrError, match="that cvr did not write"):
        outputs.claim(folder, "metrics", own=["metrics.csv"])
    (folder / ".my_secrets").unlink()
    (folder / ".snakemake_timestamp").write_text("")
    (folder / "metrics.csv").write_text("")
    assert outputs.claim(folder, "metrics", own=["metrics.csv"]) == folder


def test_pack_refuses_a_link_out_of_the_store(tmp_path, capsys):
    store = tmp_path / "s.zarr"
    shutil.copytree(V7["autoencoder"], store)
    secret = tmp_path / "secret.txt"
    secret.write_text("private\n")
    (store / "decoder" / "extra").symlink_to(secret)
    assert "is a symbolic link" in one_sentence(["pack", store, "--out", tmp_path / "s.zip"], capsys)
    assert not (tmp_path / "s.zip").exists()


SLOW_DECODE = ("import time\nfrom cvr.codecs.autoencoder import reader\n"
               "slow = reader.AutoencoderStore.decode_timestep\n"
               "def wait(self, t, *a): time.sleep(30); return slow(self, t, *a)\n"
               "reader.AutoencoderStore.decode_timestep = wait\n")
# zarr writes in its own IO thread: a signal interrupts the main thread's wait, not the write
SLOW_WRITE = ("import time\nfrom zarr.storage import _local\nslow = _local._put\n"
              "def late(*a, **k):\n    time.sleep(1)\n    return slow(*a, **k)\n"
              "_local._put = late\n")  # fmt: skip


@pytest.mark.parametrize("slow", [SLOW_DECODE, SLOW_WRITE], ids=["in-decode", "in-zarr-write"])
def test_sigterm_removes_the_temporary_and_says_so(tmp_path, slow):
    import signal
    import subprocess
    import sys

    out = tmp_path / "all.zarr"
    proc = subprocess.Popen([sys.executable, "-c", slow + "import sys\nfrom cvr.cli import main\n"
                             "sys.exit(main(sys.argv[1:]))", "decode", str(V7["autoencoder"]), "--out", str(out)],
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 60
    while not any(p.name.startswith(".all.zarr.tmp") for p in tmp_path.iterdir()) and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_the_viewer_answers_a_short_body_at_once_and_logs_no_traceback(monkeypatch, capfd):
    import socket
    import threading

    from cvr import config as cvr_config
    from cvr import viewer as viewer_mod

    server = viewer_mod.serve(V7["autoencoder"], cvr_config.load(None), port=0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    port = server.server_address[1]
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=20) as s:
            s.sendall(f"POST /tf HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: 500\r\n\r\n{{}}".encode())
            start = time.monotonic()
            assert b" 408 " in s.recv(4096)
            assert time.monotonic() - start < 5
        with socket.create_connection(("127.0.0.1", port), timeout=20) as s:  # gone before the answer
            s.sendall(f"GET /frame?size=256 HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        time.sleep(2)
    finally:
        server.shutdown()
        server.server_close()
    assert "Traceback" not in capfd.readouterr().err
