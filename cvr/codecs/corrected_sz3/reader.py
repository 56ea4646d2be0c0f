"""SZ3 with a learned correction: its reader, slab by slab (see docs/formats.md).

``LatentStore(path)`` gives a :class:`CorrectedSZ3Store` for a store of this codec (through
the registry, :mod:`cvr.codecs.abc`).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from cvr.codecs import bases, kernels, temporal
from cvr.codecs import corrected_layout as layout
from cvr.errors import CvrError, StoreError
from cvr.formats.latent import LatentStore
from cvr.formats.stats import to_unit
from cvr.integrity import read_tables, read_whole

#: (T, K, slabs) uint8 of a corrected-SZ3 store (format 6 on): 1 where the correction is added
#: to that stream, 0 where SZ3's values stand alone (format 5: added to every stream)
CORRECTED_ARRAY = "sz3_corrected"
#: (T, K, slabs) uint8 of a corrected store (format 8 on): each stream's base codec, an index
#: into the attribute ``codec.bases`` (before format 8: SZ3 for every stream)
BASE_ARRAY = "stream_base"


def label_of(used: list[str] | tuple[str, ...], correction: bool) -> str:
    """The store's label: SZ3's as before format 8 where SZ3 is the one base, else the bases'."""
    if tuple(used) == ("sz3",):
        return layout.LABEL if correction else layout.PLAIN_LABEL
    names = "/".join(bases.LABELS[b] for b in used)
    return f"{names} per stream + learned correction" if correction else f"{names} per stream (cvr store)"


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

    method = layout.NAME
    label = layout.LABEL
    ARRAYS = ("sz3/", "sz3_bound", CORRECTED_ARRAY, BASE_ARRAY, temporal.PRED_ARRAY, temporal.COEF_ARRAY,
              temporal.MOTION_ARRAY, temporal.REFS_ARRAY, "correction/")
    #: the decoded streams kept for the predictions of the timesteps after them (format 9 on): of
    #: each (variable, slab) a group's worth of timesteps (keyframe_every) while they take at most
    #: HISTORY_BYTES in all, and never fewer than HISTORY_PER_STREAM; the farthest from the last
    #: decoded dropped first. A pass over time from t-1 to t-4 needs four (temporal.MAX_ORDER); a
    #: group coded in a pyramid (format 12) refers across itself, and a pass backwards through 12
    #: timesteps with six kept decoded three times the streams it did with the group kept
    HISTORY_PER_STREAM, HISTORY_BYTES = 4, 1 << 30

    def __init__(self, path: str | Path, device: str = "auto", precision: str | None = None,
                 nonfinite: str = "restore"):  # fmt: skip
        attrs = self._open(path, nonfinite)
        try:
            self._read_codec(attrs)
        except CvrError:
            raise
        except Exception as e:
            raise StoreError(f"{self.path}: the store's attributes are damaged ({type(e).__name__}: {e}).") from None
        self.device = self.autocast = None  # torch's, where the store has a network: else it is not imported
        if self.correction is not None:
            from cvr.device import resolve_device, resolve_precision

            self.device = resolve_device(device)
            # by default the precision the encoder judged the correction in: bf16 where the device has it fast
            evaluated = self.correction.get("precision", "bf16")
            self.autocast = resolve_precision(precision or ("fp32" if evaluated == "fp32" else "auto"), self.device)
        self._ahead = None
        self._check_arrays()

    def _read_codec(self, attrs: dict) -> None:
        self._read_layout(attrs)
        codec = attrs["codec"]
        self.slab = int(codec["slab"])
        self.space = codec.get("space", "original")
        if self.space not in ("original", "unit"):
            raise StoreError(f"{self.path}: attribute codec.space {self.space!r} is not original or unit.")
        if not 1 <= self.slab <= self.shape[2]:
            raise StoreError(f"{self.path}: attribute codec.slab {self.slab} is not 1..{self.shape[2]} slices.")
        self.slabs = layout.slabs(self.shape[2], self.slab)
        self.bases = codec.get("bases", ["sz3"]) if self.attrs["format_version"] >= 8 else ["sz3"]
        if (not isinstance(self.bases, list) or not self.bases or len(self.bases) > 255
                or any(b not in bases.BASES for b in self.bases)):  # fmt: skip
            raise StoreError(f"{self.path}: attribute codec.bases {self.bases!r} is not a list of the base codecs "
                             f"{', '.join(bases.BASES)}.")  # fmt: skip
        self.correction = codec.get("correction")
        self.joint = self.correction is not None
        self.keyframe_every = 1
        if self.attrs["format_version"] >= 9:
            every = (codec.get("temporal") or {}).get("keyframe_every")
            if not isinstance(every, int) or isinstance(every, bool) or every < 1:
                raise StoreError(f"{self.path}: attribute codec.temporal.keyframe_every {every!r} is not a whole "
                                 "number of timesteps of at least 1.")  # fmt: skip
            self.keyframe_every = every
        used = codec.get("allocation", {}).get("bases", self.bases)
        self.label = label_of(used if isinstance(used, list) and set(used) <= set(self.bases) else self.bases,
                              self.joint)  # fmt: skip

    def _check_arrays(self) -> None:
        t, k = self.shape[:2]
        if self.masked:
            self._check_shapes({"mask": (self.shape, np.dtype("uint8"))})
        self.mask = self.group["mask"] if self.masked else None
        if "sz3" not in self.group:
            raise StoreError(f"{self.path}: the SZ3 streams (group sz3) are missing; the store is damaged.")
        self._check_shapes({"sz3_bound": ((t, k, len(self.slabs)), np.dtype("float64"))})
        self._bound_array, self._bounds = self.group["sz3_bound"], None
        self._flag_array, self._flags = None, None
        if self.attrs["format_version"] >= 6:
            self._check_shapes({CORRECTED_ARRAY: ((t, k, len(self.slabs)), np.dtype("uint8"))})
            self._flag_array = self.group[CORRECTED_ARRAY]
        self._base_array, self._bases = None, None
        if self.attrs["format_version"] >= 8:
            self._check_shapes({BASE_ARRAY: ((t, k, len(self.slabs)), np.dtype("uint8"))})
            self._base_array = self.group[BASE_ARRAY]
        self._pred_array = self._coef_array = self._pred = self._coef = None
        if self.attrs["format_version"] >= 9:
            n = len(self.slabs)
            self._check_shapes({temporal.PRED_ARRAY: ((t, k, n), np.dtype("uint8")),
                                temporal.COEF_ARRAY: ((t, k, n, temporal.coefs_of(self.attrs["format_version"])),
                                                      np.dtype("float32"))})  # fmt: skip
            self._pred_array, self._coef_array = self.group[temporal.PRED_ARRAY], self.group[temporal.COEF_ARRAY]
        self._motion_array = self._motion = None
        if self.attrs["format_version"] >= 11:
            self._check_shapes({temporal.MOTION_ARRAY: ((t, k, len(self.slabs), 3), np.dtype("int8"))})
            self._motion_array = self.group[temporal.MOTION_ARRAY]
        self._refs_array = self._refs = None
        if self.attrs["format_version"] >= temporal.REFS_FORMAT:
            self._check_shapes({temporal.REFS_ARRAY: ((t, k, len(self.slabs), temporal.MAX_ORDER), np.dtype("int16"))})
            self._refs_array = self.group[temporal.REFS_ARRAY]
        self._tables: dict | None = None  # the small tables as stored, read at once (_table)
        self._history: dict = {}  # (k, s): {t: decoded stream}, least recently used first
        self._history_lock = threading.Lock()
        # (k, s): (r, copies): the smoothed copies (B x, B2 x) of the stream's decoded values at
        # timestep r that its last prediction made, for the next one's (temporal.predict)
        self._smoothed: dict = {}
        self._handles: dict = {}  # the SZ3 streams' arrays, opened once
        self._checked: set = set()  # the streams' arrays whose metadata was checked (format 10 on)
        self.net = None
        if self.correction is None:
            return
        import torch

        from cvr.codecs import corrected

        net = corrected.CorrectionNet(**self.correction["network"])
        if net.variables != k:
            raise StoreError(f"{self.path}: the correction network codes {net.variables} variables, the shape {k}.")
        weights = self._read_weights("correction", net.state_dict())
        net.load_state_dict({name: torch.from_numpy(values) for name, values in weights.items()})
        self.net = net.to(self.device).eval()
        self.inference_net = self.net.for_inference()  # its leaky ReLUs fused, as the encoder judged it

    def settings(self) -> dict:
        codec = self.attrs["codec"]
        out = {key: codec[key] for key in ("allocation", "slab", "streams_by_base") if key in codec}
        if codec.get("temporal"):
            out["temporal"] = {key: codec["temporal"][key] for key in ("keyframe_every", "predicted_streams", "streams")
                               if key in codec["temporal"]}  # fmt: skip
        if codec.get("correction"):
            out["correction"] = {key: codec["correction"][key] for key in ("network", "precision")}
        return out

    def codec_line(self) -> str:
        codec = self.attrs["codec"]
        spent = {"one": "one error bound (a fraction of each variable's range) for every stream",
                 "shared": "bytes shared equally among the variables",
                 "stream": "bytes shared equally among all streams, each at its own bound",
                 "bound": "every value within the error bound"}[codec["allocation"]["kind"]]  # fmt: skip
        counts = codec.get("streams_by_base") or {}
        coded = ", ".join(f"{n} with {bases.LABELS[b]}" for b, n in counts.items() if n and b in bases.LABELS)
        timed = codec.get("temporal") or {}
        predicted = (f"; {timed['predicted_streams']} of {timed['streams']} streams coded from the timesteps "
                     f"before them or on either side (a keyframe every {timed['keyframe_every']})"
                     if timed.get("predicted_streams") else "")  # fmt: skip
        net = (codec.get("correction") or {}).get("network")
        learned = f"; the correction a network of {net['channels']} channels x {net['layers']} layers" if net else ""
        estimate = (codec.get("plan") or {}).get("decode_estimate") or {}
        slow = estimate.get("not_kept")
        if slow and not net:  # the plan dropped the correction for the decode's speed
            learned = (f"; the correction ({slow['channels']} x {slow['layers']}) not kept: with it the store would "
                       f"decode below {100 * estimate['min_share']:.0f} % of SZ3's speed "
                       "(correction.min_decode_share, estimated on the sample)")  # fmt: skip
        faster = estimate.get("faster_bases")
        if faster:  # the plan kept SPERR on fewer streams for the decode's speed
            slower = "/".join(bases.LABELS[b] for b in bases.SLOWER)
            where = ("not used" if faster["margin_db"] is None else
                     f"only where at least {faster['margin_db']:g} dB nearer the data than the faster bases")
            coded += (f" ({slower} {where}: with it wherever nearest the store would decode below "
                      f"{100 * estimate['min_share']:.0f} % of SZ3's speed, correction.min_decode_share, estimated "
                      "on the sample)")  # fmt: skip
        return (f"{codec['label']}: {spent}; slabs of {codec['slab']} z-slices"
                + (f"; streams coded: {coded}" if coded else "") + predicted + learned)

    def _prefetcher(self) -> ThreadPoolExecutor:
        """The reader's own thread that SZ3-decodes the next timestep's slab while the network
        corrects this one's (made on the first use, on a GPU only; :meth:`close` ends it)."""
        if getattr(self, "_pool", None) is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cvr-sz3-ahead")
        return self._pool

    def close(self) -> None:
        pool, self._pool = getattr(self, "_pool", None), None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def __del__(self):
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def __getstate__(self) -> dict:  # a Dask worker's copy makes its own thread
        skipped = ("_pool", "_ahead", "_history", "_history_lock", "_smoothed")
        return {k: v for k, v in self.__dict__.items() if k not in skipped}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _pool=None, _ahead=None, _history={}, _history_lock=threading.Lock(), _smoothed={})

    def check_tables(self) -> None:
        """Read and check the bounds, the per-stream flags and bases, as decoding does on its first read."""
        self.sz3_bounds(0)
        self.corrected_streams(0)
        self.stream_bases(0)
        self.predictions()

    def _table(self, array) -> np.ndarray:
        """All of one of the store's small tables (bounds, flags, bases, predictions), checked as
        every chunk is: every table read at once on the first call, in one round trip."""
        tables = self._tables
        if tables is None:
            arrays = [a for a in (self._bound_array, self._flag_array, self._base_array, self._pred_array,
                                  self._coef_array, self._refs_array, self._motion_array) if a is not None]  # fmt: skip
            values = read_tables(arrays, str(self.path), self.sealed)
            tables = self._tables = {a.path: v for a, v in zip(arrays, values, strict=True)}
        return tables[array.path]

    def sz3_bounds(self, t: int) -> np.ndarray:
        """(K, slabs) SZ3's bound of each stream of timestep t, original units."""
        if self._bounds is None:  # (T, K, slabs) float64: small, read once
            bounds = self._table(self._bound_array)
            if not (np.isfinite(bounds).all() and (bounds >= 0).all()):
                bad = int(np.flatnonzero(~(np.isfinite(bounds) & (bounds >= 0)).all(axis=(1, 2)))[0])
                raise StoreError(f"{self.path}: array sz3_bound holds values that are not bounds at timestep {bad}; "
                                 "the store is damaged.")  # fmt: skip
            self._bounds = bounds
        return self._bounds[t]

    def corrected_streams(self, t: int) -> np.ndarray:
        """(K, slabs) 1 where timestep t's stream has the correction added (every one before format 6)."""
        if self._flags is None:  # (T, K, slabs) uint8: small, read once
            if self._flag_array is None:
                flags = np.ones(self._bound_array.shape, dtype=np.uint8)
            else:
                flags = self._table(self._flag_array)
                if not np.isin(flags, (0, 1)).all():
                    bad = int(np.flatnonzero(~np.isin(flags, (0, 1)).all(axis=(1, 2)))[0])
                    raise StoreError(f"{self.path}: array {CORRECTED_ARRAY} holds values other than 0 and 1 at "
                                     f"timestep {bad}; the store is damaged.")  # fmt: skip
            self._flags = flags
        return self._flags[t]

    def stream_bases(self, t: int) -> list[list[str]]:
        """[variable][slab] the base codec of each of timestep t's streams (SZ3's before format 8)."""
        if self._bases is None:  # (T, K, slabs) uint8: small, read once
            if self._base_array is None:
                which = np.zeros(self._bound_array.shape, dtype=np.uint8)
            else:
                which = self._table(self._base_array)
                if not (which < len(self.bases)).all():
                    bad = int(np.flatnonzero(~(which < len(self.bases)).all(axis=(1, 2)))[0])
                    raise StoreError(f"{self.path}: array {BASE_ARRAY} names a base codec that attribute codec.bases "
                                     f"does not hold at timestep {bad}; the store is damaged.")  # fmt: skip
            names = np.array(self.bases, dtype=object)
            self._bases = names[which]
        return self._bases[t]

    def predictions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """(T, K, slabs) how many references each stream is predicted from (0: coded on its own),
        (T, K, slabs, 16) the coefficients (4 in format 9; cvr.codecs.temporal), (T, K, slabs, 3)
        each stream's motion (zeros before format 11) and (T, K, slabs, 4) its references as
        offsets from its timestep (before format 12 -1, -2, ...: the timesteps before it); None
        before format 9."""
        if self._pred_array is None:
            return None
        if self._pred is None:  # small, read once
            pred = self._table(self._pred_array)
            coef = self._table(self._coef_array)
            if self._refs_array is None:
                wrong = temporal.check_predictions(pred, coef, self.keyframe_every,
                                                   temporal.max_order_of(self.attrs["format_version"]))  # fmt: skip
                refs = temporal.implied_refs(pred)
            else:
                refs = self._table(self._refs_array)
                wrong = temporal.check_references(pred, refs, coef, self.keyframe_every,
                                                  self.attrs["format_version"] >= temporal.OPEN_FORMAT)  # fmt: skip
            if wrong:
                raise StoreError(f"{self.path}: array {temporal.PRED_ARRAY} {wrong}; the store is damaged.")
            motion = np.zeros((*pred.shape, 3), dtype=np.int8)
            if self._motion_array is not None:
                motion = self._table(self._motion_array)
                far = np.abs(motion.astype(np.int64)) > temporal.MAX_MOTION
                if far.any():
                    bad = int(np.flatnonzero(far.any(axis=(1, 2, 3)))[0])
                    raise StoreError(f"{self.path}: array {temporal.MOTION_ARRAY} holds a motion of more than "
                                     f"{temporal.MAX_MOTION} voxels a timestep at timestep {bad}; the store is "
                                     "damaged.")  # fmt: skip
            self._pred, self._coef, self._motion, self._refs = pred, coef, motion, refs
            if pred.any():  # the predictions' loops loaded (Numba's, from its cache) with the tables, not
                kernels.compiled()  # by the first predicted timestep: a process's setup, not a timestep's decode
        return self._pred, self._coef, self._motion, self._refs

    def _sz3(self, t: int, k: int, s: int) -> np.ndarray:
        """SZ3's (slab, Y, X) values of variable k, original units."""
        return self._sz3_many(t, [(k, s)])[0]

    def _sz3_many(self, t: int, streams: list[tuple[int, int]], as_coded: bool = False) -> list[np.ndarray]:
        """The base's values of (variable, slab) ``streams`` of timestep t (their predictions
        added), read side by side: in original units, or in the store's ``space`` where ``as_coded``."""
        found = self.predictions()
        kept = found is not None and found[0].any()  # then the values are also the history's
        coded = self._predicted(t, streams, *found) if kept else self._decoded(t, streams)
        if self.space == "unit" and not as_coded:  # in place, or into arrays of their own where they are the history's
            coded = [self._original(k, values, np.empty_like(values) if kept else values)
                     for (k, _), values in zip(streams, coded, strict=True)]  # fmt: skip
        return coded

    def _original(self, k: int, values: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Variable k's ``values`` in the unit space put in original units, min + span u, into ``out``."""
        np.multiply(values, self.span[k], out=out)
        out += self.vmin[k]
        return out

    def _decoded(self, t: int, streams: list[tuple[int, int]]) -> list[np.ndarray]:
        """The base codecs' values of ``streams`` of timestep t as stored, in the store's space."""
        names = [sz3_array_name(t, k, s) for k, s in streams]
        blobs = read_whole(self.group, names, str(self.path), self._handles, self.sealed, payload=True)
        which = self.stream_bases(t)
        base_of = [which[k][s] for k, s in streams]
        if self.attrs["format_version"] >= 10:
            for name, base, (_, s) in zip(names, base_of, streams, strict=True):
                if name not in self._checked:
                    self._check_stream_array(name, base, s)
        items = [(name, blob, base, s) for name, blob, base, (_, s) in zip(names, blobs, base_of, streams, strict=True)]
        return bases.decode_each(self._sz3_values, items, base_of)

    def _predicted(self, t: int, streams: list[tuple[int, int]], pred: np.ndarray, coef: np.ndarray,
                   motion: np.ndarray, refs: np.ndarray) -> list:  # fmt: skip
        """:meth:`_decoded` with each stream's prediction from its references added (at most
        ``keyframe_every`` other timesteps decoded: a group's and the next group's keyframe), the
        last ones kept for the next timestep's."""
        out: list = [None] * len(streams)
        with self._history_lock:
            for i, (k, s) in enumerate(streams):
                kept = self._history.get((k, s))
                if kept is not None and t in kept:
                    kept.move_to_end(t)
                    out[i] = kept[t]
        missing = [i for i, v in enumerate(out) if v is None]
        orders = {i: int(pred[t, streams[i][0], streams[i][1]]) for i in missing}
        wanted: dict = {}  # timestep: the streams needed there, in the order their references name them
        for j in range(temporal.MAX_ORDER):  # the checks: each reference another timestep of the group, no cycle
            for i in missing:
                if orders[i] > j:
                    k, s = streams[i]
                    need = wanted.setdefault(t + int(refs[t, k, s, j]), [])
                    if (k, s) not in need:
                        need.append((k, s))
        before: dict = {}  # (stream, timestep): its values there, each timestep's read side by side
        for r, need in wanted.items():
            before.update(((st, r), v) for st, v in zip(need, self._predicted(r, need, pred, coef, motion, refs),
                                                        strict=True))  # fmt: skip

        def added(i: int, values: np.ndarray) -> np.ndarray:
            k, s = streams[i]
            offsets = [int(o) for o in refs[t, k, s, : orders[i]]]
            history = [before[(k, s), t + o] for o in offsets]
            if motion[t, k, s].any():  # the history moved first: copies, their smoothings made here
                guess = temporal.predict(temporal.moved(history, motion[t, k, s], [-o for o in offsets]),
                                         coef[t, k, s])  # fmt: skip
            else:  # the smoothed copies of a reference the last prediction of the stream made, taken
                with self._history_lock:
                    ref, copies = self._smoothed.get((k, s), (None, ()))
                made = [copies if t + o == ref else () for o in offsets]
                keep: list = []
                guess = temporal.predict(history, coef[t, k, s], made, keep)
                if keep:
                    with self._history_lock:
                        self._smoothed[k, s] = (t + offsets[0], tuple(keep))
            guess += values  # as the encoder added them up
            return guess

        values_of = dict(zip(missing, self._decoded(t, [streams[i] for i in missing]), strict=True))
        timed = [i for i in missing if orders[i]]  # their predictions side by side on the decoding threads
        values_of.update(zip(timed, bases.side_by_side(added, [(i, values_of[i]) for i in timed]), strict=True))
        for i in missing:
            k, s = streams[i]
            out[i] = values = values_of[i]
            with self._history_lock:
                kept = self._history.setdefault((k, s), OrderedDict())
                kept[t] = values
                kept.move_to_end(t)
                # the timestep farthest from this one goes: the next ones decoded (t + 1 in a pass,
                # or the rest of a chain being decoded up to a timestep) need the MAX_ORDER before
                # them. (The least recently used had gone: the prediction reads t - 1 first, so t - 1
                # went first, and each timestep after it decoded its chain again, exponentially: the
                # last of 16 timesteps a keyframe took 75 s where one took 0.04 s.)
                while len(kept) > self._history_kept():
                    del kept[max(kept, key=lambda u: abs(u - t))]
        return out

    def _history_kept(self) -> int:
        """How many timesteps of each (variable, slab) the reader keeps decoded (HISTORY_PER_STREAM)."""
        timestep = 4 * math.prod(self.shape[1:])  # every stream of one timestep, float32
        # a group and the next group's keyframe (format 13's open groups)
        return max(self.HISTORY_PER_STREAM, min(self.keyframe_every + 1, self.HISTORY_BYTES // max(1, timestep)))

    def _check_stream_array(self, name: str, base: str, s: int) -> None:
        """A stream's array (format 10 on) is what a plain Zarr reader decodes as cvr does: float32
        of its slab's shape, its codec the base ``stream_base`` names (cvr.codecs.zarr_codec)."""
        from cvr.codecs.zarr_codec import base_of

        array = self._handles[name]
        a, b = self.slabs[s]
        shape = (b - a, *self.shape[3:])
        named = base_of(array)
        if array.dtype != np.float32 or tuple(array.shape) != shape or named != base:
            raise StoreError(f"{self.path}: array {name} is {array.dtype} of shape {tuple(array.shape)} coded "
                             f"{named or 'by no stream codec'}, where stream_base and the slab say {base} of "
                             f"float32 {shape}; the store is damaged.")  # fmt: skip
        self._checked.add(name)

    def _sz3_values(self, name: str, stream: np.ndarray, base: str, s: int) -> np.ndarray:
        a, b = self.slabs[s]
        try:
            return bases.decode(base, stream, (b - a, *self.shape[3:]))
        except Exception as e:
            raise StoreError(f"{self.path}: array {name} does not decode as {bases.LABELS[base]} "
                             f"({type(e).__name__}); the store is damaged.") from None  # fmt: skip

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
                self._ahead = ((t + 1, s), self._prefetcher().submit(self._uncorrected, t + 1, s))
            from cvr.codecs import corrected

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
        return self._in_units(t, k, self._values(t, k, np.arange(self.shape[2])), units)

    def decode_timestep(self, t: int, units: str = "original") -> np.ndarray:
        t = self.timestep_index(t)
        if self.net is None:  # every stream of the timestep read at once (SPERR's side by side)
            streams = [(k, s) for k in range(self.shape[1]) for s in range(len(self.slabs))]
            out = np.empty(self.shape[1:], dtype=np.float32)
            for (k, s), values in zip(streams, self._sz3_many(t, streams, as_coded=True), strict=True):
                into = out[k, self.slabs[s][0] : self.slabs[s][1]]
                if self.space == "unit":  # written straight into the timestep's array
                    self._original(k, values, into)
                else:
                    into[...] = values
            for k in range(self.shape[1]):
                out[k] = self._in_units(t, k, out[k], units)
            return out
        if units != "original":
            return np.stack([self.decode_volume(t, k, units) for k in range(self.shape[1])])
        out = np.empty(self.shape[1:], dtype=np.float32)  # every variable of a slab comes from one pass
        for s, (a, b) in enumerate(self.slabs):
            out[:, a:b] = self._slab_values(t, s, 0)
        if self.mask is not None and self.restore:
            for k in range(self.shape[1]):
                out[k] = self._restore(t, k, out[k])
        return out
