"""Dask across timesteps, with torch threads sized so torch x Dask never exceeds the cores."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import dask
from dask.callbacks import Callback
from tqdm.auto import tqdm


def available_cores() -> int:
    for var in ("SLURM_CPUS_PER_TASK", "CVR_CORES"):
        if os.environ.get(var, "").isdigit():
            return max(1, int(os.environ[var]))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def dask_workers(config: dict, n_tasks: int) -> int:
    workers = config["dask"]["workers"] or available_cores()
    return max(1, min(workers, n_tasks))


def torch_threads(workers: int) -> int:
    return max(1, available_cores() // workers)


class _TqdmCallback(Callback):
    def __init__(self, bar: tqdm, keys: set):
        super().__init__()
        self._bar = bar
        self._keys = keys

    def _posttask(self, key, result, dsk, state, worker_id):
        if key in self._keys:
            self._bar.update(1)


def _captured(fn: Callable[[int], Any], t: int) -> tuple[bool, Any]:
    try:
        return True, fn(t)
    except Exception as e:  # re-raised below, once every task has stopped
        return False, e


def map_timesteps(fn: Callable[[int], Any], timesteps: Sequence[int], config: dict, desc: str) -> list:
    """Run ``fn(t)`` for every timestep with Dask and return the results in order.

    Errors are held until every task has finished, so no task is still writing into a
    temporary store while the caller removes it; then the first error (by timestep) is raised.
    """
    workers = dask_workers(config, len(timesteps))
    tasks = [dask.delayed(_captured, pure=False)(fn, t) for t in timesteps]
    scheduler = config["dask"]["scheduler"]
    with tqdm(total=len(tasks), desc=desc, unit="timestep") as bar:
        keys = {t.key for t in tasks}
        with _TqdmCallback(bar, keys):
            outcomes = dask.compute(*tasks, scheduler=scheduler, num_workers=workers)
    for ok, value in outcomes:
        if not ok:
            raise value
    return [value for _, value in outcomes]
