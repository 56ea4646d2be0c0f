"""The cores this process may use: a SLURM job's, ``CVR_CORES``, or the CPUs it is bound to.

Its own module, without Dask or torch, so that a store's reader sizes its decoding threads
without importing either (cvr.parallel sizes Dask's workers and torch's threads with it).
"""

from __future__ import annotations

import os


def available_cores() -> int:
    for var in ("SLURM_CPUS_PER_TASK", "CVR_CORES"):
        if os.environ.get(var, "").isdigit():
            return max(1, int(os.environ[var]))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)
