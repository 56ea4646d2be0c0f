"""``latent.zarr``, written by ``cvr encode``: its format constants and its reader.

``latent.zarr`` is a Zarr v3 group that holds everything decoding needs:

- ``latent``: (T, G, Z, C, h, w), the encoder's output for every z-slice of every group of
  variables and timestep, h = (Y + pad_y) / f and w = (X + pad_x) / f, one chunk per
  (t, g): G = K groups of one variable (the paper's way), or one group of all K when they
  are coded jointly (``model.joint``; the axis is then named ``variable_group``). float32,
  or integers of a quantization step per channel, zstd-coded;
- ``decoder/<parameter>``: the decoder's weights, one array per tensor;
- ``residual`` and ``outliers/`` in error-bounded mode; ``mask`` where the source had NaN/Inf;
- attrs: format version, model config, per-variable min and max (normalisation), the
  original (T, K, Z, Y, X) shape and the padding, the byte accounting, and (format 4)
  the seal over all of them.

Decoding runs slice by slice and needs only this store. docs/formats.md is the spec.
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from cvr import __version__, error_bound
from cvr import quantize as quantize_mod
from cvr.codecs import corrected
from cvr.device import resolve_device, resolve_precision
from cvr.errors import CvrError
from cvr.formats.raw import MASK_CODES
from cvr.formats.stats import to_unit, unit_to_original
from cvr.integrity import (
    array_members,
    check_seal,
    open_group,
    read,
    read_every_chunk,
    read_whole,
    seal_version,
    sealed_chunks,
)
from cvr.models import build_model
from cvr.models.fold import for_inference
from cvr.slices import group_of, groups, padding, predict_slices, predict_volume

log = logging.getLogger("cvr")

FORMAT_VERSION = 7


# 1: float32 latents only; 2: no checksums; 3: a CRC-32C on every chunk; 4: the metadata sealed
# (integrity.seal) and the source's NaN/Inf positions kept (``mask``); 5: the codec named in the
# attrs (``codec``), and stores of SZ3 with a learned correction (:class:`CorrectedSZ3Store`);
# 6: a corrected-SZ3 store says per stream whether the correction is added (``CORRECTED_ARRAY``);
# 7: sealed at version 2 (every codec's configuration and every chunk's SHA-256: a chunk
# moved, swapped or rewritten is refused), which a store of format 7 on must carry
READABLE_VERSIONS = (1, 2, 3, 4, 5, 6, 7)

#: the first format whose stores are sealed (4), and whose seal binds every chunk (7)
SEALED_FROM, CHUNKS_SEALED_FROM = 4, 7

#: what a store written before seals (formats 1 to 3) could hold: one that holds more claims an
#: old format falsely (its seal removed), and is refused
UNSEALED_ATTRS = {"bytes", "cvr_version", "error_bound", "format", "format_version", "model", "normalisation",
                  "padding", "quantization", "shape", "slice_axis", "spacing", "timesteps", "timing", "training",
                  "variables"}  # fmt: skip
UNSEALED_ARRAYS = ("latent", "decoder/", "residual", "outliers/")

#: (T, K, slabs) uint8 of a corrected-SZ3 store (format 6 on): 1 where the correction is added
#: to that stream, 0 where SZ3's values stand alone (format 5: added to every stream)
CORRECTED_ARRAY = "sz3_corrected"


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
        "provenance": {"source_files": raw_attrs.get("source_files", []), "reader": raw_attrs.get("reader")},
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
        "error_bound": None
        if bound is None
        else {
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
        },
        "nonfinite": None
        if not masked
        else {
            "mask": "mask",
            "codes": MASK_CODES,
            "fill_value": raw_attrs.get("fill_value"),
            "note": "mask marks where the source had NaN or Inf; decoding puts them back there "
            "(cvr decode --fill gives fill_value's decoded stand-in instead)",
        },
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


AUTOENCODER_CODEC = "autoencoder"


class LatentStore:
    """Read access to latent.zarr: decode slices, volumes or timesteps on the fly.

    ``LatentStore(path)`` opens any store cvr writes: an autoencoder's (this class), or one
    of SZ3 with a learned correction (a :class:`CorrectedSZ3Store` comes back).
    """

    #: the row name and label of this store's codec in the metrics
    method = AUTOENCODER_CODEC
    label = "CNN autoencoder"

    def __new__(cls, path: str | Path | None = None, *args, **kwargs):
        if cls is LatentStore and path is not None:  # (None: unpickled, on a Dask worker)
            try:
                group = open_group(Path(path), check=False)
                if _codec_of(group.attrs.asdict()) == CORRECTED_CODEC:
                    cls = CorrectedSZ3Store
            except Exception:  # whatever is wrong with it, __init__ says in one sentence
                pass
        return super().__new__(cls)

    def _open(self, path, nonfinite: str) -> dict:
        """The checks every store's reader makes first: there, cvr's, a version it reads, sealed."""
        self.path = Path(path)
        if nonfinite not in ("restore", "fill"):
            raise CvrError(f"nonfinite must be restore or fill, got {nonfinite!r}.")
        self.restore = nonfinite == "restore"
        if not self.path.exists():
            raise CvrError(f"{self.path}: latent store not found; run `cvr encode` first.")
        self.group = open_group(self.path, check=False)  # the version first: a newer format is named as such
        attrs = self.group.attrs.asdict()
        if attrs.get("format") != "cvr-latent":
            raise CvrError(f"{self.path}: not a cvr latent store (no cvr-latent format attribute).")
        if attrs.get("format_version") not in READABLE_VERSIONS:
            raise CvrError(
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
        arrays = sorted(n for n, _ in array_members(self.group) if not any(n == a.rstrip("/") or n.startswith(a)
                                                                            for a in UNSEALED_ARRAYS))  # fmt: skip
        if extra or arrays:
            what = f"attribute {extra[0]!r}" if extra else f"member {arrays[0]}"
            raise CvrError(f"{self.path}: claims format {attrs['format_version']}, which was written without a seal, "
                           f"but holds {what}, which that format never had; the store was altered.")  # fmt: skip

    def __init__(self, path: str | Path, device: str = "auto", precision: str | None = None,
                 nonfinite: str = "restore"):  # fmt: skip
        """``precision``: fp32 (an autoencoder's default), bf16, or auto (bf16 where the device
        has fast bf16, a corrected-SZ3 store's default).

        bf16 decodes the paper's model about 4x faster on a CPU with AMX and cost 0.004 dB
        on the default run; an error-bounded store always decodes in fp32, the precision
        its residuals were computed against.

        ``nonfinite``: where the source had NaN or Inf (a store of data ingested with
        ``input.nonfinite: fill``), ``restore`` puts them back in original units; ``fill``
        gives the decoded stand-in, as metrics and rendering compare and draw.
        """
        attrs = self._open(path, nonfinite)
        precision = precision or "fp32"
        self.device = resolve_device(device)
        try:
            model = self._read_attrs(attrs)
            state = self._check_arrays(model)
        except CvrError:
            raise
        except Exception as e:  # attrs of the wrong shape or type, in a store before seals
            raise CvrError(f"{self.path}: the store's attributes are damaged ({type(e).__name__}: {e}).") from None
        self.autocast = resolve_precision(precision, self.device) if self.bounds is None else torch.float32
        model.decoder.load_state_dict(state)
        # the decoder rewritten for inference (cvr.models.fold), as the encoder judged it
        self.decoder = for_inference(model.decoder.to(self.device).eval())

    def _read_attrs(self, attrs: dict):
        """What decoding needs from the attrs, each checked for type and size; the model."""
        self._read_layout(attrs)
        q = attrs.get("quantization")
        self.steps = None if not q else np.array(q["steps"], dtype=np.float32)
        model = build_model(**attrs["model"])
        self.joint = model.channels > 1
        return model

    def _read_layout(self, attrs: dict) -> None:
        """Shape, variables, timesteps, normalisation, error bounds and the non-finite mask's
        presence, as every codec's store has them, checked."""
        self.shape = tuple(int(n) for n in attrs["shape"])
        if len(self.shape) != 5 or min(self.shape) < 1:
            raise CvrError(f"{self.path}: attribute shape {list(self.shape)} is not five positive sizes "
                           "(T, K, Z, Y, X).")  # fmt: skip
        t, k = self.shape[:2]
        self.variables = [str(v) for v in attrs["variables"]]
        self.timesteps = list(attrs["timesteps"])
        if len(self.variables) != k or len(self.timesteps) != t:
            raise CvrError(f"{self.path}: the attributes name {len(self.variables)} variables and "
                           f"{len(self.timesteps)} timesteps, the shape {k} and {t}.")  # fmt: skip
        norm = attrs["normalisation"]
        self.vmin, self.vmax, self.span = (self._per_variable(norm[key], f"normalisation.{key}", np.float32)
                                           for key in ("min", "max", "span_used"))  # fmt: skip
        eb = attrs.get("error_bound")
        self.bounds = None if not eb else self._per_variable(eb["per_variable"], "error_bound.per_variable", np.float64)
        self.masked = bool(attrs.get("nonfinite"))

    def _check_shapes(self, wanted: dict[str, tuple[tuple, np.dtype]]) -> None:
        """Each array ``name`` of ``wanted`` present, of its (shape, dtype); else the store is damaged."""
        for name, (shape, dtype) in wanted.items():
            if name not in self.group:
                raise CvrError(f"{self.path}: array {name} is missing; the store is damaged.")
            array = self.group[name]
            if tuple(array.shape) != tuple(shape) or array.dtype != dtype:
                raise CvrError(f"{self.path}: array {name} is {array.dtype} {tuple(array.shape)}, the attrs need "
                               f"{dtype} {tuple(shape)}; the store is damaged.")  # fmt: skip

    def _per_variable(self, values, name: str, dtype) -> np.ndarray:
        out = np.array(values, dtype=dtype)
        if out.shape != (self.shape[1],) or not np.isfinite(out).all():
            raise CvrError(f"{self.path}: attribute {name} is not {self.shape[1]} finite numbers.")
        return out

    def _check_arrays(self, model) -> dict:
        """Every array the format requires, with the shape and type the attrs imply; the weights."""
        t, k, z, y, x = self.shape
        f, c = model.downsample, model.latent_channels
        pad = padding(y, x, f)
        n_groups = len(groups(k, self.joint))
        latent_dtype = np.dtype("float32" if self.steps is None else self.attrs["quantization"]["dtype"])
        wanted = {"latent": ((t, n_groups, z, c, (y + pad[0]) // f, (x + pad[1]) // f), latent_dtype)}
        if self.bounds is not None:
            wanted["residual"] = ((t, k, z, y, x), np.dtype("int16"))
        if self.masked:
            wanted["mask"] = ((t, k, z, y, x), np.dtype("uint8"))
        self._check_shapes(wanted)
        self.latent = self.group["latent"]
        self.mask = self.group["mask"] if self.masked else None
        if "decoder" not in self.group:
            raise CvrError(f"{self.path}: the decoder's weights (group decoder) are missing; the store is damaged.")
        weights = self.group["decoder"]
        state = {}
        for name, tensor in model.decoder.state_dict().items():
            if name not in weights:
                raise CvrError(f"{self.path}: decoder weight {name} is missing; the store is damaged.")
            if tuple(weights[name].shape) != tuple(tensor.shape):
                raise CvrError(f"{self.path}: decoder weight {name} has shape {tuple(weights[name].shape)}, the model "
                               f"needs {tuple(tensor.shape)}; the store is damaged.")  # fmt: skip
            values = read(weights[name], (0,) * weights[name].ndim, ..., str(self.path), self.sealed).astype(np.float32)
            if not np.isfinite(values).all():
                raise CvrError(f"{self.path}: decoder weight {name} holds non-finite values; the store is damaged.")
            state[name] = torch.from_numpy(values)
        return state

    @property
    def bytes(self) -> dict:
        return self.attrs["bytes"]

    def check_tables(self) -> None:
        """Read and check what decoding reads lazily of the whole store (nothing, for an autoencoder's)."""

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

    def _precision(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.autocast == torch.bfloat16)

    def _chunk(self, name: str, key: tuple[int, int], load):
        """The last chunk read of an array, kept: slice-by-slice reads of one (t, k), as the
        progressive and reduced-resolution decodes make, read and decompress it once."""
        cached = self._recent.get(name)
        if cached is None or cached[0] != key:
            cached = (key, load())
            self._recent[name] = cached  # one assignment: threads decoding other volumes only miss
        return cached[1]

    def _latents(self, t: int, k: int, z) -> np.ndarray:
        """The latents of the slices z of variable k's group (one decode gives all its variables)."""
        g = group_of(k, self.joint)[0]

        def load():
            codes = read(self.latent, (t, g, 0, 0, 0, 0), (t, g), str(self.path), self.sealed)
            return codes if self.steps is None else quantize_mod.dequantize(codes, self.steps)

        return self._chunk("latent", (t, g), load)[z]

    def _correct(self, t: int, k: int, z: slice | list | np.ndarray, prediction: np.ndarray) -> np.ndarray:
        """Error-bounded stores: the prediction (original units) plus the quantized residual."""

        def load():
            codes = read(self.group["residual"], (t, k, 0, 0, 0), (t, k), str(self.path), self.sealed)
            exact = np.zeros(0, np.float32)
            if f"{t}_{k}" in self.group["outliers"]:
                exact = read(self.group["outliers"][f"{t}_{k}"], (0,), ..., str(self.path), self.sealed)
            # the exact values are in C order over the volume: where each slice's begin
            per_slice = (codes == error_bound.ESCAPE).sum(axis=(1, 2))
            return codes, exact, np.concatenate([[0], np.cumsum(per_slice)])

        codes_all, exact_all, offsets = self._chunk("residual", (t, k), load)
        chosen = np.arange(codes_all.shape[0])[z]
        exact = (np.concatenate([exact_all[offsets[i] : offsets[i + 1]] for i in chosen]) if exact_all.size
                 else exact_all)  # fmt: skip
        return error_bound.reconstruct(prediction, codes_all[z], error_bound.step_of(float(self.bounds[k])), exact)

    def decode_slices(self, t: int, k: int, z: slice | list | np.ndarray) -> np.ndarray:
        """Slices ``z`` of variable k at timestep t as (n, Y, X) in [0, 1]."""
        _, _, _, y, x = self.shape
        with self._precision():
            unit = predict_slices(self.decoder, self._latents(t, k, z), self.device, y, x)
        unit = unit[:, group_of(k, self.joint)[1]]
        if self.bounds is None:
            return unit
        orig = self._correct(t, k, z, unit_to_original(unit, self.vmin[k], self.vmax[k], self.span[k]))
        return to_unit(orig, self.vmin[k], self.span[k])

    def decode_volume(self, t: int, k: int, units: str = "original", batch: int = 16) -> np.ndarray:
        """The (Z, Y, X) volume of variable k at timestep t, decoded ``batch`` slices at a time."""
        t, k = self.timestep_index(t), self.variable_index(k)
        y, x = self.shape[3:]
        with self._precision():
            unit = predict_volume(self.decoder, self._latents(t, k, slice(None)), self.device, y, x, batch,
                                  channel=group_of(k, self.joint)[1])  # fmt: skip
        return self._finish(t, k, unit, units)

    def _finish(self, t: int, k: int, unit: np.ndarray, units: str) -> np.ndarray:
        """A decoded (Z, Y, X) volume in [0, 1] to ``units``, its residual added where bounded."""
        if self.bounds is None and units == "unit":
            return unit
        orig = unit_to_original(unit, self.vmin[k], self.vmax[k], self.span[k])
        if self.bounds is not None:
            orig = self._correct(t, k, slice(None), orig)
            if units == "unit":
                return to_unit(orig, self.vmin[k], self.span[k])
        if self.mask is not None and self.restore:
            orig = self._restore(t, k, orig)
        return orig

    def _restore(self, t: int, k: int, volume: np.ndarray) -> np.ndarray:
        """NaN, +Inf and -Inf put back where the source had them."""
        codes = self._mask_codes(t, k)
        if codes.any():
            for name, value in (("nan", np.nan), ("posinf", np.inf), ("neginf", -np.inf)):
                volume[codes == MASK_CODES[name]] = value
        return volume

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
        """(K, Z, Y, X) of timestep t; jointly coded variables come from one pass of the decoder."""
        if not self.joint:
            return np.stack([self.decode_volume(t, k, units) for k in range(self.shape[1])])
        t = self.timestep_index(t)
        y, x = self.shape[3:]
        with self._precision():
            unit = predict_volume(self.decoder, self._latents(t, 0, slice(None)), self.device, y, x)
        return np.stack([self._finish(t, k, np.ascontiguousarray(unit[:, k]), units) for k in range(self.shape[1])])


CORRECTED_CODEC = corrected.NAME

#: reads and SZ3-decodes the next timestep's slab while the network corrects this one's
_AHEAD = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cvr-sz3-ahead")


def sz3_array_name(t: int, k: int, s: int) -> str:
    """The array of SZ3's stream of timestep t, variable k, slab s of z-slices."""
    return f"sz3/t{t}_v{k}_s{s}"


class CorrectedSZ3Store(LatentStore):
    """A store of SZ3 streams per (timestep, variable, slab of z-slices), and the weights of a
    correction network where it paid (:mod:`cvr.codecs.corrected`).

    A slab decodes on its own: SZ3 of every variable over the slab and ``halo`` slices of its
    neighbours, then the network over all variables at once, so the store is ``joint`` where
    it has a correction. The last slab decoded is kept, all its variables.
    """

    method = CORRECTED_CODEC

    def __init__(self, path: str | Path, device: str = "auto", precision: str | None = None,
                 nonfinite: str = "restore"):  # fmt: skip
        attrs = self._open(path, nonfinite)
        self.device = resolve_device(device)
        try:
            self._read_codec(attrs)
        except CvrError:
            raise
        except Exception as e:
            raise CvrError(f"{self.path}: the store's attributes are damaged ({type(e).__name__}: {e}).") from None
        # by default the precision the encoder judged the correction in: bf16 where the device has it fast
        evaluated = (self.correction or {}).get("precision", "bf16")
        self.autocast = resolve_precision(precision or ("fp32" if evaluated == "fp32" else "auto"), self.device)
        self._ahead = None
        self._check_arrays()

    def _read_codec(self, attrs: dict) -> None:
        self._read_layout(attrs)
        codec = attrs["codec"]
        self.slab = int(codec["slab"])
        self.space = codec.get("space", "original")
        if self.space not in ("original", "unit"):
            raise CvrError(f"{self.path}: attribute codec.space {self.space!r} is not original or unit.")
        if not 1 <= self.slab <= self.shape[2]:
            raise CvrError(f"{self.path}: attribute codec.slab {self.slab} is not 1..{self.shape[2]} slices.")
        self.slabs = corrected.slabs(self.shape[2], self.slab)
        self.correction = codec.get("correction")
        self.joint = self.correction is not None
        self.label = corrected.LABEL if self.joint else corrected.PLAIN_LABEL

    def _check_arrays(self) -> None:
        t, k = self.shape[:2]
        if self.masked:
            self._check_shapes({"mask": (self.shape, np.dtype("uint8"))})
        self.mask = self.group["mask"] if self.masked else None
        if "sz3" not in self.group:
            raise CvrError(f"{self.path}: the SZ3 streams (group sz3) are missing; the store is damaged.")
        self._check_shapes({"sz3_bound": ((t, k, len(self.slabs)), np.dtype("float64"))})
        self._bound_array, self._bounds = self.group["sz3_bound"], None
        self._flag_array, self._flags = None, None
        if self.attrs["format_version"] >= 6:
            self._check_shapes({CORRECTED_ARRAY: ((t, k, len(self.slabs)), np.dtype("uint8"))})
            self._flag_array = self.group[CORRECTED_ARRAY]
        self._handles: dict = {}  # the SZ3 streams' arrays, opened once
        self.net = None
        if self.correction is None:
            return
        net = corrected.CorrectionNet(**self.correction["network"])
        if net.variables != k:
            raise CvrError(f"{self.path}: the correction network codes {net.variables} variables, the shape {k}.")
        if "correction" not in self.group:
            raise CvrError(f"{self.path}: the correction's weights (group correction) are missing; the store is "
                           "damaged.")  # fmt: skip
        weights = self.group["correction"]
        state = {}
        for name, tensor in net.state_dict().items():
            if name not in weights or tuple(weights[name].shape) != tuple(tensor.shape):
                raise CvrError(f"{self.path}: correction weight {name} is missing or of the wrong shape; the store "
                               "is damaged.")  # fmt: skip
            values = read(weights[name], (0,) * weights[name].ndim, ..., str(self.path), self.sealed).astype(np.float32)
            if not np.isfinite(values).all():
                raise CvrError(f"{self.path}: correction weight {name} holds non-finite values; the store is damaged.")
            state[name] = torch.from_numpy(values)
        net.load_state_dict(state)
        self.net = net.to(self.device).eval()
        self.inference_net = self.net.for_inference()  # its leaky ReLUs fused, as the encoder judged it

    def check_tables(self) -> None:
        """Read and check SZ3's bounds and the per-stream flags, as decoding does on its first read."""
        self.sz3_bounds(0)
        self.corrected_streams(0)

    def sz3_bounds(self, t: int) -> np.ndarray:
        """(K, slabs) SZ3's bound of each stream of timestep t, original units."""
        if self._bounds is None:  # (T, K, slabs) float64: small, read once
            bounds = read_every_chunk(self._bound_array, str(self.path), self.sealed)
            if not (np.isfinite(bounds).all() and (bounds >= 0).all()):
                bad = int(np.flatnonzero(~(np.isfinite(bounds) & (bounds >= 0)).all(axis=(1, 2)))[0])
                raise CvrError(f"{self.path}: array sz3_bound holds values that are not bounds at timestep {bad}; "
                               "the store is damaged.")  # fmt: skip
            self._bounds = bounds
        return self._bounds[t]

    def corrected_streams(self, t: int) -> np.ndarray:
        """(K, slabs) 1 where timestep t's stream has the correction added (every one before format 6)."""
        if self._flags is None:  # (T, K, slabs) uint8: small, read once
            if self._flag_array is None:
                flags = np.ones(self._bound_array.shape, dtype=np.uint8)
            else:
                flags = read_every_chunk(self._flag_array, str(self.path), self.sealed)
                if not np.isin(flags, (0, 1)).all():
                    bad = int(np.flatnonzero(~np.isin(flags, (0, 1)).all(axis=(1, 2)))[0])
                    raise CvrError(f"{self.path}: array {CORRECTED_ARRAY} holds values other than 0 and 1 at "
                                   f"timestep {bad}; the store is damaged.")  # fmt: skip
            self._flags = flags
        return self._flags[t]

    def _sz3(self, t: int, k: int, s: int) -> np.ndarray:
        """SZ3's (slab, Y, X) values of variable k, original units."""
        return self._sz3_many(t, [(k, s)])[0]

    def _sz3_many(self, t: int, streams: list[tuple[int, int]], as_coded: bool = False) -> list[np.ndarray]:
        """SZ3's values of (variable, slab) ``streams`` of timestep t, read side by side: in
        original units, or in the store's ``space`` where ``as_coded``."""
        names = [sz3_array_name(t, k, s) for k, s in streams]
        blobs = read_whole(self.group, names, str(self.path), self._handles, self.sealed)
        return [self._sz3_values(name, blob, k, s, as_coded)
                for name, blob, (k, s) in zip(names, blobs, streams, strict=True)]  # fmt: skip

    def _sz3_values(self, name: str, stream: np.ndarray, k: int, s: int, as_coded: bool = False) -> np.ndarray:
        a, b = self.slabs[s]
        try:
            values = corrected.sz3_decompress(stream, (b - a, *self.shape[3:]))
            if self.space == "unit" and not as_coded:  # min + span u, in place
                values *= self.span[k]
                values += self.vmin[k]
            return values
        except Exception as e:
            raise CvrError(f"{self.path}: array {name} does not decode as SZ3 ({type(e).__name__}); the store is "
                           "damaged.") from None  # fmt: skip

    def _slab_values(self, t: int, s: int, k: int) -> np.ndarray:
        """Slab s decoded, original units: (K, n, Y, X) of every variable with a correction, else (1, n, Y, X)."""
        if self.net is None:
            return self._chunk("slab", (t, s, k), lambda: self._sz3(t, k, s)[None])

        def load():
            a, b = self.slabs[s]
            ahead, self._ahead = self._ahead, None
            values, lo, bounds = ahead[1].result() if ahead is not None and ahead[0] == (t, s) else \
                self._uncorrected(t, s)  # fmt: skip
            # SZ3 of the next timestep's slab while the network runs on this one, on a GPU (on a CPU the
            # two would share the cores, and pysz holds the GIL while it decodes: measured no faster)
            if t + 1 < self.shape[0] and self.device.type != "cpu":
                self._ahead = ((t + 1, s), _AHEAD.submit(self._uncorrected, t + 1, s))
            out = corrected.correct(self.inference_net, values, self.vmin, self.span, bounds, self.device,
                                    self.autocast, unit=self.space == "unit")  # fmt: skip
            return out[:, a - lo : b - lo]

        return self._chunk("slab", (t, s), load)

    def _uncorrected(self, t: int, s: int) -> tuple[np.ndarray, int, np.ndarray]:
        """SZ3's values of slab s with the network's halo, every variable, in the store's
        ``space``; the first slice's index; the slab's bounds."""
        a, b = self.slabs[s]
        h = self.net.halo
        lo, hi = max(0, a - h), min(self.shape[2], b + h)
        needed = [j for j, (c, d) in enumerate(self.slabs) if c < hi and d > lo]
        streams = [(v, j) for j in needed for v in range(self.shape[1])]
        decoded = dict(zip(streams, self._sz3_many(t, streams, as_coded=True), strict=True))
        parts = [np.stack([decoded[v, j] for v in range(self.shape[1])]) for j in needed]
        first = self.slabs[needed[0]][0]
        values = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
        # the correction is scaled by the stream's bound, so a bound of 0 adds none where it is not kept
        return values[:, lo - first : hi - first], lo, self.sz3_bounds(t)[:, s] * self.corrected_streams(t)[:, s]

    def _values(self, t: int, k: int, z: np.ndarray) -> np.ndarray:
        """(n, Y, X) original values of slices ``z`` (sorted or not) of variable k."""
        out = np.empty((z.size, *self.shape[3:]), dtype=np.float32)
        for s, (a, b) in enumerate(self.slabs):
            inside = (z >= a) & (z < b)
            if inside.any():
                values = self._slab_values(t, s, k)
                out[inside] = values[k if self.net is not None else 0][z[inside] - a]
        return out

    def decode_slices(self, t: int, k: int, z: slice | list | np.ndarray) -> np.ndarray:
        z_idx = np.arange(self.shape[2])[z] if isinstance(z, slice) else np.asarray(z, dtype=int).reshape(-1)
        return to_unit(self._values(t, k, z_idx), self.vmin[k], self.span[k])

    def decode_volume(self, t: int, k: int, units: str = "original", batch: int = 16) -> np.ndarray:
        t, k = self.timestep_index(t), self.variable_index(k)
        orig = self._values(t, k, np.arange(self.shape[2]))
        if units == "unit":
            return to_unit(orig, self.vmin[k], self.span[k])
        if self.mask is not None and self.restore:
            orig = self._restore(t, k, orig)
        return orig

    def decode_timestep(self, t: int, units: str = "original") -> np.ndarray:
        t = self.timestep_index(t)
        if self.net is None or units != "original":
            return np.stack([self.decode_volume(t, k, units) for k in range(self.shape[1])])
        out = np.empty(self.shape[1:], dtype=np.float32)  # every variable of a slab comes from one pass
        for s, (a, b) in enumerate(self.slabs):
            out[:, a:b] = self._slab_values(t, s, 0)
        if self.mask is not None and self.restore:
            for k in range(self.shape[1]):
                out[k] = self._restore(t, k, out[k])
        return out
