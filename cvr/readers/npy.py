"""NumPy files: one array per ``.npy``, named arrays in an ``.npz``."""

from __future__ import annotations

import threading
import zipfile
from pathlib import Path

import numpy as np

from cvr.errors import CvrError
from cvr.readers import register
from cvr.readers.base import ArrayInfo, Index, Reader

_ERRORS = (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile)

#: NumPy parses a header with ast.literal_eval, and CPython 3.11's AST construction is not safe in
#: two threads at once (gh-106905: "SystemError: AST constructor recursion depth mismatch", seen
#: in ingest's threads): one header at a time. The data of a .npy is read outside the lock.
_HEADERS = threading.Lock()


def _npz_header(z: zipfile.ZipFile, member: str) -> ArrayInfo:
    with z.open(member) as f:
        major, _ = np.lib.format.read_magic(f)
        read_header = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
        shape, _, dtype = read_header(f)
    return tuple(shape), dtype


@register
class NpyReader(Reader):
    name = "npy"
    extensions = (".npy", ".npz")

    def arrays(self, path: Path) -> dict[str | None, ArrayInfo]:
        try:
            if path.suffix.lower() == ".npz":
                with zipfile.ZipFile(path) as z, _HEADERS:
                    return {m[: -len(".npy")]: _npz_header(z, m) for m in z.namelist() if m.endswith(".npy")}
            with open(path, "rb") as f:
                if f.read(6) != b"\x93NUMPY":
                    raise CvrError(f"{path}: not a readable NumPy file (no .npy header).")
            with _HEADERS:
                arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except _ERRORS as e:
            raise CvrError(f"{path}: not a readable NumPy file ({e}).") from None
        if not isinstance(arr, np.ndarray):
            raise CvrError(f"{path}: holds several arrays; give one array per .npy file.")
        return {None: (tuple(arr.shape), arr.dtype)}

    def read(self, path: Path, key: str | None, index: Index) -> np.ndarray:
        try:
            if key is None:
                with _HEADERS:
                    mapped = np.load(path, mmap_mode="r", allow_pickle=False)
                return np.array(mapped[index])
            with _HEADERS, np.load(path, allow_pickle=False) as z:  # a member's header and data in one read
                return np.asarray(z[key][index])
        except _ERRORS as e:
            raise CvrError(f"{path}: cannot read {key or 'the array'} ({e}).") from None
