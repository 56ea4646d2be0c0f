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
import warnings
import zipfile
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec
from zarr.core.sync import sync

from cvr.errors import CvrError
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
            check_zip(path)
            group = zarr.open_group(zarr.storage.ZipStore(path, mode="r"), mode="r")
        else:
            group = zarr.open_group(path, mode=mode)
    except CvrError:
        raise
    except zipfile.BadZipFile as e:
        raise CvrError(f"{path}: not a readable zip; it is truncated or damaged ({e}).") from None
    except FileNotFoundError:
        raise CvrError(f"{path}: not a Zarr store (no zarr.json).") from None
    except Exception as e:  # damaged metadata raises whatever the parser meets
        raise CvrError(f"{path}: not a readable Zarr store; its metadata is damaged ({_reason(e)}).") from None
    if mode == "r" and check:
        check_seal(group, str(path))
    return group


def _reason(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text[:160]}" if text else type(e).__name__


# --- the seal: a checksum over the metadata that decoding depends on ---------------------

SEAL = "integrity"


def _digest(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _facts(array: zarr.Array) -> dict:
    """What reading an array depends on: shape, type, chunking, codecs, names, its attrs."""
    return {
        "shape": list(array.shape),
        "dtype": str(array.dtype),
        "chunks": list(array.chunks),
        "codecs": [c.to_dict()["name"] for c in array.metadata.codecs],
        "dimension_names": list(array.metadata.dimension_names or []),
        "attrs": _digest(array.attrs.asdict()),
    }


def seal(path: str | Path) -> dict:
    """Record in the root attrs a SHA-256 of every other attr and of every array's metadata.

    Call it last, once everything else is written; :func:`check_seal` (in every read through
    :func:`open_group`) then refuses a store whose attrs or array metadata were edited since.
    """
    group = zarr.open_group(path, mode="r+")
    attrs = {k: v for k, v in group.attrs.asdict().items() if k != SEAL}
    record = {
        "algorithm": "sha256",
        "attrs": {k: _digest(v) for k, v in attrs.items()},
        "arrays": {name: _facts(array) for name, array in _arrays(group)},
    }
    record["sha256"] = _digest({"attrs": record["attrs"], "arrays": record["arrays"]})
    group.attrs[SEAL] = record
    return record


def check_seal(group: zarr.Group, where: str, required: bool = False) -> None:
    """Refuse, naming what, a store whose metadata differs from its seal (stores written
    before seals were recorded pass unless ``required``)."""
    try:
        attrs = group.attrs.asdict()
        record = attrs.get(SEAL)
        if record is None:
            if required:
                raise CvrError(f"{where}: the store's integrity record is missing; its metadata cannot be trusted.")
            return
        if not isinstance(record, dict) or _digest({"attrs": record.get("attrs"), "arrays": record.get("arrays")}) \
                != record.get("sha256"):  # fmt: skip
            raise CvrError(f"{where}: the store's integrity record was altered; its metadata cannot be trusted.")
        sealed = record["attrs"]
        for key, value in attrs.items():
            if key == SEAL:
                continue
            if key not in sealed:
                raise CvrError(f"{where}: attribute {key!r} was added after the store was written.")
            if _digest(value) != sealed[key]:
                raise CvrError(f"{where}: attribute {key!r} differs from what was written; the store was altered.")
        for key in sealed:
            if key not in attrs:
                raise CvrError(f"{where}: attribute {key!r} is missing; the store was altered.")
        present = dict(_arrays(group))
        for name, facts in record["arrays"].items():
            if name not in present:
                raise CvrError(f"{where}: array {name} is missing; the store is damaged.")
            found = _facts(present[name])
            for fact, value in facts.items():
                if found.get(fact) != value:
                    raise CvrError(f"{where}: array {name} has {fact} {found.get(fact)}, {value} when written; "
                                   "the store was altered.")  # fmt: skip
    except CvrError:
        raise
    except Exception as e:  # a damaged member's metadata raises whatever the parser meets
        raise CvrError(f"{where}: the store's metadata is damaged ({_reason(e)}).") from None


def _chunk_key(array: zarr.Array, index: tuple[int, ...]) -> str:
    key = array.metadata.encode_chunk_key(index)
    return f"{array.path}/{key}" if array.path else key


def read(array: zarr.Array, chunk: tuple[int, ...], selection, where: str) -> np.ndarray:
    """``array[selection]``, all of it inside chunk ``chunk``, refusing a missing or corrupt chunk."""
    name = array.path or "(root)"
    if not sync(array.store.exists(_chunk_key(array, chunk))):
        raise CvrError(f"{where}: array {name}, chunk {chunk} is missing; the store is damaged.")
    try:
        return np.asarray(array[selection])
    except zipfile.BadZipFile as e:
        raise CvrError(f"{where}: array {name}, chunk {chunk} is damaged in the zip ({e}).") from None
    except Exception as e:  # whatever a damaged chunk makes its codecs raise
        if "checksum" in str(e):
            raise CvrError(f"{where}: array {name}, chunk {chunk} is corrupt (its CRC-32C does not match).") from None
        raise CvrError(f"{where}: array {name}, chunk {chunk} cannot be decoded; the store is damaged "
                       f"({_reason(e)}).") from None  # fmt: skip


def read_every_chunk(array: zarr.Array, where: str) -> np.ndarray:
    """All of ``array``, refusing it as :func:`read` refuses a chunk if any chunk is missing or corrupt."""
    import asyncio
    import itertools

    grid = [range(-(-s // c)) for s, c in zip(array.shape, array.chunks, strict=True)]
    keys = [(index, _chunk_key(array, index)) for index in itertools.product(*grid)]

    async def every():
        return await asyncio.gather(*(array.store.exists(k) for _, k in keys))

    for (index, _), there in zip(keys, sync(every()), strict=True):
        if not there:
            raise CvrError(f"{where}: array {array.path or '(root)'}, chunk {index} is missing; the store is damaged.")
    return read(array, (0,) * array.ndim, ..., where)


def read_whole(group: zarr.Group, names: list[str], where: str, handles: dict | None = None) -> list[np.ndarray]:
    """Every one-chunk array ``names`` of ``group`` read whole, side by side in zarr's event
    loop (one round trip, not two a name), each refused as :func:`read` refuses: missing,
    its chunk missing, or corrupt. ``handles``, where given, keeps the arrays opened (their
    metadata parsed) from one call to the next; then a uint8 array coded as cvr writes
    streams (bytes and a CRC-32C) in a store on the local disk is read from its file
    directly, its checksum verified as zarr verifies it: zarr's per-chunk machinery costs
    a millisecond, 50 times the read of a small file."""
    import asyncio

    async def one(name: str):
        array = handles.get(name) if handles is not None else None
        if array is None:
            try:
                array = await group._async_group.getitem(name)
            except KeyError:
                return name, KeyError(name)
            if handles is not None:
                handles[name] = array
        key = _chunk_key(array, (0,) * array.ndim)
        if not await array.store_path.store.exists(key):
            return name, FileNotFoundError(key)
        try:
            return name, await array.getitem(...)
        except Exception as e:
            return name, e

    async def every(todo):
        return await asyncio.gather(*(one(n) for n in todo))

    found: dict[str, object] = {}
    if handles is not None:
        for name in names:
            direct = _read_stream_file(handles.get(name))
            if direct is not None:
                found[name] = direct
    todo = [n for n in names if n not in found]
    if todo:
        found.update(sync(every(todo)))
    out = []
    for name in names:
        value = found[name]
        if isinstance(value, KeyError):
            raise CvrError(f"{where}: array {name} is missing; the store is damaged.")
        if isinstance(value, FileNotFoundError):
            raise CvrError(f"{where}: array {name}, chunk {(0,)} is missing; the store is damaged.")
        if isinstance(value, zipfile.BadZipFile):
            raise CvrError(f"{where}: array {name}, chunk (0,) is damaged in the zip ({value}).")
        if isinstance(value, Exception):
            if "checksum" in str(value):
                raise CvrError(f"{where}: array {name}, chunk (0,) is corrupt (its CRC-32C does not match).")
            raise CvrError(f"{where}: array {name}, chunk (0,) cannot be decoded; the store is damaged "
                           f"({_reason(value)}).")  # fmt: skip
        out.append(np.asarray(value))
    return out


def _read_stream_file(array) -> object | None:
    """The values of a one-chunk uint8 ``array`` of codecs (bytes, crc32c) in a LocalStore, read
    from its file (or the exception zarr's read would meet); None where it is not such an array."""
    if array is None or array.metadata.zarr_format != 3 or array.dtype != np.uint8 or array.ndim != 1:
        return None
    from zarr.codecs import BytesCodec
    from zarr.storage import LocalStore

    store = array.store_path.store
    codecs = array.metadata.codecs
    if not (isinstance(store, LocalStore) and len(codecs) == 2 and isinstance(codecs[0], BytesCodec)
            and isinstance(codecs[1], Crc32cCodec) and tuple(array.chunks) == tuple(array.shape)):  # fmt: skip
        return None
    import google_crc32c

    path = Path(store.root) / _chunk_key(array, (0,))
    try:
        data = path.read_bytes()
    except OSError as e:  # FileNotFoundError among them: named missing by the caller
        return e
    if len(data) < 4:
        return ValueError(f"the chunk is {len(data)} bytes, shorter than its checksum")
    if np.uint32(google_crc32c.value(data[:-4])).tobytes() != data[-4:]:
        return ValueError("Stored and computed checksum do not match.")
    values = np.frombuffer(data, dtype=np.uint8, count=len(data) - 4)
    if values.size != array.shape[0]:
        return ValueError(f"the chunk holds {values.size} bytes, the array {array.shape[0]}")
    return values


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
        raise CvrError(f"{path}: store not found.")
    try:
        group = open_group(path)
    except (FileNotFoundError, ValueError, KeyError) as e:
        raise CvrError(f"{path}: not a Zarr store ({e}).") from None
    if path.suffix == ".zip":
        check_zip(path, hashes=True)
    arrays = chunks = unchecked = 0
    for _, array in _arrays(group):
        arrays += 1
        checked = has_checksum(array)
        unchecked += not checked
        for index in np.ndindex(*array.cdata_shape):
            sel = tuple(slice(i * c, min((i + 1) * c, n)) for i, c, n in zip(index, array.chunks, array.shape,
                                                                                 strict=True))  # fmt: skip
            read(array, index, sel, str(path))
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
        raise CvrError(f"{store}: not a Zarr v3 store folder (no zarr.json).")
    if out.suffix != ".zip":
        raise CvrError(f"{out}: the packed store must end in .zip.")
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


def check_zip(path: Path, hashes: bool = False) -> None:
    """Refuse a packed store that is truncated or altered: every file of the manifest present
    with its size, every metadata file (and, with ``hashes``, every file) with its SHA-256;
    the chunks' own CRC-32Cs and the zip's CRC-32s guard each read of the rest."""
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            if MANIFEST not in names:
                raise CvrError(f"{path}: not a store packed by cvr (no {MANIFEST}).")
            try:
                manifest = json.loads(z.read(MANIFEST))
                files = manifest["files"]
                if not isinstance(files, dict):
                    raise TypeError("files is not a mapping")
            except (ValueError, KeyError, TypeError) as e:
                raise CvrError(f"{path}: its manifest {MANIFEST} is damaged ({_reason(e)}).") from None
            if set(names) - set(files) - {MANIFEST}:
                extra = sorted(set(names) - set(files) - {MANIFEST})[0]
                raise CvrError(f"{path}: {extra} was not packed; the zip was altered.")
            for name, info in files.items():
                if name not in names:
                    raise CvrError(f"{path}: {name} is missing from the zip; it arrived incomplete.")
                if z.getinfo(name).file_size != info["bytes"]:
                    raise CvrError(f"{path}: {name} has {z.getinfo(name).file_size} bytes, {info['bytes']} were "
                                   "packed; the zip was altered.")  # fmt: skip
                metadata = name == "zarr.json" or name.endswith("/zarr.json")
                if (hashes or metadata) and hashlib.sha256(z.read(name)).hexdigest() != info["sha256"]:
                    raise CvrError(f"{path}: {name} differs from what was packed; the zip was altered.")
    except zipfile.BadZipFile as e:
        raise CvrError(f"{path}: not a readable zip; it is truncated or damaged ({e}).") from None
