"""``latent.zarr``, written by ``cvr encode``: the container every store codec's store is.

This module owns what every store shares, whichever codec wrote it: the format version and
its rules (which versions are read, which must be sealed and how), the root attrs
(:func:`store_attrs`: shape, variables, timesteps, normalisation, the error bound, the byte
accounting, the codec's name and how it was chosen), the non-finite ``mask``, and
:class:`LatentStore`, the base of every codec's reader: ``LatentStore(path)`` opens any store,
checks it as a container, and hands back the reader of its codec through the registry
(:mod:`cvr.codecs.abc`). What each codec stores beside, and how it decodes, is in its package:
``cvr/codecs/autoencoder/`` (latents and the decoder's weights), ``cvr/codecs/corrected_sz3/``
(SZ3's streams and the correction's weights). docs/formats.md is the spec.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cvr import __version__, error_bound
from cvr.errors import CvrError, StoreError, StoreNotFoundError
from cvr.formats.raw import MASK_CODES
from cvr.formats.stats import to_unit, unit_to_original
from cvr.integrity import (
    array_members,
    check_seal,
    open_group,
    read,
    read_tables,
    seal_version,
    sealed_chunks,
)

log = logging.getLogger("cvr")

FORMAT_VERSION = 13


# 1: float32 latents only; 2: no checksums; 3: a CRC-32C on every chunk; 4: the metadata sealed
# (integrity.seal) and the source's NaN/Inf positions kept (``mask``); 5: the codec named in the
# attrs (``codec``), and stores of SZ3 with a learned correction (:class:`CorrectedSZ3Store`);
# 6: a corrected-SZ3 store says per stream whether the correction is added (``CORRECTED_ARRAY``);
# 7: sealed at version 2 (every codec's configuration and every chunk's SHA-256: a chunk
# moved, swapped or rewritten is refused), which a store of format 7 on must carry; 8: a
# corrected store codes each stream with its own base codec, SZ3, SPERR or ZFP (``BASE_ARRAY``);
# 9: a corrected store's stream may be coded from the timesteps before it (cvr.codecs.temporal);
# 10: each stream is a float32 array of its slab whose codec (cvr.codecs.zarr_codec) names its
# base, so that a plain Zarr reader decodes it (before: the stream's bytes as a uint8 array)
# 11: a predicted stream may move its history first, whole voxels a timestep (array
# stream_motion: a front that travels is predicted where it has gone); 12: a group of timesteps
# is coded in a pyramid, a stream predicted from the coded timesteps nearest it on either side
# (array stream_refs: its references); 13: a group may also refer to the next group's keyframe
# (an open group, its timesteps coded between two keyframes: cvr.codecs.temporal.open_coding_order)
READABLE_VERSIONS = (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13)

#: the first format whose stores are sealed (4), and whose seal binds every chunk (7)
SEALED_FROM, CHUNKS_SEALED_FROM = 4, 7

#: what a store written before seals (formats 1 to 3) could hold: one that holds more claims an
#: old format falsely (its seal removed), and is refused
UNSEALED_ATTRS = {"bytes", "cvr_version", "error_bound", "format", "format_version", "model", "normalisation",
                  "padding", "quantization", "shape", "slice_axis", "spacing", "timesteps", "timing", "training",
                  "variables"}  # fmt: skip
#: (formats 1 to 3 were all the autoencoder's: its reader's ARRAYS are what such a store holds)



LATENT_DIMENSIONS = ("time", "variable", "z", "channel", "latent_y", "latent_x")


JOINT_DIMENSIONS = ("time", "variable_group", "z", "channel", "latent_y", "latent_x")


def byte_accounting(shape, latent_shape, decoder_parameters: int, stored_latent_bytes: int,
                    quantized: bool = False, weight_bytes: int = 4) -> dict:  # fmt: skip
    """Sizes against the raw float32 volume, with and without the decoder's weights.

    Float32 latents count 4 bytes a value, as the paper; quantized latents count the bytes
    their zstd-coded chunks take in the store.
    """
    raw_bytes = int(np.prod(shape)) * 4
    float32_bytes = int(np.prod(latent_shape)) * 4
    latent_bytes = stored_latent_bytes if quantized else float32_bytes
    decoder_bytes = decoder_parameters * weight_bytes
    return {
        "raw_bytes": raw_bytes,
        "latent_values": int(np.prod(latent_shape)),
        "latent_format": "quantized" if quantized else "float32",
        "latent_bytes": latent_bytes,
        "float32_latent_bytes": float32_bytes,
        "decoder_parameters": decoder_parameters,
        "decoder_bytes": decoder_bytes,
        "total_bytes": latent_bytes + decoder_bytes,
        "ratio_without_decoder": raw_bytes / latent_bytes,
        "ratio_with_decoder": raw_bytes / (latent_bytes + decoder_bytes),
        "latent_stored_bytes": stored_latent_bytes,
        "note": "quantized: latent_bytes are the zstd-coded chunks on disk; float32: 4 bytes a value, as "
        "the paper (latent_stored_bytes is then what zstd makes of them)",
    }


def _bound_attrs(bound: dict) -> dict:
    return {
        "mode": bound["mode"],
        "max_abs_error": bound["max_abs_error"],
        "per_variable": [float(b) for b in bound["per_variable"]],
        "requested_per_variable": [float(b) for b in bound["requested_per_variable"]],
        "source_rounding": [float(r) for r in bound["source_rounding"]],
        "margin": error_bound.MARGIN,
        "outliers": bound["outliers"],
        "verified": True,
        "note": "every value was checked within per_variable x (1 - margin) of raw.zarr before "
        "writing; per_variable is the requested bound less source_rounding, the most float32 "
        "rounding moved a value of the source files, so the requested bound holds against them",
    }


def _nonfinite_attrs(raw_attrs: dict) -> dict:
    missing = list(raw_attrs.get("missing_value") or [])  # the source's marks of missing data: NaN's code
    declared = dict(raw_attrs.get("declared_missing") or {})  # the files' own (NetCDF's _FillValue)
    out = {
        "mask": "mask",
        "codes": MASK_CODES,
        "fill_value": raw_attrs.get("fill_value"),
        "note": "mask marks where the source had NaN or Inf" + (", or a value of missing_value (marked as NaN)"
                                                                 if missing else "") +
        (", or a mark of missing data its files declare (declared_missing, marked as NaN)" if declared else "") +
        "; decoding puts them back there (cvr decode --fill gives fill_value's decoded stand-in instead)",
    }  # fmt: skip
    if missing:
        out["missing_value"] = missing
    if declared:
        out["declared_missing"] = declared
    return out


def store_attrs(*, model: dict | None, training: dict, raw_attrs: dict, shape, pad, stats: dict, span,
                accounting: dict, rate: dict | None, bound: dict | None, masked: bool, timing: dict,
                codec: dict) -> dict:  # fmt: skip
    """The root attrs of a complete store: written here, read by :class:`LatentStore`.

    ``codec``: its ``name`` (autoencoder or corrected-sz3), its label, and what a corrected-SZ3
    store needs to decode (SZ3's bound per variable, the slab size, the network's shape), with
    how the encoder chose it (``choice``). ``model`` is the autoencoder's config (None without one).

    ``bound``: in error-bounded mode, the mode, the requested bound, and per variable the
    bound held against raw.zarr, the one requested and the source's float32 rounding.
    """
    t, k, z, y, x = shape
    provenance = {"source_files": raw_attrs.get("source_files", []), "reader": raw_attrs.get("reader")}
    if raw_attrs.get("suspected_missing_value"):  # values ingest took for marks of missing data, not named
        provenance["suspected_missing_value"] = raw_attrs["suspected_missing_value"]
    return {
        "cvr_output": "latent",
        "format": "cvr-latent",
        "format_version": FORMAT_VERSION,
        "cvr_version": __version__,
        "codec": codec,
        "model": model,
        "training": training,
        "variables": raw_attrs["variables"],
        "timesteps": raw_attrs["timesteps"],
        "spacing": raw_attrs.get("spacing", [1.0, 1.0, 1.0]),
        "metadata": raw_attrs.get("metadata"),  # cvr.metadata: units, coordinates, times of the source
        "provenance": provenance,
        "shape": [t, k, z, y, x],
        "padding": None if pad is None else {"y": [0, pad[0]], "x": [0, pad[1]]},
        "slice_axis": "z",
        "normalisation": {
            "min": [v["min"] for v in stats["variables"]],
            "max": [v["max"] for v in stats["variables"]],
            "span_used": [float(s) for s in span],
        },
        "bytes": accounting,
        "quantization": rate,
        "error_bound": None if bound is None else _bound_attrs(bound),
        "nonfinite": None if not masked else _nonfinite_attrs(raw_attrs),
        "timing": {**timing, "note": "wall time of reading, normalising, encoding and writing every slice"},
    }


_WARNED: set[str] = set()


def _warn_once(path: Path, version: int) -> None:
    """Say, once per store and process, that an older store's chunks cannot be checked for place."""
    if str(path) not in _WARNED:
        _WARNED.add(str(path))
        log.warning("%s: a store of format %d: its chunks are checked against their CRC-32C but not bound to their "
                    "place (format %d on); encode it again to have that checked", path, version, CHUNKS_SEALED_FROM)


def _codec_of(attrs: dict) -> str:
    return (attrs.get("codec") or {}).get("name", AUTOENCODER_CODEC)


def _reader_of_codec(name: str) -> type:
    from cvr.codecs.abc import reader_of

    return reader_of(name)


def _reader_of(path) -> tuple[type, object]:
    """The reader class of the store's codec, through the registry (:mod:`cvr.codecs.abc`), and
    the group opened to read it (None where it would not open); the container's own class where
    the store cannot say (its reader then says what is wrong, in one sentence)."""
    from cvr.codecs.abc import reader_of

    try:
        group = open_group(Path(path), check=False)
        name = _codec_of(group.attrs.asdict())
    except Exception:  # whatever is wrong with it, __init__ says in one sentence
        return LatentStore, None
    reader = reader_of(name) if isinstance(name, str) else None
    return (reader if reader is not None else LatentStore), group


AUTOENCODER_CODEC = "autoencoder"
AUTOENCODER_LABEL = "CNN autoencoder"


class LatentStore:
    """Read access to latent.zarr: decode slices, volumes or timesteps on the fly.

    ``LatentStore(path)`` opens any store cvr writes: an autoencoder's (this class), or one
    of SZ3 with a learned correction (a :class:`CorrectedSZ3Store` comes back).
    """

    #: the row name and label of this store's codec in the metrics (each codec's reader sets them)
    method: str = ""
    label: str = ""
    #: the arrays and groups (ending in /) a store of the codec holds beside the container's mask
    ARRAYS: tuple[str, ...] = ()

    def __new__(cls, path: str | Path | None = None, *args, **kwargs):
        group = None
        if cls is LatentStore and path is not None:  # (None: unpickled, on a Dask worker)
            cls, group = _reader_of(path)
        store = super().__new__(cls)
        # the group opened to choose the class, which _open takes rather than open it again (a
        # store's root metadata, every array's copied into it, read and parsed once: 4 ms of a
        # 25 ms open of a six-timestep store on a 2-core AMD EPYC)
        store._opened = (Path(path), group) if group is not None else None
        return store

    def _open(self, path, nonfinite: str) -> dict:
        """The checks every store's reader makes first: there, cvr's, a version it reads, sealed."""
        self.path = Path(path)
        if nonfinite not in ("restore", "fill"):
            raise CvrError(f"nonfinite must be restore or fill, got {nonfinite!r}.")
        self.restore = nonfinite == "restore"
        if not self.path.exists():
            raise StoreNotFoundError(f"{self.path}: latent store not found; run `cvr encode` first.")
        opened, self._opened = getattr(self, "_opened", None), None
        same = opened is not None and opened[0] == self.path
        self.group = opened[1] if same else open_group(self.path, check=False)  # the version first: a newer
        # format is named as such
        attrs = self.group.attrs.asdict()
        if attrs.get("format") != "cvr-latent":
            raise StoreError(f"{self.path}: not a cvr latent store (no cvr-latent format attribute).")
        if attrs.get("format_version") not in READABLE_VERSIONS:
            raise StoreError(
                f"{self.path}: latent format version {attrs.get('format_version')} is not "
                f"supported by cvr {__version__} (it reads versions {', '.join(map(str, READABLE_VERSIONS))})."
            )
        version = attrs["format_version"]
        check_seal(self.group, str(self.path), required=version >= SEALED_FROM,
                   min_version=2 if version >= CHUNKS_SEALED_FROM else 1)  # fmt: skip
        if version < SEALED_FROM and seal_version(self.group) == 0:
            self._check_unsealed_layout(attrs)
        self.sealed = sealed_chunks(self.group)
        if self.sealed is None:
            _warn_once(self.path, version)
        self.attrs = attrs
        self._recent: dict[str, tuple] = {}
        return attrs

    def _check_unsealed_layout(self, attrs: dict) -> None:
        """A store of a format before seals holds only what such a store held, else it is a newer
        store whose seal was removed and its version lowered."""
        extra = sorted(set(attrs) - UNSEALED_ATTRS)
        owned = _reader_of_codec(AUTOENCODER_CODEC).ARRAYS
        arrays = sorted(n for n, _ in array_members(self.group) if not any(n == a.rstrip("/") or n.startswith(a)
                                                                            for a in owned))  # fmt: skip
        if extra or arrays:
            what = f"attribute {extra[0]!r}" if extra else f"member {arrays[0]}"
            raise StoreError(f"{self.path}: claims format {attrs['format_version']}, which was written without a seal, "
                             f"but holds {what}, which that format never had; the store was altered.")  # fmt: skip

    def __init__(self, path: str | Path, device: str = "auto", precision: str | None = None,
                 nonfinite: str = "restore"):  # fmt: skip
        """A store whose codec no registered reader decodes (each codec's reader is a subclass)."""
        attrs = self._open(path, nonfinite)
        raise StoreError(f"{self.path}: its codec {_codec_of(attrs)!r} is not one cvr {__version__} reads.")

    def _read_layout(self, attrs: dict) -> None:
        """Shape, variables, timesteps, normalisation, error bounds and the non-finite mask's
        presence, as every codec's store has them, checked."""
        self.shape = tuple(int(n) for n in attrs["shape"])
        if len(self.shape) != 5 or min(self.shape) < 1:
            raise StoreError(f"{self.path}: attribute shape {list(self.shape)} is not five positive sizes "
                             "(T, K, Z, Y, X).")  # fmt: skip
        t, k = self.shape[:2]
        self.variables = [str(v) for v in attrs["variables"]]
        self.timesteps = list(attrs["timesteps"])
        if len(self.variables) != k or len(self.timesteps) != t:
            raise StoreError(f"{self.path}: the attributes name {len(self.variables)} variables and "
                             f"{len(self.timesteps)} timesteps, the shape {k} and {t}.")  # fmt: skip
        norm = attrs["normalisation"]
        self.vmin, self.vmax, self.span = (self._per_variable(norm[key], f"normalisation.{key}", np.float32)
                                           for key in ("min", "max", "span_used"))  # fmt: skip
        eb = attrs.get("error_bound")
        self.bounds = None if not eb else self._per_variable(eb["per_variable"], "error_bound.per_variable", np.float64)
        self.masked = bool(attrs.get("nonfinite"))
        self.metadata = self._metadata(attrs.get("metadata"))

    def _metadata(self, meta) -> dict:
        """The source's attrs, coordinates and times (:mod:`cvr.metadata`; {} in stores before
        them), their sizes checked against the shape."""
        if meta is None:
            return {}
        t, _, *zyx = self.shape
        ok = isinstance(meta, dict) and all(isinstance(meta.get(key, {}), dict) for key in ("global", "variables",
                                                                                               "coords"))  # fmt: skip
        time = meta.get("time") if ok else None
        if ok and time is not None:
            ok = isinstance(time, dict) and isinstance(time.get("values"), list) and len(time["values"]) == t
        if ok:
            for axis, c in meta.get("coords", {}).items():
                ok = ok and axis in "zyx" and len(axis) == 1 and isinstance(c, dict) \
                    and len(c.get("values") or []) == zyx["zyx".index(axis)]
        if not ok:
            raise StoreError(f"{self.path}: attribute metadata does not match the store's shape {list(self.shape)}; "
                             "the store is damaged.")  # fmt: skip
        return meta

    def _check_shapes(self, wanted: dict[str, tuple[tuple, np.dtype]]) -> None:
        """Each array ``name`` of ``wanted`` present, of its (shape, dtype); else the store is damaged."""
        for name, (shape, dtype) in wanted.items():
            if name not in self.group:
                raise StoreError(f"{self.path}: array {name} is missing; the store is damaged.")
            array = self.group[name]
            if tuple(array.shape) != tuple(shape) or array.dtype != dtype:
                raise StoreError(f"{self.path}: array {name} is {array.dtype} {tuple(array.shape)}, the attrs need "
                                 f"{dtype} {tuple(shape)}; the store is damaged.")  # fmt: skip

    def _per_variable(self, values, name: str, dtype) -> np.ndarray:
        out = np.array(values, dtype=dtype)
        if out.shape != (self.shape[1],) or not np.isfinite(out).all():
            raise StoreError(f"{self.path}: attribute {name} is not {self.shape[1]} finite numbers.")
        return out

    @property
    def bytes(self) -> dict:
        return self.attrs["bytes"]

    def _read_weights(self, name: str, wanted: dict) -> dict[str, np.ndarray]:
        """The float32 values of a network's weights in the store's group ``name`` (``decoder``,
        ``correction``: the network's name too, in the sentence for what is wrong), each of
        ``wanted`` (a state dict: each weight's name and a tensor of the shape the network needs),
        their metadata read in one call and their chunks in one round trip (:func:`read_tables`)."""
        if name not in self.group:
            raise StoreError(f"{self.path}: the {name}'s weights (group {name}) are missing; the store is damaged.")
        weights = dict(self.group[name].arrays())
        for key, tensor in wanted.items():
            if key not in weights:
                raise StoreError(f"{self.path}: {name} weight {key} is missing; the store is damaged.")
            if tuple(weights[key].shape) != tuple(tensor.shape):
                raise StoreError(f"{self.path}: {name} weight {key} has shape {tuple(weights[key].shape)}, the "
                                 f"{name} needs {tuple(tensor.shape)}; the store is damaged.")  # fmt: skip
        out = {}
        for key, values in zip(wanted, read_tables([weights[k] for k in wanted], str(self.path), self.sealed),
                               strict=True):  # fmt: skip
            if not np.isfinite(values).all():
                raise StoreError(f"{self.path}: {name} weight {key} holds non-finite values; the store is damaged.")
            out[key] = values.astype(np.float32)
        return out

    def check_tables(self) -> None:
        """Read and check what decoding reads lazily of the whole store (a codec's reader says what)."""

    def close(self) -> None:
        """Let go of what the reader holds beyond the arrays (a codec's reader says what)."""

    def settings(self) -> dict:
        """What ``cvr info`` says of the codec's settings."""
        return {}

    def codec_line(self) -> str:
        """The report's line on the codec."""
        return self.label

    def variable_index(self, variable: int | str) -> int:
        if isinstance(variable, int) or str(variable).lstrip("-").isdigit():
            i = int(variable)
            if not -len(self.variables) <= i < len(self.variables):
                raise CvrError(f"{self.path}: variable index {i} is out of range.")
            return i % len(self.variables)
        if variable not in self.variables:
            raise CvrError(f"{self.path}: no variable {variable!r}; it has {', '.join(self.variables)}.")
        return self.variables.index(variable)

    def timestep_index(self, t: int) -> int:
        if not -self.shape[0] <= t < self.shape[0]:
            raise CvrError(f"{self.path}: timestep {t} is outside 0..{self.shape[0] - 1}.")
        return t % self.shape[0]

    def _chunk(self, name: str, key: tuple[int, int], load):
        """The last chunk read of an array, kept: slice-by-slice reads of one (t, k), as the
        progressive and reduced-resolution decodes make, read and decompress it once."""
        cached = self._recent.get(name)
        if cached is None or cached[0] != key:
            cached = (key, load())
            self._recent[name] = cached  # one assignment: threads decoding other volumes only miss
        return cached[1]

    def _restore(self, t: int, k: int, volume: np.ndarray) -> np.ndarray:
        """NaN, +Inf and -Inf put back where the source had them."""
        codes = self._mask_codes(t, k)
        if codes.any():
            for name, value in (("nan", np.nan), ("posinf", np.inf), ("neginf", -np.inf)):
                volume[codes == MASK_CODES[name]] = value
        return volume

    def _in_units(self, t: int, k: int, orig: np.ndarray, units: str) -> np.ndarray:
        """A decoded (Z, Y, X) volume in original units to ``units``: [0, 1], or original units with
        NaN and Inf put back where the source had them (where the store restores them)."""
        if units == "unit":
            return to_unit(orig, self.vmin[k], self.span[k])
        if self.mask is not None and self.restore:
            orig = self._restore(t, k, orig)
        return orig

    def _mask_codes(self, t: int, k: int) -> np.ndarray:
        return read(self.mask, (t, k, 0, 0, 0), (t, k), str(self.path), self.sealed)

    def restore_slices(self, t: int, k: int, z: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Slices ``z`` of (t, k) in original units with NaN and Inf put back (where the store
        restores them): what decode_volume gives of those slices."""
        if self.mask is None or not self.restore:
            return values
        codes = self._chunk("mask", (t, k), lambda: self._mask_codes(t, k))[z]
        for name, value in (("nan", np.nan), ("posinf", np.inf), ("neginf", -np.inf)):
            values[codes == MASK_CODES[name]] = value
        return values

    def decode_progressive(self, t: int, k: int, strides=(8, 4, 2, 1), units: str = "unit"):
        """Yield (stride, volume) passes: every stride-th z-slice decoded, the rest linear between.

        Each pass decodes only the slices the passes before it lacked, so the last (stride 1)
        is the full decode, value for value. The one (Z, Y, X) buffer is refined in place
        and yielded each time: copy it to keep a pass.
        """
        t, k = self.timestep_index(t), self.variable_index(k)
        z = self.shape[2]
        volume = np.empty(self.shape[2:], dtype=np.float32)
        known = np.zeros(z, dtype=bool)
        for stride in sorted({max(1, int(s)) for s in strides}, reverse=True):
            wanted = np.zeros(z, dtype=bool)
            wanted[::stride] = True
            wanted[-1] = True  # the last slice too, so that nothing is extrapolated
            new = np.flatnonzero(wanted & ~known)
            for i in range(0, new.size, 16):
                volume[new[i : i + 16]] = self.decode_slices(t, k, new[i : i + 16])
            known |= wanted
            have = np.flatnonzero(known)
            missing = np.flatnonzero(~known)
            if missing.size:  # linear along z between the nearest decoded slices
                hi = have[np.searchsorted(have, missing)]
                lo = have[np.searchsorted(have, missing) - 1]
                w = ((missing - lo) / (hi - lo)).astype(np.float32)[:, None, None]
                volume[missing] = (1 - w) * volume[lo] + w * volume[hi]
            if units == "unit":
                yield stride, volume
            else:
                yield stride, unit_to_original(volume, self.vmin[k], self.vmax[k], self.span[k])

    def decode_at(self, t: int, k: int, factor: int, units: str = "unit") -> np.ndarray:
        """The volume at 1/factor resolution (the paper's Fig. 4): every factor-th z-slice,
        each decoded at full resolution and averaged over factor x factor blocks in y and x.

        Only 1/factor of the slices are decoded; memory beyond the result is the decoder's
        work on one slice. Its voxels are ``factor`` times the store's spacing.
        """
        t, k = self.timestep_index(t), self.variable_index(k)
        z, y, x = self.shape[2:]
        f = max(1, int(factor))
        idx = np.arange(0, z, f)
        ny, nx = -(-y // f), -(-x // f)
        out = np.empty((idx.size, ny, nx), dtype=np.float32)
        for j, zi in enumerate(idx):
            unit = self.decode_slices(t, k, [int(zi)])[0]
            padded = np.pad(unit, ((0, ny * f - y), (0, nx * f - x)), mode="edge")
            out[j] = padded.reshape(ny, f, nx, f).mean(axis=(1, 3))
        if units == "unit":
            return out
        return unit_to_original(out, self.vmin[k], self.vmax[k], self.span[k])

    def decode_timestep(self, t: int, units: str = "original") -> np.ndarray:
        """(K, Z, Y, X) of timestep t, a variable at a time (a codec's reader may do it in one pass)."""
        return np.stack([self.decode_volume(t, k, units) for k in range(self.shape[1])])
