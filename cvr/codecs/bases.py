"""The base codecs a corrected store codes each stream with: SZ3, SPERR and ZFP (format 8 on).

Neither base wins everywhere (issue 28's measurements): SPERR's wavelets are 3 to 12 dB
ahead of SZ3 at equal bytes on smooth fields, SZ3's prediction far ahead on fields that are
mostly empty with sharp edges, and ZFP's blocks rarely first but cheap to try. So each
stream (a timestep's slab of one variable) is coded with every base the config lists, and
the one nearest the data at the stream's bytes is kept (:func:`nearest_at_budget`); under
an error bound, the smallest stream whose every value is within the bound
(:func:`smallest_at_bound`). The store records each stream's base (array ``stream_base``,
an index into the attribute ``codec.bases``).

A stream's *bound* is what the correction is scaled by and clamped to: SZ3's absolute
error bound as it was given, and for SPERR in rate mode and ZFP at a byte budget, where no
bound is given, the stream's own largest error, measured when it is coded.
"""

from __future__ import annotations

import collections
import math
import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from cvr.errors import CvrError
from cvr.memory import keep_freed_memory

#: every base a store may name, in the order the config's default lists them
BASES = ("sz3", "sperr", "zfp")
LABELS = {"sz3": "SZ3", "sperr": "SPERR", "zfp": "ZFP"}
#: the bases that decode several times slower than SZ3 (SPERR: 10 to 50 Mvox/s on a 2-core AMD
#: EPYC against SZ3's 110 to 270): the ones a stream is coded with only by a margin of dB where
#: the store would decode too slowly (nearest_at_budget's slower_margin_db, chosen by
#: cvr.codecs.corrected_sz3.plan under correction.min_decode_share)
SLOWER = ("sperr",)


def decode(base: str, stream, shape: Sequence[int]) -> np.ndarray:
    """The (Z, Y, X) float32 values of a stream of ``base``."""
    keep_freed_memory()
    shape = tuple(int(s) for s in shape)
    if base == "sz3":
        from cvr.codecs.sz3 import sz3_decompress

        return sz3_decompress(stream, shape)
    if base == "sperr":
        from cvr.codecs.sperr import sperr_decompress

        return sperr_decompress(stream, shape)
    if base == "zfp":
        from cvr.codecs.zfp import ZFPCodec

        values = ZFPCodec().decompress(bytes(stream))
        if values.shape != shape:
            raise ValueError(f"a ZFP stream of shape {values.shape} where {shape} was expected")
        return values
    raise CvrError(f"unknown base codec {base!r}; cvr knows {', '.join(BASES)}.")


#: the bases whose decoder runs outside Python's lock (SPERR's C function: cvr.codecs.sperr), so
#: that several of their streams decode at once; pysz and zfpy hold it while they decode
PARALLEL = ("sperr",)
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _forget_pool() -> None:
    """In a forked child: the parent's threads are not there, so a pool of its own is made."""
    global _POOL, _POOL_LOCK
    _POOL, _POOL_LOCK = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _pool() -> ThreadPoolExecutor:
    """One pool of decoding threads for the process, a thread a core (shared by every store
    and every caller's thread, so that no more streams decode at once than there are cores)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            from cvr.cores import available_cores

            _POOL = ThreadPoolExecutor(max_workers=available_cores(), thread_name_prefix="cvr-decode")
        return _POOL


def decode_each(decode_one: Callable[..., np.ndarray], items: Sequence[tuple], which: Sequence[str]) -> list:
    """``decode_one(*item)`` for each item, whose base is ``which[i]``: where two or more are of a
    base in :data:`PARALLEL` and the machine has several cores, those side by side on the
    decoding threads and this one (which first decodes the rest), each thread taking the next
    not yet taken, in order; an item's exception is raised. (With this thread idle while the
    decoding threads did them, three SPERR streams on two cores took two streams' time.)"""
    fast = [i for i, base in enumerate(which) if base in PARALLEL]
    pool = _pool() if len(fast) > 1 else None
    if pool is None or pool._max_workers < 2:
        return [decode_one(*item) for item in items]
    out: list = [None] * len(items)
    queue = collections.deque(fast)

    def one(i: int) -> None:
        try:
            out[i] = (decode_one(*items[i]), None)
        except Exception as e:  # raised below, the first in the items' order
            out[i] = (None, e)

    def take() -> None:
        while True:
            try:
                i = queue.popleft()
            except IndexError:
                return
            one(i)

    helpers = [pool.submit(take) for _ in range(min(pool._max_workers, len(fast) - 1))]
    parallel = set(fast)
    for i in range(len(items)):
        if i not in parallel:
            one(i)
    take()
    for h in helpers:
        h.result()
    for _, error in out:
        if error is not None:
            raise error
    return [value for value, _ in out]


def side_by_side(work: Callable[..., np.ndarray], items: Sequence[tuple]) -> list:
    """``work(*item)`` for each item, in order, on the decoding threads side by side where there
    are two or more items and cores (numpy's array arithmetic runs outside Python's lock: the
    predictions of a timestep's streams, :mod:`cvr.codecs.temporal`); an item's exception is raised."""
    pool = _pool() if len(items) > 1 else None
    if pool is None or pool._max_workers < 2:
        return [work(*item) for item in items]
    futures = [pool.submit(work, *item) for item in items[1:]]
    first = work(*items[0])
    return [first, *(f.result() for f in futures)]


def _max_error(decoded: np.ndarray, volume: np.ndarray) -> float:
    return float(np.max(np.abs(decoded.astype(np.float64) - volume))) if volume.size else 0.0


def sse(decoded: np.ndarray, volume: np.ndarray) -> float:
    return float(np.sum(np.square(decoded - volume, dtype=np.float64)))


def _fit(base: str, vol: np.ndarray, budget: float, search: bool) -> tuple[bytes, float, np.ndarray] | None:
    """:func:`at_budget`'s stream and bound, with the stream's decoded values (decoded once)."""
    keep_freed_memory()
    if base == "sz3":
        from cvr.codecs.corrected import fit_best

        stream, bound = fit_best(vol, budget, search)
        return stream, bound, decode(base, stream, vol.shape)
    if base == "sperr":
        from cvr.codecs.sperr import sperr_fit

        stream = sperr_fit(vol, budget)[0]
    elif base == "zfp":
        from cvr.codecs.zfp import ZFPCodec

        stream = ZFPCodec().fit(vol, int(budget))
    else:
        raise CvrError(f"unknown base codec {base!r}; cvr knows {', '.join(BASES)}.")
    if stream is None or len(stream) > budget:
        return None
    decoded = decode(base, stream, vol.shape)
    return stream, _max_error(decoded, vol), decoded


def at_budget(base: str, volume: np.ndarray, budget: float, search: bool = True) -> tuple[bytes, float] | None:
    """``base``'s stream of ``volume`` within ``budget`` bytes and its bound (see the module's
    note), or None where the base cannot code it there (a shape SPERR refuses, a stream that
    cannot fit)."""
    found = _fit(base, np.ascontiguousarray(volume, dtype=np.float32), budget, search)
    return None if found is None else found[:2]


def nearest_at_budget(volume: np.ndarray, budget: float, bases: Sequence[str], search: bool = True,
                      memo: dict | None = None, slower_margin_db: float = 0.0) -> tuple[str, bytes, float]:  # fmt: skip
    """Of ``bases``' streams of ``volume`` within ``budget`` bytes, the one nearest the data
    (squared error): its base, its stream and its bound. The first base's stream stands where
    none fits (its true size then shows in the store's bytes). ``memo``: each base's stream,
    bound and error, kept for a later call on the same volume and budget. ``slower_margin_db``:
    a base of :data:`SLOWER` (SPERR) is taken only where it is this many dB nearer the data
    than the others (its squared error weighed up by it): the plan's trade of a little PSNR
    for a faster decode (cvr.codecs.corrected_sz3.plan, correction.min_decode_share)."""
    vol = np.ascontiguousarray(volume, dtype=np.float32)
    memo = {} if memo is None else memo
    weigh = 10.0 ** (float(slower_margin_db) / 10.0)
    best = None
    for base in bases:
        if base not in memo:
            found = _fit(base, vol, budget, search)
            memo[base] = None if found is None else (found[0], found[1], sse(found[2], vol))
        if memo[base] is None:
            continue
        stream, bound, err = memo[base]
        if base in SLOWER:
            err *= weigh
        if len(stream) > budget and best is not None:
            continue
        if best is None or (len(best[2]) > budget and len(stream) <= budget) or err < best[0]:
            best = (err, base, stream, bound)
    if best is None:
        raise CvrError(f"none of the base codecs {', '.join(bases)} can code a volume of shape {vol.shape}.")
    return best[1], best[2], best[3]


def at_bound(base: str, volume: np.ndarray, bound: float) -> bytes | None:
    """``base``'s stream of ``volume`` with every value within ``bound`` (checked on its decode
    where the base's own guarantee is not SZ3's), or None where it cannot."""
    keep_freed_memory()
    vol = np.ascontiguousarray(volume, dtype=np.float32)
    if base == "sz3":
        from cvr.codecs.sz3 import sz3_smallest

        return sz3_smallest(vol, bound)
    try:
        if base == "sperr":
            from cvr.codecs.sperr import sperr_compress

            stream = sperr_compress(vol, absolute=float(bound))
        elif base == "zfp":
            from cvr.codecs.zfp import ZFPCodec

            if bound <= 0:
                return None
            stream = ZFPCodec().encode(vol, math.floor(math.log2(bound)))
        else:
            raise CvrError(f"unknown base codec {base!r}; cvr knows {', '.join(BASES)}.")
    except RuntimeError:  # SPERR's filter refused the volume
        return None
    return stream if _max_error(decode(base, stream, vol.shape), vol) <= bound else None


def smallest_at_bound(volume: np.ndarray, bound: float, bases: Sequence[str]) -> tuple[str, bytes]:
    """Of ``bases``' streams of ``volume`` within ``bound`` everywhere, the smallest, and its base."""
    found = [(base, s) for base in bases if (s := at_bound(base, volume, bound)) is not None]
    if not found:
        raise CvrError(f"none of the base codecs {', '.join(bases)} can code a volume of shape "
                       f"{np.shape(volume)} within the bound {bound:g}.")  # fmt: skip
    return min(found, key=lambda f: len(f[1]))
