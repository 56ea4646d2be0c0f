"""Shared fixtures: a tiny config and a tiny pipeline run through the Python API."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from cvr import config as cvr_config


def _cores_per_worker() -> int:
    """cvr's cores (:func:`cvr.parallel.available_cores`) shared among pytest-xdist's workers."""
    from cvr.parallel import available_cores

    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    return max(1, available_cores() // max(1, workers))


# each worker its share of the cores, for cvr (CVR_CORES: its torch and Dask threads) and OpenMP:
# two workers of two threads each on two cores, oversubscribed, took a fifth more CPU time for
# the same tests (pytest -n 2 here: 1047 CPU-s and 545 s; with a core each, 852 CPU-s and 450 s)
# Set in the workers alone: they inherit the controller's environment, so values the controller set
# would stand in for the user's.
if "PYTEST_XDIST_WORKER" in os.environ:
    share = str(_cores_per_worker())
    os.environ.setdefault("OMP_NUM_THREADS", share)
    os.environ.setdefault("CVR_CORES", share)


def skip_without_bf16() -> None:
    """Skip the calling test, with the reason, where this CPU cannot run bf16 kernels (an
    AVX2-only CPU, or CVR_NO_BF16 set: tests/test_portability.py runs every bf16 test so)."""
    import torch

    from cvr.device import bf16_runs

    if not bf16_runs(torch.device("cpu")):
        pytest.skip("this CPU cannot run bf16 kernels (no AVX-512 BW/VL/DQ or AVX-NE-CONVERT, or CVR_NO_BF16 set)")


@pytest.fixture
def needs_bf16():
    """Asked for by a test of bf16 arithmetic: skips it (see the hook below)."""
    skip_without_bf16()


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """A test that needs bf16 skips before any fixture is built (a session fixture, built before
    a function's, would otherwise train a model for a test that then skips)."""
    if "needs_bf16" in getattr(item, "fixturenames", ()):
        skip_without_bf16()


def pytest_collection_modifyitems(config, items):
    """The slow tests (a whole DAG, every stage killed and rerun) first, the rest in their order:
    with pytest -n, a worker then takes a DAG at the start, not at the end while the other waits
    (the CI DAG's group alone is a quarter of the suite's time, and its module sorts last)."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def tiny_config(results: Path, **overrides) -> dict:
    cfg = {
        "dataset": "tiny",
        "results": str(results),
        "synthetic": {"shape": [16, 24, 32], "variables": 2, "timesteps": 3, "seed": 5,
                      "voxel_size_um": 3.0},
        "train": {"batch_size": 4, "max_steps": 12, "eval_every": 4, "validation_slices": 8,
                  "checkpoint_every": 4, "precision": "fp32", "device": "cpu"},
        "render": {"image_size": 48, "variables": [0], "timesteps": [0, -1]},
        "dask": {"workers": 2},
        # the paper's store: the autoencoder, float32 latents and weights; tests of cvr's own
        # codecs (quantized latents, corrected SZ3, auto) encode their own. No time (every
        # timestep a keyframe), which codes each stream a second time where it may pay: the
        # suite's budget; tests/test_temporal.py, the golden store of format 9 and the DAGs of
        # config/ci.yaml and config/examples/ run the default's time
        "encode": {"codec": "autoencoder", "latent": "float32", "decoder_dtype": "float32",
                   "temporal": {"keyframe_every": 1}},
    }  # fmt: skip
    for key, value in overrides.items():
        cfg[key] = {**cfg.get(key, {}), **value} if isinstance(value, dict) else value
    return cvr_config.load(cfg)


def sz3_store(settings: dict, target_ratio: float | None = None, bound: float | None = None) -> Path:
    """``settings`` (a config dict for cvr.config.load: dataset, results, input, ...) ingested,
    normalised and encoded into an SZ3-only store (no network, no model: seconds) at
    ``target_ratio``, or within ``bound`` of each variable's range (no search of the bytes:
    faster); its latent.zarr."""
    from cvr.encode import encode
    from cvr.ingest import ingest
    from cvr.normalise import normalise

    target = {"target_ratio": target_ratio} if bound is None else {"max_abs_error": bound, "error_bound": "relative"}
    encode_settings = {"codec": "corrected-sz3", **target, "correction": {"enabled": False}, "sz3_search": False,
                       "bases": ["sz3"]}  # fmt: skip
    cfg = cvr_config.load({**settings, "synthetic": {"enabled": False}, "encode": encode_settings})
    d = cvr_config.dataset_dir(cfg)
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model.pt", d / "latent.zarr")
    return d / "latent.zarr"


@pytest.fixture(scope="session")
def pipeline(tmp_path_factory):
    """synth -> ingest -> normalise -> train -> encode, once for the whole session."""
    from cvr import synth
    from cvr.encode import encode
    from cvr.ingest import ingest
    from cvr.normalise import normalise
    from cvr.train import train

    root = tmp_path_factory.mktemp("pipeline")
    cfg = tiny_config(root)
    d = cvr_config.dataset_dir(cfg)
    synth.write(cfg, d / "input")
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    summary = train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
    accounting = encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt",
                        d / "latent.zarr")  # fmt: skip
    return {"config": cfg, "dir": d, "train": summary, "bytes": accounting}


@pytest.fixture(scope="session")
def installed(tmp_path_factory):
    """cvr built as a wheel and installed into a fresh virtual environment outside the
    checkout: its python. The wheel alone is installed there; the other packages are the
    test environment's (a path to them), so nothing is downloaded."""
    import subprocess
    import sys
    import sysconfig

    root = Path(__file__).resolve().parents[1]
    where = tmp_path_factory.mktemp("wheel")
    run = {"check": True, "capture_output": True, "text": True}
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(where / "dist"), str(root)], **run)  # fmt: skip
    wheel = next((where / "dist").glob("cvr-*.whl"))
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(where / "venv")], **run)
    python = where / "venv" / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                    str(wheel)], **run)  # fmt: skip
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          **run).stdout.strip()  # fmt: skip
    (Path(site) / "test_environment.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python
