"""The README's commands as written: every `cvr ...` line of its shell blocks parses with cvr's
own parser, every repository file it names exists, and the user-data example runs its first
step (the flame written where config/examples/npy.yaml looks, smaller) and is planned by ingest."""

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
