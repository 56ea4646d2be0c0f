"""Corrected SZ3's plan: the base codecs' bytes and bounds chosen on a sample of the dataset
(SZ3, SPERR, ZFP: :mod:`cvr.codecs.bases`), and the correction trained on that sample and
kept where it pays (:class:`Planner`)."""

from __future__ import annotations

import logging
import math
import time
from collections import Counter

import numpy as np

from cvr.codecs import bases, corrected, sz3, temporal
from cvr.formats.stats import from_unit, to_unit
from cvr.progress import progress
from cvr.quality import PSNR_CEILING, psnr

log = logging.getLogger("cvr")

#: dB on the sample by which one bound for all, or bytes shared by variable, must beat bytes
#: shared by stream (SZ3's own way, as the baseline spends them) to be chosen over it
PREFER_MARGIN_DB = 0.05

#: the share of a try's training minutes (correction.minutes, a safety net) a smaller network is given
SMALLER_SHARE = 0.5

#: SZ3's bounds searched, as fractions of a variable's range (the SZ3 baseline searches up to 1.0 too)
LO, HI = 1e-7, 1.0

#: the store's bytes besides the streams (cvr.codecs.corrected_sz3.encoder's per-timestep arrays):
#: each array's chunk a timestep, and each stream's share of them and its own CRC-32C (measured)
OVERHEAD_PER_TIMESTEP, OVERHEAD_PER_STREAM = 60.0, 31.0

#: the timings of the plan's decode estimate (:meth:`Planner.decode_share`) are the least of this many
TIMING_REPEATS = 3

#: the margins (dB) tried, in order, by which SPERR's stream must be nearer the data than the faster
#: bases' to be kept where the store of the nearest bases would decode too slowly (Planner._slower_margin):
#: the last, infinite, leaves SPERR out
SLOWER_MARGINS_DB = (0.25, 0.5, 1.0, 2.0, 4.0, math.inf)
#: the least voxels of the sample for that: below, a stream's decode is the reader's own work more
#: than its base's and the estimate reads noise (3 x 2 x 16x24x32 voxels: 8 % of SZ3's speed with
#: SPERR, 8 % without), so the choice of the bases would follow the timings' noise from run to run
SLOWER_MIN_VOXELS = 1 << 18

#: where some variables' streams leave this fraction of the budget or more unspent, the others get it
FILL_SHORT = 0.03
#: tries at giving it to them (each half the last) before every stream keeps its own share
FILL_TRIES = 3


def nearer(corrected_values: np.ndarray, plain: np.ndarray, original: np.ndarray) -> bool:
    """Whether the correction brings a stream nearer the original than SZ3's own values (squared error)."""
    return bool(np.sum(np.square(corrected_values - original, dtype=np.float64)) <
                np.sum(np.square(plain - original, dtype=np.float64)))  # fmt: skip


class Planner:
    """The sample's pieces (original values, and in [0, 1]), their streams by bound (cached),
    and the ways to spend bytes on them, for one plan of ``codec`` (a CorrectedSZ3Codec).

    Bytes are spent in whichever of three ways gives the sample the higher mean PSNR: one
    bound for all (a fraction of each variable's range), the bytes shared equally among the
    variables, or equally among all streams (each stream its own bound, as the SZ3 baseline
    is given its budget volume by volume); the last alone where the sample is part of the
    dataset."""

    def __init__(self, codec, mode: str, target: float | None):
        self.codec, self.mode, self.target = codec, mode, target
        self.k = k = codec.shape[1]
        boxes = codec._sample()
        data = codec.data
        self.originals = [np.stack([np.asarray(data[i, v, zs, ys, xs], dtype=np.float32) for v in range(k)])
                          for i, zs, ys, xs in boxes]  # fmt: skip
        self.n = len(self.originals)
        self.fraction = sum(o.size for o in self.originals) / float(np.prod(codec.shape))
        self.sampled = sorted({i for i, *_ in boxes})
        log.info("encode: the sample: %d pieces of %s voxels at %d of %d timesteps, %.1f %% of the dataset",
                 self.n, "x".join(map(str, self.originals[0].shape[1:])), len(self.sampled), codec.shape[0],
                 100 * self.fraction)  # fmt: skip
        self.raw_bytes = 4 * float(np.prod(codec.shape))
        # what the store holds besides the streams, a timestep's arrays of each stream's bound,
        # base, prediction and flags (zstd and CRC-32C each) and each stream's CRC-32C: 2.6 %
        # of a 64:1 store of 200 timesteps of 2 x 32^3, 0.1 % of 10 of 4 x 64^3
        self.overhead = float(codec.shape[0]) * (OVERHEAD_PER_TIMESTEP + OVERHEAD_PER_STREAM * k * len(codec.slabs))
        # SZ3 codes values in [0, 1], as the SZ3 baseline is given them; an error bound, the values themselves
        self.space = "original" if mode == "error_bound" else "unit"
        self.vmin, self.span = codec.vmin, codec.span
        self.units = [np.stack([to_unit(o[v], self.vmin[v], self.span[v]) for v in range(k)]) for o in self.originals]
        self.bases = tuple(codec.bases)
        self.cache: dict[tuple, tuple[str, bytes]] = {}  # (base, stream) by (piece, variable, bound)
        self.fits: dict[tuple, dict] = {}  # each base's stream by (piece, variable, budget)
        # the decode estimate's (decode_share), where the plan makes one: SZ3's streams of the sample
        # (base, stream, shape), the least time they took, and the pieces the predictions may reach
        self._yardstick: list[tuple] | None = None
        self.sz3_seconds: float | None = None
        self._predicted_pieces = 0

    # the base codecs' streams of the sample

    @staticmethod
    def _key(i: int, v: int, bound: float) -> tuple:
        return (i, v, float(f"{bound:.12g}"))

    def span_of(self, v: int) -> float:
        return float(self.span[v])

    def stream(self, i: int, v: int, bound: float) -> tuple[str, bytes]:
        """A piece's stream of variable v at ``bound`` (original units) and its base: under an
        error bound the smallest of the bases' within it, as the writer codes; else SZ3's."""
        key = self._key(i, v, bound)
        if key not in self.cache:
            self.cache[key] = (bases.smallest_at_bound(self.originals[i][v], bound, self.bases)
                               if self.space == "original" else
                               ("sz3", sz3.sz3_compress(self.units[i][v], bound / self.span_of(v))))  # fmt: skip
        return self.cache[key]

    def fitted(self, i: int, v: int, budget: float, use: tuple[str, ...], margin: float = 0.0) -> float:
        """A stream's bound (original units) for the stream nearest the data within ``budget``
        among the bases ``use`` (:func:`cvr.codecs.bases.nearest_at_budget`, as the writer codes;
        ``margin``: its slower_margin_db)."""
        memo = self.fits.setdefault((i, v, float(budget)), {})
        base, blob, e = bases.nearest_at_budget(self.units[i][v], budget, use, self.codec.search, memo, margin)
        bound = e * self.span_of(v)
        self.cache[self._key(i, v, bound)] = (base, blob)
        return bound

    def bases_of(self, alloc: list[np.ndarray]) -> dict[str, int]:
        """How many of the sample's streams each base codes under ``alloc``."""
        return dict(Counter(base for base, _ in self.streams_of(alloc)))

    def streams_of(self, alloc: list[np.ndarray]) -> list[tuple[str, bytes]]:
        """The sample's streams under ``alloc``, each with its base."""
        return [self.stream(i, v, alloc[i][v]) for i in range(self.n) for v in range(self.k)]

    def nbytes(self, alloc: list[np.ndarray]) -> float:
        """Estimated bytes of the whole dataset's store (its streams and what it holds with
        them), per-block per-variable bounds."""
        return sum(len(blob) for _, blob in self.streams_of(alloc)) / self.fraction + self.overhead

    def decoded(self, alloc: list[np.ndarray]) -> list[np.ndarray]:
        """As the store's reader decodes: each stream's base, then from [0, 1] to original units where coded so."""
        out = []
        for i, o in enumerate(self.originals):
            values = [bases.decode(*self.stream(i, v, alloc[i][v]), o.shape[1:]) for v in range(self.k)]
            if self.space == "unit":
                values = [from_unit(u, self.vmin[v], self.span[v]) for v, u in enumerate(values)]
            out.append(np.stack(values))
        return out

    def mean_psnr(self, volumes: list[np.ndarray]) -> float:
        values = [psnr(float(np.mean(((d[v].astype(np.float64) - o[v]) / float(self.span[v])) ** 2)))
                  for d, o in zip(volumes, self.originals, strict=True) for v in range(self.k)]  # fmt: skip
        return float(np.mean(np.minimum(values, PSNR_CEILING)))

    def decode_share(self, alloc: list[np.ndarray], net=None) -> float:
        """The store's decode speed under ``alloc`` (with the correction ``net``, a CorrectionNet,
        where given) as a share of SZ3's, estimated on the sample: SZ3's yardstick streams
        (:meth:`plan`) decoded one at a time, as a scientist runs SZ3, against the sample decoded
        as the store's reader decodes a pass (:meth:`_store_pass`), the two timed in turn, the
        least of :data:`TIMING_REPEATS` each. (Timed apart, the yardstick once before the
        training and each try after it, each part warm in a loop of its own, the estimate had
        kept an 8 x 3 correction on the hydration kind at 128:1 at 26 % where the store decoded
        at 7 %: SZ3's yardstick read 37 ms where it takes 21 to 25, and the correction run piece
        after piece, its kernels warm, half of its time in a pass.)"""
        yardstick = self._yardstick
        which = [base for base, *_ in yardstick]
        sz3_best = store_best = math.inf
        for _ in range(TIMING_REPEATS):
            inference = net.for_inference() if net is not None else None  # as a store opened anew makes it
            start = time.perf_counter()
            bases.decode_each(bases.decode, yardstick, which)
            middle = time.perf_counter()
            self._store_pass(alloc, inference)
            sz3_best, store_best = min(sz3_best, middle - start), min(store_best, time.perf_counter() - middle)
        self.sz3_seconds = sz3_best if self.sz3_seconds is None else min(self.sz3_seconds, sz3_best)
        return sz3_best / max(store_best, 1e-9)

    def _store_pass(self, alloc: list[np.ndarray], inference=None) -> None:
        """The sample decoded as the store's reader decodes a pass over its timesteps, piece by
        piece: the piece's streams side by side (:func:`cvr.codecs.bases.decode_each`: SPERR's on
        the decoding threads), then on the pieces a prediction from time may reach (all but a
        keyframe's share of them) every stream predicted from :data:`cvr.codecs.temporal.MAX_ORDER`
        references with every term, at most what the writer predicts (it decides per stream after
        the plan), side by side on the decoding threads; then the correction (``inference``, on the
        encoding machine's device and precision), else the values to original units."""
        coef = np.full(temporal.COEFS, 0.1, dtype=np.float32)

        def predicted(values: np.ndarray) -> np.ndarray:
            guess = temporal.predict([values] * temporal.MAX_ORDER, coef)
            guess += values  # as the reader adds the residual
            return guess

        codec, unit = self.codec, self.space == "unit"
        for i, o in enumerate(self.originals):
            items = [(*self.stream(i, v, alloc[i][v]), o.shape[1:]) for v in range(self.k)]
            values = bases.decode_each(bases.decode, items, [base for base, *_ in items])
            if i < self._predicted_pieces:
                values = bases.side_by_side(predicted, [(u,) for u in values])
            if inference is not None:
                corrected.correct(inference, np.stack(values), self.vmin, self.span, alloc[i], codec.device,
                                  codec.precision, unit=unit)  # fmt: skip
            elif unit:
                for v, u in enumerate(values):
                    u *= self.span[v]
                    u += self.vmin[v]

    def uniform(self, bound: np.ndarray) -> list[np.ndarray]:
        return [np.asarray(bound, dtype=np.float64)] * self.n

    def _bound(self, relative: float) -> np.ndarray:
        return relative * self.span.astype(np.float64)

    # the ways to spend bytes

    def allocate(self, budget: float, use: tuple[str, ...]) -> dict:
        """The best of the three ways to spend ``budget`` (bytes of the whole dataset), each stream
        of the per-stream way in the nearest of the bases ``use`` (one bound, or bytes shared by
        variable, are SZ3's: a bound means the same for every stream only within one base). Where the
        sample is part of the dataset, bytes per stream alone: a bound found on a part says
        little of the bytes it takes elsewhere (on 16 timesteps of 256^3, one sampled, one bound
        took 1.8 times the budget), while a budget per stream is met by every stream."""
        found, k = [], self.k
        if "sz3" in use and self.fraction < 1.0:
            log.info("encode: the sample is %.1f %% of the dataset, so SZ3's bytes are spent per stream",
                     100 * self.fraction)  # fmt: skip
        elif "sz3" in use:
            rel = corrected.bisect_bound(lambda e: self.nbytes(self.uniform(self._bound(e))), budget, LO, HI)
            found.append({"kind": "one", "bound": self._bound(rel)})
            if k > 1:
                shared = [corrected.bisect_bound(
                    lambda e, v=v: sum(len(self.stream(i, v, e * self.span_of(v))[1]) for i in range(self.n)),
                    (budget - self.overhead) / k, LO, HI) * self.span_of(v) for v in range(k)]  # fmt: skip
                found.append({"kind": "shared", "bound": np.array(shared)})
        density = max(0.0, budget - self.overhead) / float(np.prod(self.codec.shape))  # stream bytes a voxel
        scale, per_stream = self._filled(density, use)
        found.append({"kind": "stream", "bytes_per_voxel": density, "blocks": per_stream,
                      **({"variable_scale": scale} if any(f != 1.0 for f in scale) else {})})  # fmt: skip
        for f in found:
            f["sample"] = f["blocks"] if f["kind"] == "stream" else self.uniform(f["bound"])
            f["psnr"] = self.mean_psnr(self.decoded(f["sample"]))
        # each stream its own bound is what the SZ3 baseline does: another way only where it wins clearly
        best = max(found, key=lambda f: f["psnr"])
        if best["psnr"] < found[-1]["psnr"] + PREFER_MARGIN_DB:
            best = found[-1]
        log.info("encode: %s: bytes spent %s (sample PSNR %s); the sample's streams coded with %s",
                 "/".join(bases.LABELS[b] for b in use), best["kind"],
                 ", ".join(f"{f['kind']} {f['psnr']:.2f} dB" for f in found),
                 ", ".join(f"{bases.LABELS[b]} {n}" for b, n in self.bases_of(best["sample"]).items()))  # fmt: skip
        return {**best, "bases": list(use) if best["kind"] == "stream" else ["sz3"],
                "compared": {f["kind"]: float(f["psnr"]) for f in found}}

    def _per_stream(self, density: float, use: tuple[str, ...], scale: list[float],
                    margin: float = 0.0) -> list[np.ndarray]:  # fmt: skip
        """The sample's streams' bounds at ``density`` bytes a voxel times each variable's ``scale``,
        each stream the nearest of the bases ``use`` (SPERR's by ``margin`` dB: :meth:`fitted`)."""
        return [np.array([self.fitted(i, v, density * scale[v] * self.originals[i][v].size, use, margin)
                          for v in range(self.k)]) for i in range(self.n)]  # fmt: skip

    def _filled(self, density: float, use: tuple[str, ...], margin: float = 0.0) -> tuple[list[float],
                                                                                          list[np.ndarray]]:
        """Each variable's factor on the bytes a voxel its streams are given, and the sample's
        streams' bounds. All 1 (the same bytes a voxel for every stream), except where the
        streams of some variables cannot use their share (a field SZ3 codes as it is in a
        fraction of it: a step between two values, a mostly empty one) and leave
        :data:`FILL_SHORT` of the budget or more unspent: the other variables' streams are then
        given what those leave (200 timesteps of a smooth field and a sharp one at 64:1 had
        come out 74:1), halved until the sample's streams stay within the budget."""
        k, ones = self.k, [1.0] * self.k
        blocks = self._per_stream(density, use, ones, margin)
        used = np.array([len(blob) for _, blob in self.streams_of(blocks)], dtype=np.float64).reshape(self.n, k).sum(0)
        share = np.array([density * sum(o[v].size for o in self.originals) for v in range(k)])
        short = used < (1.0 - FILL_SHORT) * share
        left = float(np.sum(share[short] - used[short]))
        if short.all() or not short.any() or left < FILL_SHORT * float(np.sum(share)):
            return ones, blocks
        extra = left / float(np.sum(share[~short]))
        for _ in range(FILL_TRIES):
            scale = [1.0 + extra if not short[v] else 1.0 for v in range(k)]
            raised = self._per_stream(density, use, scale, margin)
            spent = sum(len(blob) for _, blob in self.streams_of(raised))
            if spent <= float(np.sum(share)):
                log.info("encode: %s's streams leave %.0f %% of their bytes unused; the other variables' "
                         "streams get them (%.2f times their share)",
                         ", ".join(str(self.codec.raw.attrs["variables"][v]) for v in range(k) if short[v]),
                         100 * left / float(np.sum(share[short])), 1.0 + extra)  # fmt: skip
                return scale, raised
            extra /= 2.0
        return ones, blocks

    @staticmethod
    def described(alloc: dict) -> dict:
        out = {"kind": alloc["kind"], **({"compared": alloc["compared"]} if "compared" in alloc else {})}
        if "bases" in alloc:
            out["bases"] = list(alloc["bases"])
        if "slower_margin_db" in alloc:
            out["slower_margin_db"] = float(alloc["slower_margin_db"])
        if alloc["kind"] == "stream":
            out["bytes_per_voxel"] = float(alloc["bytes_per_voxel"])
            if "variable_scale" in alloc:
                out["variable_scale"] = [float(f) for f in alloc["variable_scale"]]
        else:
            out["bound"] = [float(b) for b in alloc["bound"]]
        return out

    def allocations(self, weights: int, enabled: bool) -> tuple[dict, list]:
        """The allocation of the bases alone, and the allocations to try the correction with, in
        order, each a function that finds it (empty: no correction to try)."""
        mode, target = self.mode, self.target
        if mode == "error_bound":  # SZ3 decodes the same everywhere; the margin only covers its float32 check
            alone = {"kind": "bound", "bound": self.codec.bound * (1.0 - 1e-5), "bases": list(self.bases)}
            alone["sample"] = self.uniform(alone["bound"])
            return alone, []
        if mode == "target_ratio":
            budget = self.raw_bytes / target
            alone = self.allocate(budget, self.bases)
            if not (enabled and budget > weights):
                return alone, []
            # SZ3's errors are the ones the correction learns best (on the turbulence kind several dB
            # over SZ3's streams, hundredths over SPERR's): SZ3 with it first, then the nearest bases with it
            uses = list(dict.fromkeys([("sz3",), self.bases] if "sz3" in self.bases else [self.bases]))
            return alone, [lambda w=weights, use=use: self.allocate(budget - w, use) for use in uses]
        # target_psnr: SZ3's loosest bound that keeps it, then a looser one with the network
        rel0 = corrected.bisect_bound(
            lambda e: 0 if self.mean_psnr(self.decoded(self.uniform(self._bound(e)))) >= target else 1, 0.5, LO, HI)
        alone = {"kind": "one", "bound": self._bound(rel0), "bases": ["sz3"]}
        alone["sample"] = self.uniform(alone["bound"])
        if not enabled:
            return alone, []

        def looser(_weights: int = weights) -> dict:  # the bound is the same whatever the weights' bytes
            with_net = {"kind": "one", "bound": self._bound(rel0 * 1.5), "bases": ["sz3"]}
            with_net["sample"] = self.uniform(with_net["bound"])
            return with_net

        return alone, [looser]

    # the plan

    def plan(self) -> dict:
        """The bases' bytes and bounds, and the correction (see CorrectedSZ3Codec.plan_for).

        The correction is tried on SZ3's streams and on the nearest bases' streams (once where
        those are SZ3's); the better that pays is kept, and then the smaller networks of
        ``correction.smaller`` on its bases (:meth:`_smaller`)."""
        cfg, codec = self.codec.settings, self.codec
        net_config = {"variables": self.k, "channels": cfg["channels"], "layers": cfg["layers"]}
        weights = corrected.weight_bytes(net_config)
        out: dict = {"codec": corrected.NAME, "slab": codec.slab, "mode": self.mode, "target": self.target,
                     "space": self.space, "sample": {"blocks": self.n, "fraction": self.fraction,
                                                     "timesteps": self.sampled,
                                                     "box": list(self.originals[0].shape[1:])}}  # fmt: skip
        alone, tries = self.allocations(weights, cfg["enabled"])
        bytes0 = self.nbytes(alone["sample"])
        psnr0 = self.mean_psnr(self.decoded(alone["sample"]))
        out.update(allocation=self.described(alone), correction=None, sample_psnr=psnr0, sample_psnr_alone=psnr0,
                   sample_psnr_sz3=psnr0,
                   estimated_bytes=bytes0, estimated_ratio=self.raw_bytes / bytes0,
                   sample_streams_by_base=self.bases_of(alone["sample"]))  # fmt: skip
        log.info("encode: the base codecs alone: sample PSNR %.2f dB, estimated ratio %.2f:1", psnr0,
                 self.raw_bytes / bytes0)  # fmt: skip
        sz3_alone = alone
        if self.mode == "target_ratio" and "sz3" in self.bases and self.bases != ("sz3",):
            # SZ3 alone, for the record: its streams are cached from the bases' search
            sz3_alone = self.allocate(self.raw_bytes / self.target, ("sz3",))
            out["sample_psnr_sz3"] = sz3_alone["psnr"]
        floor = float(cfg.get("min_decode_share", 0.0))
        slower = (alone["kind"] == "stream" and any(b in bases.SLOWER for b in out["sample_streams_by_base"])
                  and sum(o.size for o in self.originals) >= SLOWER_MIN_VOXELS)  # fmt: skip
        if floor > 0 and (tries or slower):
            # the decode estimate's yardstick: SZ3 as a scientist runs it, its default predictor at one
            # bound (a fraction of each variable's range) for the same bytes, one stream at a time (with
            # the plan's SZ3 streams, each its predictor searched, as the yardstick, the estimate had kept
            # a 4 x 2 correction on the hydration kind at 32:1 at 25 % where the store decoded at 16 %)
            yardstick = sz3_alone["sample"]
            if self.mode == "target_ratio":
                rel = corrected.bisect_bound(lambda e: self.nbytes(self.uniform(self._bound(e))),
                                             self.raw_bytes / self.target, LO, HI)  # fmt: skip
                yardstick = self.uniform(self._bound(rel))
            self._yardstick = [(*self.stream(i, v, yardstick[i][v]), self.originals[i].shape[1:])
                               for i in range(self.n) for v in range(self.k)]  # fmt: skip
            t, every = self.codec.shape[0], int(self.codec.config["encode"]["temporal"]["keyframe_every"])
            if every > 1 and t > 1:  # the share of the pieces a prediction may reach: all but the keyframes'
                self._predicted_pieces = round(self.n * (1.0 - len(range(0, t, every)) / t))
            share = self.decode_share(alone["sample"])
            out["decode_estimate"] = {"min_share": floor, "share_without_correction": share,
                                      "predicted_pieces": self._predicted_pieces}
            if slower and share < floor:  # the bases alone too slow: SPERR only where it is well ahead
                faster = self._slower_margin(alone, floor, share, float(sz3_alone["psnr"]))
                if faster is not None:
                    alone, record = faster
                    out["decode_estimate"]["faster_bases"] = record
                    out["decode_estimate"]["share_without_correction"] = record["share"]
                    psnr0, bytes0 = alone["psnr"], self.nbytes(alone["sample"])
                    out.update(allocation=self.described(alone), sample_psnr=psnr0, sample_psnr_alone=psnr0,
                               estimated_bytes=bytes0, estimated_ratio=self.raw_bytes / bytes0,
                               sample_streams_by_base=self.bases_of(alone["sample"]))  # fmt: skip
        if tries and floor > 0:
            # on the fastest streams a try may use: SZ3's alone where it is one (SPERR's decode slower)
            fastest, cheapest = self._fastest_correction([alone["sample"], sz3_alone["sample"]],
                                                         net_config)  # fmt: skip
            out["decode_estimate"]["share_untrained"] = fastest
            if fastest < floor:  # no size of it can be kept: none trained (a try is a minute or two)
                out["decode_estimate"].update(share_with_correction=None, not_kept=cheapest)
                log.info("encode: with the correction (any of its sizes, estimated on the sample with a network "
                         "made anew) the store would decode at %.0f %% of SZ3's speed at most, below "
                         "correction.min_decode_share's %.0f %%: the bases alone, no correction trained",
                         100 * fastest, 100 * floor)  # fmt: skip
                tries = []
        # one budget of training time for the plan: where the nearest bases are SZ3 on every stream the
        # try on SZ3's streams is the only one, else the two share it (on the default run's data the
        # second try doubled the encode's training, 2 minutes more of a 15-minute run)
        only_sz3 = set(out["sample_streams_by_base"]) == {"sz3"}
        share = 1.0 if only_sz3 else 1.0 / max(1, len(tries))
        best, best_find, tried, seen = None, None, [], []
        # both tries, the better that pays kept: stopping at SZ3's where it beat the nearest bases
        # alone lost 2.2 dB on make run's data (29.23 against 31.46 dB), the nearest bases with the
        # correction being the better there
        for find in tries:
            with_net = find()
            streams = self.streams_of(with_net["sample"])
            if streams in seen:  # the nearest bases chose SZ3 for every stream: the same training again
                log.info("encode: the nearest bases code the sample's streams as SZ3 alone does; the "
                         "correction's try on SZ3's streams stands for both")  # fmt: skip
                continue
            seen.append(streams)
            tried.append(self._try_correction(with_net, net_config, weights, psnr0, bytes0, share))
            if tried[-1]["pays"] and (best is None or tried[-1]["sample_psnr"] > best["sample_psnr"]):
                best, best_find = tried[-1], find
        if best is not None:
            best = self._smaller(best, best_find, psnr0, bytes0, share, tried)
        if best is not None and floor > 0:
            best = self._fast_enough(best, tried, floor, out["decode_estimate"])
        if "decode_estimate" in out:  # SZ3's yardstick: the least time it took in any of the timings
            out["decode_estimate"]["sz3_seconds"] = self.sz3_seconds
        if tried:
            out["tried_corrections"] = [{**{k: v for k, v in t.items() if k != "correction"}, "kept": t is best}
                                        for t in tried]  # fmt: skip
            out["tried_correction"] = out["tried_corrections"][tried.index(best) if best is not None else -1]
        if best is not None:
            out.update(allocation=best["allocation"], sample_psnr=best["sample_psnr"],
                       estimated_bytes=best["estimated_bytes"], estimated_ratio=best["estimated_ratio"],
                       correction=best["correction"])  # fmt: skip
        return out

    def _slower_margin(self, alone: dict, floor: float, share: float, sz3_psnr: float) -> tuple[dict, dict] | None:
        """Where the bases alone (``alone``, bytes per stream) would decode below ``floor`` of SZ3's
        speed (``share``, estimated on the sample): the same bytes with each stream in SPERR (the
        bases of :data:`cvr.codecs.bases.SLOWER`) only where it is :data:`SLOWER_MARGINS_DB` dB
        nearer the data than the faster bases, the least margin that reaches ``floor``, while the
        sample's PSNR stays at least each base's alone at the same bytes (``sz3_psnr`` SZ3's;
        SPERR's found here): the speed is not bought below what a scientist gets from the best
        of them. The allocation (``slower_margin_db``, which the writer weighs SPERR's streams
        by; the faster bases alone where every margin was needed) and the record of what it
        cost; None where no margin keeps the PSNR so, or none makes the store faster. (The bases
        alone had kept SPERR on every stream it was the nearest on: the hydration kind at 128:1
        decoded at 18 % of SZ3's speed, the correction held to 20 %.)"""
        use = tuple(alone["bases"])
        rest = tuple(b for b in use if b not in bases.SLOWER)
        if not rest:
            return None
        density = float(alone["bytes_per_voxel"])
        # the least the sample may be left at: each base alone at the same bytes (SPERR's streams cached)
        singles = {"sz3": sz3_psnr, **{b: float(self.allocate(self.raw_bytes / self.target, (b,))["psnr"])
                                       for b in use if b != "sz3"}}  # fmt: skip
        least = max(singles.values())
        found, tried = None, []  # found: (margin, scale, blocks, PSNR, share), the last margin that kept the PSNR
        nearest = self.streams_of(alone["blocks"])
        for margin in SLOWER_MARGINS_DB:
            # the bytes spent again (_filled): SZ3 may not use a stream's share where SPERR did, and
            # the other variables' streams are given what it leaves
            scale, blocks = self._filled(density, rest) if margin == math.inf else self._filled(density, use, margin)
            tried.append({"margin_db": None if margin == math.inf else margin})
            if self.streams_of(blocks) == nearest:  # SPERR that far ahead on every stream it had: the same
                tried[-1]["same_streams"] = True  # store, whose estimate is not timed again (its noise)
                continue
            psnr_now = tried[-1]["sample_psnr"] = self.mean_psnr(self.decoded(blocks))
            if psnr_now < least:
                break
            found = (margin, scale, blocks, psnr_now, self.decode_share(blocks))
            tried[-1]["share"] = found[4]
            if found[4] >= floor:
                break
        slower_label = "/".join(bases.LABELS[b] for b in bases.SLOWER if b in use)
        why = None
        if found is None:
            why = (f"with any margin the sample's PSNR would fall below {least:.2f} dB, the best base's alone at "
                   "the same bytes")
        elif found[4] <= share:  # no faster (a small slab's decode is the reader's own work)
            why = f"the store would decode no faster with fewer of its streams ({100 * found[4]:.0f} %)"
        if why is not None:
            log.info("encode: the bases alone would decode at %.0f %% of SZ3's speed (estimated on the sample), below "
                     "correction.min_decode_share's %.0f %%; %s kept wherever it is the nearest: %s", 100 * share,
                     100 * floor, slower_label, why)  # fmt: skip
            return None
        margin, scale, blocks, psnr_now, share_now = found
        counts = self.bases_of(blocks)
        log.info("encode: the bases alone would decode at %.0f %% of SZ3's speed (estimated on the sample), below "
                 "correction.min_decode_share's %.0f %%: %s %s (%d of the sample's %d streams), %.0f %% at a "
                 "sample PSNR of %.2f dB (%.2f with it wherever nearest, %.2f the best base's alone)", 100 * share,
                 100 * floor, slower_label, "left out" if margin == math.inf else
                 f"only where it is {margin:g} dB nearer the data than {'/'.join(bases.LABELS[b] for b in rest)}",
                 sum(counts.get(b, 0) for b in bases.SLOWER), self.n * self.k, 100 * share_now, psnr_now,
                 alone["psnr"], least)  # fmt: skip
        record = {"share_all_bases": share, "share": share_now, "sample_psnr_all_bases": float(alone["psnr"]),
                  "sample_psnr": psnr_now, "sample_psnr_each_base_alone": singles,
                  "margin_db": None if margin == math.inf else margin, "tried": tried,
                  "sample_streams_by_base": counts}  # fmt: skip
        out = {**alone, "blocks": blocks, "sample": blocks, "psnr": psnr_now}
        out.pop("variable_scale", None)
        if any(f != 1.0 for f in scale):
            out["variable_scale"] = scale
        if margin == math.inf:
            out["bases"] = list(rest)
        else:
            out["slower_margin_db"] = margin
        return out, record

    def _fastest_correction(self, allocs: list[list[np.ndarray]], net_config: dict) -> tuple[float, dict]:
        """The decode share (:meth:`decode_share`) of the store with the cheapest correction the
        plan could keep (``correction.channels`` x ``layers`` or the smallest of
        ``correction.smaller``) on a network made anew, before any is trained (its cost is its
        size's, whatever its weights), on the fastest of ``allocs`` (the streams the tries may
        use: SZ3's alone decode faster than the nearest bases' where those are SPERR's, and the
        first try is on SZ3's). (On 150 timesteps of 2 x 32^3 the plan trained three networks,
        3 minutes of a 7-minute encode, then kept none: each would decode at 6 % of SZ3's speed.)
        Also that network's config."""
        sizes = [(int(net_config["channels"]), int(net_config["layers"]))]
        sizes += [(int(c), int(n)) for c, n in self.codec.settings.get("smaller", [])]
        channels, layers = min(sizes, key=lambda cn: cn[0] * cn[0] * cn[1])
        net = corrected.CorrectionNet(self.k, channels, layers).to(self.codec.device)
        distinct = [a for i, a in enumerate(allocs) if not any(a is b for b in allocs[:i])]
        share = max((self.decode_share(a, net) for a in distinct), default=0.0)
        return share, {"variables": self.k, "channels": channels, "layers": layers}

    def _smaller(self, best: dict, find, psnr0: float, bytes0: float, share: float, tried: list) -> dict:
        """The correction of the smallest of ``correction.smaller`` (channels x layers, tried in
        order on the bases ``best`` was kept on, each its own weights counted) that is as good as
        ``best`` on the sample: at a target ratio within ``correction.smaller_within_db`` of its
        PSNR, at a target PSNR no more bytes; ``best`` where none is. A smaller network decodes
        faster: on the hydration kind at 8:1 a 4 x 2 network gives the PSNR of the 8 x 3 one and
        the store decodes 1.7 times as fast; at 32:1 and 128:1 it is 0.8 and 1.7 dB behind on the
        sample, and not kept (bench/correction_size.py)."""
        cfg = self.codec.settings
        sizes = sorted({(int(c), int(n)) for c, n in cfg.get("smaller", [])}, key=lambda cn: cn[0] * cn[0] * cn[1])
        main = best["correction"]["network"]
        for channels, layers in sizes:
            if channels * channels * layers >= main["channels"] ** 2 * main["layers"]:
                continue  # not smaller than the one kept
            net_config = {"variables": self.k, "channels": channels, "layers": layers}
            weights = corrected.weight_bytes(net_config)
            # half a try's training time: a smaller network takes fewer seconds a step
            t = self._try_correction(find(weights), net_config, weights, psnr0, bytes0, SMALLER_SHARE * share)
            tried.append(t)
            good = t["pays"] and (t["sample_psnr"] >= best["sample_psnr"] - float(cfg["smaller_within_db"])
                                  if self.mode != "target_psnr" else t["estimated_bytes"] <= best["estimated_bytes"])
            log.info("encode: the correction of %d x %d (%d bytes of weights) against %d x %d's: sample PSNR %.2f "
                     "against %.2f dB; %s", channels, layers, weights, main["channels"], main["layers"],
                     t["sample_psnr"], best["sample_psnr"], "kept: it decodes faster" if good else "not kept")
            if good:
                return t  # the sizes in order of their cost: the first as good is the smallest
        return best

    @staticmethod
    def _fast_enough(best: dict, tried: list, floor: float, estimate: dict) -> dict | None:
        """``best``, or where its store would decode below ``floor`` of SZ3's speed (estimated on the
        sample), the try that pays with the highest sample PSNR among those fast enough (a smaller
        network of ``correction.smaller``), or None: no correction. ``estimate``: the plan's record."""
        estimate["share_with_correction"] = best["decode_share"]
        if best["decode_share"] >= floor:
            return best
        fast = [t for t in tried if t["pays"] and t["decode_share"] >= floor]
        chosen = max(fast, key=lambda t: t["sample_psnr"]) if fast else None
        estimate["share_with_correction"] = None if chosen is None else chosen["decode_share"]
        estimate["not_kept"] = best["network"]
        log.info("encode: with the correction of %d x %d the store would decode at %.0f %% of SZ3's speed (estimated "
                 "on the sample), below correction.min_decode_share's %.0f %%: %s", best["network"]["channels"],
                 best["network"]["layers"], 100 * best["decode_share"], 100 * floor,
                 "the bases alone, without the correction" if chosen is None else
                 f"the correction of {chosen['network']['channels']} x {chosen['network']['layers']} instead "
                 f"({100 * chosen['decode_share']:.0f} %)")  # fmt: skip
        return chosen

    def _try_correction(self, with_net: dict, net_config: dict, weights: int, psnr0: float, bytes0: float,
                        share: float = 1.0) -> dict:  # fmt: skip
        """The correction trained on the sample at ``with_net``'s bounds, for ``share`` of
        ``correction.minutes``: what it gives, and whether it pays."""
        cfg, codec, k = self.codec.settings, self.codec, self.k
        cfg = {**cfg, "minutes": float(cfg["minutes"]) * share, "channels": net_config["channels"],
               "layers": net_config["layers"]}
        inputs = self.decoded(with_net["sample"])
        with progress(total=int(cfg["steps"]), desc="correction", unit="step") as bar:
            net, summary = corrected.train(inputs, self.originals, self.vmin.astype(np.float32),
                                           self.span.astype(np.float32), with_net["sample"], cfg, codec.device,
                                           codec.precision, seed=codec.config["seed"],
                                           on_step=lambda _: bar.update(1))  # fmt: skip
        # as the writer does (format 6): the correction on the pieces' streams it brings nearer the data alone
        fixed, helped = [], 0
        for d, b, o in zip(inputs, with_net["sample"], self.originals, strict=True):
            c = codec._corrected(net, d, b)
            better = [nearer(c[v], d[v], o[v]) for v in range(k)]
            fixed.append(np.stack([c[v] if better[v] else d[v] for v in range(k)]))
            helped += sum(better)
        psnr1 = self.mean_psnr(fixed)
        # the store's decode estimated on the sample, the correction run as the reader runs it
        share_of_sz3 = self.decode_share(with_net["sample"], net) if self._yardstick is not None else None
        log.info("encode: the correction brings %d of the sample's %d streams nearer the data", helped, self.n * k)
        bytes1 = self.nbytes(with_net["sample"]) + weights
        raw_bytes = self.raw_bytes
        pays = ((psnr1 > psnr0 + cfg["min_gain_db"]) if self.mode != "target_psnr" else
                (psnr1 >= self.target and bytes1 < bytes0))  # fmt: skip
        used = "/".join(bases.LABELS[b] for b in with_net.get("bases", ["sz3"]))
        log.info("encode: %s with the correction (%d steps, %.0f s): sample PSNR %.2f dB, estimated ratio %.2f:1; "
                 "%s", used, summary["steps"], summary["seconds"], psnr1, raw_bytes / bytes1,
                 "it pays" if pays else "not kept: it does not pay for its weights")  # fmt: skip
        return {"network": dict(net_config), "sample_psnr": psnr1, "estimated_ratio": raw_bytes / bytes1,
                "estimated_bytes": bytes1,
                "sample_streams_corrected": [helped, self.n * k], "allocation": self.described(with_net),
                "sample_streams_by_base": self.bases_of(with_net["sample"]), "training": summary,
                "pays": bool(pays), "decode_share": share_of_sz3,
                "correction": {"network": net_config, "training": summary,
                               "weights": {n: w.detach().cpu().float().numpy().tolist()
                                           for n, w in net.state_dict().items()}}}  # fmt: skip
