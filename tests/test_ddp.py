"""Training with several processes (DistributedDataParallel under torchrun), on CPU with gloo."""

import json
import subprocess
import sys

import torch

from cvr.models.io import load_model
from tests.conftest import tiny_config


def test_two_gloo_processes_train_one_model_and_rank_0_writes_it(pipeline, tmp_path):
    d = pipeline["dir"]
    cfg = tiny_config(tmp_path, train={"batch_size": 4, "max_steps": 8, "eval_every": 4, "checkpoint_every": 4})
    config_file = tmp_path / "config.json"
    config_file.write_text(json.dumps(cfg))
    out = tmp_path / "model"
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m", "cvr",
         "train", "--config", str(config_file), "--raw", str(d / "raw.zarr"), "--stats", str(d / "stats.json"),
         "--out", str(out)],
        capture_output=True, text=True, timeout=300, env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    _, saved = load_model(out / "model.pt")
    assert saved["summary"]["processes"] == 2
    assert saved["summary"]["steps"] == 8
    assert saved["summary"]["stop_reason"] == "step budget"
    rows = (out / "train_log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["4", "8"]  # one log, written by rank 0 alone
    assert saved["summary"]["batch_size"] == 4  # the global batch: 2 slices a process
    ckpt = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 8 and "ranks" not in ckpt
