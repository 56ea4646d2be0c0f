"""Everything cvr does beneath zarr's public API, in one place: zarr's event loop, its async
group and store calls, buffer prototypes, and reading a chunk's file on the local disk
directly. A zarr upgrade that changes these breaks this module alone (cvr.integrity, the
checks built on it, holds none of them)."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import zarr
from zarr.core.sync import sync

__all__ = ["chunk_file", "exists", "get", "get_many", "list_keys", "member", "put", "read_arrays",
           "run", "settle", "store_of", "table_decoder"]  # fmt: skip


def run(coroutine):
    """Run ``coroutine`` in zarr's own event loop (as zarr's synchronous API does) and return its result."""
    return sync(coroutine)


async def _others() -> None:
    me = asyncio.current_task()
    while pending := [t for t in asyncio.all_tasks() if t is not me and not t.done()]:
        await asyncio.wait(pending)


def settle(timeout: float = 30.0) -> None:
    """Wait until zarr's event loop has finished every write in flight.

    zarr's synchronous calls wait on a coroutine in zarr's own IO thread; a signal that
    interrupts the wait (SIGTERM, Ctrl-C) leaves the coroutine running, and it would write
    into a folder after the folder was removed. Call this before removing a half-written store.
    """
    from concurrent.futures import wait

    from zarr.core import sync as zsync

    loop = zsync.loop[0]
    if loop is None or loop.is_closed() or not loop.is_running():
        return
    wait([asyncio.run_coroutine_threadsafe(_others(), loop)], timeout=timeout)


def store_of(array) -> object:
    """The zarr store an array (synchronous or asynchronous) reads from."""
    return array.store_path.store


async def get(store, key: str) -> bytes | None:
    """The stored bytes of ``key``, None where absent."""
    from zarr.core.buffer import default_buffer_prototype

    buf = await store.get(key, prototype=default_buffer_prototype())
    return None if buf is None else buf.to_bytes()


def put(store, key: str, data: bytes) -> None:
    """Store ``data`` under ``key`` as it is (a chunk whose codecs' output the caller made)."""
    from zarr.core.buffer import default_buffer_prototype

    run(store.set(key, default_buffer_prototype().buffer.from_bytes(data)))


async def exists(store, key: str) -> bool:
    return await store.exists(key)


def get_many(store, keys: list[str], direct: bool = False) -> list[bytes | None]:
    """The stored bytes of ``keys`` (None where absent), read side by side in zarr's event loop;
    with ``direct``, in a store on the local disk, read from their files here (many small
    files: zarr's loop reads each in a thread of its own, a third of a millisecond apiece)."""
    from zarr.storage import LocalStore

    if direct and isinstance(store, LocalStore):
        root = Path(store.root)
        out: list[bytes | None] = []
        for key in keys:
            try:
                out.append((root / key).read_bytes())
            except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
                out.append(None)
        return out

    async def every():
        return await asyncio.gather(*(get(store, k) for k in keys))

    return run(every())


def read_arrays(arrays: list) -> list:
    """Every value of each of ``arrays`` (zarr arrays), read side by side in zarr's event loop
    (one round trip for all); each an array, or the exception its read raised."""

    async def whole(array):
        try:
            return await array._async_array.getitem(...)
        except Exception as e:  # the caller names the array and the damage
            return e

    async def every():
        return await asyncio.gather(*(whole(a) for a in arrays))

    return run(every())


def table_decoder(array):
    """A function that decodes a chunk of ``array`` from its stored bytes here, where its codecs
    are those cvr writes its small tables with (bytes little-endian, zstd or none, CRC-32C;
    ValueError where the checksum or the size is wrong), without zarr's per-chunk machinery (a
    millisecond a chunk); None for any other codecs (then zarr reads it). What every chunk of the
    array shares is worked out once, here: a store's tables are a chunk a timestep each."""
    import google_crc32c
    from numcodecs import Zstd
    from zarr.codecs import BytesCodec, Crc32cCodec, ZstdCodec

    codecs = array.metadata.codecs if array.metadata.zarr_format == 3 else ()
    zstd = len(codecs) == 3 and isinstance(codecs[1], ZstdCodec)
    if not ((zstd or len(codecs) == 2) and isinstance(codecs[0], BytesCodec) and isinstance(codecs[-1], Crc32cCodec)
            and (codecs[0].endian is None or codecs[0].endian.value == "little")):  # fmt: skip
        return None
    chunk = tuple(int(c) for c in array.chunks)
    dtype, kept = np.dtype(array.dtype).newbyteorder("<"), np.dtype(array.dtype)
    size = dtype.itemsize * math.prod(chunk)
    unzip = Zstd().decode if zstd else bytes
    crc = google_crc32c.value

    def decode(data: bytes) -> np.ndarray:
        if len(data) < 4 or crc(data[:-4]).to_bytes(4, "little") != data[-4:]:
            raise ValueError("Stored and computed checksum do not match.")
        raw = unzip(data[:-4])
        if len(raw) != size:
            raise ValueError(f"the chunk holds {len(raw)} bytes, not {size}")
        return np.frombuffer(raw, dtype=dtype).reshape(chunk).astype(kept, copy=False)

    return decode


def list_keys(store, prefix: str) -> list[str]:
    """Every key stored under ``prefix``."""

    async def listed():
        return [k async for k in store.list_prefix(prefix)]

    return run(listed())


async def member(group: zarr.Group, name: str):
    """The asynchronous array (or group) ``name`` of ``group``; KeyError where there is none."""
    return await group._async_group.getitem(name)


def chunk_file(array, key: str) -> Path | None:
    """The file of chunk ``key`` where ``array`` lies in a store on the local disk, of one
    chunk, with the codecs cvr writes streams with (one codec to bytes, then a CRC-32C: bytes
    of a uint8 array, or from format 10 a base codec's, cvr.codecs.zarr_codec); else None.
    ``array`` must be an array (its chunk key is the caller's)."""
    from zarr.codecs import BytesCodec, Crc32cCodec
    from zarr.storage import LocalStore

    from cvr.codecs.zarr_codec import base_of

    if array.metadata.zarr_format != 3:
        return None
    store = store_of(array)
    codecs = array.metadata.codecs
    plain = array.dtype == np.uint8 and array.ndim == 1 and isinstance(codecs[0], BytesCodec)
    if not (isinstance(store, LocalStore) and len(codecs) == 2 and (plain or base_of(array) is not None)
            and isinstance(codecs[1], Crc32cCodec) and tuple(array.chunks) == tuple(array.shape)):  # fmt: skip
        return None
    return Path(store.root) / key
