import csv

import numpy as np
import pytest
import torch

from cvr import synth
from cvr.errors import CvrError
from cvr.ingest import ingest
from cvr.models.io import load_model
from cvr.normalise import normalise
from cvr.train import train
from tests.conftest import tiny_config


def prepared(tmp_path, **train_keys):
    cfg = tiny_config(tmp_path, train=train_keys)
    d = tmp_path / "tiny"
    if not (d / "raw.zarr").exists():
        synth.write(cfg, d / "input")
        ingest(cfg, d / "raw.zarr")
        normalise(cfg, d / "raw.zarr", d / "stats.json")
    return cfg, d


def weights(path):
    model, _ = load_model(path)
    return model.state_dict()


def test_a_killed_training_resumes_where_it_was(tmp_path):
    cfg, d = prepared(tmp_path / "a", max_steps=8, eval_every=4, checkpoint_every=4, patience=50)
    whole = train(cfg, d / "raw.zarr", d / "stats.json", d / "whole")
    # the same run stopped half way (as a kill after the checkpoint would), then resumed
    half_cfg, _ = prepared(tmp_path / "a", max_steps=4, eval_every=4, checkpoint_every=4, patience=50)
    train(half_cfg, d / "raw.zarr", d / "stats.json", d / "split")
    (d / "split" / "model.pt").unlink()
    resumed = train(cfg, d / "raw.zarr", d / "stats.json", d / "split")
    assert whole["steps"] == resumed["steps"] == 8
    a, b = weights(d / "whole" / "model.pt"), weights(d / "split" / "model.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    with open(d / "split" / "train_log.csv") as f:
        assert [int(r["step"]) for r in csv.DictReader(f)] == [4, 8]


def test_a_changed_config_does_not_resume(tmp_path):
    cfg, d = prepared(tmp_path, max_steps=4, eval_every=4, checkpoint_every=4)
    train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
    other, _ = prepared(tmp_path, max_steps=4, eval_every=4, checkpoint_every=4, batch_size=2)
    summary = train(other, d / "raw.zarr", d / "stats.json", d / "model")
    assert summary["steps"] == 4  # started afresh; a resume would have done nothing


def test_training_stops_when_validation_mse_stops_decreasing(tmp_path):
    # a learning rate too small to change the validation MSE: patience evaluations later it stops
    cfg, d = prepared(tmp_path, max_steps=1000, eval_every=2, patience=3, learning_rate=1e-30)
    summary = train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
    assert summary["stop_reason"] == "validation MSE stopped decreasing"
    assert summary["steps"] == 2 * (1 + 3)


def test_step_budget_and_seeded_determinism(tmp_path):
    cfg, d = prepared(tmp_path, max_steps=3, eval_every=3)
    one = train(cfg, d / "raw.zarr", d / "stats.json", d / "one")
    train(cfg, d / "raw.zarr", d / "stats.json", d / "two")
    assert one["stop_reason"] == "step budget" and one["steps"] == 3
    a, b = weights(d / "one" / "model.pt"), weights(d / "two" / "model.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (d / "one" / "training.png").stat().st_size > 1000


def test_a_damaged_checkpoint_means_training_afresh(tmp_path):
    cfg, d = prepared(tmp_path, max_steps=4, eval_every=4)
    (d / "model").mkdir(parents=True)
    (d / "model" / "checkpoint.pt").write_bytes(b"\x00 not a checkpoint")
    summary = train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
    assert summary["steps"] == 4


def test_fine_tuning_starts_from_the_given_model(pipeline, tmp_path):
    from cvr.config import load
    from cvr.models.io import load_model
    from cvr.train import train

    d = pipeline["dir"]
    start, _ = load_model(d / "model" / "model.pt")
    # another seed, so that a fresh start would begin from other random weights
    cfg = load({**pipeline["config"], "seed": 1, "train": {**pipeline["config"]["train"], "max_steps": 1,
                                                           "init_from": str(d / "model" / "model.pt")}})  # fmt: skip
    train(cfg, d / "raw.zarr", d / "stats.json", tmp_path / "tuned")
    tuned, _ = load_model(tmp_path / "tuned" / "model.pt")
    # one ADADELTA step from the trained weights stays near them; a fresh start is far away
    fresh_cfg = load({**pipeline["config"], "seed": 1, "train": {**pipeline["config"]["train"], "max_steps": 1}})
    train(fresh_cfg, d / "raw.zarr", d / "stats.json", tmp_path / "fresh")
    fresh, _ = load_model(tmp_path / "fresh" / "model.pt")
    w = "decoder.0.weight"
    near = (tuned.state_dict()[w] - start.state_dict()[w]).abs().max()
    far = (fresh.state_dict()[w] - start.state_dict()[w]).abs().max()
    assert near < far / 5
    wrong = load({**cfg, "model": {"preset": "shuffle"}})
    with pytest.raises(CvrError, match=r"is a model .*jain2017.*but the config asks for .*shuffle"):
        train(wrong, d / "raw.zarr", d / "stats.json", tmp_path / "wrong")


def test_the_prefetcher_hands_out_the_batches_the_source_would_in_order(pipeline):
    import numpy as np
    import zarr

    from cvr.formats.stats import load_stats
    from cvr.slice_pool import Prefetcher, SliceSource

    d = pipeline["dir"]
    raw = zarr.open_group(d / "raw.zarr", mode="r")
    stats = load_stats(d / "stats.json")
    # a pool of one volume, swapped every 2 batches: the background thread reads Zarr as it goes
    direct, ahead = (SliceSource(raw, stats, 8, 1, np.random.default_rng(3), rotate_every=2) for _ in range(2))
    for source in (direct, ahead):  # as if the memory budget held two of the six volumes
        source.pool_size, source.pool_ids = 2, source.pool_ids[:2]
    prefetch = Prefetcher(ahead, 4)
    try:
        got = [prefetch.batch().numpy() for _ in range(7)]
    finally:
        prefetch.close()
    assert all(np.array_equal(direct.batch(4), b) for b in got)


def test_random_crops_lie_inside_the_data_and_narrow_slices_are_taken_whole(pipeline):
    import numpy as np
    import zarr

    from cvr.formats.stats import load_stats
    from cvr.slice_pool import SliceSource

    d = pipeline["dir"]
    raw = zarr.open_group(d / "raw.zarr", mode="r")
    stats = load_stats(d / "stats.json")
    source = SliceSource(raw, stats, 8, 64, np.random.default_rng(1), crop=16)
    assert source.window == source.valid == (16, 16)
    batch = source.batch(6)
    assert batch.shape == (6, 1, 16, 16)
    volumes = [source.load(i)[:, :, : source.y, : source.x] for i in range(source.n_volumes)]  # the data, unpadded
    for crop in batch:
        windows = (v[:, :, a : a + 16, b : b + 16] for v in volumes for a in range(source.y - 15)
                   for b in range(source.x - 15))  # fmt: skip
        assert any((w == crop[None]).all(axis=(1, 2, 3)).any() for w in windows)
    # a crop wider than the slices: whole slices, padded, as without crops
    whole = SliceSource(raw, stats, 8, 64, np.random.default_rng(1), crop=64)
    plain = SliceSource(raw, stats, 8, 64, np.random.default_rng(1))
    assert whole.window == plain.window == (24, 32) and whole.valid == (source.y, source.x)
    assert np.array_equal(whole.batch(3), plain.batch(3))
    # one epoch: as many voxels as the dataset holds
    t, k, z, y, x = raw["data"].shape
    assert source.epoch_steps(4) * 4 * 16 * 16 == pytest.approx(t * k * z * y * x)


def test_an_epoch_budget_stops_training_after_the_dataset_s_voxels(tmp_path):
    cfg, d = prepared(tmp_path, crop=16, max_epochs=0.5, max_steps=10**6, eval_every=6, patience=1000)
    summary = train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
    t, k, z, y, x = cfg["synthetic"]["timesteps"], cfg["synthetic"]["variables"], *cfg["synthetic"]["shape"]
    assert summary["stop_reason"] == "epoch budget"
    assert summary["steps"] == -(-0.5 * t * k * z * y * x // (4 * 16 * 16))
    assert summary["crop"] == [16, 16] and summary["epochs"] == pytest.approx(0.5, abs=0.02)
    assert summary["val_mse_still_falling"] in (True, False)


def test_a_crop_that_the_model_cannot_code_is_refused(tmp_path):
    cfg, d = prepared(tmp_path, crop=12)
    with pytest.raises(CvrError, match=r"train\.crop 12 is not a multiple of 8"):
        train(cfg, d / "raw.zarr", d / "stats.json", d / "model")


def test_still_falling_reads_the_last_quarter_of_the_evaluations():
    from cvr.report import _training_line
    from cvr.train import still_falling

    falling = [{"val_mse": 1.0 / (i + 1)} for i in range(12)]
    flat = [{"val_mse": v} for v in (1.0, 0.5, 0.3, 0.2, 0.2, 0.2, 0.2, 0.2001, 0.2, 0.2, 0.2, 0.2)]
    assert still_falling(falling)["val_mse_still_falling"] is True
    assert still_falling(flat) == {"val_mse_still_falling": False, "val_mse_fall_last_quarter": 0.0}
    assert still_falling(falling[:3])["val_mse_still_falling"] is None
    line = _training_line({"steps": 40, "batch_size": 4, "crop": [16, 16], "epochs": 0.5, "elapsed_s": 3,
                           "device": "cpu", "precision": "fp32", "stop_reason": "epoch budget",
                           **still_falling(falling)})  # fmt: skip
    assert "random 16x16 crops (0.50 epochs of the data)" in line and "stopped by the epoch budget" in line
    assert "still falling" in line


def test_the_validation_sample_holds_one_volume_at_a_time(tmp_path):
    """Reading the validation slices keeps one volume at a time, not every volume a slice came
    from (a 4 GB run's training peaked at 4.1 GB so). Measured in a process of its own, so that
    no thread another test left behind allocates inside the window, on volumes of 1 MiB, so that
    what zarr itself allocates per read (a few hundred KB, and not the same on every machine:
    CI's peak on 48 KB volumes was 60 KB above this machine's) is small beside what is measured."""
    import json
    import subprocess
    import sys

    import numpy as np
    import zarr

    t, k, z, y, x = 4, 2, 16, 128, 128
    data = zarr.open_group(tmp_path / "raw.zarr", mode="w").create_array(
        "data", shape=(t, k, z, y, x), chunks=(1, 1, z, y, x), dtype="float32")  # fmt: skip
    data[:] = np.random.default_rng(0).random(data.shape, dtype=np.float32)
    volume = z * y * x * 4  # one variable's volume, float32; 128 is a multiple of 8, so no padding
    code = ("import json, sys, tracemalloc, zarr\n"
            "from cvr.slice_pool import validation_slices\n"
            "raw = zarr.open_group(sys.argv[1], mode='r')\n"
            "stats = {'variables': [{'min': 0.0, 'max': 1.0}] * int(sys.argv[2])}\n"
            "validation_slices(raw, stats, 8, 12, 0)\n"  # zarr's first read sets up what it keeps
            "tracemalloc.start(); sample = validation_slices(raw, stats, 8, 12, 0)\n"
            "print(json.dumps([tracemalloc.get_traced_memory()[1], sample.nbytes]))")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path / "raw.zarr"), str(k)],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    peak, nbytes = json.loads(proc.stdout.splitlines()[-1])
    assert nbytes == 12 * y * x * 4
    picks = np.random.default_rng([0, 99]).integers(0, [t, k, z], size=(12, 3))  # as validation_slices draws
    held = len({(int(a), int(b)) for a, b, _ in picks})
    # one read holds its compressed chunk, the decoded chunk, the array zarr returns and the normalised
    # copy, and under load zarr's IO thread can still hold the read before's chunks (peaks of 3.6 and
    # 5.5 MiB measured here, beside two busy processes): six volumes, where holding all would be more
    assert held >= 7 and peak < 2 * nbytes + 6 * volume < nbytes + (held + 1) * volume, (peak, nbytes, volume)


def test_a_training_its_wall_time_net_cut_says_so_and_what_it_cost(tmp_path, caplog):
    """The log and the report name the cut, the steps run of those asked for, the speed, and how
    fast the validation PSNR was still rising (what the steps not run would have given)."""
    from cvr.report import _training_line

    cfg, d = prepared(tmp_path, max_steps=10**6, max_minutes=0.05, eval_every=2, patience=1000)
    with caplog.at_level("WARNING", logger="cvr"):
        summary = train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
    assert summary["stop_reason"] == "wall-time budget" and summary["cut_by_wall_time"] is True
    assert summary["max_steps"] == 10**6 and 0 < summary["steps"] < 10**6 and summary["steps_per_s"] > 0
    assert f"after {summary['steps']} of the 1000000 steps asked for" in caplog.text
    assert "train.max_minutes 0.05" in caplog.text
    line = _training_line(summary)
    assert "wall-time net" in line and "depends on this machine's speed" in line
    if summary["val_psnr_gain_last_quarter_db"] is not None:
        assert "validation PSNR rose" in line
    budget = train(tiny_config(tmp_path, train={"max_steps": 4, "eval_every": 2}), d / "raw.zarr",
                   d / "stats.json", tmp_path / "model2")  # fmt: skip
    assert budget["cut_by_wall_time"] is False and "wall-time" not in _training_line(budget)


def test_the_report_reads_a_model_s_training_summary_without_torch(pipeline, tmp_path):
    """read_summary (what the report reads, in a process that never imports torch) gives the
    summary torch.load gives, and refuses a pickle that names anything else."""
    import pickle
    import subprocess
    import sys
    import zipfile

    from cvr.report import read_summary

    model = pipeline["dir"] / "model" / "model.pt"
    expected = torch.load(model, map_location="cpu", weights_only=True)["summary"]
    assert read_summary(model) == expected and expected["steps"] > 0
    check = ("import sys\nfrom cvr.report import _training_summary\nfrom pathlib import Path\n"
             "s = _training_summary(Path(sys.argv[1]))\nassert 'torch' not in sys.modules\nprint(s['steps'])")
    proc = subprocess.run([sys.executable, "-c", check, str(model)], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == str(expected["steps"]), proc.stderr
    evil = tmp_path / "evil.pt"
    with zipfile.ZipFile(evil, "w") as archive:
        archive.writestr("evil/data.pkl", pickle.dumps({"summary": {"steps": 1}, "x": subprocess.Popen}))
    with pytest.raises(pickle.UnpicklingError, match=r"subprocess\.Popen is not part of a cvr model file"):
        read_summary(evil)


def test_validation_on_large_slices_takes_windows_of_training_s_size_inside_the_data(tmp_path):
    """Slices larger than train.crop are validated on windows of it, one inside each slice at a
    fixed offset (whole slices of 1024 x 1024 had made an evaluation 134 million voxels, and a
    batch of them 25 GB of activations); the picks and their order are those of whole slices."""
    import zarr

    from cvr.slice_pool import validation_slices

    t, k, z, y, x = 2, 1, 4, 150, 100  # neither a multiple of the crop: windows inside the data
    data = zarr.open_group(tmp_path / "raw.zarr", mode="w").create_array(
        "data", shape=(t, k, z, y, x), chunks=(1, 1, z, y, x), dtype="float32")  # fmt: skip
    data[:] = np.random.default_rng(1).random(data.shape, dtype=np.float32)
    raw = zarr.open_group(tmp_path / "raw.zarr", mode="r")
    stats = {"variables": [{"min": 0.0, "max": 1.0}]}
    whole = validation_slices(raw, stats, 8, 6, 0)
    windows = validation_slices(raw, stats, 8, 6, 0, window=(64, 64))
    assert whole.shape == (6, 1, 152, 104) and windows.shape == (6, 1, 64, 64)
    for w, s in zip(windows, whole, strict=True):  # each window lies in its own slice, never in the padding
        inside = [(oy, ox) for oy in range(y - 64 + 1) for ox in range(x - 64 + 1)
                  if np.array_equal(s[:, oy : oy + 64, ox : ox + 64], w)]  # fmt: skip
        assert inside, "a validation window is not a window of its slice inside the data"
    assert np.array_equal(validation_slices(raw, stats, 8, 6, 0, window=(64, 64)), windows)  # fixed
    # a window no smaller than the slice: the whole slices, as before
    assert np.array_equal(validation_slices(raw, stats, 8, 6, 0, window=(256, 256)), whole)


def test_a_pass_of_the_networks_takes_fewer_slices_a_batch_where_they_are_large():
    from cvr.slices import BATCH_VOXELS, slices_per_batch

    assert slices_per_batch(32, 64, 64) == 32  # the default dataset's batches, as before
    assert slices_per_batch(32, 1024, 1024) == BATCH_VOXELS // (1024 * 1024) == 2
    assert slices_per_batch(32, 4096, 4096) == 1  # never none


def test_training_on_slices_larger_than_its_crop_validates_on_windows(tmp_path):
    """The evaluation's sample is windows of training's size, and the training runs."""
    import zarr

    from cvr.train import _Training

    cfg, d = prepared(tmp_path, max_steps=2, eval_every=2, validation_slices=4, crop=16)
    y, x = zarr.open_group(d / "raw.zarr", mode="r")["data"].shape[-2:]
    assert min(y, x) > 16, "the tiny dataset's slices must be larger than the crop"
    summary = train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
    assert summary["crop"] == [16, 16] and summary["steps"] == 2
    run = _Training(cfg, d / "raw.zarr", d / "stats.json", d / "again")
    assert run.val.shape[0] == 4 and run.val.shape[-2:] == (16, 16) and run.valid == (16, 16)
