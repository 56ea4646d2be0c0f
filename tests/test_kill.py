"""Interrupted runs: a stage killed with SIGKILL part way, then run again, ends with the
outputs of a run never interrupted (stages write under a temporary name and rename when
complete; training resumes from its checkpoint)."""

import io
import json
import logging
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
import zarr

from tests.conftest import tiny_config

STAGES = ["synth", "ingest", "normalise", "train", "encode", "metrics"]
#: about what a stage's process takes to start (Python, torch) before the stage begins
STARTUP_S = 3.0


def config(root):
    return tiny_config(root, synthetic={"shape": [16, 24, 32], "timesteps": 4},
                       train={"max_steps": 30, "eval_every": 10, "checkpoint_every": 10, "patience": 1000},
                       encode={"latent": "quantized"}, metrics={"baselines": ["sz3"], "wavelets": ["db1"]})  # fmt: skip


def run_here(stage, cfg) -> str:
    """The stage as ``cvr <stage>`` runs it (the CLI's own parser and dispatch), in this process,
    without a process start per stage (3 s of Python and torch); what it logged."""
    from cvr import cli

    logged = io.StringIO()
    handler = logging.StreamHandler(logged)
    logger = logging.getLogger("cvr")
    logger.addHandler(handler)
    level, logger.level = logger.level, logging.INFO
    try:
        cli.run(cli.build_parser().parse_args([stage, "--config", json.dumps(cfg)]))
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    return logged.getvalue()


def run_killed(stage, cfg, kill_after=None, kill_when=None) -> str:
    """Run a stage in a process of its own and SIGKILL it ``kill_after`` seconds in (if it is still
    running), or sooner, as soon as ``kill_when()`` is true; "killed" or "finished first"."""
    cmd = [sys.executable, "-m", "cvr", stage, "--config", json.dumps(cfg)]
    with subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) as proc:
        deadline = time.monotonic() + (kill_after or 600)
        while proc.poll() is None and time.monotonic() < deadline and not (kill_when and kill_when()):
            time.sleep(0.02)
        if proc.poll() is not None:
            return "finished first"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        return "killed"


def outputs(d):
    """What each stage leaves, as comparable values (timings left out)."""
    out = {}
    raw = zarr.open_group(d / "raw.zarr", mode="r")
    out["raw"] = np.asarray(raw["data"][...])
    out["stats"] = {k: v for k, v in json.loads((d / "stats.json").read_text()).items()
                    if k not in ("source", "raw_seal", "sha256")}  # fmt: skip
    state = torch.load(d / "model" / "model.pt", weights_only=True)["state_dict"]
    out["model"] = {k: v.numpy() for k, v in state.items()}
    out["latent"] = np.asarray(zarr.open_group(d / "latent.zarr", mode="r")["latent"][...])
    rows = [line.split(",") for line in (d / "metrics" / "metrics.csv").read_text().splitlines()]
    keep = [i for i, name in enumerate(rows[0]) if "mvox" not in name]
    out["metrics"] = [[r[i] for i in keep] for r in rows]
    return out


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


@pytest.mark.slow
def test_each_stage_killed_part_way_then_rerun_ends_as_an_uninterrupted_run(tmp_path):
    reference = config(tmp_path / "reference")
    durations = {}
    for stage in STAGES:  # in this process: the outputs must not depend on the process that wrote them
        start = time.perf_counter()
        run_here(stage, reference)
        durations[stage] = time.perf_counter() - start + STARTUP_S
    killed = config(tmp_path / "killed")
    d = tmp_path / "killed" / "tiny"
    outcomes = {}
    for stage in STAGES:
        if stage == "train":  # as soon as its first checkpoint is written, so that the rerun resumes from it
            outcomes[stage] = run_killed(stage, killed, kill_when=(d / "model" / "checkpoint.pt").exists)
            assert outcomes[stage] == "killed" and not (d / "model" / "model.pt").exists()
        else:  # the others part way: once they write their output (under a temporary name), or 0.6 of their time
            outcomes[stage] = run_killed(stage, killed, kill_after=durations[stage] * 0.6,
                                  kill_when=lambda: any(".tmp-" in p.name for p in d.rglob("*")))  # fmt: skip
        logged = run_here(stage, killed)  # the rerun, as a fresh process would (what it reads is on disk)
        # it removed what the killed process left under temporary names
        assert not [p for p in d.rglob("*") if ".tmp-" in p.name], (stage, outcomes[stage])
        if stage == "train":
            assert "resuming training" in logged, logged[-2000:]
    assert list(outcomes.values()).count("killed") >= 3, outcomes
    a, b = outputs(tmp_path / "reference" / "tiny"), outputs(tmp_path / "killed" / "tiny")
    for key in a:
        assert same(a[key], b[key]), (key, outcomes)
