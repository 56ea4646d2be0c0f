"""Ingest: the user's timesteps, in any format cvr reads, into ``raw.zarr`` (``cvr ingest``).

The store is a Zarr v3 group with one array ``data`` of shape (T, K, Z, Y, X), float32,
dimension names (time, variable, z, y, x). Slices for the autoencoder are taken along z,
so a slice is a (Y, X) image. Attributes record the variable names, timestep labels, voxel
spacing, the reader and its options, every source file's name, size and SHA-256, and what
the files say about their values (units, coordinates, times: :mod:`cvr.metadata`).

Ingest runs in two steps. :func:`plan` reads only headers: it finds the files, tells which
array of which file is which (timestep, variable), and checks shapes and dtypes of all of
them before anything is written. :func:`ingest` then reads and writes with Dask, one task per
block of timesteps aligned to the store's chunks (or shards), so no two writers ever touch
one chunk and peak memory is a few timesteps whatever T is.
"""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from cvr import __version__
from cvr.errors import CvrError
from cvr.formats.raw import DIMENSIONS, MASK_CODES, RAW_FORMAT_VERSION, declared_phrase
from cvr.inputs import _Planner, input_section, read_volume, spacing
from cvr.integrity import ARRAY_CONFIG, consolidate, seal, sha256, with_checksum, writes_stores
from cvr.metadata import gather
from cvr.outputs import atomic_path, claim
from cvr.parallel import map_timesteps

log = logging.getLogger("cvr")

_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")


def _size(path: Path) -> int:
    return path.stat().st_size if path.is_file() else sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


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


def missing_values(inp: dict) -> list[float]:
    """``input.missing_value`` as a list (a number, a list of them, or none)."""
    value = inp.get("missing_value")
    if value is None:
        return []
    return [float(v) for v in (value if isinstance(value, list) else [value])]


def _missing(raw: np.ndarray, values: list[float]) -> np.ndarray | None:
    """Where ``raw`` holds one of ``values`` exactly, each compared in raw's own dtype (a float32
    file's 1e35 is float32's nearest, not float64's); None where none is held."""
    found = None
    for value in values:
        if np.issubdtype(raw.dtype, np.integer):
            info = np.iinfo(raw.dtype)
            if value != int(value) or not info.min <= value <= info.max:
                continue  # no integer of the dtype is that value
        elif not np.issubdtype(raw.dtype, np.floating):
            continue
        with np.errstate(over="ignore"):
            target = raw.dtype.type(value)
        if not np.isfinite(target):  # beyond the dtype's range: no value of the files is it
            continue
        hit = raw == target
        if hit.any():
            found = hit if found is None else found | hit
    return found


#: a value looks like a mark of missing data (ingest's warning, :func:`suspected_missing`) where at
#: least this share of a volume's voxels (and SUSPECT_LEAST of them) hold it exactly, at one end of
#: its range, and it lies farther from every other value than SUSPECT_GAP times their span
SUSPECT_SHARE, SUSPECT_LEAST, SUSPECT_GAP = 1e-3, 8, 10.0


def suspected_missing(vol: np.ndarray, known: np.ndarray | None = None) -> tuple[float, int, float, float] | None:
    """A value at either end of a float32 volume's range (of its ``known`` voxels where given, else
    of every voxel: finite) that looks like a mark of missing data, not a value of the field (1e35
    over land where the field spans -5000 .. 3000, -9999 beside values of 0 .. 300): (the value,
    its voxels, the least and the largest of the other values), or None."""
    v = vol.reshape(-1) if known is None else vol[known]
    if v.size < 2:
        return None
    hi, lo = float(v.max()), float(v.min())
    for end in (hi, lo):
        at = v == np.float32(end)
        n = int(at.sum())
        if n < max(SUSPECT_LEAST, SUSPECT_SHARE * v.size) or n == v.size:
            continue
        rest = v[~at]
        least, largest = float(rest.min()), float(rest.max())
        gap = end - largest if end == hi else least - end
        if largest > least and gap > SUSPECT_GAP * (largest - least):
            return end, n, least, largest
    return None


def _halved(a: np.ndarray) -> np.ndarray:
    """Sums of two neighbours along every axis longer than one (the last alone where it is odd)."""
    for axis in range(a.ndim):
        if a.shape[axis] > 1:
            a = np.add.reduceat(a, np.arange(0, a.shape[axis], 2), axis=axis)
    return a


def filled(vol: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``vol`` with each voxel not ``known`` given a value from the known ones around it
    (``input.fill_value: auto``), float32: push-pull, the known voxels averaged over blocks of 2,
    4, 8, ... until every block holds one, each hole then taking its smallest block's mean. The
    filled values lie within the known ones' range and follow them, so that a land mask neither
    widens the variable's range (and so every error bound and PSNR measured against it) nor
    leaves an edge for the codecs to spend bytes on; they are decoded as NaN, not as data."""
    if known.all():
        return vol
    if not known.any():  # nothing to follow: the volume's every voxel missing
        return np.zeros(vol.shape, np.float32)
    weight = known.astype(np.float64)
    mean = np.where(known, vol, 0).astype(np.float64)
    levels = []
    while True:
        levels.append((mean, weight > 0))
        if weight.all():
            break
        total, weight = _halved(mean * weight), _halved(weight)
        mean = np.divide(total, weight, out=np.zeros_like(total), where=weight > 0)
    value = levels[-1][0]
    for mean, held in reversed(levels[:-1]):
        for axis in range(value.ndim):
            if mean.shape[axis] > 1:
                value = np.repeat(value, 2, axis=axis)
        value = np.where(held, mean, value[tuple(slice(0, n) for n in mean.shape)])
    return np.where(known, vol, value.astype(np.float32))


def _convert(raw: np.ndarray, name: str, label: str, path: Path, inp: dict,
             marks: dict | None = None, marks_as_nan: bool = False) -> tuple[np.ndarray, dict]:  # fmt: skip
    """To float32, with the nonfinite policy applied to NaN, Inf and the values ``input.missing_value``
    names; the counts of what was found, and a value that looks like a mark of missing data.

    ``marks``: the marks of missing data the file declares for this array (its reader's
    ``missing_marks``), stored as missing as ``input.missing_value``'s are; where the reader gave
    them back as NaN (``marks_as_nan``), or a mark is NaN, every NaN of the array is missing."""
    declared = [v for values in (marks or {}).values() for v in values]
    # read back as NaN, the marks are in the file's packed units, not the values': not compared
    compared = [] if marks_as_nan else [v for v in declared if math.isfinite(v)]
    absent = _missing(raw, missing_values(inp) + compared)
    if declared and (marks_as_nan or any(math.isnan(v) for v in declared)) and raw.dtype.kind == "f":
        at_nan = np.isnan(raw)
        if at_nan.any():
            absent = at_nan if absent is None else absent | at_nan
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is counted and refused below
        vol = raw.astype(np.float32, copy=False)
    counts = {"nan": 0, "posinf": 0, "neginf": 0, "rounded": 0, "max_abs_rounding": 0.0,
              "missing": 0 if absent is None else int(absent.sum())}  # fmt: skip
    if raw.dtype != np.float32:
        held = raw if absent is None else raw[~absent]  # a missing value's rounding is not the data's
        counts["rounded"], counts["max_abs_rounding"] = _rounding(held, vol if absent is None else vol[~absent])
        if counts["rounded"]:
            finite_raw = held[np.isfinite(held)] if np.issubdtype(raw.dtype, np.floating) else held
            largest = float(np.max(np.abs(finite_raw.astype(np.float64)))) if finite_raw.size else 0.0
            if counts["max_abs_rounding"] > ROUNDING_TOLERANCE * largest:
                raise CvrError(
                    f"{path}: variable {name} at timestep {label} has values that float32 cannot hold: rounding "
                    f"moves them by up to {counts['max_abs_rounding']:.3g}, against a largest magnitude of "
                    f"{largest:.3g} (float32's smallest normal number is {np.finfo(np.float32).tiny:.3g}); "
                    "rescale the data before ingest."
                )
    if absent is not None:  # missing, as NaN is, from here on (a copy: vol may be the file's own array)
        vol = np.where(absent, np.float32(np.nan), vol)
    finite = np.isfinite(vol)
    if finite.all():
        counts["suspect"] = suspected_missing(vol)
        return vol, counts
    nan, pos, neg = np.isnan(raw), np.isposinf(raw), np.isneginf(raw)
    if absent is not None:  # a NaN the file declares missing is counted as missing, not as NaN
        counts.update(nan=int((nan & ~absent).sum()))
        nan = nan | absent
    else:
        counts.update(nan=int(nan.sum()))
    counts.update(posinf=int(pos.sum()), neginf=int(neg.sum()))
    overflow = int((~finite).sum()) - counts["nan"] - counts["missing"] - counts["posinf"] - counts["neginf"]
    if overflow:
        big = float(np.max(np.abs(raw[np.isfinite(raw)])))
        raise CvrError(f"{path}: variable {name} at timestep {label} has {overflow} values beyond the float32 "
                       f"range (largest magnitude {big:.6g}); rescale the data before ingest.")  # fmt: skip
    if inp["nonfinite"] == "error" and counts["nan"] + counts["posinf"] + counts["neginf"]:
        raise CvrError(
            f"{path}: variable {name} at timestep {label} has {counts['nan']} NaN, {counts['posinf']} +Inf and "
            f"{counts['neginf']} -Inf values; clean the data or set input.nonfinite: fill."
        )
    mask = np.zeros(vol.shape, np.uint8)
    mask[nan] = MASK_CODES["nan"]
    mask[pos] = MASK_CODES["posinf"]
    mask[neg] = MASK_CODES["neginf"]
    vol = filled(vol, finite) if inp["fill_value"] == "auto" else np.where(finite, vol, np.float32(inp["fill_value"]))
    counts["mask"] = mask
    counts["suspect"] = suspected_missing(vol, finite)
    return vol, counts


@writes_stores
def _raw_attrs(config: dict, p, inp: dict, results: list[dict], chunks, shards, metadata: dict,
               marks: dict | None = None) -> dict:  # fmt: skip
    """raw.zarr's root attrs: what was read from where, and what converting it to float32 did."""
    counts = np.concatenate([r["counts"] for r in results]).sum(axis=0)
    moved = np.concatenate([r["moved"] for r in results]).max(axis=0)
    hashes = {f: h for r in results for f, h in r["hashes"].items()}
    fill = _masked(inp, marks)
    return {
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
        "missing_value": missing_values(inp),
        "declared_missing": _declared_by_variable(p, marks or {}),
        "suspected_missing_value": _suspects(p.names, results),
        "fill_value": None if not fill else "auto" if inp["fill_value"] == "auto" else float(inp["fill_value"]),
        "nonfinite_and_rounded": {
            n: {**dict(zip(("nan", "posinf", "neginf", "rounded", "missing"), map(int, counts[j]), strict=True)),
                "max_abs_rounding": float(moved[j])}
            for j, n in enumerate(p.names)
        },
        "chunks": list(chunks),
        "shards": list(shards) if shards else None,
        "metadata": metadata,
    }


def ingest(config: dict, out: str | Path) -> Path:
    """Read the timesteps named by the config into the Zarr store ``out``."""
    inp = input_section(config)
    p = _Planner(inp).plan()
    metadata = gather(p, inp)  # headers alone, before anything is written
    out = claim(out, "raw", p.files)
    t, k, (z, y, x) = p.t, p.k, p.shape
    chunks, shards, block = _store_layout(config, t, k, p.shape)
    marks = declared_marks(p)
    fill = _masked(inp, marks)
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

        write = _BlockWriter(p, inp, data, mask, block, first_use, marks)
        results = map_timesteps(write, range(-(-t // block)), config, desc="ingest")
        attrs = _raw_attrs(config, p, inp, results, chunks, shards, metadata, marks)
        held = any(c["missing"] for c in attrs["nonfinite_and_rounded"].values())
        if mask is not None and not _masked(inp) and not held:  # a mask for the files' declared marks alone,
            del group["mask"]  # and none held (xarray gives every float variable a NaN fill): no mask
            attrs["fill_value"] = None
        _log_declared(attrs)
        _warn_suspects(attrs["suspected_missing_value"])
        group.attrs.update(attrs)
        seal(tmp)
        consolidate(tmp)
    log.info("wrote %s: %d timesteps x %d variables x %s voxels", out, t, k, p.shape)
    return out


def _masked(inp: dict, marks: dict | None = None) -> bool:
    """Whether raw.zarr has a mask of the voxels the source had no value at: under nonfinite fill,
    or where input.missing_value or the files (``marks``: :func:`declared_marks`) name marks of
    missing data (stored as missing whatever nonfinite says)."""
    return inp["nonfinite"] == "fill" or bool(missing_values(inp)) or any((marks or {}).values())


def declared_marks(p) -> dict:
    """Every array ingest reads (by (path, key)): the marks of missing data its file declares
    (the reader's ``missing_marks``: NetCDF's _FillValue and missing_value), read from the
    headers once, before anything is written."""
    out: dict = {}
    for row in p.entries:
        for e in row:
            if (e.path, e.key) not in out:
                out[e.path, e.key] = p.reader.missing_marks(e.path, e.key)
    return out


def _declared_by_variable(p, marks: dict) -> dict:
    """raw.zarr's attrs ``declared_missing``: per variable whose files declare marks of missing
    data, the first file's declaration ({attribute: [values]}, NaN as "NaN": JSON has none)."""
    out: dict = {}
    for row in p.entries:
        for name, e in zip(p.names, row, strict=True):
            found = marks.get((e.path, e.key)) or {}
            if found and name not in out:
                out[name] = {a: [v if math.isfinite(v) else "NaN" for v in values] for a, values in found.items()}
    return out


def _log_declared(attrs: dict) -> None:
    """What ingest stored as missing because the files declare it so, per variable."""
    counts = attrs["nonfinite_and_rounded"]
    for name, found in attrs["declared_missing"].items():
        if not counts[name]["missing"]:  # declared, none held (xarray gives every float variable a NaN fill)
            continue
        log.info("ingest: variable %s: %d voxels stored as missing (the files' %s), decoded as NaN", name,
                 counts[name]["missing"], declared_phrase(found))  # fmt: skip


def _suspects(names: list[str], results: list[dict]) -> dict:
    """Per variable, the first value found that looks like a mark of missing data (in the
    timesteps' order): raw.zarr's attrs ``suspected_missing_value``."""
    out: dict = {}
    for r in results:
        for j, (value, voxels, least, largest, label, path) in sorted(r.get("suspects", {}).items()):
            out.setdefault(names[j], {"value": value, "voxels": voxels, "timestep": label, "file": path,
                                      "other_values": [least, largest]})  # fmt: skip
    return out


def _warn_suspects(found: dict) -> None:
    """Ingest's warning of each value :func:`_suspects` found, with the key that handles it."""
    for name, s in found.items():
        log.warning("ingest: variable %s holds %g in %d voxels of timestep %s (%s), far beyond its other values "
                    "(%g .. %g): if it marks missing data, set input.missing_value: %g; "
                    "as data it sets the range that every error bound and PSNR is measured against", name,
                    s["value"], s["voxels"], s["timestep"], s["file"], *s["other_values"], s["value"])  # fmt: skip


class _BlockWriter:
    """Writes block ``b`` of the timesteps (``block`` of them) of every variable into the arrays."""

    def __init__(self, p, inp: dict, data, mask, block: int, first_use: dict, marks: dict | None = None):
        self.p, self.inp, self.data, self.mask, self.block, self.first_use = p, inp, data, mask, block, first_use
        self.marks = marks or {}

    def __call__(self, b: int) -> dict:
        """Timesteps [t0, t1) of every variable: whole chunks (or shards), one Zarr write."""
        p, k = self.p, self.p.k
        t0, t1 = b * self.block, min((b + 1) * self.block, p.t)
        counts = np.zeros((t1 - t0, k, 5), np.int64)
        suspects: dict = {}  # variable: (value, voxels, least, largest, timestep, file), the first found
        moved = np.zeros((t1 - t0, k), np.float64)
        region = np.empty((t1 - t0, k, *p.shape), np.float32)
        region_mask = np.zeros(region.shape, np.uint8) if self.mask is not None else None
        for i in range(t0, t1):
            for j in range(k):
                e = p.entries[i][j]
                vol, c = _convert(read_volume(p, e), p.names[j], p.labels[i], e.path, self.inp,
                                  self.marks.get((e.path, e.key)), p.reader.marks_read_as_nan)  # fmt: skip
                region[i - t0, j] = vol
                counts[i - t0, j] = [c["nan"], c["posinf"], c["neginf"], c["rounded"], c["missing"]]
                if c.get("suspect") is not None and j not in suspects:
                    suspects[j] = (*c["suspect"], p.labels[i], str(e.path))
                moved[i - t0, j] = c["max_abs_rounding"]
                if "mask" in c:
                    region_mask[i - t0, j] = c["mask"]
        self.data[t0:t1] = region  # Zarr encodes and writes the chunks concurrently
        if self.mask is not None:
            self.mask[t0:t1] = region_mask
        hashes = {str(f): sha256(f) for f, blk in self.first_use.items() if blk == b}
        return {"counts": counts, "moved": moved, "hashes": hashes, "suspects": suspects}
