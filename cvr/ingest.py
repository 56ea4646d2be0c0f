"""Ingest: the user's timesteps, in any format cvr reads, into ``raw.zarr`` (``cvr ingest``).

The store is a Zarr v3 group with one array ``data`` of shape (T, K, Z, Y, X), float32,
dimension names (time, variable, z, y, x). Slices for the autoencoder are taken along z,
so a slice is a (Y, X) image. Attributes record the variable names, timestep labels, voxel
spacing, the reader and its options, and every source file's name, size and SHA-256.

Ingest runs in two steps. :func:`plan` reads only headers: it finds the files, tells which
array of which file is which (timestep, variable), and checks shapes and dtypes of all of
them before anything is written. :func:`ingest` then reads and writes with Dask, one task per
block of timesteps aligned to the store's chunks (or shards), so no two writers ever touch
one chunk and peak memory is a few timesteps whatever T is.
"""

from __future__ import annotations

import glob
import hashlib
import logging
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from cvr import __version__, readers, synth
from cvr.config import dataset_dir
from cvr.errors import CvrError
from cvr.integrity import ARRAY_CONFIG, check_seal, open_group, seal, with_checksum
from cvr.outputs import atomic_path, claim
from cvr.parallel import map_timesteps
from cvr.readers.base import ArrayInfo, Reader

log = logging.getLogger("cvr")

DIMENSIONS = ("time", "variable", "z", "y", "x")
RAW_FORMAT_VERSION = 2  # 1: before it was recorded; 2: the metadata sealed (integrity.seal)
#: codes of the ``mask`` array written under ``input.nonfinite: fill``
MASK_CODES = {"finite": 0, "nan": 1, "posinf": 2, "neginf": 3}
_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")


def natural_key(path: str) -> list:
    """Sort key that puts t2 before t10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(path))]


def input_section(config: dict) -> dict:
    """The ``input`` options in effect: the synthetic files, or the user's own."""
    if config["synthetic"]["enabled"]:
        k = config["synthetic"]["variables"]
        return {
            **config["input"],
            "format": "npy",
            "glob": str(dataset_dir(config) / "input" / "t*.npy"),
            "files": [],
            "variables": [],
            "rename": {f"var{i}": name for i, name in enumerate(synth.variable_names(k))},
            "dataset": "{variable}",
            "axis_order": "vzyx",
            "nonfinite": "error",
        }
    return config["input"]


def _glob(pattern: str) -> list[Path]:
    return [Path(f) for f in sorted(glob.glob(pattern), key=natural_key)]


def source_files(inp: dict) -> dict[str | None, list[Path]]:
    """The input files, per variable when the glob has ``{variable}`` (else under None).

    Raises CvrError when there are none; the lists are not otherwise checked.
    """
    if inp["files"]:
        if "{variable}" in "".join(inp["files"]):
            raise CvrError("config key input.files: {variable} works in input.glob only.")
        files = [Path(f) for f in inp["files"]]
        for f in files:
            if not f.exists():
                raise CvrError(f"{f}: input file not found (listed in input.files).")
        return {None: files}
    pattern = inp["glob"]
    if not pattern:
        raise CvrError("config keys input.glob and input.files are both empty while synthetic.enabled is false.")
    if "{variable}" not in pattern:
        files = _glob(pattern)
        if not files:
            raise CvrError(f"{pattern}: no input files match this glob.")
        return {None: files}
    if not inp["variables"]:
        raise CvrError(f"{pattern}: the glob has {{variable}}, so input.variables must list the variables.")
    per_variable = {}
    for name in inp["variables"]:
        sub = pattern.replace("{variable}", glob.escape(name))
        per_variable[name] = _glob(sub)
        if not per_variable[name]:
            raise CvrError(f"{sub}: no input files match this glob (variable {name}).")
    return per_variable


def input_paths(config: dict) -> list[str]:
    """Every input file, for Snakemake's rule inputs; empty (not an error) when there are none."""
    try:
        groups = source_files(input_section(config))
    except CvrError:
        return []
    return [str(f) for files in groups.values() for f in files]


@dataclass(frozen=True)
class Entry:
    """Where one variable of one timestep lives: an array in a file, and its t and v index."""

    path: Path
    key: str | None
    t: int | None = None
    v: int | None = None


@dataclass
class Plan:
    """What ingest will read, checked before anything is written."""

    fmt: str
    reader: Reader
    axis_order: str
    source_names: list[str]
    names: list[str]
    labels: list[str]
    entries: list[list[Entry]]  # [timestep][variable]
    shape: tuple[int, int, int]  # (Z, Y, X)
    dtypes: list[np.dtype]  # per variable, as stored in the files
    files: list[Path] = field(default_factory=list)  # every source file, in first-use order

    @property
    def t(self) -> int:
        return len(self.labels)

    @property
    def k(self) -> int:
        return len(self.names)


def _template_regex(template: str) -> re.Pattern:
    parts = re.split(r"(\{variable\}|\{timestep\})", template.lstrip("/"))
    out = []
    for part in parts:
        if part == "{variable}":
            out.append(r"(?P<variable>[^/]+?)")
        elif part == "{timestep}":
            out.append(r"(?P<timestep>[^/]+?)")
        else:
            out.append(re.escape(part))
    return re.compile("^" + "".join(out) + "$")


def _auto_axes(ndim: int, named: bool, path: Path, key: str | None) -> str:
    table = {3: "zyx", 4: "tzyx" if named else "vzyx", 5: None if named else "tvzyx"}
    order = table.get(ndim)
    if order is None:
        what = f"array {key!r}" if key else "the array"
        raise CvrError(f"{path}: {what} has {ndim} axes; set input.axis_order (letters t, v, z, y, x).")
    return order


class _Planner:
    def __init__(self, inp: dict):
        self.inp = inp
        self.groups = source_files(inp)
        first = next(iter(self.groups.values()))[0]
        fmt = inp["format"] if inp["format"] != "auto" else readers.detect_format(first)
        self.fmt = fmt
        self.reader = readers.reader_class(fmt)(inp)
        self._arrays: dict[Path, dict[str | None, ArrayInfo]] = {}

    def arrays(self, path: Path) -> dict[str | None, ArrayInfo]:
        if path not in self._arrays:
            if not path.exists():
                raise CvrError(f"{path}: input file not found.")
            if path.is_file() and path.stat().st_size == 0:
                raise CvrError(f"{path}: the file is empty.")
            self._arrays[path] = self.reader.arrays(path)
            if not self._arrays[path]:
                raise CvrError(f"{path}: holds no arrays.")
        return self._arrays[path]

    def _file_contents(self, path: Path, variable: str | None) -> list[tuple[str | None, str | None, str | None]]:
        """(source variable name, timestep label, array key) for every array of ``path`` cvr takes."""
        arrays = self.arrays(path)
        if list(arrays) == [None]:  # one unnamed array
            return [(variable, None, None)]
        template = self.inp["dataset"]
        if variable is not None:
            template = template.replace("{variable}", variable)
        if "{variable}" not in template and "{timestep}" not in template:
            key = template.lstrip("/")
            if key not in arrays:
                raise CvrError(f"{path}: has no array {key!r} (input.dataset); it holds {_list(arrays)}.")
            return [(variable, None, key)]
        regex = _template_regex(template)
        found = []
        for key, (shape, _) in arrays.items():
            m = regex.match(key)
            if m and len(shape) >= 3:
                groups = m.groupdict()
                found.append((groups.get("variable", variable), groups.get("timestep"), key))
        if not found:
            raise CvrError(f"{path}: no array matches input.dataset {self.inp['dataset']!r}; it holds {_list(arrays)}.")
        return found

    def _axes(self, path: Path, key: str | None, named: bool) -> str:
        shape, _ = self.arrays(path)[key]
        order = self.inp["axis_order"]
        if order == "auto":
            order = _auto_axes(len(shape), named, path, key)
        what = f"array {key!r}" if key else "the array"
        if len(order) != len(shape):
            raise CvrError(f"{path}: {what} has {len(shape)} axes but input.axis_order {order!r} names {len(order)}.")
        if sorted(set(order)) != sorted(order) or not set("zyx") <= set(order):
            raise CvrError(f"config key input.axis_order {order!r} must name z, y and x once each.")
        if named and "v" in order:
            raise CvrError(
                f"{path}: input.axis_order {order!r} has a v axis, but each variable is its own array here."
            )
        return order

    def _steps(self, variable: str | None, files: list[Path]) -> list[tuple[str, dict[str, Entry]]]:
        """(label, {source variable name: Entry}) for every timestep in ``files``."""
        steps = []
        for path in files:
            contents = self._file_contents(path, variable)
            named = variable is not None or any(v is not None for v, _, _ in contents)
            by_step: dict[str | None, list] = {}
            for v, ts, key in contents:
                by_step.setdefault(ts, []).append((v, key))
            for ts in sorted(by_step, key=lambda s: natural_key(s or "")):
                items = by_step[ts]
                order = self._axes(path, items[0][1], named)
                if order != self.axis_order and self.axis_order:
                    raise CvrError(f"{path}: array {items[0][1]!r} has axes {order!r}, others {self.axis_order!r}.")
                self.axis_order = order
                if "t" in order and ts is not None:
                    raise CvrError(f"{path}: input.dataset has {{timestep}}, so input.axis_order cannot have t.")
                n_t = self.arrays(path)[items[0][1]][0][order.index("t")] if "t" in order else 1
                for i in range(n_t):
                    t_index = i if "t" in order else None
                    step: dict[str, Entry] = {}
                    for v, key in items:
                        shape = self.arrays(path)[key][0]
                        if len(shape) != len(order):
                            raise CvrError(f"{path}: array {key!r} has {len(shape)} axes, others {len(order)}.")
                        if "v" in order:
                            for j in range(shape[order.index("v")]):
                                step[f"var{j}"] = Entry(path, key, t_index, j)
                        else:
                            step[v if v is not None else _default_name(key)] = Entry(path, key, t_index)
                    steps.append((_label(path, ts, t_index, len(files)), step))
        return steps

    def plan(self) -> Plan:
        inp = self.inp
        self.axis_order = ""
        groups = [(variable, self._steps(variable, files)) for variable, files in self.groups.items()]
        first_variable, first = groups[0]
        labels = [label for label, _ in first]
        steps = [step for _, step in first]
        for variable, other in groups[1:]:
            if len(other) != len(first):
                raise CvrError(f"{self.groups[variable][0].parent}: variable {variable} has {len(other)} timesteps "
                               f"in its files, but variable {first_variable} has {len(first)}.")  # fmt: skip
            for step, (_, more) in zip(steps, other, strict=True):
                step.update(more)
        axis_order = self.axis_order

        available = list(steps[0])
        wanted = list(inp["variables"]) or available
        for i, step in enumerate(steps):
            missing = [v for v in wanted if v not in step]
            if missing:
                files = list(dict.fromkeys(e.path for e in step.values()))
                where = files[0] if len(files) == 1 else ", ".join(map(str, files))
                raise CvrError(f"{where}: has no variable {missing[0]!r} (timestep {labels[i]}); it holds "
                               f"{list(step)}.")  # fmt: skip
        for old in inp["rename"]:
            if old not in wanted:
                raise CvrError(f"config key input.rename: {old!r} is not one of the variables taken, {wanted}.")
        names = [inp["rename"].get(v, v) for v in wanted]
        for name in names:
            if not _NAME.match(name):
                raise CvrError(f"variable name {name!r} has characters other than letters, digits and _.+-; "
                               f"give it another with input.rename.")  # fmt: skip
        if len(set(names)) != len(names):
            raise CvrError(f"variable names {names} repeat a name; use input.rename.")
        entries = [[step[v] for v in wanted] for step in steps]
        shape, dtypes = self._check(entries, wanted, labels, axis_order)
        files = list(dict.fromkeys(e.path for row in entries for e in row))
        return Plan(self.fmt, self.reader, axis_order, wanted, names, labels, entries, shape, dtypes, files)

    def _check(self, entries, names, labels, axis_order) -> tuple[tuple[int, int, int], list[np.dtype]]:
        """Same (Z, Y, X) everywhere, the same dtype for a variable at every timestep, real numbers."""
        first = entries[0][0]
        ref_shape = None
        dtypes: list[np.dtype] = []
        for k, name in enumerate(names):
            ref = entries[0][k]
            dtype0 = self.arrays(ref.path)[ref.key][1]
            if not (np.issubdtype(dtype0, np.floating) or np.issubdtype(dtype0, np.integer)):
                raise CvrError(f"{ref.path}: variable {name} has dtype {dtype0}, which is not a real number type.")
            dtypes.append(dtype0)
            for i, row in enumerate(entries):
                e = row[k]
                shape, dtype = self.arrays(e.path)[e.key]
                spatial = tuple(int(shape[axis_order.index(a)]) for a in "zyx")
                if ref_shape is None:
                    ref_shape = spatial
                if min(spatial) < 1:
                    raise CvrError(f"{e.path}: variable {name} at timestep {labels[i]} has (z, y, x) shape "
                                   f"{spatial}; every axis needs at least one voxel.")  # fmt: skip
                if spatial != ref_shape:
                    raise CvrError(f"{e.path}: variable {name} at timestep {labels[i]} has (z, y, x) shape {spatial}, "
                                   f"but {first.path.name} has {ref_shape}.")  # fmt: skip
                if dtype != dtype0:
                    raise CvrError(f"{e.path}: variable {name} at timestep {labels[i]} has dtype {dtype}, "
                                   f"but {dtype0} in {ref.path.name}.")  # fmt: skip
        return ref_shape, dtypes


def _list(arrays: dict) -> str:
    names = [str(k) for k in arrays]
    return ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")


def _default_name(key: str | None) -> str:
    return "var0" if key is None else key.rsplit("/", 1)[-1]


def _label(path: Path, ts: str | None, i: int | None, n_files: int) -> str:
    stem = path.name[: -len(".zarr")] if path.name.endswith(".zarr") else path.stem
    inner = ts if ts is not None else (str(i) if i is not None else None)
    if inner is None:
        return stem
    return inner if n_files == 1 else f"{stem}:{inner}"


def plan(config: dict) -> Plan:
    """Find the inputs and check them, reading headers only."""
    return _Planner(input_section(config)).plan()


def spacing(config: dict) -> list[float]:
    """Voxel size (z, y, x): the synthetic voxel edge, or input.spacing for the user's files."""
    if config["synthetic"]["enabled"]:
        return [float(config["synthetic"]["voxel_size_um"])] * 3
    return [float(s) for s in config["input"]["spacing"]]


def _sha256(path: Path) -> str:
    """SHA-256 of a file, or of a folder (a Zarr store): every file's relative path and bytes, sorted."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        if f != path:
            h.update(str(f.relative_to(path)).encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 22), b""):
                h.update(block)
    return h.hexdigest()


def _size(path: Path) -> int:
    return path.stat().st_size if path.is_file() else sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def read_volume(p: Plan, entry: Entry) -> np.ndarray:
    """One (Z, Y, X) volume in the file's dtype."""
    order = p.axis_order
    index = tuple(entry.t if a == "t" else entry.v if a == "v" else slice(None) for a in order)
    kept = [a for a in order if a in "zyx"]
    arr = p.reader.read(entry.path, entry.key, index)
    return np.ascontiguousarray(arr.transpose([kept.index(a) for a in "zyx"]))


def _store_layout(config: dict, t: int, k: int, shape: tuple[int, int, int]) -> tuple[tuple, tuple | None, int]:
    """Chunks, shards (or None), and how many timesteps each writer takes: one chunk's or one shard's."""
    full = (t, *shape)
    ct, cz, cy, cx = (min(c, n) if c > 0 else n for c, n in zip(config["ingest"]["chunks"], full, strict=True))
    n = config["ingest"]["shard_timesteps"]
    if n == 0:
        return (ct, 1, cz, cy, cx), None, ct
    if n % ct:
        raise CvrError(f"config key ingest.shard_timesteps ({n}) must be a multiple of the time chunk ({ct}).")
    st = min(n, t)
    if st % ct:  # fewer timesteps than one shard: one chunk in time
        ct = st
    # a shard holds whole chunks; the array's edge may cut through the last one
    shards = (st, k, *(-(-size // c) * c for size, c in zip(shape, (cz, cy, cx), strict=True)))
    return (ct, 1, cz, cy, cx), shards, st


#: rounding to float32 may move a value by at most this fraction of the volume's largest
#: magnitude (float32 itself rounds by 6e-8 of it); beyond, the values are ones float32
#: cannot hold (below its smallest normal number) and are refused
ROUNDING_TOLERANCE = 1e-6


def _rounding(raw: np.ndarray, vol: np.ndarray) -> tuple[int, float]:
    """How many finite values float32 changed, exactly, and the most it moved one."""
    if np.issubdtype(raw.dtype, np.floating):
        with np.errstate(over="ignore", invalid="ignore"):
            back = vol.astype(raw.dtype)
            changed = (back != raw) & np.isfinite(raw) & np.isfinite(vol)
        if not changed.any():
            return 0, 0.0
        return int(changed.sum()), float(np.max(np.abs(back[changed].astype(np.float64) - raw[changed])))
    info = np.iinfo(raw.dtype)
    if info.bits <= 16:  # every int16 and uint16 is a float32 exactly
        return 0, 0.0
    f64 = vol.astype(np.float64)
    # compare in the integers: a float64 of 2**64 - 1 is 2**64, so a float comparison would miss it
    in_range = (f64 >= float(info.min)) & (f64 < 2.0 ** (info.bits - (info.min < 0)))
    back = np.where(in_range, f64, 0).astype(raw.dtype)
    changed = ~in_range | (back != raw)
    if not changed.any():
        return 0, 0.0
    a, b = back[changed & in_range], raw[changed & in_range]
    err = float(np.max(np.where(a >= b, a - b, b - a))) if a.size else 0.0
    if (~in_range).any():
        err = max(err, float(np.max(f64[~in_range] - raw[~in_range].astype(np.float64))), 1.0)
    return int(changed.sum()), err


def _convert(raw: np.ndarray, name: str, label: str, path: Path, inp: dict) -> tuple[np.ndarray, dict]:
    """To float32, with the nonfinite policy applied; the counts of what was found."""
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is counted and refused below
        vol = raw.astype(np.float32, copy=False)
    counts = {"nan": 0, "posinf": 0, "neginf": 0, "rounded": 0, "max_abs_rounding": 0.0}
    if raw.dtype != np.float32:
        counts["rounded"], counts["max_abs_rounding"] = _rounding(raw, vol)
        if counts["rounded"]:
            finite_raw = raw[np.isfinite(raw)] if np.issubdtype(raw.dtype, np.floating) else raw
            largest = float(np.max(np.abs(finite_raw.astype(np.float64)))) if finite_raw.size else 0.0
            if counts["max_abs_rounding"] > ROUNDING_TOLERANCE * largest:
                raise CvrError(
                    f"{path}: variable {name} at timestep {label} has values that float32 cannot hold: rounding "
                    f"moves them by up to {counts['max_abs_rounding']:.3g}, against a largest magnitude of "
                    f"{largest:.3g} (float32's smallest normal number is {np.finfo(np.float32).tiny:.3g}); "
                    "rescale the data before ingest."
                )
    finite = np.isfinite(vol)
    if finite.all():
        return vol, counts
    nan, pos, neg = np.isnan(raw), np.isposinf(raw), np.isneginf(raw)
    counts.update(nan=int(nan.sum()), posinf=int(pos.sum()), neginf=int(neg.sum()))
    overflow = int((~finite).sum()) - counts["nan"] - counts["posinf"] - counts["neginf"]
    if overflow:
        big = float(np.max(np.abs(raw[np.isfinite(raw)])))
        raise CvrError(f"{path}: variable {name} at timestep {label} has {overflow} values beyond the float32 "
                       f"range (largest magnitude {big:.6g}); rescale the data before ingest.")  # fmt: skip
    if inp["nonfinite"] == "error":
        raise CvrError(
            f"{path}: variable {name} at timestep {label} has {counts['nan']} NaN, {counts['posinf']} +Inf and "
            f"{counts['neginf']} -Inf values; clean the data or set input.nonfinite: fill."
        )
    mask = np.zeros(vol.shape, np.uint8)
    mask[nan] = MASK_CODES["nan"]
    mask[pos] = MASK_CODES["posinf"]
    mask[neg] = MASK_CODES["neginf"]
    vol = np.where(finite, vol, np.float32(inp["fill_value"]))
    counts["mask"] = mask
    return vol, counts


def ingest(config: dict, out: str | Path) -> Path:
    """Read the timesteps named by the config into the Zarr store ``out``."""
    inp = input_section(config)
    p = _Planner(inp).plan()
    out = claim(out, "raw", p.files)
    t, k, (z, y, x) = p.t, p.k, p.shape
    chunks, shards, block = _store_layout(config, t, k, p.shape)
    fill = inp["nonfinite"] == "fill"
    for name, dtype in zip(p.names, p.dtypes, strict=True):
        if dtype.name != "float32":
            log.warning("variable %s is %s in the files; the store holds float32 (values rounded are counted "
                        "in attrs['nonfinite_and_rounded'])", name, dtype)  # fmt: skip
    first_use = {}
    for i, row in enumerate(p.entries):
        for e in row:
            first_use.setdefault(e.path, i // block)
    log.info("ingest: %d timesteps x %d variables x %s voxels from %d %s files, %d writers' blocks of %d",
             t, k, p.shape, len(p.files), p.fmt, -(-t // block), block)  # fmt: skip

    with atomic_path(out, "raw", p.files) as tmp:
        group = zarr.open_group(tmp, mode="w")
        # lossless: Blosc's byte shuffle then LZ4, faster than Zarr's default zstd and smaller on floats
        kwargs = {"shards": shards} if shards else {}
        kwargs["compressors"] = with_checksum(BloscCodec(cname="lz4", clevel=5, shuffle="shuffle"))
        kwargs["config"] = ARRAY_CONFIG
        data = group.create_array("data", shape=(t, k, z, y, x), chunks=chunks, dtype="float32",
                                  dimension_names=DIMENSIONS, **kwargs)  # fmt: skip
        mask = None
        if fill:
            mask = group.create_array("mask", shape=(t, k, z, y, x), chunks=chunks, dtype="uint8", fill_value=0,
                                      dimension_names=DIMENSIONS, **kwargs)  # fmt: skip

        def write_block(b: int) -> dict:
            """Timesteps [t0, t1) of every variable: whole chunks (or shards), one Zarr write."""
            t0, t1 = b * block, min((b + 1) * block, t)
            counts = np.zeros((t1 - t0, k, 4), np.int64)
            moved = np.zeros((t1 - t0, k), np.float64)
            region = np.empty((t1 - t0, k, z, y, x), np.float32)
            region_mask = np.zeros(region.shape, np.uint8) if fill else None
            for i in range(t0, t1):
                for j in range(k):
                    e = p.entries[i][j]
                    vol, c = _convert(read_volume(p, e), p.names[j], p.labels[i], e.path, inp)
                    region[i - t0, j] = vol
                    counts[i - t0, j] = [c["nan"], c["posinf"], c["neginf"], c["rounded"]]
                    moved[i - t0, j] = c["max_abs_rounding"]
                    if "mask" in c:
                        region_mask[i - t0, j] = c["mask"]
            data[t0:t1] = region  # Zarr encodes and writes the chunks concurrently
            if fill:
                mask[t0:t1] = region_mask
            hashes = {str(f): _sha256(f) for f, blk in first_use.items() if blk == b}
            return {"counts": counts, "moved": moved, "hashes": hashes}

        results = map_timesteps(write_block, range(-(-t // block)), config, desc="ingest")
        counts = np.concatenate([r["counts"] for r in results]).sum(axis=0)
        moved = np.concatenate([r["moved"] for r in results]).max(axis=0)
        hashes = {f: h for r in results for f, h in r["hashes"].items()}
        group.attrs.update(
            {
                "cvr_output": "raw",
                "format": "cvr-raw",
                "format_version": RAW_FORMAT_VERSION,
                "cvr_version": __version__,
                "stage": "ingest",
                "variables": p.names,
                "source_variables": p.source_names,
                "timesteps": p.labels,
                "spacing": spacing(config),
                "sliced_along": "z",
                "source_dtype": {n: d.name for n, d in zip(p.names, p.dtypes, strict=True)},
                "source_files": [
                    {"file": str(f.resolve()), "bytes": _size(f), "sha256": hashes[str(f)]} for f in p.files
                ],
                "reader": {
                    "format": p.fmt,
                    "axis_order": p.axis_order,
                    **{key: inp[key] for key in ("glob", "files", "dataset", "variables", "rename")},
                    **p.reader.provenance(),
                },
                "nonfinite_policy": inp["nonfinite"],
                "fill_value": float(inp["fill_value"]) if fill else None,
                "nonfinite_and_rounded": {
                    n: {**dict(zip(("nan", "posinf", "neginf", "rounded"), map(int, counts[j]), strict=True)),
                        "max_abs_rounding": float(moved[j])}
                    for j, n in enumerate(p.names)
                },
                "chunks": list(chunks),
                "shards": list(shards) if shards else None,
            }
        )
        seal(tmp)
        with warnings.catch_warnings():  # consolidated metadata is not (yet) in the v3 spec; xarray reads it
            warnings.filterwarnings("ignore", message="Consolidated metadata", category=UserWarning)
            zarr.consolidate_metadata(tmp)
    log.info("wrote %s: %d timesteps x %d variables x %s voxels", out, t, k, p.shape)
    return out


def open_raw(path: str | Path) -> zarr.Group:
    """raw.zarr, its seal checked (stores of format 2 on), its arrays' shapes checked."""
    path = Path(path)
    if not path.exists():
        raise CvrError(f"{path}: raw store not found; run `cvr ingest` first.")
    group = open_group(path)
    attrs = group.attrs.asdict()
    if attrs.get("format_version", 1) not in (1, RAW_FORMAT_VERSION):
        raise CvrError(f"{path}: raw format version {attrs.get('format_version')} is not supported by cvr "
                       f"{__version__}.")  # fmt: skip
    check_seal(group, str(path), required=attrs.get("format_version", 1) >= 2)
    if "data" not in group:
        raise CvrError(f"{path}: not a cvr raw store (no array data).")
    data = group["data"]
    if data.ndim != 5 or min(data.shape) < 1:
        raise CvrError(f"{path}: array data has shape {tuple(data.shape)}, not (T, K, Z, Y, X) with every size "
                       "at least 1.")  # fmt: skip
    if "mask" in group and tuple(group["mask"].shape) != tuple(data.shape):
        raise CvrError(f"{path}: array mask has shape {tuple(group['mask'].shape)}, data {tuple(data.shape)}.")
    return group
