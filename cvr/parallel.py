"""Dask across timesteps, with torch threads sized so torch x Dask never exceeds the cores.

``dask.scheduler`` is ``threads`` (default), ``processes`` or ``synchronous`` inside the
job, or the address of a running distributed scheduler (``tcp://host:8786``) whose workers
see the same file system; each task then sets torch's threads to its worker's share of
the worker machine's cores.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import dask
import numpy as np
from dask.callbacks import Callback

from cvr.cores import available_cores
from cvr.errors import CvrError
from cvr.progress import progress

ADDRESS_PREFIXES = ("tcp://", "tls://", "inproc://", "ucx://", "ws://", "wss://")


def is_address(scheduler: str) -> bool:
    return scheduler.startswith(ADDRESS_PREFIXES)


def dask_workers(config: dict, n_tasks: int) -> int:
    workers = config["dask"]["workers"] or available_cores()
    return max(1, min(workers, n_tasks))


def compute(tasks: list, config: dict, n_tasks: int):
    """``dask.compute`` with the configured scheduler (a local one, or a distributed address)."""
    scheduler = config["dask"]["scheduler"]
    if is_address(scheduler):
        with _client(scheduler, config["dask"]["connect_timeout_s"]) as client:
            return tuple(client.gather(client.compute(list(tasks))))
    if scheduler != "threads":
        return dask.compute(*tasks, scheduler=scheduler, num_workers=dask_workers(config, n_tasks))
    from dask import threaded

    pool = getattr(threaded, "ContextAwareThreadPoolExecutor", ThreadPoolExecutor)(dask_workers(config, n_tasks))
    try:  # threaded.get itself, not the name: a name makes dask import distributed to look for a client (0.5 s)
        return dask.compute(*tasks, scheduler=threaded.get, pool=pool)
    finally:  # a signal in this thread leaves the workers running: they finish before the caller cleans up
        pool.shutdown(wait=True, cancel_futures=True)


def _client(address: str, timeout_s: float):
    try:
        from distributed import Client
    except ImportError:
        raise CvrError(f"dask.scheduler {address!r} needs the distributed package: "
                       'pip install -e ".[cluster]".') from None  # fmt: skip
    try:
        return Client(address, timeout=f"{timeout_s:g}s")
    except OSError as e:
        raise CvrError(f"dask.scheduler {address!r}: no scheduler answers there ({e}).") from None


def torch_threads(workers: int) -> int:
    return max(1, available_cores() // workers)


class _TqdmCallback(Callback):
    def __init__(self, bar, keys: set):
        super().__init__()
        self._bar = bar
        self._keys = keys

    def _posttask(self, key, result, dsk, state, worker_id):
        if key in self._keys:
            self._bar.update(1)


def _zarr_empty_chunks() -> bool | None:
    zarr = sys.modules.get("zarr")
    return None if zarr is None else bool(zarr.config.get("array.write_empty_chunks"))


def _torch():
    """torch where the work uses it (its module imported it), else None: stages that never
    touch torch (ingest, normalise) do not pay the seconds of importing it."""
    return sys.modules.get("torch")


def _zarr_setting(empty_chunks: bool | None):
    """The caller's zarr write_empty_chunks, in a worker's process too (nothing where it had none)."""
    if empty_chunks is None:
        return contextlib.nullcontext()
    import zarr

    return zarr.config.set({"array.write_empty_chunks": empty_chunks})


def _captured(fn: Callable[[int], Any], t: int, distributed: bool = False,
              empty_chunks: bool | None = None) -> tuple[bool, Any]:  # fmt: skip
    torch = _torch()
    if distributed and torch is not None:  # on a worker of a distributed cluster: its share of that machine's cores
        from distributed import get_worker

        worker = get_worker()
        torch.set_num_threads(max(1, available_cores() // max(1, worker.state.nthreads)))
    try:
        with _zarr_setting(empty_chunks):
            return True, fn(t)
    except Exception as e:  # re-raised below, once every task has stopped
        return False, e


def use_all_cores(share: int = 1) -> None:
    """torch's threads: this job's cores (divided among ``share`` processes, as under torchrun).
    The one place cvr sets them, with :func:`map_timesteps`' share per Dask worker."""
    import torch

    torch.set_num_threads(max(1, available_cores() // max(1, share)))


def map_timesteps(fn: Callable[[Any], Any], timesteps: Sequence, config: dict, desc: str,
                  unit: str = "timestep") -> list:  # fmt: skip
    """Run ``fn(t)`` for every timestep (or other item: ``unit`` names it in the progress bar)
    with Dask and return the results in order.

    Errors are held until every task has finished, so no task is still writing into a
    temporary store while the caller removes it; then the first error (by timestep) is raised.
    """
    scheduler = config["dask"]["scheduler"]
    remote = is_address(scheduler)
    # zarr's write_empty_chunks is a setting of the process (cvr's writers set it: every chunk on
    # disk, so that a missing file is damage); a distributed worker is another process
    empty = _zarr_empty_chunks() if remote else None
    tasks = [dask.delayed(_captured, pure=False)(fn, t, remote, empty) for t in timesteps]
    # torch's threads are the process's: workers x threads = the cores while the tasks run,
    # every core again for the serial work around them
    torch = _torch()
    if torch is None:
        return _run(tasks, scheduler, remote, config, desc, unit)
    before = torch.get_num_threads()
    if not remote:
        torch.set_num_threads(torch_threads(dask_workers(config, len(tasks))))
    try:
        return _run(tasks, scheduler, remote, config, desc, unit)
    finally:
        torch.set_num_threads(before)


def _run(tasks, scheduler, remote, config, desc, unit="timestep") -> list:
    with progress(total=len(tasks), desc=desc, unit=unit) as bar:
        if remote:
            from distributed import as_completed

            with _client(scheduler, config["dask"]["connect_timeout_s"]) as client:
                futures = client.compute(tasks)
                for _ in as_completed(futures):
                    bar.update(1)
                outcomes = client.gather(futures)
        else:
            with _TqdmCallback(bar, {t.key for t in tasks}):
                outcomes = compute(tasks, config, len(tasks))
    for ok, value in outcomes:
        if not ok:
            raise value
    return [value for _, value in outcomes]


def block_timesteps(n_timesteps: int, blocks: int, block: int) -> range:
    """The timesteps of block ``block`` of ``blocks``: contiguous, sizes differing by at most one."""
    if not 0 <= block < blocks:
        raise CvrError(f"block {block} is outside 0..{blocks - 1}.")
    edges = np.linspace(0, n_timesteps, min(blocks, n_timesteps) + 1).round().astype(int)
    if block >= len(edges) - 1:
        return range(0)
    return range(int(edges[block]), int(edges[block + 1]))
