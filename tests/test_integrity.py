"""Checksums, verification and packing: corrupt, missing or altered data is refused by name."""

import shutil
import zipfile

import numpy as np
import pytest

from cvr.cli import main
from cvr.decode import decode
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.integrity import pack, verify


def flip_a_byte(chunk_file, offset=5):
    data = bytearray(chunk_file.read_bytes())
    data[min(offset, len(data) - 1)] ^= 0xFF
    chunk_file.write_bytes(bytes(data))


@pytest.fixture
def copies(pipeline, tmp_path):
    d = pipeline["dir"]
    for name in ("raw.zarr", "latent.zarr"):
        shutil.copytree(d / name, tmp_path / name)
    return tmp_path


def test_sound_stores_verify_and_every_array_carries_a_checksum(copies, capsys):
    for name in ("raw.zarr", "latent.zarr"):
        result = verify(copies / name)
        assert result["chunks"] > 0 and result["arrays_without_checksum"] == 0
        assert main(["verify", str(copies / name)]) == 0


@pytest.mark.parametrize(("store", "array", "chunk", "key"), [
    ("raw.zarr", "data", (1, 1, 0, 0, 0), "data/c/1/1/0/0/0"),
    ("latent.zarr", "latent", (2, 0, 0, 0, 0, 0), "latent/c/2/0/0/0/0/0"),
    ("latent.zarr", "decoder/0.weight", (0, 0, 0, 0), "decoder/0.weight/c/0/0/0/0"),
])  # fmt: skip
def test_a_flipped_byte_is_named_by_verify_and_refused_by_decoding(copies, capsys, store, array, chunk, key):
    flip_a_byte(copies / store / key)
    with pytest.raises(CvrError, match=rf"array {array}, chunk \({', '.join(map(str, chunk))},?\) is corrupt"):
        verify(copies / store)
    assert main(["verify", str(copies / store)]) == 2
    err = capsys.readouterr().err
    assert "is corrupt" in err and "Traceback" not in err
    if store == "latent.zarr":
        with pytest.raises(CvrError, match="is corrupt"):
            LatentStore(copies / store, device="cpu").decode_volume(chunk[0], chunk[1])
        assert not (copies / "out.npy").exists()


def test_a_missing_chunk_is_named_not_read_as_zeros(copies):
    (copies / "latent.zarr" / "latent" / "c" / "1" / "1" / "0" / "0" / "0" / "0").unlink()
    with pytest.raises(CvrError, match=r"array latent, chunk \(1, 1, 0, 0, 0, 0\) is missing"):
        verify(copies / "latent.zarr")
    store = LatentStore(copies / "latent.zarr", device="cpu")
    store.decode_volume(1, 0)  # the other variable is whole
    with pytest.raises(CvrError, match="is missing"):
        store.decode_volume(1, 1)


def test_a_packed_store_decodes_renders_and_verifies_as_the_folder(copies, pipeline, tmp_path):
    packed = pack(copies / "latent.zarr", tmp_path / "latent.zip")
    with zipfile.ZipFile(packed) as z:
        assert "cvr-manifest.json" in z.namelist()
    assert verify(packed)["chunks"] == verify(copies / "latent.zarr")["chunks"]
    folder, zipped = (LatentStore(p, device="cpu") for p in (copies / "latent.zarr", packed))
    assert np.array_equal(folder.decode_timestep(2), zipped.decode_timestep(2))
    decode(packed, tmp_path / "t2.npy", timestep=2, device="cpu")
    assert np.array_equal(np.load(tmp_path / "t2.npy"), folder.decode_timestep(2))
    out = tmp_path / "one.png"
    import json

    from tests.conftest import tiny_config

    cfg = json.dumps(tiny_config(pipeline["config"]["results"]))
    assert main(["render", "--image", "--config", cfg, "--latent", str(packed), "--out", str(out)]) == 0
    assert out.stat().st_size > 0


def test_a_truncated_or_altered_zip_is_refused_by_name(copies, tmp_path):
    packed = pack(copies / "latent.zarr", tmp_path / "latent.zip")
    cut = tmp_path / "cut.zip"
    cut.write_bytes(packed.read_bytes()[: packed.stat().st_size // 2])
    with pytest.raises(CvrError, match=r"cut\.zip: not a readable zip; it is truncated"):
        LatentStore(cut, device="cpu")
    with pytest.raises(CvrError, match="truncated"):
        verify(cut)
    # one chunk's bytes changed inside the zip, its size kept: the zip's CRC-32 and the manifest catch it
    altered = tmp_path / "altered.zip"
    with zipfile.ZipFile(packed) as src, zipfile.ZipFile(altered, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "latent/c/0/0/0/0/0/0":
                data = bytes([data[0] ^ 0xFF]) + data[1:]
            dst.writestr(item, data)
    with pytest.raises(CvrError, match=r"latent/c/0/0/0/0/0/0 differs from what was packed"):
        verify(altered)
    with pytest.raises(CvrError, match=r"latent/c/0/0/0/0/0/0 differs from what was packed"):  # every read checks it
        LatentStore(altered, device="cpu").decode_volume(0, 0)


def test_encode_verifies_what_it_wrote_and_metrics_agree(pipeline):
    import zarr

    from cvr.metrics import compute_metrics

    d = pipeline["dir"]
    verified = zarr.open_group(d / "latent.zarr", mode="r").attrs["verified"]
    assert verified["mode"] == "all" and verified["volumes"] == 3 * 2
    summary = compute_metrics(pipeline["config"], d / "raw.zarr", d / "stats.json", d / "latent.zarr",
                              d / "metrics_check")  # fmt: skip
    ae = summary["methods"][0]
    assert ae["method"] == "autoencoder"
    assert ae["mean_psnr"] == pytest.approx(verified["mean_psnr"], abs=1e-6)


def test_a_store_that_decodes_beyond_its_bound_is_never_completed(pipeline, tmp_path, monkeypatch):
    from cvr.encode import encode
    from tests.conftest import tiny_config

    d = pipeline["dir"]
    cfg = tiny_config(tmp_path, encode={"latent": "quantized", "max_abs_error": 0.01, "error_bound": "relative"})
    from cvr.codecs.autoencoder import AutoencoderStore

    real = AutoencoderStore._correct
    # a fault only the reader has (a decoder bug, say): encoding's own checks pass, the store's decode does not
    monkeypatch.setattr(AutoencoderStore, "_correct", lambda self, *a: real(self, *a) + 1.0)
    with pytest.raises(CvrError, match=r"beyond the bound .* nothing was written"):
        encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", tmp_path / "latent.zarr")
    assert not (tmp_path / "latent.zarr").exists()
