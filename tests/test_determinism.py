"""The same config and seed on a CPU give byte-identical latent.zarr arrays, run after run.

What is deterministic by design is the same config, seed and number of threads: torch's
reductions split over another number of threads round otherwise. So each run here has one
thread (CVR_CORES=1), and the two run side by side, each loading the cores the other uses:
the bytes must not depend on the load, nor on which run gets a core first.
"""

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import zarr

from tests.conftest import tiny_config


def run_pipeline(root):
    cfg = tiny_config(root, encode={"latent": "quantized", "decoder_dtype": "float16"},
                      train={"precision": "auto"})  # fmt: skip
    text = json.dumps(cfg)
    env = {**os.environ, "CVR_CORES": "1", "OMP_NUM_THREADS": "1"}
    # every stage from scratch, one after the other, in one fresh process (a process each cost 3 s more a stage)
    script = ("import sys\nfrom cvr.cli import main\n"
              "for stage in ('synth', 'ingest', 'normalise', 'train', 'encode'):\n"
              "    if main([stage, '--config', sys.argv[1]]):\n        sys.exit(stage)\n")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", script, text], capture_output=True, text=True, env=env,
                          stdin=subprocess.DEVNULL)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root / "tiny" / "latent.zarr"


def chunk_files(store):
    return {str(p.relative_to(store)): p.read_bytes() for p in store.rglob("*") if p.is_file()
            and p.name != "zarr.json"}  # fmt: skip


def test_two_runs_from_scratch_write_the_same_bytes(tmp_path):
    with ThreadPoolExecutor(2) as pool:
        a, b = pool.map(run_pipeline, [tmp_path / "a", tmp_path / "b"])
    files_a, files_b = chunk_files(a), chunk_files(b)
    assert files_a.keys() == files_b.keys()
    assert all(files_a[k] == files_b[k] for k in files_a), [k for k in files_a if files_a[k] != files_b[k]][:5]
    za, zb = (zarr.open_group(p, mode="r") for p in (a, b))
    assert np.array_equal(za["latent"][...], zb["latent"][...])
    assert za.attrs["quantization"] == zb.attrs["quantization"]
