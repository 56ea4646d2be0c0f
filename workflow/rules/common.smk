# Helpers shared by the rules. Each stage receives only the config sections it reads
# (cvr.config.STAGE_SECTIONS, which `cvr <stage>` uses too), so changing, say, the render
# settings reruns render and report, not training.
import functools
import json
import math
import shlex
import sys
from pathlib import Path

from cvr import layout
from cvr.config import for_stage
from cvr.inputs import input_paths
from cvr.outputs import check_dag_outputs

# every path under {results}/{dataset}/, from the one layout the CLI and the report use too
P = {name: str(path) for name, path in layout.paths(config).items()}
# the interpreter that runs Snakemake has cvr installed, whether or not .venv/bin is on PATH
CVR = f"{shlex.quote(sys.executable)} -m cvr"

def stage_config(stage):
    """The JSON config a rule passes to `cvr <stage> --config`.

    A function, so that Snakemake does not read the braces of values such as
    input.dataset: "{variable}" as wildcards.
    """
    text = json.dumps(for_stage(config, stage), sort_keys=True)
    return lambda wildcards: text


def folder_of(output_name):
    """A param: the folder that holds the rule's output ``output_name`` (the stage's --out)."""
    return lambda wildcards, output: str(Path(output[output_name]).parent)


def log_of(job):
    """A job's log file (job: the rule's name, with ``{block}`` where it has one)."""
    return str(layout.log_path(config, job))


def ingest_input(wildcards):
    if config["synthetic"]["enabled"]:
        return [P["input"]]
    return input_paths(config)


def transfer_function():
    """The transfer function file as a rule input; none for a preset's name."""
    from cvr.transfer_function import PRESETS

    name = config["render"]["transfer_function"]
    return [] if name in PRESETS else name


BLOCKS = config["blocks"]


def timestep_mb():
    """Megabytes of one timestep (all variables, float32): from raw.zarr once it exists,
    else from the synthetic shape, else from the input files' headers (what ingest will
    read); what the memory requests below scale with."""
    meta = Path(P["raw"]) / "data" / "zarr.json"
    if meta.is_file():
        shape = json.loads(meta.read_text())["shape"]
        return 4 * math.prod(shape[1:]) / 2**20
    if config["synthetic"]["enabled"]:
        s = config["synthetic"]
        return 4 * s["variables"] * math.prod(s["shape"]) / 2**20
    return _input_timestep_mb()


@functools.cache
def _input_timestep_mb():
    """One timestep of the user's files as ingest's plan finds it (headers alone), or, where the
    plan fails (ingest itself then says why, in one sentence), the files' size, at most 1 GB."""
    from cvr.inputs import plan

    try:
        p = plan(config)
        return 4 * p.k * math.prod(p.shape) / 2**20
    except Exception:
        sizes = [Path(f).stat().st_size for f in input_paths(config) if Path(f).is_file()]
        return min(1024.0, sum(sizes) / 2**20) if sizes else 1024.0


def mem_mb(base, per_timestep):
    """A memory request: base MB plus per_timestep x the size of one timestep."""
    return lambda wildcards, attempt: int((base + per_timestep * timestep_mb()) * attempt)
