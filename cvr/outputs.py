"""Where cvr may write, and how: an output never replaces what cvr did not make.

Every stage writes through :func:`atomic_path` (one file or folder, replaced whole) or into
a folder it has :func:`claim_folder`-ed (a model or metrics folder it fills file by file).
Before anything is written, :func:`claim` checks the path:

- a path that does not exist, or an empty folder, may be written;
- a path that exists must be an output of the same kind made by cvr: a folder with cvr's
  marker file (``.cvr-output.json``), a Zarr store whose attrs say which stage wrote it, a
  JSON file with a ``cvr_output`` key, a PNG with cvr's ``Software`` text, a report with
  cvr's ``generator`` meta tag, a zip with cvr's manifest. Anything else is refused with one
  sentence, unless overwriting is allowed (``--force`` or ``overwrite: true``, which set
  :func:`overwriting` for the stage);
- an output may never be one of its own inputs, nor lie inside one or hold one.

Replacing an existing output is atomic: the new one is written under a hidden temporary
name beside it, then exchanged with the old in one ``renameat2(RENAME_EXCHANGE)`` call (or,
where the file system lacks it, two renames with signals held, undone on the next run if
a kill lands between them), so the final name always holds the old or the new, complete.
"""

from __future__ import annotations

import contextlib
import contextvars
import csv
import ctypes
import ctypes.util
import errno
import functools
import json
import logging
import os
import shutil
import signal
import sys
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from cvr import __version__
from cvr.errors import CvrError

log = logging.getLogger("cvr")

MARKER = ".cvr-output.json"
PNG_SOFTWARE = "cvr"  # the PNG text chunk ``Software`` of every PNG cvr writes
HTML_GENERATOR = '<meta name="generator" content="cvr">'
PACK_MANIFEST = "cvr-manifest.json"
# the attrs by which an older cvr's Zarr stores are recognised (before ``cvr_output``)
_LEGACY_ZARR = {"raw": ("stage", "ingest"), "latent": ("format", "cvr-latent")}

_overwrite: contextvars.ContextVar[bool] = contextvars.ContextVar("cvr_overwrite", default=False)


@contextlib.contextmanager
def overwriting(allowed: bool = True) -> Iterator[None]:
    """Within this context, outputs that cvr did not make may be replaced (``--force``)."""
    token = _overwrite.set(bool(allowed))
    try:
        yield
    finally:
        _overwrite.reset(token)


def _cvr_hidden(name: str) -> bool:
    """A hidden name cvr or Snakemake leaves in an output folder: the marker, a temporary, a timestamp."""
    return name in (MARKER, ".snakemake_timestamp") or (name.startswith(".") and (".tmp-" in name or ".old-" in name))


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _old_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.old-{os.getpid()}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _dead_siblings(path: Path, tag: str) -> list[Path]:
    found = []
    for sibling in path.parent.glob(f".{path.name}.{tag}-*"):
        pid = sibling.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not _alive(int(pid)):
            found.append(sibling)
    return found


def recover(path: Path) -> None:
    """Undo what a killed writer left: an old output set aside is put back if the final name
    is empty, and stale temporaries are removed."""
    for old in _dead_siblings(path, "old"):
        if not (path.exists() or path.is_symlink()):
            os.replace(old, path)
            log.info("%s: put back the output a killed run had set aside", path)
        else:
            _remove(old)
    for tmp in _dead_siblings(path, "tmp"):
        _remove(tmp)


def _check_parent(path: Path) -> None:
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CvrError(f"{parent}: cannot create the output folder ({e.strerror}).") from None
    if not os.access(parent, os.W_OK):
        raise CvrError(f"{parent}: the output folder is not writable.")


def _read_json(path: Path) -> dict | None:
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) else None


def zarr_kind(path: Path) -> str | None:
    """The kind of output a Zarr store folder is, from its root attrs; None if not cvr's."""
    meta = _read_json(path / "zarr.json")
    if meta is None:
        return None
    attrs = meta.get("attributes") or {}
    if not isinstance(attrs, dict):
        return None
    if isinstance(attrs.get("cvr_output"), str):
        return attrs["cvr_output"]
    for kind, (key, value) in _LEGACY_ZARR.items():
        if attrs.get(key) == value:
            return kind
    if "block" in attrs:
        return "latent-block"
    if "decoded_from" in attrs:
        return "decoded"
    return None


#: the comment that marks a .pvd collection as cvr's
PVD_MARK = "<!-- cvr_output: decoded-vti -->"
#: the bytes after the array of a .npy that cvr decode wrote (np.load reads the array alone)
NPY_MARK = b"\n#cvr_output: decoded-npy\n"


def kind_of(path: Path) -> str | None:
    """What cvr made at ``path``, or None where it is not recognisably cvr's."""
    if path.is_dir():
        marker = _read_json(path / MARKER)
        if marker is not None and isinstance(marker.get("kind"), str):
            return marker["kind"]
        return zarr_kind(path)
    if not path.is_file():
        return None
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            data = _read_json(path)
            return data.get("cvr_output") if data and isinstance(data.get("cvr_output"), str) else None
        if suffix == ".png":
            from PIL import Image

            with Image.open(path) as im:
                software = im.text.get("Software", "") if hasattr(im, "text") else ""
            return "png" if software.startswith(PNG_SOFTWARE) else None
        if suffix in (".html", ".htm"):
            with open(path, "rb") as f:
                return "report" if HTML_GENERATOR.encode() in f.read(8192) else None
        if suffix == ".zip":
            with zipfile.ZipFile(path) as z:
                return "pack" if PACK_MANIFEST in z.namelist() else None
        if suffix == ".nc":
            import netCDF4

            with netCDF4.Dataset(path) as nc:
                return "decoded-netcdf" if getattr(nc, "cvr_output", None) == "decoded-netcdf" else None
        if suffix == ".npy":
            with open(path, "rb") as f:
                f.seek(max(0, path.stat().st_size - len(NPY_MARK)))
                return "decoded-npy" if f.read() == NPY_MARK else None
        if suffix == ".pvd":
            with open(path, "rb") as f:
                return "decoded-vti" if PVD_MARK.encode() in f.read(4096) else None
    except Exception:  # an unreadable file of that name is not cvr's: refuse to replace it
        return None
    return None


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink() and not any(path.iterdir())


def _inside(a: Path, b: Path) -> bool:
    return a == b or b in a.parents


def check_inputs(path: Path, inputs: Iterable) -> None:
    """Refuse an output that is one of its inputs, lies inside one, or holds one."""
    out = Path(path).resolve()
    for given in inputs:
        if given is None:
            continue
        inp = Path(given).resolve()
        if _inside(out, inp) or _inside(inp, out):
            what = "is" if out == inp else "lies inside" if _inside(out, inp) else "holds"
            raise CvrError(f"{path}: the output {what} its own input {given}; choose another output path.")


def claim(path: str | Path, kind: str, inputs: Iterable = (), own: Iterable[str] = ()) -> Path:
    """Check that ``path`` may receive an output of ``kind``; raise CvrError if not.

    ``own``: for a folder a stage fills, the names of what it writes there; a folder holding
    only those (as an older cvr left it, without the marker) is the stage's own too.
    """
    path = Path(path)
    check_inputs(path, inputs)
    recover(path)
    if not (path.exists() or path.is_symlink()) or _is_empty_dir(path):
        return path
    found = kind_of(path)
    if found == kind or _overwrite.get():
        return path
    if own and path.is_dir() and not path.is_symlink() and found is None and all(
            p.name in set(own) or _cvr_hidden(p.name) for p in path.iterdir()):  # fmt: skip
        return path
    what = "a folder" if path.is_dir() else "a file"
    made = f"cvr's {found} output" if found else f"{what} that cvr did not write"
    raise CvrError(f"{path}: exists and is {made}, not a {kind} output; choose another output path, or pass "
                   "--force (overwrite: true) to replace it.")  # fmt: skip


def check_dag_outputs(paths: dict[str, Path], skip: Iterable[str] = ()) -> None:
    """Refuse, naming the first, an output path of the DAG that holds something cvr did not write.

    Snakemake removes a job's outputs before it runs the job, so the check :func:`claim` makes
    in each stage would come too late under Snakemake: the Snakefile calls this first, for
    every path of the layout (``paths``, from :func:`cvr.layout.paths`; names in ``skip`` and
    patterns with ``{block}`` left out). A path inside a folder cvr marked as its own is cvr's.
    """
    for name, path in paths.items():
        if name in skip or "{" in str(path) or not (path.exists() or path.is_symlink()) or _is_empty_dir(path):
            continue
        if kind_of(path) is not None or any(kind_of(folder) is not None for folder in path.parents):
            continue
        what = "a folder" if path.is_dir() and not path.is_symlink() else "a file"
        raise CvrError(f"{path}: exists and is {what} that cvr did not write, and the workflow would delete "
                       "it to write its output there; move it, or set overwrite: true in the config to replace "
                       "it.")  # fmt: skip


def mark(folder: Path, kind: str) -> None:
    """Leave cvr's marker in an output folder, so that a later run may replace it."""
    tmp = folder / f"{MARKER}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps({"kind": kind, "cvr_version": __version__}) + "\n")
    os.replace(tmp, folder / MARKER)  # whole, for processes that claim the folder side by side


def claim_folder(path: str | Path, kind: str, inputs: Iterable = (), own: Iterable[str] = ()) -> Path:
    """A folder that a stage fills file by file (the model, the metrics): claimed, made, marked."""
    path = claim(path, kind, inputs, own)
    _check_parent(path)
    path.mkdir(exist_ok=True)
    mark(path, kind)
    return path


# --- the exchange: old and new swap places in one system call ---------------------------

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


@functools.cache
def _renameat2():
    """libc's renameat2, or None where libc lacks it."""
    name = ctypes.util.find_library("c")
    return getattr(ctypes.CDLL(name, use_errno=True), "renameat2", None) if name else None


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically; False where the system or file system cannot."""
    fn = _renameat2()
    if not fn:
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _replace(tmp: Path, path: Path) -> None:
    """Put ``tmp`` under ``path``: the final name never holds neither."""
    if not (path.exists() or path.is_symlink()):
        os.replace(tmp, path)
        return
    if path.is_file() and not path.is_symlink() and tmp.is_file():
        os.replace(tmp, path)  # one rename replaces a file atomically
        return
    if _exchange(tmp, path):
        _remove(tmp)  # now the old output
        return
    old = _old_name(path)
    held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM, signal.SIGHUP})
    try:
        os.replace(path, old)
        os.replace(tmp, path)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
    _remove(old)


@contextlib.contextmanager
def atomic_path(path: str | Path, kind: str | None = None, inputs: Iterable = (), folder_kind: str | None = None,
                ) -> Iterator[Path]:  # fmt: skip
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    ``kind``: the output's kind, checked by :func:`claim` first (None for a file inside a
    folder the stage has already claimed). ``folder_kind``: the written folder is marked
    with it. On any error the temporary is removed, so nothing half-written ever sits
    under the final name and the old output, if any, stays as it was.
    """
    path = Path(path)
    if kind is not None:
        claim(path, kind, inputs)
    _check_parent(path)
    recover(path)
    tmp = _tmp_name(path)
    _remove(tmp)
    try:
        yield tmp
        if folder_kind is not None:
            tmp.mkdir(exist_ok=True)
            mark(tmp, folder_kind)
    except BaseException:
        if "zarr" in sys.modules:  # a signal can interrupt zarr's wait, not the write it waits on
            from cvr import storage

            storage.settle()
        _remove(tmp)
        raise
    _replace(tmp, path)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def write_json(path: str | Path, data: dict, kind: str | None = None, inputs: Iterable = ()) -> None:
    """``data`` as JSON, tagged ``cvr_output: kind`` when given, so a rerun may replace it."""
    body = {"cvr_output": kind, **data} if kind else data
    with atomic_path(path, kind, inputs) as tmp, open(tmp, "w") as f:
        json.dump(body, f, indent=2, sort_keys=False, allow_nan=False)
        f.write("\n")


def read_json(path: str | Path, what: str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CvrError(f"{path}: {what} not found; run the stage that writes it first.")
    try:
        with open(path) as f:
            data = json.load(f)
    except json.JSONDecodeError as e:
        raise CvrError(f"{path}: {what} is not valid JSON ({e.msg}).") from None
    except UnicodeDecodeError:
        raise CvrError(f"{path}: {what} is not a text file.") from None
    if not isinstance(data, dict):
        raise CvrError(f"{path}: {what} must be a JSON object.")
    return data


def write_csv(path: str | Path, rows: list[dict], fields: list[str]) -> None:
    """``rows`` as CSV with the header ``fields`` (a missing key is an empty cell), atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for r in rows:
            writer.writerow({key: r.get(key) for key in fields})


def folder_bytes(path: str | Path) -> int:
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


#: matplotlib's ``savefig(metadata=...)`` for every PNG cvr writes: how a rerun knows it
PNG_METADATA = {"Software": PNG_SOFTWARE}


def png_info():
    """PIL's ``pnginfo`` carrying :data:`PNG_METADATA`."""
    from PIL.PngImagePlugin import PngInfo

    info = PngInfo()
    for key, value in PNG_METADATA.items():
        info.add_text(key, value)
    return info
