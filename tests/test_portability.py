"""The same suite and the same sentences on any CPU: bf16 runs only where torch says it can.

CVR_NO_BF16=1 makes cvr act as on a CPU without bf16 kernels (an AVX2-only AMD EPYC, say);
these tests set it, so what such a CPU does is checked on every machine.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from cvr.device import NO_BF16_ENV, bf16_fast, bf16_runs, resolve_precision
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden"
CPU = torch.device("cpu")


def test_without_bf16_kernels_auto_is_fp32_and_an_explicit_bf16_is_one_sentence(monkeypatch):
    monkeypatch.setenv(NO_BF16_ENV, "1")
    assert not bf16_runs(CPU) and not bf16_fast(CPU)
    assert resolve_precision("auto", CPU) == torch.float32
    assert resolve_precision("fp32", CPU) == torch.float32
    with pytest.raises(CvrError, match=r"^precision bf16 was asked for, but cpu cannot run bf16 kernels here"):
        resolve_precision("bf16", CPU)
    with pytest.raises(CvrError, match="bf16"):
        LatentStore(GOLDEN / "latent_v7.zarr", device="cpu", precision="bf16")


def test_decode_with_bf16_on_a_cpu_without_it_is_one_sentence_and_exit_2(tmp_path):
    env = {**os.environ, NO_BF16_ENV: "1"}
    out = subprocess.run([sys.executable, "-m", "cvr.cli", "decode", str(GOLDEN / "latent_v7.zarr"), "--timestep",
                          "0", "--out", str(tmp_path / "t0.npy"), "--precision", "bf16"],
                         capture_output=True, text=True, env=env, stdin=subprocess.DEVNULL)  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert "cannot run bf16 kernels" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "t0.npy").exists()


def test_every_bf16_test_of_the_suite_skips_with_its_reason_where_bf16_cannot_run():
    """The suite's bf16 tests (marker bf16) run with the capability check forced off, as on
    an AVX2-only CPU: none fails, each one that needs bf16 says why it skipped."""
    env = {**os.environ, NO_BF16_ENV: "1"}
    env.pop("PYTEST_XDIST_WORKER", None)
    # the files that hold a test marked bf16 (collecting the whole suite takes 20 s more)
    files = [str(p) for p in sorted((ROOT / "tests").glob("test_*.py")) if "mark.bf16" in p.read_text()]
    assert len(files) >= 3
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "0", "-m",
                          "bf16", "-rs", *files], capture_output=True, text=True, env=env,
                         cwd=ROOT, stdin=subprocess.DEVNULL)  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:]
    skips = [line for line in out.stdout.splitlines() if line.startswith("SKIPPED")]
    assert skips and all("cannot run bf16 kernels" in line for line in skips), skips
    counted = re.findall(r"^SKIPPED \[(\d+)\]", out.stdout, re.M)
    assert sum(map(int, counted)) >= 10  # the decode test, the correction network, the rewrite x8
    assert re.search(r"^\d+ skipped, \d+ deselected in ", out.stdout, re.M), out.stdout[-3000:]  # none failed or passed
