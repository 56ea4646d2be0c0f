"""SZ3 with a learned correction as a store codec: its plan, writer and finish (after NeurLZ).

The numerics (SZ3's calls, the correction network, its training and its sample) are in
:mod:`cvr.codecs.corrected`; the reader is :class:`cvr.codecs.corrected_sz3.reader.CorrectedSZ3Store`.
See docs/codec.md.
"""

from __future__ import annotations

import hashlib
import logging
import math
from pathlib import Path

import numpy as np
import torch
import zarr

from cvr.codecs import bases, corrected, temporal
from cvr.codecs.abc import StoreCodec, Target, register_codec
from cvr.codecs.context import EncodeContext, chunk_bytes
from cvr.codecs.corrected_sz3.plan import Planner, nearer
from cvr.codecs.corrected_sz3.reader import BASE_ARRAY, CORRECTED_ARRAY, CorrectedSZ3Store, label_of, sz3_array_name
from cvr.codecs.sz3 import sz3_compress
from cvr.device import resolve_precision
from cvr.errors import CvrError
from cvr.formats.latent import store_attrs
from cvr.formats.stats import from_unit, to_unit
from cvr.integrity import ARRAY_CONFIG, with_checksum, write_stream
from cvr.parallel import block_timesteps, map_timesteps

log = logging.getLogger("cvr")

#: a table's chunk (a timestep's values) of at most this many bytes is stored without zstd (_table_codecs)
TABLE_RAW_BYTES = 16


def _summed(per: list[list[dict]]) -> list[dict]:
    """Per variable, the figures of several groups of timesteps (or blocks) summed key by key."""
    return [{key: sum(p[v][key] for p in per) for key in per[0][v]} for v in range(len(per[0]))]

@register_codec
class CorrectedSZ3Codec(EncodeContext, StoreCodec):
    """SZ3 per (timestep, variable, slab) and, where it pays, a correction network (cvr.codecs.corrected).

    ``plan`` chooses SZ3's bound (one fraction of each variable's range, or the error bound)
    and trains the network on a sample of the dataset; ``write`` codes timesteps with it;
    ``finish`` adds the weights, the byte accounting and the attrs. A plan is JSON (the
    weights as lists), so that cluster jobs share it as they share the autoencoder's.
    """

    name = corrected.NAME
    label = corrected.LABEL
    reader = CorrectedSZ3Store
    auto_bounded = True  # under an error bound, auto codes SZ3 at the bound (bench/error_bound.py)

    def __init__(self, config: dict, raw_path, stats_path, model_path=None):
        EncodeContext.__init__(self, config, raw_path, stats_path)
        self.settings = config["encode"]["correction"]
        self.slab = corrected.slab_size(self.shape[2:], config["encode"]["slab_voxels"])
        self.slabs = corrected.slabs(self.shape[2], self.slab)
        self.precision = resolve_precision(self.settings["precision"], self.device)
        self.search = bool(config["encode"]["sz3_search"])
        self.bases = tuple(config["encode"]["bases"])

    def _sample(self) -> list[corrected.Box]:
        """Pieces of the dataset, about ``correction.sample_voxels`` voxels in all (corrected.sample_boxes)."""
        return corrected.sample_boxes(self.shape, self.slab, int(self.settings["sample_voxels"]),
                                      int(self.settings["crop"]))  # fmt: skip

    def plan(self, target: Target) -> dict:
        """The plan for ``target`` (error_bound, target_ratio or target_psnr; see :meth:`plan_for`)."""
        if target.mode == "step":
            raise CvrError("encode.step sets the autoencoder's quantization step; with encode.codec "
                           f"{self.config['encode']['codec']} give target_ratio or target_psnr instead, or set "
                           "encode.codec: autoencoder.")  # fmt: skip
        return self.plan_for(target.mode, target.value)

    def figures(self, plan: dict, measure: bool = True) -> dict:
        return {"label": label_of(plan["allocation"].get("bases", self.bases), plan["correction"] is not None),
                "sample_psnr": plan["sample_psnr"], "estimated_ratio": plan["estimated_ratio"],
                "sample": plan["sample"]}  # fmt: skip

    def plan_for(self, mode: str, target: float | None) -> dict:
        """SZ3's bounds and the correction for ``mode``: target_ratio (the ratio to reach, decoder
        weights counted), target_psnr (the mean PSNR to keep) or error_bound (the bound as given);
        chosen on a sample of the dataset (:class:`cvr.codecs.corrected_sz3.plan.Planner`)."""
        return Planner(self, mode, target).plan()

    def _corrected(self, net, volume: np.ndarray, bound: np.ndarray) -> np.ndarray:
        """A sample block corrected slab by slab, exactly as the store's reader will."""
        return corrected.correct(net.for_inference(), volume, self.vmin.astype(np.float32),
                                 self.span.astype(np.float32), bound, self.device, self.precision)  # fmt: skip

    def block_arrays(self, plan: dict, written: dict) -> list[str]:
        return ["sz3", "sz3_bound", CORRECTED_ARRAY, BASE_ARRAY, temporal.PRED_ARRAY, temporal.COEF_ARRAY,
                temporal.MOTION_ARRAY, temporal.REFS_ARRAY]

    def _table_codecs(self, dtype: str, per_stream: int = 1) -> list:
        """The compressors of a table of a value or a few a stream, a chunk a timestep: zstd where
        a chunk's values take more than TABLE_RAW_BYTES, else none (its CRC-32C alone). A zstd
        frame costs about 11 bytes: a timestep's two uint8 stream bases took 15 bytes with it, 6
        without, and the tables of the mostly empty nbody kind within 1e-4 of the range 0.75 % of
        the store, leaving it behind SZ3's (116.34 against 116.43:1)."""
        raw = np.dtype(dtype).itemsize * per_stream * self.shape[1] * len(self.slabs)
        return self.zstd if raw > TABLE_RAW_BYTES else with_checksum()

    def create(self, path: Path, plan: dict | None = None, written: dict | None = None) -> zarr.Group:
        t, k = self.shape[:2]
        group = zarr.open_group(path, mode="w")
        group.create_group("sz3")
        group.create_array("sz3_bound", shape=(t, k, len(self.slabs)), chunks=(1, k, len(self.slabs)),
                           dtype="float64", compressors=self._table_codecs("float64"),
                           dimension_names=("time", "variable", "slab"),
                           config=ARRAY_CONFIG)  # fmt: skip
        # 1 where the correction is added to the stream (it brought that stream nearer the data), 0 where not
        group.create_array(CORRECTED_ARRAY, shape=(t, k, len(self.slabs)), chunks=(1, k, len(self.slabs)),
                           dtype="uint8", compressors=self._table_codecs("uint8"),
                           dimension_names=("time", "variable", "slab"),
                           fill_value=0, config=ARRAY_CONFIG)  # fmt: skip
        # each stream's base codec: an index into the attribute codec.bases
        group.create_array(BASE_ARRAY, shape=(t, k, len(self.slabs)), chunks=(1, k, len(self.slabs)),
                           dtype="uint8", compressors=self._table_codecs("uint8"),
                           dimension_names=("time", "variable", "slab"),
                           fill_value=0, config=ARRAY_CONFIG)  # fmt: skip
        # each stream coded on its own (0) or from 1 to 4 other timesteps (its references), and the
        # prediction's coefficients (cvr.codecs.temporal)
        group.create_array(temporal.PRED_ARRAY, shape=(t, k, len(self.slabs)), chunks=(1, k, len(self.slabs)),
                           dtype="uint8", compressors=self._table_codecs("uint8"),
                           dimension_names=("time", "variable", "slab"),
                           fill_value=0, config=ARRAY_CONFIG)  # fmt: skip
        group.create_array(temporal.COEF_ARRAY, shape=(t, k, len(self.slabs), temporal.COEFS),
                           chunks=(1, k, len(self.slabs), temporal.COEFS),
                           dtype="float32", compressors=self.zstd,
                           dimension_names=("time", "variable", "slab", "coefficient"), fill_value=0.0,
                           config=ARRAY_CONFIG)  # fmt: skip
        # each predicted stream's motion, whole voxels a timestep along z, y, x (its history moved by it)
        group.create_array(temporal.MOTION_ARRAY, shape=(t, k, len(self.slabs), 3), chunks=(1, k, len(self.slabs), 3),
                           dtype="int8", compressors=self._table_codecs("int8", 3),
                           dimension_names=("time", "variable", "slab", "axis"),
                           fill_value=0, config=ARRAY_CONFIG)  # fmt: skip
        # each predicted stream's references, nearest first, as offsets from its timestep (r - t)
        group.create_array(temporal.REFS_ARRAY, shape=(t, k, len(self.slabs), temporal.MAX_ORDER),
                           chunks=(1, k, len(self.slabs), temporal.MAX_ORDER), dtype="int16",
                           compressors=self._table_codecs("int16", temporal.MAX_ORDER),
                           dimension_names=("time", "variable", "slab", "reference"), fill_value=0,
                           config=ARRAY_CONFIG)  # fmt: skip
        self.create_mask(group)
        return group

    def _correction_net(self, plan: dict):
        """The plan's correction network as the store's reader will run it (float16-rounded weights), or None."""
        if plan["correction"] is None:
            return None
        net = corrected.CorrectionNet(**plan["correction"]["network"])
        net.load_state_dict({name: torch.tensor(np.array(values, dtype=np.float16).astype(np.float32))
                             for name, values in plan["correction"]["weights"].items()})  # fmt: skip
        return net.to(self.device).eval().for_inference()

    def _worth_correcting(self, net, volume: np.ndarray, coded: np.ndarray, bounds: np.ndarray,
                          space: str) -> np.ndarray:  # fmt: skip
        """(K, slabs) 1 where the correction brings a stream nearer the original ``volume``, as the
        reader decodes it (``coded``: the base's values of every stream, prediction added, in the
        store's space; the correction of a slab sees its halo, and stays within the bound).

        The correction is trained on a sample; on the timesteps it did not see it can move values
        the wrong way (on the 4.3 GB run, trained on timestep 0: +5 to 6 dB there on two variables,
        -4 to -7.5 dB on them at timesteps 8 and 15). So each stream keeps it only where it helps,
        and no stream is farther from the data than SZ3's own values."""
        k, z = volume.shape[:2]
        flags = np.zeros((k, len(self.slabs)), dtype=np.uint8)
        vmin, span = self.vmin.astype(np.float32), self.span.astype(np.float32)
        for s, (a, b) in enumerate(self.slabs):
            lo, hi = max(0, a - net.halo), min(z, b + net.halo)
            fixed = corrected.correct(net, coded[:, lo:hi], vmin, span, bounds[:, s], self.device, self.precision,
                                      unit=space == "unit")[:, a - lo : b - lo]  # fmt: skip
            for v in range(k):
                plain = from_unit(coded[v, a:b], vmin[v], span[v]) if space == "unit" else coded[v, a:b]
                flags[v, s] = nearer(fixed[v], plain, volume[v, a:b])
        return flags

    def write(self, path: Path, plan: dict, timesteps) -> dict:
        return self._write_streams(self.create(path), plan, timesteps)

    def check_plan(self, body) -> str | None:
        """The allocation's bytes a voxel and each variable's factor on them, which the writer
        multiplies: finite numbers, one factor a variable."""
        alloc = body.get("allocation") if isinstance(body, dict) else None
        if not isinstance(alloc, dict):
            return "its body has no allocation"

        def number(x) -> bool:
            return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0

        if alloc.get("kind") == "stream" and not number(alloc.get("bytes_per_voxel")):
            return "its allocation's bytes_per_voxel is not a number of 0 or more"
        scale = alloc.get("variable_scale", [1.0] * self.shape[1])
        if not (isinstance(scale, list) and len(scale) == self.shape[1] and all(number(f) and f > 0 for f in scale)):
            return f"its allocation's variable_scale is not {self.shape[1]} positive numbers, one a variable"
        if "slower_margin_db" in alloc and not number(alloc["slower_margin_db"]):
            return "its allocation's slower_margin_db is not a number of 0 or more"
        return None

    def merge(self, written: list[dict]) -> dict:
        """The blocks' figures summed: exact values, and what time saved per variable."""
        out = {"exact_values": sum(int(w.get("exact_values", 0)) for w in written)}
        per = [w["temporal"] for w in written if w.get("temporal")]
        if per:
            out["temporal"] = _summed(per)
        return out

    def _write_streams(self, group: zarr.Group, plan: dict, timesteps) -> dict:
        alloc = plan["allocation"]
        use = tuple(alloc.get("bases", self.bases))  # the plan's: SZ3 alone where the correction pays most on it
        # SPERR's streams only where they are this many dB nearer the data: the plan's, to decode fast enough
        margin = float(alloc.get("slower_margin_db", 0.0))
        sz3 = group["sz3"]
        kind = alloc["kind"]
        every = int(self.config["encode"]["temporal"]["keyframe_every"])

        def nearest(values: np.ndarray, v: int, budget: float) -> tuple[str, bytes, float, np.ndarray]:
            """The stream of ``values`` nearest them within ``budget`` bytes among the bases ``use``."""
            base, blob, e = bases.nearest_at_budget(values, budget, use, self.search, slower_margin_db=margin)
            return base, blob, e * float(self.span[v]), bases.decode(base, blob, values.shape)

        def code(values: np.ndarray, v: int, budget: float) -> tuple[str, bytes, float, np.ndarray]:
            """The stream of ``values`` (a slab of variable v, or its residual, in the store's
            space), its base, its bound in original units and its decoded values."""
            if kind == "bound":  # error-bounded: only the bound matters, so the smallest stream
                base, blob = bases.smallest_at_bound(values, alloc["bound"][v], use)
                return base, blob, alloc["bound"][v], bases.decode(base, blob, values.shape)
            if kind != "stream":
                blob = sz3_compress(values, alloc["bound"][v] / float(self.span[v]))
                return "sz3", blob, alloc["bound"][v], bases.decode("sz3", blob, values.shape)
            return nearest(values, v, budget)

        # at a target ratio, a predicted stream is given the bytes its stream on its own takes and
        # kept where it is nearer the data: the bytes the plan sized stay the store's. (Under one
        # bound for all, fewer bytes at the bound had left the store short of its target: the
        # hydration dataset at 32:1 came out 37.4:1 at 32.70 dB, 32.0:1 at 33.19 dB without time.)
        equal_bytes = kind == "stream" or plan["mode"] == "target_ratio"

        def code_residual(values: np.ndarray, v: int, budget: float, own: int, side: int) -> tuple:
            if not equal_bytes:  # at the stream's bound, as it is coded on its own
                return code(values, v, budget)
            # within the bytes of the stream on its own (less ``side``, the prediction's coefficients
            # and motion); below its budget where it did not use it (a field coded as it is in a
            # fraction of it), whose rest the plan gave to other streams
            return nearest(values, v, (min(budget, own) if kind == "stream" else own) - side)

        def better(new: tuple, old: tuple, target: np.ndarray, v: int) -> bool:
            """Whether the predicted stream ``new`` beats ``old`` (each: bytes, decoded values,
            squared error)."""
            if equal_bytes:  # at the same bytes: the nearer the data
                return new[2] < old[2]
            # under a bound: every value within it, checked as the reader adds them up
            if kind == "bound" and float(np.max(np.abs(new[1].astype(np.float64) - target))) > alloc["bound"][v]:
                return False
            return new[0] < old[0]

        net = self._correction_net(plan)
        k, nslabs = self.shape[1], len(self.slabs)
        unit = plan["space"] == "unit"  # the streams code (x - min)/span (never under a bound): the reader scales back
        names = list(self.raw.attrs["variables"])
        scale = alloc.get("variable_scale", [1.0] * k)  # each variable's factor on its streams' bytes

        def target_of(i: int, v: int, s: int) -> np.ndarray:
            """Slab s of variable v at timestep i as it is coded: in the store's space."""
            a, b = self.slabs[s]
            values = np.asarray(self.data[i, v, a:b], dtype=np.float32)
            return np.ascontiguousarray(to_unit(values, self.vmin[v], self.span[v]) if unit else values,
                                        dtype=np.float32)  # fmt: skip

        def predicted(target: np.ndarray, past: list, distances: list, v: int, budget: float, own: int,
                      probe: float):  # fmt: skip
            """``target`` coded as its residual against its prediction from ``past`` (its references'
            decoded values, ``distances`` timesteps away): (bytes with the coefficients, the reader's
            values, squared error, base, stream, bound, coefficients, motion), or None where the
            probe says it cannot pay."""
            c, motion, guess, residual_bytes = temporal.fitted(past, target, probe, distances)
            if not temporal.promising(target, guess, probe, residual_bytes):
                return None
            side = temporal.side_bytes(motion)
            p_base, p_blob, p_bound, residual = code_residual(target - guess, v, budget, own, side)
            guess += residual  # what the reader adds up
            return (len(p_blob) + side, guess, bases.sse(guess, target), p_base, p_blob, p_bound, c, motion)

        # at equal bytes per stream, the keyframe of a chain (a slab of a variable over a group of
        # timesteps) that time pays on gets KEY_WEIGHT times its share and the chain's other streams
        # the rest: every timestep after it is predicted from it, so its bytes count more than once
        weigh = kind == "stream" and every > 1

        def budget_of(v: int, target: np.ndarray) -> float:
            return alloc.get("bytes_per_voxel", 0.0) * scale[v] * target.size

        def keyframe(v: int, s: int, steps: list[int], memo: dict) -> tuple:
            """The stream of slab s of variable v at a group's keyframe ``steps[0]`` as that group
            codes it (the same bytes wherever it is coded: an open group before it codes it again
            for its values): (base, stream, bound, values), the stream on its own at its share
            (bytes, values, squared error), whether it is weighed, the probe's stream of the
            next timestep (base, stream, bound, values) or None, and the stream at its share
            (base, stream, bound, values: the first where it is not weighed). ``memo``: kept by
            keyframe, for the chain's other orders."""
            i, n = steps[0], len(steps)
            if i in memo:
                return memo[i]
            target = target_of(i, v, s)
            budget = budget_of(v, target)
            coded = single = code(target, v, budget)
            own = (len(coded[1]), coded[3], bases.sse(coded[3], target))
            weighed, ahead = False, None
            if weigh and n >= temporal.KEY_GROUP:
                # the probe: the next timestep predicted from this stream, both at their share
                following = target_of(steps[1], v, s)
                ahead = nxt = code(following, v, budget)
                trial = predicted(following, [coded[3]], [steps[1] - i], v, budget, len(nxt[1]),
                                  coded[2] / float(self.span[v]))  # fmt: skip
                if trial is not None and trial[2] < temporal.KEY_PROBE * bases.sse(nxt[3], following):
                    weighed = True
                    coded = code(target, v, temporal.KEY_WEIGHT * budget)
            memo[i] = (coded, own, weighed, ahead, single)
            return memo[i]

        def code_chain(v: int, s: int, steps: list[int], order: list[int],
                       after: list[int] | None, memo: dict) -> tuple[float, dict]:  # fmt: skip
            """The chain of slab s of variable v over a group's ``steps`` coded in ``order``, each
            stream from the nearest coded before it (temporal.references): its cost (at equal bytes
            its squared error, else its bytes) and, per timestep, what is written; and where its
            keyframe is weighed, the same of the chain without time (every stream on its own at its
            share, as the store without time codes it), else None and None. ``after``: the next
            group's steps where ``order`` refers to its keyframe (an open group, format 13), whose
            stream that group writes. ``memo``: the keyframes coded, shared by a chain's orders."""
            refs_of = temporal.references(order)
            last_use = {r: max((j for j, u in enumerate(order) if r in refs_of[u]), default=-1) for r in order}
            decoded: dict = {}  # timestep: decoded values, while a timestep coded after refers to it
            n, ahead = len(steps), None
            written = [t for t in order if after is None or t != after[0]]
            share = dict.fromkeys(written, 1.0)  # each stream's factor on its budget: the keyframe's weighed below
            out: dict = {}
            plain: dict = {}  # the chain without time, where the keyframe is weighed
            weighed = False
            for idx, i in enumerate(order):
                if after is not None and i == after[0]:  # the next group's keyframe: its values alone
                    decoded[i] = keyframe(v, s, after, memo)[0][3]
                    continue
                target = target_of(i, v, s)
                budget = budget_of(v, target)
                pred, c, m = 0, np.zeros(temporal.COEFS, dtype=np.float32), (0, 0, 0)
                if idx == 0:
                    (base, blob, bound, values), own, weighed, ahead, single = keyframe(v, s, steps, memo)
                    reference, err = own, bases.sse(values, target)
                    if weighed:
                        share = temporal.shares(order, None if after is None else after[0])
                    past = []
                else:
                    # the stream on its own at its share: what it is without time
                    alone, ahead = (ahead, None) if n > 1 and i == steps[1] else (None, ahead)
                    base, blob, bound, values = single = alone or code(target, v, budget)
                    own = (len(blob), values, bases.sse(values, target))
                    reference = own  # the store without time: every stream on its own at its share
                    err = own[2]
                    past = [decoded[r] for r in refs_of[i]]
                if past:
                    distances = [i - r for r in refs_of[i]]
                    probe = bound / (1.0 if kind == "bound" else float(self.span[v]))
                    if share[i] == 1:
                        new = predicted(target, past, distances, v, budget, own[0], probe)
                        take = new is not None and better(new, own, target, v)
                    else:  # a chain whose keyframe took more: the stream has more or less than its share
                        less = budget * share[i]
                        new = predicted(target, past, distances, v, less, int(less), probe)
                        if new is None or new[2] > reference[2]:
                            # time does not pay here: the stream on its own within the bytes left to it
                            base, blob, bound, values = code(target, v, less)
                            own = (len(blob), values, bases.sse(values, target))
                            err = own[2]
                        take = new is not None and (new[2] <= reference[2] or better(new, own, target, v))
                    if take:
                        (_, values, err, base, blob, bound, c, m), pred = new, len(past)
                refs = np.zeros(temporal.MAX_ORDER, dtype=np.int16)
                refs[:pred] = [r - i for r in refs_of[i]][:pred]
                out[i] = {"base": base, "blob": blob, "bound": bound, "values": values, "pred": pred, "coef": c,
                          "motion": m, "refs": refs, "err": err, "reference": reference[::2],
                          "bytes": len(blob) + (temporal.side_bytes(m) if pred else 0)}  # fmt: skip
                if weighed:
                    plain[i] = {**out[i], "base": single[0], "blob": single[1], "bound": single[2],
                                "values": single[3], "pred": 0, "coef": np.zeros(temporal.COEFS, dtype=np.float32),
                                "motion": (0, 0, 0), "refs": np.zeros(temporal.MAX_ORDER, dtype=np.int16),
                                "err": reference[2], "bytes": reference[0]}  # fmt: skip
                decoded[i] = values
                for r in [r for r in decoded if last_use[r] <= idx]:  # no timestep after refers to it
                    del decoded[r]
            key = "err" if equal_bytes else "bytes"
            if not weighed:
                return sum(float(o[key]) for o in out.values()), out, None, None
            return sum(float(o[key]) for o in out.values()), out, sum(float(o[key]) for o in plain.values()), plain

        # the groups, cut at each block's first timestep (``blocks``: each block a SLURM job), and
        # each group whose next group's keyframe is in its block open (format 13): its pyramid
        # between the two keyframes. A block's last group stays closed, so that each block codes
        # on its own, and one encode of every timestep writes what the blocks' jobs write
        wanted, cut, following = set(timesteps), [], {}
        blocks = max(1, int(self.config.get("blocks", 1)))
        for b in range(min(blocks, self.shape[0])):
            part = temporal.groups([t for t in block_timesteps(self.shape[0], blocks, b) if t in wanted], every)
            following.update({g[0]: part[j + 1] for j, g in enumerate(part[:-1])})
            cut += part
        # the keyframes a group before may be predicted from: coded as the probe decides, always
        referred = {g[0] for g in following.values()}

        def encode_group(steps: list[int]) -> dict:
            # each chain (a slab of a variable over the group) coded in time order (each stream from
            # the timesteps before it) and in a pyramid (from either side: between this keyframe and
            # the next where the group is open, temporal.open_coding_order, else temporal.coding_order),
            # the better kept: on the time-dense flame the pyramid, 2 dB nearer at 32:1 (closed); on the
            # time-dense turbulence time order, 0.4 dB nearer (bench/temporal.py)
            after = following.get(steps[0]) if every > 1 and len(steps) > 1 else None
            orders = [(list(steps), None)]
            if after is not None:
                orders.append((temporal.open_coding_order(steps, after[0]), after))
            elif every > 1 and temporal.coding_order(steps) != list(steps):
                orders.append((temporal.coding_order(steps), None))

            def best_chain(v: int, s: int) -> tuple[dict, str | None]:
                """The chain's better order's streams, and the digest of the next group's keyframe's
                stream where that order refers to it. Where the keyframe was weighed and the chain
                came out farther from the data than without time (the bytes the keyframe took cost the
                other streams more than time gave them back), the chain without time, unless a group
                before may be predicted from this keyframe as weighed (``referred``)."""
                memo: dict = {}
                (cost, out, plain_cost, plain), nxt = min(
                    ((code_chain(v, s, steps, order, nxt, memo), nxt) for order, nxt in orders),
                    key=lambda c: c[0][0])  # fmt: skip
                if plain is not None and steps[0] not in referred and plain_cost < cost:
                    return plain, None
                return out, None if nxt is None else hashlib.sha256(memo[nxt[0]][0][1]).hexdigest()

            best = {(v, s): best_chain(v, s) for v in range(k) for s in range(nslabs)}
            chains = {key: out for key, (out, _) in best.items()}
            # what an open group's streams were predicted from, and what this group's keyframe is:
            # checked against each other once every group is coded (below)
            uses = {key: digest for key, (_, digest) in best.items() if digest is not None}
            keyframes = {key: hashlib.sha256(out[steps[0]]["blob"]).hexdigest() for key, out in chains.items()}
            saved = [{"bytes": 0, "bytes_without_time": 0, "sse": 0.0, "sse_without_time": 0.0} for _ in range(k)]
            for i in steps:
                if self.mask is not None:
                    group["mask"][i] = np.asarray(self.mask[i])
                bounds = np.zeros((k, nslabs))
                which = np.zeros(bounds.shape, dtype=np.uint8)
                pred = np.zeros(bounds.shape, dtype=np.uint8)
                coef = np.zeros((k, nslabs, temporal.COEFS), dtype=np.float32)
                motion = np.zeros((k, nslabs, 3), dtype=np.int8)
                refs = np.zeros((k, nslabs, temporal.MAX_ORDER), dtype=np.int16)
                coded = np.empty(self.shape[1:], dtype=np.float32)
                for v in range(k):
                    for s, (a, b) in enumerate(self.slabs):
                        o = chains[v, s].pop(i)
                        bounds[v, s], pred[v, s], coef[v, s] = o["bound"], o["pred"], o["coef"]
                        motion[v, s], refs[v, s] = o["motion"], o["refs"]
                        saved[v]["bytes"] += o["bytes"]
                        saved[v]["bytes_without_time"] += o["reference"][0]
                        saved[v]["sse"] += o["err"]  # in the store's space: a ratio per variable is reported
                        saved[v]["sse_without_time"] += o["reference"][1]
                        coded[v, a:b] = o["values"]
                        base, blob = o["base"], o["blob"]
                        which[v, s] = self.bases.index(base)
                        # a plain Zarr reader decodes it through cvr's codec of its base, to the
                        # data's units where it holds values (cvr.codecs.zarr_codec)
                        scale_to, offset = (float(np.float32(self.span[v])), 0.0 if pred[v, s] else
                                            float(np.float32(self.vmin[v]))) if unit else (1.0, 0.0)  # fmt: skip
                        write_stream(sz3, sz3_array_name(i, v, s).split("/", 1)[1], blob, base,
                                     (b - a, *self.shape[3:]), scale_to, offset,
                                     attrs={"timestep": i, "variable": names[v], "z": [a, b],
                                            "holds": "residual" if pred[v, s] else "values"},
                                     # a dimension a slab: slabs differ in length, and xarray opens the group
                                     dimension_names=(f"z_slab{s}", "y", "x"))  # fmt: skip
                group["sz3_bound"][i] = bounds
                group[BASE_ARRAY][i] = which
                group[temporal.PRED_ARRAY][i] = pred
                group[temporal.COEF_ARRAY][i] = coef
                group[temporal.MOTION_ARRAY][i] = motion
                group[temporal.REFS_ARRAY][i] = refs
                if net is None:
                    group[CORRECTED_ARRAY][i] = np.zeros(bounds.shape, dtype=np.uint8)
                else:
                    volume = np.asarray(self.data[i], dtype=np.float32)
                    group[CORRECTED_ARRAY][i] = self._worth_correcting(net, volume, coded, bounds, plan["space"])
            return {"saved": saved, "first": steps[0], "next": after[0] if after else None, "uses": uses,
                    "keyframes": keyframes}  # fmt: skip

        done = map_timesteps(encode_group, cut, self.config, desc="encode",
                             unit="group")  # fmt: skip
        # an open group's streams are predicted from the next group's keyframe as this job coded it
        # again: the stream that group wrote must be that one, or the reader would add the
        # prediction to other values (the encoder is deterministic; this is the guard that says so)
        keyframes = {d["first"]: d["keyframes"] for d in done}
        for d in done:
            for (v, s), digest in d["uses"].items():
                if keyframes[d["next"]][v, s] != digest:
                    raise CvrError(f"{self.raw_path}: the keyframe of variable {v}, slab {s} at timestep {d['next']} "
                                   f"came out differently when coded again for the group before it (timesteps "
                                   f"{d['first']} on), so that group's streams would decode to other values; "
                                   "nothing is written.")  # fmt: skip
        return {"exact_values": 0, "temporal": _summed([d["saved"] for d in done]) if done else []}

    def _streams_by_base(self, path: Path) -> dict[str, int]:
        """How many of the store's streams each base codes."""
        counts = np.bincount(np.asarray(zarr.open_array(path / BASE_ARRAY, mode="r")[...]).ravel(),
                             minlength=len(self.bases))  # fmt: skip
        return {base: int(n) for base, n in zip(self.bases, counts, strict=False)}

    def _temporal_attrs(self, path: Path, written: dict) -> dict:
        """Time in the store: the keyframe interval, how many streams are predicted, and per
        variable what time saved (bytes within the bound, or dB at the same bytes)."""
        pred = np.asarray(zarr.open_array(path / temporal.PRED_ARRAY, mode="r")[...])
        out = {"keyframe_every": int(self.config["encode"]["temporal"]["keyframe_every"]),
               "predicted_streams": int((pred > 0).sum()), "streams": int(pred.size), "per_variable": {}}
        for name, fig in zip(self.raw.attrs["variables"], written.get("temporal") or [], strict=False):
            both = fig["sse"] > 0 and fig["sse_without_time"] > 0
            db = 10 * np.log10(fig["sse_without_time"] / fig["sse"]) if both else 0.0
            out["per_variable"][name] = {"bytes": int(fig["bytes"]), "db_gained": round(float(db), 4),
                                         "bytes_without_time": int(fig["bytes_without_time"])}  # fmt: skip
        return out

    def finish(self, path: Path, plan: dict, written: dict, encode_seconds: float, choice: dict) -> dict:
        t, k, z, y, x = self.shape
        group = zarr.open_group(path, mode="r+")
        n_params = 0
        if plan["correction"] is not None:
            weights = group.create_group("correction")
            for name, values in plan["correction"]["weights"].items():
                arr = np.array(values, dtype=np.float16)
                weights.create_array(name, shape=arr.shape, dtype="float16", chunks=arr.shape or (1,),
                                     compressors=with_checksum(), config=ARRAY_CONFIG)[...] = arr  # fmt: skip
                n_params += arr.size
        raw_bytes = 4 * t * k * z * y * x
        stream_bytes = sum(chunk_bytes(path / name) for name in self.block_arrays(plan, written))
        accounting = {
            "raw_bytes": raw_bytes, "latent_format": "sz3", "latent_bytes": stream_bytes,
            "decoder_parameters": n_params, "decoder_bytes": 2 * n_params, "total_bytes": stream_bytes + 2 * n_params,
            "ratio_with_decoder": raw_bytes / (stream_bytes + 2 * n_params),
            "ratio_without_decoder": raw_bytes / stream_bytes,
            "note": "latent_bytes: the base codecs' streams, their bases and bounds and where the correction is "
                    "added, as stored "
                    "(CRC-32C included); decoder: the correction network's float16 weights",
        }  # fmt: skip
        self.count_mask(path, accounting)
        raw_attrs = self.raw.attrs.asdict()
        codec = {"name": corrected.NAME,
                 "label": label_of(plan["allocation"].get("bases", self.bases), plan["correction"] is not None),
                 "allocation": plan["allocation"], "slab": self.slab, "space": plan["space"],
                 "bases": list(self.bases), "streams_by_base": self._streams_by_base(path),
                 "temporal": self._temporal_attrs(path, written),
                 "correction": None if plan["correction"] is None else {
                     "network": plan["correction"]["network"], "training": plan["correction"]["training"],
                     "precision": "bf16" if self.precision == torch.bfloat16 else "fp32",
                     "clamp": "each correction within its stream's bound (array sz3_bound: SZ3's error bound, "
                              "or the stream's largest error where its base has none), so every value within "
                              "twice that bound",
                     "where": f"added to the streams where array {CORRECTED_ARRAY} holds 1: those it brought nearer "
                              "the data"},
                 "plan": {key: value for key, value in plan.items() if key not in ("correction", "allocation")},
                 "choice": choice}  # fmt: skip
        group.attrs.update(store_attrs(
            model=None, training={}, raw_attrs=raw_attrs, shape=self.shape, pad=None, stats=self.stats,
            span=self.span, accounting=accounting, rate=None, bound=self.bound_attrs(0), masked=self.mask is not None,
            codec=codec, timing={"encode_seconds": encode_seconds,
                                 "encode_mvox_s": t * k * z * y * x / encode_seconds / 1e6,
                                 "device": str(self.device), "dask_workers": self.workers},
        ))  # fmt: skip
        self.seal_and_verify(path)
        return accounting


