"""How long the README's two commands take from a fresh clone: ``make test`` (as CI runs it,
``.ci/run`` with CI=true and no standard input) and, with ``--run``, ``make run``.

    .venv/bin/python bench/commands.py [--run] [--keep]

Clones the repository's committed HEAD into a temporary folder, so what is measured is what
a new user gets: the bootstrap of .venv included.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import DOCS, ROOT, write_json


def timed(command: list[str], cwd: Path, env: dict, log: Path) -> tuple[float, int, str]:
    start = time.perf_counter()
    with open(log, "w") as out:
        rc = subprocess.run(command, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=out,
                            stderr=subprocess.STDOUT).returncode  # fmt: skip
    return time.perf_counter() - start, rc, log.read_text()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="store_true", help="also time make run (about 10 minutes more)")
    parser.add_argument("--keep", action="store_true", help="keep the clone")
    parser.add_argument("--no-bf16", action="store_true",
                        help="run both as on a CPU without bf16 kernels (CVR_NO_BF16=1), as an AVX2-only CPU")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="cvr-fresh-"))
    clone = work / "cvr"
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=clone, capture_output=True,
                          text=True).stdout.strip()  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["CI"] = "true"
    if args.no_bf16:
        env["CVR_NO_BF16"] = "1"
        os.environ["CVR_NO_BF16"] = "1"  # and the page says so
    rows = {}
    seconds, rc, text = timed(["bash", ".ci/run"], clone, env, work / "make_test.log")
    summary = re.findall(r"=+ (.*(?:passed|failed).*) in [\d.]+s", text)
    pytest_s = re.findall(r" in ([\d.]+)s(?: \(|\s*=)", text)
    rows["make test"] = {"seconds": seconds, "status": rc, "pytest": summary[-1] if summary else None,
                         "pytest_seconds": float(pytest_s[-1]) if pytest_s else None,
                         "failed": re.findall(r"^FAILED (\S+)", text, re.M)}  # fmt: skip
    print(f"commit {head}, fresh clone in {clone}")
    print(f"make test (.ci/run, CI=true): {seconds / 60:5.1f} min, exit {rc}, pytest: "
          f"{rows['make test']['pytest']} in {(rows['make test']['pytest_seconds'] or 0) / 60:.1f} min")
    for name in rows["make test"]["failed"]:
        print(f"  failed: {name}")
    if args.run:
        seconds, rc, text = timed(["make", "run"], clone, env, work / "make_run.log")
        rows["make run"] = {"seconds": seconds, "status": rc, "log_bytes": len(text), "commit": head}
        print(f"make run (.venv already there): {seconds / 60:5.1f} min, exit {rc}, log {len(text) / 1024:.0f} KB")
    if not args.run:  # the last measured make run stays on the page, with its own commit
        previous = DOCS / "commands.json"
        if previous.exists():
            data = json.loads(previous.read_text()).get("data", {})
            run = data.get("rows", {}).get("make run")
            if run:
                run.setdefault("commit", data.get("commit"))
                rows["make run"] = run
                print(f"make run (measured earlier, on commit {run['commit']}): {run['seconds'] / 60:5.1f} min, "
                      f"exit {run['status']}")
    write_json("commands", {"commit": head, "rows": rows, "no_bf16": args.no_bf16})
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    if any(r["status"] for r in rows.values()):
        sys.exit(1)


if __name__ == "__main__":
    main()
