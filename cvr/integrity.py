"""Checksums, verification and transfer: a store never hands back wrong numbers silently.

Every chunk cvr writes (``raw.zarr``, ``latent.zarr``, decoded stores) ends in a CRC-32C
(Zarr v3's ``crc32c`` codec), and every chunk of the grid is written, even an empty one,
so that a missing chunk file is damage, not a fill value. ``verify`` reads every chunk of
every array and names the first bad one; ``read`` is what decoding reads through, so a
corrupt or missing chunk stops it with the same message.

``pack`` writes a store as one zip file (Zarr's ZipStore layout, chunks stored as they are,
already compressed) with a manifest of every file's size and SHA-256; ``open_group`` reads
a folder or such a zip, and refuses a zip that arrived truncated or altered, by name.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import warnings
import zipfile
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec

from cvr import storage
from cvr.codecs import zarr_codec  # noqa: F401 (registers the streams' codecs with zarr)
from cvr.errors import CvrError, StoreError, StoreNotFoundError
from cvr.outputs import atomic_path

log = logging.getLogger("cvr")

MANIFEST = "cvr-manifest.json"
ARRAY_CONFIG = {"write_empty_chunks": True}  # every chunk on disk: a missing file is damage


@contextlib.contextmanager
def writing():
    """Within it, arrays opened again to be written write every chunk too, even an empty one
    (``ARRAY_CONFIG`` is not stored with an array); every writer of a store runs in it."""
    with zarr.config.set({"array.write_empty_chunks": True}):
        yield


def writes_stores(fn):
    """Decorator: ``fn`` runs :func:`writing`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with writing():
            return fn(*args, **kwargs)

    return wrapper


def with_checksum(*codecs) -> list:
    """Bytes-to-bytes codecs for ``create_array(compressors=...)``, a CRC-32C last."""
    return [*codecs, Crc32cCodec()]


def has_checksum(array: zarr.Array) -> bool:
    return any(isinstance(c, Crc32cCodec) for c in array.metadata.codecs)


def open_group(path: str | Path, mode: str = "r", check: bool = True) -> zarr.Group:
    """A store folder, or a zip written by ``pack`` (checked against its manifest); its
    metadata checked against the seal it carries (see :func:`seal`) unless ``check`` is off,
    for a reader that checks the format's version first."""
    path = Path(path)
    try:
        if path.suffix == ".zip" and path.is_file():
            _check_zip_once(path)
            group = zarr.open_group(zarr.storage.ZipStore(path, mode="r"), mode="r")
        else:
            group = zarr.open_group(path, mode=mode)
    except CvrError:
        raise
    except zipfile.BadZipFile as e:
        raise StoreError(f"{path}: not a readable zip; it is truncated or damaged ({e}).") from None
    except FileNotFoundError:
        raise StoreError(f"{path}: not a Zarr store (no zarr.json).") from None
    except Exception as e:  # damaged metadata raises whatever the parser meets
        raise StoreError(f"{path}: not a readable Zarr store; its metadata is damaged ({_reason(e)}).") from None
    if mode == "r" and check:
        check_seal(group, str(path))
    return group


def _reason(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text[:160]}" if text else type(e).__name__


# --- the seal: a checksum over the metadata that decoding depends on ---------------------

SEAL = "integrity"


def digest(value) -> str:
    """SHA-256 of a JSON value, keys sorted: the same for the same value wherever it is written."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


_digest = digest


#: the seal's version: 1 named each array's codecs; 2 (latent format 7 on) records their whole
#: configuration and a SHA-256 of every chunk, so a chunk moved, swapped or rewritten with a
#: valid CRC-32C, or a codec's setting edited (a byte order, say), is refused
SEAL_VERSION = 2

#: the part of a chunk's SHA-256 the seal keeps (128 bits, as hex)
CHUNK_DIGEST_CHARS = 32


def _facts(array: zarr.Array, version: int = SEAL_VERSION) -> dict:
    """What reading an array depends on: shape, type, chunking, codecs, names, its attrs."""
    codecs = [c.to_dict() for c in array.metadata.codecs]
    return {
        "shape": list(array.shape),
        "dtype": str(array.dtype),
        "chunks": list(array.chunks),
        "codecs": codecs if version >= 2 else [c["name"] for c in codecs],
        "dimension_names": list(array.metadata.dimension_names or []),
        "attrs": _digest(array.attrs.asdict()),
    }


def chunk_digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:CHUNK_DIGEST_CHARS]


def _chunk_keys(group: zarr.Group, name: str) -> list[str]:
    """Every key stored under array ``name`` but its metadata: its chunk (or shard) files."""
    keys = storage.list_keys(group.store, f"{name}/")
    return sorted(k for k in keys if not k.endswith("zarr.json") and "/.snakemake" not in k)


def _chunk_digests(group: zarr.Group, names: list[str]) -> dict[str, str]:
    keys = [k for name in names for k in _chunk_keys(group, name)]
    found = storage.get_many(group.store, keys)
    return {k: chunk_digest(data) for k, data in zip(keys, found, strict=True) if data is not None}


def seal(path: str | Path) -> dict:
    """Record in the root attrs a SHA-256 of every other attr, of every array's metadata and
    (seal version 2) of every chunk.

    Call it last, once everything else is written; :func:`check_seal` (in every read through
    :func:`open_group`) then refuses a store whose attrs or array metadata were edited since,
    and :func:`read` (given :func:`sealed_chunks`) a chunk that differs from what was written.
    """
    group = zarr.open_group(path, mode="r+")
    attrs = {k: v for k, v in group.attrs.asdict().items() if k != SEAL}
    arrays = dict(_arrays(group))
    record = {
        "algorithm": "sha256",
        "version": SEAL_VERSION,
        "attrs": {k: _digest(v) for k, v in attrs.items()},
        "arrays": {name: _facts(array) for name, array in arrays.items()},
        "chunks": _chunk_digests(group, list(arrays)),
    }
    record["sha256"] = _digest(_sealed_part(record))
    group.attrs[SEAL] = record
    return record


def consolidate(path: str | Path) -> None:
    """Every array's metadata copied into the root zarr.json (Zarr's consolidated metadata):
    a store then opens with one read, ``xarray.open_zarr`` opens it without a warning, and no
    reader lists the folder (where Snakemake leaves its ``.snakemake_timestamp``). Call it
    after the last :func:`seal`: the copy is what cvr's readers read, checked against the seal
    as the arrays' own files are, and :func:`verify` refuses a store where the two differ."""
    with warnings.catch_warnings():  # consolidated metadata is not (yet) in the v3 spec; zarr and xarray read it
        warnings.filterwarnings("ignore", message="Consolidated metadata", category=UserWarning)
        zarr.consolidate_metadata(str(path))


def _check_consolidated(path: Path, group: zarr.Group) -> None:
    """The consolidated copy of the arrays' metadata (what cvr reads) is what their own zarr.json
    files say (what a reader that ignores the copy reads), array by array."""
    if getattr(group.metadata, "consolidated_metadata", None) is None or path.suffix == ".zip":
        return
    try:
        plain = zarr.open_group(path, mode="r", use_consolidated=False)
        own = {name: a.metadata.to_dict() for name, a in _arrays(plain)}
    except Exception as e:
        raise StoreError(f"{path}: an array's own metadata is unreadable ({_reason(e)}); the store was altered.") \
            from None  # fmt: skip
    copy = {name: a.metadata.to_dict() for name, a in _arrays(group)}
    for name in sorted(set(own) | set(copy)):
        if own.get(name) != copy.get(name):
            raise StoreError(f"{path}: the metadata of array {name} differs from its copy in the root zarr.json "
                             "(consolidated metadata); the store was altered.")  # fmt: skip


def _sealed_part(record: dict) -> dict:
    """What a seal's own SHA-256 covers: version 1, the attrs and arrays; version 2, the chunks too."""
    if record.get("version", 1) == 1:
        return {"attrs": record.get("attrs"), "arrays": record.get("arrays")}
    return {k: record.get(k) for k in ("version", "attrs", "arrays", "chunks")}


def seal_version(group: zarr.Group) -> int:
    """0 for a store without a seal, else its seal's version."""
    record = group.attrs.get(SEAL)
    return int(record.get("version", 1)) if isinstance(record, dict) else 0


def sealed_chunks(group: zarr.Group) -> dict[str, str] | None:
    """The chunk digests of a store sealed at version 2 (key -> digest), for :func:`read`; None before."""
    record = group.attrs.get(SEAL)
    if isinstance(record, dict) and record.get("version", 1) >= 2:
        return record["chunks"]
    return None


#: the only configurations of the codecs that change values on decoding that cvr ever wrote;
#: a store sealed before version 2 recorded the codecs' names alone, so these are checked
_VALUE_CODECS = {"bytes": lambda c: c.get("configuration", {}).get("endian", "little") == "little",
                 "transpose": lambda c: False}  # fmt: skip


def _check_codecs_as_written(name: str, array: zarr.Array, where: str) -> None:
    for c in array.metadata.codecs:
        c = c.to_dict()
        ok = _VALUE_CODECS.get(c["name"])
        if ok is not None and not ok(c) and not (c["name"] == "bytes" and array.dtype.itemsize == 1):
            raise StoreError(f"{where}: array {name} has codec {c['name']} configured as {c.get('configuration')}, "
                             "which cvr never writes; the store was altered.")  # fmt: skip


def check_seal(group: zarr.Group, where: str, required: bool = False, min_version: int = 1) -> None:
    """Refuse, naming what, a store whose metadata differs from its seal (stores written
    before seals were recorded pass unless ``required``; a seal older than ``min_version``,
    what the store's format version promises, is refused as a downgrade)."""
    try:
        attrs = group.attrs.asdict()
        record = attrs.get(SEAL)
        if record is None:
            if required:
                raise StoreError(f"{where}: the store's integrity record is missing; its metadata cannot be trusted.")
            return
        if not isinstance(record, dict) or _digest(_sealed_part(record)) != record.get("sha256"):
            raise StoreError(f"{where}: the store's integrity record was altered; its metadata cannot be trusted.")
        version = record.get("version", 1)
        if version not in (1, 2):
            raise StoreError(f"{where}: the store's integrity record is of version {version}, which this cvr does not "
                             "know; its metadata cannot be trusted.")  # fmt: skip
        if version < min_version:
            raise StoreError(f"{where}: the store's integrity record is of version {version}, older than its format "
                             f"allows ({min_version}); the store was altered.")  # fmt: skip
        sealed = record["attrs"]
        for key, value in attrs.items():
            if key == SEAL:
                continue
            if key not in sealed:
                raise StoreError(f"{where}: attribute {key!r} was added after the store was written.")
            if _digest(value) != sealed[key]:
                raise StoreError(f"{where}: attribute {key!r} differs from what was written; the store was altered.")
        for key in sealed:
            if key not in attrs:
                raise StoreError(f"{where}: attribute {key!r} is missing; the store was altered.")
        present = dict(_arrays(group))
        if version >= 2:
            added = sorted(set(present) - set(record["arrays"]))
            if added:
                raise StoreError(f"{where}: array {added[0]} was added after the store was written.")
        for name, facts in record["arrays"].items():
            if name not in present:
                raise StoreError(f"{where}: array {name} is missing; the store is damaged.")
            if version < 2:
                _check_codecs_as_written(name, present[name], where)
            found = json.loads(json.dumps(_facts(present[name], version)))  # as the seal holds it: JSON
            for fact, value in facts.items():
                if found.get(fact) != value:
                    raise StoreError(f"{where}: array {name} has {fact} {found.get(fact)}, {value} when written; "
                                     "the store was altered.")  # fmt: skip
    except CvrError:
        raise
    except Exception as e:  # a damaged member's metadata raises whatever the parser meets
        raise StoreError(f"{where}: the store's metadata is damaged ({_reason(e)}).") from None


def _chunk_key(array: zarr.Array, index: tuple[int, ...]) -> str:
    key = array.metadata.encode_chunk_key(index)
    return f"{array.path}/{key}" if array.path else key


def _check_chunk(name: str, key: str, chunk, data: bytes | None, sealed: dict | None, where: str) -> None:
    """Refuse a chunk that is missing, or (``sealed``: the store's chunk digests) not the one written there."""
    if data is None:
        raise StoreError(f"{where}: array {name}, chunk {chunk} is missing; the store is damaged.")
    if sealed is None:
        return
    expected = sealed.get(key)
    if expected is None:
        raise StoreError(f"{where}: array {name}, chunk {chunk} was not written with the store; the store was altered.")
    if chunk_digest(data) != expected:
        import google_crc32c

        if len(data) < 4 or np.uint32(google_crc32c.value(data[:-4])).tobytes() != data[-4:]:
            raise StoreError(f"{where}: array {name}, chunk {chunk} is corrupt (its CRC-32C does not match).")
        raise StoreError(f"{where}: array {name}, chunk {chunk} is not the chunk written there (its SHA-256 differs "
                         "from the seal's); the store was altered or its chunks moved.")  # fmt: skip


def read(array: zarr.Array, chunk: tuple[int, ...], selection, where: str, sealed: dict | None = None) -> np.ndarray:
    """``array[selection]``, all of it inside chunk ``chunk``, refusing a missing or corrupt chunk,
    and with ``sealed`` (:func:`sealed_chunks`) one that is not the chunk written there."""
    name = array.path or "(root)"
    key = _chunk_key(array, chunk)
    if sealed is None:
        if not storage.run(storage.exists(array.store, key)):
            raise StoreError(f"{where}: array {name}, chunk {chunk} is missing; the store is damaged.")
    else:
        _check_chunk(name, key, chunk, storage.get_many(array.store, [key])[0], sealed, where)
    try:
        return np.asarray(array[selection])
    except zipfile.BadZipFile as e:
        raise StoreError(f"{where}: array {name}, chunk {chunk} is damaged in the zip ({e}).") from None
    except Exception as e:  # whatever a damaged chunk makes its codecs raise
        if "checksum" in str(e):
            raise StoreError(f"{where}: array {name}, chunk {chunk} is corrupt (its CRC-32C does not match).") from None
        raise StoreError(f"{where}: array {name}, chunk {chunk} cannot be decoded; the store is damaged "
                         f"({_reason(e)}).") from None  # fmt: skip


def read_tables(arrays: list[zarr.Array], where: str, sealed: dict | None = None) -> list[np.ndarray]:
    """All of each of ``arrays`` (a store's small tables), refusing it as :func:`read` refuses a
    chunk if any chunk is missing or corrupt: every chunk fetched and checked at once, and
    decoded here where its codecs are cvr's tables' (else read by zarr). Seven tables read one
    by one through zarr took 20 ms, a tenth of a 64^3 timestep's decode."""
    import itertools

    keyed = []
    facts = {}  # each array's name, chunk shape, shape and chunk decoder, looked up once
    for array in arrays:
        chunks, shape = tuple(array.chunks), tuple(array.shape)
        facts[id(array)] = (array.path or "(root)", chunks, shape, storage.table_decoder(array))
        grid = [range(-(-s // c)) for s, c in zip(shape, chunks, strict=True)]
        keyed += [(array, index, _chunk_key(array, index)) for index in itertools.product(*grid)]
    found = storage.get_many(arrays[0].store, [k for _, _, k in keyed], direct=True) if keyed else []
    out = {id(a): np.empty(a.shape, dtype=a.dtype) for a in arrays}
    slow = set()  # the arrays zarr reads: codecs other than the tables', or a chunk that does not decode
    for (array, index, key), data in zip(keyed, found, strict=True):
        name, chunks, shape, decode = facts[id(array)]
        _check_chunk(name, key, index, data, sealed, where)
        if id(array) in slow:
            continue
        try:
            values = None if decode is None else decode(data)
        except Exception:  # damaged: zarr's read below names what is wrong
            values = None
        if values is None:
            slow.add(id(array))
            continue
        at = tuple(slice(i * c, min(n, (i + 1) * c)) for i, c, n in zip(index, chunks, shape, strict=True))
        out[id(array)][at] = values[tuple(slice(0, s.stop - s.start) for s in at)]
    todo = [a for a in arrays if id(a) in slow]
    for array, values in zip(todo, storage.read_arrays(todo) if todo else [], strict=True):
        if isinstance(values, Exception):  # the chunks were all there: read one by one, the damage named
            values = read(array, (0,) * array.ndim, ..., where)
        out[id(array)] = np.asarray(values)
    return [out[id(a)] for a in arrays]


def write_stream(group: zarr.Group, name: str, stream: bytes, base: str, shape: tuple[int, ...],
                 scale: float = 1.0, offset: float = 0.0, attrs: dict | None = None,
                 dimension_names: tuple[str, ...] = ("z", "y", "x")) -> None:  # fmt: skip
    """Array ``name`` of ``group``: one base codec's ``stream`` of float32 values of ``shape``,
    stored as it is and a CRC-32C after it, its metadata naming the codec that decodes it
    (:mod:`cvr.codecs.zarr_codec`, ``scale`` and ``offset`` to the data's units) so that a
    plain Zarr reader decodes it; cvr's reader reads the stream with ``read_whole(payload=True)``."""
    import google_crc32c

    from cvr.codecs.zarr_codec import codec_for

    array = group.create_array(name, shape=shape, chunks=shape, dtype="float32", fill_value=np.nan,
                               serializer=codec_for(base, scale, offset), compressors=[Crc32cCodec()],
                               dimension_names=dimension_names, attributes=attrs or {},
                               config=ARRAY_CONFIG)  # fmt: skip
    data = bytes(stream)
    storage.put(storage.store_of(array), _chunk_key(array, (0,) * len(shape)),
                data + np.uint32(google_crc32c.value(data)).tobytes())


def read_whole(group: zarr.Group, names: list[str], where: str, handles: dict | None = None,
               sealed: dict | None = None, payload: bool = False) -> list[np.ndarray]:  # fmt: skip
    """Every one-chunk array ``names`` of ``group`` read whole, side by side in zarr's event
    loop (one round trip, not two a name), each refused as :func:`read` refuses: missing,
    its chunk missing, or corrupt. ``handles``, where given, keeps the arrays opened (their
    metadata parsed) from one call to the next; then an array coded as cvr writes streams
    (one codec to bytes and a CRC-32C) in a store on the local disk is read from its file
    directly, its checksum verified as zarr verifies it: zarr's per-chunk machinery costs
    a millisecond, 50 times the read of a small file. With ``sealed`` (:func:`sealed_chunks`)
    each chunk must be the one written there. With ``payload``, what each holds is its chunk's
    bytes before the CRC-32C, as uint8 (a stream as coded, whatever codec the array names:
    :func:`write_stream`), not the values zarr decodes."""
    import asyncio

    async def member(name: str):
        try:
            return await storage.member(group, name)
        except KeyError:
            return KeyError(name)

    async def one(name: str):
        array = handles.get(name) if handles is not None else None
        if array is None:
            array = await member(name)
            if isinstance(array, KeyError):
                return name, array
            if handles is not None:
                handles[name] = array
        key = _chunk_key(array, (0,) * array.ndim)
        if sealed is None:
            if not await storage.exists(storage.store_of(array), key):
                return name, FileNotFoundError(key)
        else:
            data = await storage.get(storage.store_of(array), key)
            try:
                _check_chunk(name, key, (0,), data, sealed, where)
            except CvrError as e:
                return name, e
        try:
            if payload and isinstance(array.metadata.codecs[-1], Crc32cCodec) and len(array.metadata.codecs) == 2:
                data = data if sealed is not None else await storage.get(storage.store_of(array), key)
                return name, _payload(array, data)
            return name, await array.getitem(...)
        except Exception as e:
            return name, e

    async def every(todo):
        return await asyncio.gather(*(one(n) for n in todo))

    found: dict[str, object] = {}
    if handles is not None:
        # the arrays not yet opened, opened first in one round trip, so that their chunks too are
        # read from their files here (through zarr's loop each file is read in a thread of its own:
        # a third of a millisecond a stream, 8 ms of a fresh store's 100 ms pass over 24 streams)
        # (a name missing, or a group's, is left to one(), which names it as before)
        new = [n for n in dict.fromkeys(names) if n not in handles]

        async def open_all():
            return await asyncio.gather(*(member(n) for n in new))

        if new:
            handles.update((n, a) for n, a in zip(new, storage.run(open_all()), strict=True)
                           if isinstance(a, zarr.AsyncArray))  # fmt: skip
        for name in names:
            direct = _read_stream_file(handles.get(name), sealed, where, payload)
            if direct is not None:
                found[name] = direct
    todo = [n for n in names if n not in found]
    if todo:
        found.update(storage.run(every(todo)))
    return [_value_or_refusal(name, found[name], where) for name in names]


def _value_or_refusal(name: str, value, where: str) -> np.ndarray:
    """What :func:`read_whole` read of array ``name``, or the sentence for what went wrong."""
    if isinstance(value, CvrError):
        raise value
    if isinstance(value, KeyError):
        raise StoreError(f"{where}: array {name} is missing; the store is damaged.")
    if isinstance(value, FileNotFoundError):
        raise StoreError(f"{where}: array {name}, chunk {(0,)} is missing; the store is damaged.")
    if isinstance(value, zipfile.BadZipFile):
        raise StoreError(f"{where}: array {name}, chunk (0,) is damaged in the zip ({value}).")
    if isinstance(value, Exception):
        if "checksum" in str(value):
            raise StoreError(f"{where}: array {name}, chunk (0,) is corrupt (its CRC-32C does not match).")
        raise StoreError(f"{where}: array {name}, chunk (0,) cannot be decoded; the store is damaged "
                         f"({_reason(value)}).")  # fmt: skip
    return np.asarray(value)


def _read_stream_file(array, sealed: dict | None = None, where: str = "", payload: bool = False) -> object | None:
    """The values of a one-chunk uint8 ``array`` of codecs (bytes, crc32c) in a LocalStore, read
    from its file (or the exception zarr's read would meet); with ``payload`` also those of an
    array of a base codec's stream (:func:`write_stream`), its stream; None where it is not such
    an array."""
    if array is None:
        return None
    key = _chunk_key(array, (0,) * array.ndim)
    path = storage.chunk_file(array, key)
    if path is None or (array.dtype != np.uint8 and not payload):
        return None
    try:
        data = path.read_bytes()
    except OSError as e:  # FileNotFoundError among them: named missing by the caller
        return e
    if sealed is not None:
        try:
            _check_chunk(array.path, key, (0,), data, sealed, where)
        except CvrError as e:
            return e
    try:
        return _payload(array, data)
    except ValueError as e:
        return e


def _payload(array, data: bytes) -> np.ndarray:
    """A chunk's bytes before its CRC-32C, checked against it, as uint8: a uint8 array's values
    (as many as it holds), or the stream of a base codec's array. ValueError where they differ."""
    import google_crc32c

    if len(data) < 4:
        raise ValueError(f"the chunk is {len(data)} bytes, shorter than its checksum")
    if np.uint32(google_crc32c.value(data[:-4])).tobytes() != data[-4:]:
        raise ValueError("Stored and computed checksum do not match.")
    values = np.frombuffer(data, dtype=np.uint8, count=len(data) - 4)
    if array.dtype == np.uint8 and values.size != array.shape[0]:
        raise ValueError(f"the chunk holds {values.size} bytes, the array {array.shape[0]}")
    return values


def array_members(group: zarr.Group):
    """(path, array) of every array in ``group`` and the groups under it, by path."""
    return _arrays(group)


def _arrays(group: zarr.Group, prefix: str = ""):
    with warnings.catch_warnings():  # Snakemake's .snakemake_timestamp in a store folder is not Zarr's
        warnings.simplefilter("ignore", zarr.errors.ZarrUserWarning)
        members = sorted(group.members(), key=lambda m: m[0])
    for name, member in members:
        if isinstance(member, zarr.Group):
            yield from _arrays(member, f"{prefix}{name}/")
        else:
            yield f"{prefix}{name}", member


def verify(path: str | Path) -> dict:
    """Read every chunk of every array of a store; raise CvrError at the first bad one."""
    path = Path(path)
    if not path.exists():
        raise StoreNotFoundError(f"{path}: store not found.")
    try:
        group = open_group(path)
    except CvrError:
        raise
    except (FileNotFoundError, ValueError, KeyError) as e:
        raise StoreError(f"{path}: not a Zarr store ({e}).") from None
    if path.suffix == ".zip":
        check_zip(path, hashes=True)
    _check_consolidated(path, group)
    arrays = chunks = unchecked = 0
    sealed = sealed_chunks(group)
    if sealed is not None:
        members = dict(_arrays(group))
        stored = {k for name in members for k in _chunk_keys(group, name)}
        extra = sorted(stored - set(sealed))
        if extra:
            raise StoreError(f"{path}: {extra[0]} was not written with the store; the store was altered.")
    for _, array in _arrays(group):
        arrays += 1
        checked = has_checksum(array)
        unchecked += not checked
        for index in np.ndindex(*array.cdata_shape):
            sel = tuple(slice(i * c, min((i + 1) * c, n)) for i, c, n in zip(index, array.chunks, array.shape,
                                                                                 strict=True))  # fmt: skip
            read(array, index, sel, str(path), sealed)
            chunks += 1
    result = {"arrays": arrays, "chunks": chunks, "arrays_without_checksum": unchecked}
    if unchecked:
        log.warning("%s: %d arrays carry no checksum (written before cvr stored them); their chunks were read "
                    "but cannot be checked", path, unchecked)  # fmt: skip
    log.info("%s: every chunk is sound: %d chunks of %d arrays", path, chunks, arrays)
    return result


def sha256(path: str | Path) -> str:
    """SHA-256 of a file, or of a folder (a Zarr store): every file's relative path and bytes, sorted."""
    path = Path(path)
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        if f != path:
            h.update(str(f.relative_to(path)).encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 22), b""):  # read at once, in this iteration
                h.update(block)
    return h.hexdigest()


def pack(store: str | Path, out: str | Path) -> Path:
    """The store folder as one zip (stored, not recompressed) with a manifest of its files."""
    store, out = Path(store), Path(out)
    if not (store / "zarr.json").is_file():
        raise StoreError(f"{store}: not a Zarr v3 store folder (no zarr.json).")
    if out.suffix != ".zip":
        raise CvrError(f"{out}: the packed store must end in .zip.")
    for dirpath, dirnames, filenames in os.walk(store):  # os.walk does not enter linked folders: they are named
        for name in [*dirnames, *filenames]:
            if (Path(dirpath) / name).is_symlink():
                raise StoreError(f"{Path(dirpath) / name}: is a symbolic link; cvr packs only a store's own files, "
                                 "never what a link points to.")  # fmt: skip
    verify(store)
    files = sorted(p for p in store.rglob("*") if p.is_file() and not p.name.startswith(".snakemake"))
    entries = {str(p.relative_to(store)): {"bytes": p.stat().st_size, "sha256": sha256(p)} for p in files}
    manifest = {"format": "cvr-pack", "files": entries}
    with atomic_path(out, "pack", [store]) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as z:
        for p in files:
            z.write(p, str(p.relative_to(store)))
        z.writestr(MANIFEST, json.dumps(manifest, indent=1))
    log.info("wrote %s: %d files of %s", out, len(files), store)
    return out


_ZIPS_CHECKED: dict[tuple, bool] = {}


def _check_zip_once(path: Path) -> None:
    """:func:`check_zip` with every file's SHA-256, once per process for a zip of this size and time
    (a reader reopens it per timestep; a zip edited since is checked again)."""
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino)
    if key not in _ZIPS_CHECKED:
        check_zip(path, hashes=True)
        _ZIPS_CHECKED[key] = True


def check_zip(path: Path, hashes: bool = False) -> None:
    """Refuse a packed store that is truncated or altered: every file of the manifest present
    with its size, every metadata file (and, with ``hashes``, every file) with its SHA-256;
    the chunks' own CRC-32Cs and the zip's CRC-32s guard each read of the rest."""
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            if MANIFEST not in names:
                raise StoreError(f"{path}: not a store packed by cvr (no {MANIFEST}).")
            try:
                manifest = json.loads(z.read(MANIFEST))
                files = manifest["files"]
                if not isinstance(files, dict):
                    raise TypeError("files is not a mapping")
            except (ValueError, KeyError, TypeError) as e:
                raise StoreError(f"{path}: its manifest {MANIFEST} is damaged ({_reason(e)}).") from None
            if set(names) - set(files) - {MANIFEST}:
                extra = sorted(set(names) - set(files) - {MANIFEST})[0]
                raise StoreError(f"{path}: {extra} was not packed; the zip was altered.")
            for name, info in files.items():
                if name not in names:
                    raise StoreError(f"{path}: {name} is missing from the zip; it arrived incomplete.")
                if z.getinfo(name).file_size != info["bytes"]:
                    raise StoreError(f"{path}: {name} has {z.getinfo(name).file_size} bytes, {info['bytes']} were "
                                     "packed; the zip was altered.")  # fmt: skip
                metadata = name == "zarr.json" or name.endswith("/zarr.json")
                if (hashes or metadata) and hashlib.sha256(z.read(name)).hexdigest() != info["sha256"]:
                    raise StoreError(f"{path}: {name} differs from what was packed; the zip was altered.")
    except zipfile.BadZipFile as e:
        raise StoreError(f"{path}: not a readable zip; it is truncated or damaged ({e}).") from None
