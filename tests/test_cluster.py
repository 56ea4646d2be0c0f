"""Planning a cluster run: the SLURM profile on the paper's Dataset3 in shape (dry run)."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def dry_run(*args):
    exe = Path(sys.executable).with_name("snakemake")
    return subprocess.run([str(exe), "-n", "--nolock", *args], cwd=ROOT, capture_output=True, text=True)


def job_resources(output: str) -> dict[str, list[str]]:
    """rule -> the resources line of each of its jobs in a dry run."""
    found: dict[str, list[str]] = {}
    for block in re.split(r"\n(?=rule \w+:)", output):
        name = re.match(r"rule (\w+):", block)
        res = re.search(r"^\s+resources: (.*)$", block, re.M)
        if name and res:
            found.setdefault(name[1], []).append(res[1])
    return found


def test_the_slurm_profile_plans_dataset3_with_a_job_per_block_and_gpus_for_train_and_encode(tmp_path):
    proc = dry_run("--profile", "profiles/slurm", "--configfile", "config/dataset3.yaml",
                   "--config", f"results={tmp_path}")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    counts = {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)$", proc.stdout, re.M) if m[1] != "total"}
    assert counts == {"synth": 1, "ingest": 1, "normalise": 1, "train": 1, "encode_plan": 1, "encode_block": 14,
                      "encode_gather": 1, "metrics_block": 14, "metrics": 1, "curve": 1, "render": 1,
                      "comparison": 1, "animation": 1, "filters": 1, "report": 1, "all": 1}  # fmt: skip
    resources = job_resources(proc.stdout)
    for rule in ("train", "encode_plan", "encode_block"):
        assert all("gpu=1" in r and "CHANGE_ME_gpu_partition" in r for r in resources[rule]), rule
    for rule in ("metrics_block", "ingest", "render", "report"):
        assert not any("gpu=" in r for r in resources[rule]), rule
    # memory follows the size of a timestep: 39 x 100^3 float32 = 149 MB, 4 of them plus 2 GB per block job
    mem = {int(re.search(r"mem_mb=(\d+)", r)[1]) for r in resources["encode_block"]}
    assert mem == {2000 + int(4 * 39 * 100**3 * 4 / 2**20)}
    assert not any(tmp_path.iterdir())  # a dry run writes nothing


def test_the_local_profile_runs_the_same_dag_in_one_process(tmp_path):
    proc = dry_run("--profile", "profiles/local", "--configfile", "config/dataset3.yaml",
                   "--config", f"results={tmp_path}", "--cores", "2")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert re.search(r"^encode_block\s+14$", proc.stdout, re.M)
    assert "gpu=1" not in proc.stdout
