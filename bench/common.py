"""Shared set-up of the benches: the default config's synthetic dataset, ingested once, and
the writing of each bench's table.

Every bench prints its figures; :func:`write_json` then writes them, as printed, to
``docs/benchmarks/<bench>.md`` (with the command, the date and the machine) and its data to
``docs/benchmarks/<bench>.json``, so the figures in the docs are the bench's own, never
typed by hand. ``make bench-docs`` runs every bench.
"""

from __future__ import annotations

import json
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cvr import config as cvr_config  # noqa: E402
from cvr import synth  # noqa: E402
from cvr.formats.latent import LatentStore  # noqa: E402
from cvr.formats.raw import open_raw  # noqa: E402
from cvr.formats.stats import load_stats, ranges, to_unit  # noqa: E402
from cvr.ingest import ingest  # noqa: E402
from cvr.normalise import normalise  # noqa: E402
from cvr.quality import error_metrics  # noqa: E402

OUT = ROOT / "bench" / "out"
DOCS = ROOT / "docs" / "benchmarks"


class _Tee:
    """stdout, kept as well: what the bench printed is its table."""

    def __init__(self, stream):
        self.stream, self.text = stream, []

    def write(self, text):
        self.text.append(text)
        return self.stream.write(text)

    def flush(self):
        self.stream.flush()

    def __getattr__(self, name):
        return getattr(self.stream, name)


_printed = _Tee(sys.stdout)
sys.stdout = _printed


def machine() -> dict:
    """What the figures were measured on."""
    import os
    import platform

    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    from cvr.device import NO_BF16_ENV, bf16_fast, bf16_runs, cpu_has_amx

    cpu_device = torch.device("cpu")
    bf16 = ("disabled (CVR_NO_BF16=1)" if os.environ.get(NO_BF16_ENV, "") not in ("", "0") else
            "fast (AMX)" if bf16_fast(cpu_device) else "runs, not fast (no AMX)" if bf16_runs(cpu_device) else
            "cannot run")  # fmt: skip
    return {"cpu": cpu, "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(), "gpu": gpu,
            "torch": torch.__version__, "python": platform.python_version(), "cpu_bf16": bf16,
            "amx": cpu_has_amx()}  # fmt: skip


def prepare(name: str, overrides: dict | None = None) -> tuple[dict, Path]:
    """The default config (with overrides) and its dataset folder under bench/out/."""
    cfg = cvr_config.load(ROOT / "config" / "config.yaml")
    cfg["results"] = str(OUT)
    cfg["dataset"] = name
    for key, value in (overrides or {}).items():
        cfg[key].update(value)
    cfg = cvr_config.load(cfg)
    return cfg, ingested(cfg)


def npy_config(work: Path, kind: str, folder: Path, names: list[str]) -> dict:
    """The default config (config/config.yaml) reading a kind's one .npy a timestep in ``folder``
    (bench/kinds.py's write_npy) as a user's files, its variables named, results under ``work``."""
    cfg = cvr_config.load(ROOT / "config" / "config.yaml")
    cfg.update({"results": str(work), "dataset": kind})
    cfg["synthetic"]["enabled"] = False
    cfg["input"].update({"glob": str(folder / "step*.npy"), "axis_order": "vzyx",
                         "rename": {f"var{i}": n for i, n in enumerate(names)}})  # fmt: skip
    return cfg


def ingested(cfg: dict, keep_input: bool = True) -> Path:
    """The dataset folder of a synthetic config, written, ingested and normalised once."""
    d = cvr_config.dataset_dir(cfg)
    if not (d / "stats.json").exists():
        synth.write(cfg, d / "input")
        ingest(cfg, d / "raw.zarr")
        normalise(cfg, d / "raw.zarr", d / "stats.json")
        if not keep_input:
            shutil.rmtree(d / "input")
    return d


def best_of(fn, repeats: int, warm_up: bool = True) -> float:
    """The fastest of ``repeats`` timed calls of ``fn``, in seconds (after one untimed call)."""
    if warm_up:
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def autoencoder_psnr(latent: Path, raw_path: Path, stats_path: Path, precision: str = "fp32") -> dict:
    """Mean over (t, k) of the PSNR of the decoded volume, as `cvr metrics` computes it."""
    store = LatentStore(latent, device="auto", precision=precision)
    raw = open_raw(raw_path)["data"]
    vmin, span = ranges(load_stats(stats_path))
    values = []
    for t in range(raw.shape[0]):
        for k in range(raw.shape[1]):
            truth = to_unit(raw[t, k], vmin[k], span[k])
            rec = to_unit(store.decode_volume(t, k), vmin[k], span[k])
            values.append(error_metrics(truth, rec)["psnr"])
    return {"mean_psnr": float(np.mean(values)), "min_psnr": float(np.min(values))}


def write_json(name: str, data: dict) -> Path:
    """The bench's data to bench/out/ and, with what it printed, to docs/benchmarks/."""
    import datetime

    OUT.mkdir(parents=True, exist_ok=True)
    DOCS.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.json"
    path.write_text(json.dumps(data, indent=2) + "\n")
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    where = machine()
    # quoted as a shell needs it (a variant's name has spaces), so the command runs as written
    command = shlex.join(["python", "bench/" + Path(sys.argv[0]).name, *sys.argv[1:]])
    (DOCS / f"{name}.json").write_text(json.dumps({"command": command, "measured": when, "machine": where,
                                                   "data": data}, indent=2) + "\n")  # fmt: skip
    on = f"{where['cpu']}, {where['cores']} cores, bf16 on the CPU: {where['cpu_bf16']}" + (
        f", {where['gpu']}" if where["gpu"] else ", no GPU")
    printed = "".join(_printed.text).rstrip()
    (DOCS / f"{name}.md").write_text(
        f"# {name}\n\nWritten by `{command}` on {when} ({on}; torch {where['torch']}). What the bench "
        f"printed:\n\n```\n{printed}\n```\n\nIts data: [{name}.json]({name}.json).\n"
    )
    print(f"wrote {path}, {DOCS / (name + '.md')} and {DOCS / (name + '.json')}")
    return path


def print_measured_by(name: str, results: dict) -> None:
    """For a bench's tables printed again from its JSON: the run that measured them (from
    docs/benchmarks/<name>.json where ``results`` does not say), printed on top."""
    measured = DOCS / f"{name}.json"
    if "measured_by" not in results and measured.exists():
        meta = json.loads(measured.read_text())
        if "--tables-from" not in meta.get("command", "--tables-from"):
            results["measured_by"] = {key: meta[key] for key in ("command", "measured", "machine")}
    if "measured_by" in results:
        meta, m = results["measured_by"], results["measured_by"]["machine"]
        print(f"Measured by `{meta['command']}` on {meta['measured']} ({m['cpu']}, {m['cores']} cores, torch "
              f"{m['torch']}); the tables below are that run's, printed again from its JSON.")
