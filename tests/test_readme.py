"""The README's commands as written: every `cvr ...` line of its shell blocks parses with cvr's
own parser, every repository file it names exists, the commands that read a store or a shipped
file run on a small store where config/config.yaml puts it, and the user-data example runs its
first step (the flame written where config/examples/npy.yaml looks, smaller) and is planned by
ingest. The stages by hand are the commands the DAG's rules run (tests/test_workflow.py)."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from cvr import config as cvr_config
from cvr.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def shell_lines() -> list[str]:
    """Each command of the README's ```sh blocks, continuation lines joined, comments dropped."""
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", README, re.S):
        text = block.replace("\\\n", " ")
        for line in text.splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if line and not line.startswith("#"):
                lines.append(line)
    return lines


def test_every_cvr_command_of_the_readme_parses():
    commands = [shlex.split(line) for line in shell_lines() if line.startswith("cvr ")]
    assert len(commands) >= 15, commands
    parser = build_parser()
    for words in commands:
        try:
            parser.parse_args(words[1:])
        except SystemExit as e:
            pytest.fail(f"README command does not parse ({e}): {' '.join(words)}")


def test_every_repository_file_the_readme_names_exists():
    named = set(re.findall(r"(?<![\w/.-])((?:config|bench|profiles|workflow|docs|tests)/[\w./-]+\.(?:yaml|json|py|md))",
                           README))  # fmt: skip
    assert "config/examples/paraview_colormap.json" in named and "config/examples/npy.yaml" in named
    missing = sorted(p for p in named if not (ROOT / p).is_file())
    assert not missing, missing


def test_the_user_data_example_writes_what_its_config_reads(tmp_path):
    line = next(x for x in shell_lines() if "bench/kinds.py" in x)
    words = shlex.split(line)
    assert words[:2] == [".venv/bin/python", "bench/kinds.py"]
    # as written, smaller (the README's 64^3 x 6 takes a minute of solver time): the same names, where
    out = subprocess.run([sys.executable, str(ROOT / words[1]), *words[2:], "--size", "16", "--timesteps", "2"],
                         cwd=tmp_path, capture_output=True, text=True)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    import yaml

    from cvr.inputs import plan

    example = yaml.safe_load((ROOT / "config" / "examples" / "npy.yaml").read_text())
    example["input"]["glob"] = str(tmp_path / example["input"]["glob"])
    p = plan(cvr_config.load(example))
    assert p.t == 2 and p.shape == (16, 16, 16) and p.names[:2] == ["density", "pressure"]


def test_the_readmes_commands_on_a_store_run_as_written(tmp_path, monkeypatch):
    """Every README command that reads a store (decode, verify, pack, render --image) or a file
    the repository ships (tf), run as written from a folder holding config/ and a small store
    where config/config.yaml puts it (6 timesteps of its 4 variables, 16x20x24, SZ3 alone with
    the config's time): each exits 0 and writes what it names."""
    import shutil

    import numpy as np
    import yaml

    from cvr import synth
    from cvr.cli import main
    from cvr.encode import encode
    from cvr.ingest import ingest
    from cvr.normalise import normalise

    shutil.copytree(ROOT / "config", tmp_path / "config")
    settings = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    for key, value in {"results": str(tmp_path / "results"), "dask": {"workers": 1},
                       "synthetic": {"shape": [16, 20, 24], "variables": 4, "timesteps": 6},
                       "encode": {"codec": "corrected-sz3", "target_ratio": 16, "correction": {"enabled": False},
                                  "sz3_search": False}}.items():  # fmt: skip
        settings[key] = {**settings.get(key, {}), **value} if isinstance(value, dict) else value
    cfg = cvr_config.load(settings)
    d = cvr_config.dataset_dir(cfg)
    synth.write(cfg, d / "input")
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model.pt", d / "latent.zarr")
    assert d == tmp_path / "results" / "synthetic"
    monkeypatch.chdir(tmp_path)
    commands = [shlex.split(line) for line in shell_lines()
                if line.startswith(("cvr decode", "cvr verify", "cvr pack", "cvr tf", "cvr render"))
                and ("--image" in line or not line.startswith("cvr render"))]  # fmt: skip
    assert len(commands) == 6, commands
    for words in commands:
        assert main(words[1:]) == 0, " ".join(words)
    assert np.load(tmp_path / "t3.npy").shape == (4, 16, 20, 24)
    for out in ["all.zarr/zarr.json", "latent.zip", "c3s.png", "my_tf.json", "my_tf.png"]:
        assert (tmp_path / out).is_file() and (tmp_path / out).stat().st_size > 0, out
