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
import re
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from cvr import __version__
from cvr.errors import CvrError
from cvr.formats.raw import DIMENSIONS, MASK_CODES, RAW_FORMAT_VERSION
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


@writes_stores
def _raw_attrs(config: dict, p, inp: dict, results: list[dict], chunks, shards, metadata: dict) -> dict:
    """raw.zarr's root attrs: what was read from where, and what converting it to float32 did."""
    counts = np.concatenate([r["counts"] for r in results]).sum(axis=0)
    moved = np.concatenate([r["moved"] for r in results]).max(axis=0)
    hashes = {f: h for r in results for f, h in r["hashes"].items()}
    fill = inp["nonfinite"] == "fill"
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
        "fill_value": float(inp["fill_value"]) if fill else None,
        "nonfinite_and_rounded": {
            n: {**dict(zip(("nan", "posinf", "neginf", "rounded"), map(int, counts[j]), strict=True)),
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

        write = _BlockWriter(p, inp, data, mask, block, first_use)
        results = map_timesteps(write, range(-(-t // block)), config, desc="ingest")
        group.attrs.update(_raw_attrs(config, p, inp, results, chunks, shards, metadata))
        seal(tmp)
        consolidate(tmp)
    log.info("wrote %s: %d timesteps x %d variables x %s voxels", out, t, k, p.shape)
    return out


class _BlockWriter:
    """Writes block ``b`` of the timesteps (``block`` of them) of every variable into the arrays."""

    def __init__(self, p, inp: dict, data, mask, block: int, first_use: dict):
        self.p, self.inp, self.data, self.mask, self.block, self.first_use = p, inp, data, mask, block, first_use

    def __call__(self, b: int) -> dict:
        """Timesteps [t0, t1) of every variable: whole chunks (or shards), one Zarr write."""
        p, k = self.p, self.p.k
        t0, t1 = b * self.block, min((b + 1) * self.block, p.t)
        counts = np.zeros((t1 - t0, k, 4), np.int64)
        moved = np.zeros((t1 - t0, k), np.float64)
        region = np.empty((t1 - t0, k, *p.shape), np.float32)
        region_mask = np.zeros(region.shape, np.uint8) if self.mask is not None else None
        for i in range(t0, t1):
            for j in range(k):
                e = p.entries[i][j]
                vol, c = _convert(read_volume(p, e), p.names[j], p.labels[i], e.path, self.inp)
                region[i - t0, j] = vol
                counts[i - t0, j] = [c["nan"], c["posinf"], c["neginf"], c["rounded"]]
                moved[i - t0, j] = c["max_abs_rounding"]
                if "mask" in c:
                    region_mask[i - t0, j] = c["mask"]
        self.data[t0:t1] = region  # Zarr encodes and writes the chunks concurrently
        if self.mask is not None:
            self.mask[t0:t1] = region_mask
        hashes = {str(f): sha256(f) for f, blk in self.first_use.items() if blk == b}
        return {"counts": counts, "moved": moved, "hashes": hashes}
