"""Time in a corrected store (format 9 on): a stream coded from the timesteps before it (from
format 12, or on either side of it).

Consecutive dumps of a simulation share most of their structure, so a stream (a timestep's
slab of one variable) may be coded as its *residual* against a prediction from the same
slab's decoded values at the one or two timesteps before it:

    prediction = c1 x(t-1) + c2 x(t-2) + c3 B(x(t-1)) + c0    (c2 = 0 from t-1 alone)

with x the values the reader decodes (the base codec's, before the learned correction, in the
store's coding space), so the encoder predicts from what the reader will have and errors do
not accumulate, and B the 3x3x3 box mean (:func:`smooth`): x(t-1) carries its own coding
error, and the fit weighs the smoothed copy against it (on the time-dense turbulence at 32:1,
+0.7 dB over the fit without it). The coefficients are the least-squares fit of the stream to
its history (16 bytes a stream, stored). Each stream is coded both ways and keeps the better (the fewer bytes
within the bound or at a target PSNR's bound; at a target ratio the nearer the data at the same
bytes, a stream under one bound for all given the bytes of its stream on its own): where time does not pay, a
stream is coded on its own, as before format 9. The second coding is tried only where a probe
says it may pay (:func:`promising`: SZ3's residual stream smaller than its stream of the values
at the stream's bound), which keeps encoding sparse dumps about as fast as without time.

**The timesteps either side** (format 12 on): the writer also codes a chain (a slab of a
variable over a group of timesteps) in a pyramid (:func:`coding_order`): its keyframe, its last
timestep, then each timestep halfway between two coded ones, so that most streams are predicted
from decoded timesteps on either side of them (a video coder's B-frames), from the nearest four
coded before them (:func:`references`; array ``stream_refs``), and keeps the better of the
pyramid and time order. Interpolating in time beats extrapolating where a field moves: on the
time-dense flame within 1e-3 of the range, 1.50 times the ratio without time (1.12 in time order
alone, format 11); the time-dense turbulence keeps time order at a ratio (bench/temporal.py).

**Random access stays bounded**: every ``keyframe_every``-th timestep (and the first of each
block of timesteps a cluster job codes) is a keyframe, coded on its own, so decoding any
timestep decodes at most ``keyframe_every - 1`` others; ``keyframe_every`` from format 13,
whose groups may be open: coded in a pyramid between their keyframe and the next group's
(:func:`open_coding_order`), the group's last timestep no longer predicted from its keyframe
alone across the whole group. Decoder and encoder compute the
prediction with the one function here (:func:`predict`), in float32, in the same order, so
both get the same bits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cvr.codecs import kernels

#: array (T, K, slabs) uint8: 0 a stream coded on its own, else how many references its
#: prediction is made from: before format 12, j is from t-1, ..., t-j; from format 12 the first j
#: of the stream's references (:data:`REFS_ARRAY`)
PRED_ARRAY = "stream_pred"
#: array (T, K, slabs, MAX_ORDER) int16 (format 12 on): each predicted stream's references, the
#: timesteps its prediction is made from, nearest first, as offsets from its own timestep (r - t:
#: -1 the timestep before, 2 the one after next); the first stream_pred of them are used, the
#: rest 0. The terms of :data:`TERMS` take them in this order (x1 the first reference, ...)
REFS_ARRAY = "stream_refs"
#: the first format whose predictions have references of their own (:data:`REFS_ARRAY`)
REFS_FORMAT = 12
#: the first format whose groups may refer to the next group's keyframe (an open group: its
#: timesteps coded in a pyramid between two keyframes, :func:`open_coding_order`), so that
#: decoding a timestep decodes at most ``keyframe_every`` others, not ``keyframe_every - 1``
OPEN_FORMAT = 13
#: array (T, K, slabs, COEFS) float32: each predicted stream's coefficients (:data:`TERMS`)
COEF_ARRAY = "stream_coef"
#: the terms of the prediction from format 10, each times its coefficient, summed in this
#: order: x(t-1) and its six neighbours along z, y, x (a shift by one voxel, the edge
#: repeated: a motion of less than a voxel), x(t-1) smoothed once, twice and three times
#: (:func:`smooth`: the coding error of x(t-1) filtered at three scales), x(t-2) and it smoothed
#: once and twice, x(t-3), x(t-4) (each skipped, its coefficient zero, where the prediction does
#: not reach back to it), and a constant
TERMS = ("x1", "x1[z-1]", "x1[z+1]", "x1[y-1]", "x1[y+1]", "x1[x-1]", "x1[x+1]", "B x1", "B2 x1", "B3 x1",
         "x2", "B x2", "B2 x2", "x3", "x4", "1")  # fmt: skip
#: the farthest timestep a prediction reaches back to (array stream_pred's largest value): format
#: 9's from t-1 and t-2; from format 10 up to t-4, x(t-3) and x(t-4) a higher-order extrapolation
#: in time (on the time-dense turbulence within 1e-3 of the range, 6.5 % fewer bytes than from
#: t-1 and t-2 alone: bench/temporal_terms.py, docs/benchmarks/temporal_terms.md)
MAX_ORDER, MAX_ORDER_FORMAT_9 = 4, 2
#: the coefficients a predicted stream has, and their bytes (float32); format 9's had 4: c1, c2,
#: c3, c0 of c1 x(t-1) + c2 x(t-2) + c3 B(x(t-1)) + c0
COEFS, COEFS_FORMAT_9 = len(TERMS), 4
COEF_BYTES = 4 * COEFS
#: the bytes of a predicted stream's motion where it is not zero (three int8; a zero motion, in
#: a zstd chunk of the timestep's, costs next to nothing and is not counted)
MOTION_BYTES = 3
#: at equal bytes per stream, the keyframe of a chain (a slab of a variable over a group of at
#: least KEY_GROUP timesteps) gets KEY_WEIGHT times its share where the probe says time pays on
#: it (the next timestep predicted from it nearer the data than KEY_PROBE times its squared error
#: on its own, both at their share): every timestep after it is predicted from it. The chain's
#: other streams share the rest. On the time-dense turbulence at 32:1, twice the share gains
#: 0.14 to 0.25 dB over equal shares, 1.5 times less, 3 times hardly more (bench/temporal_terms.py)
KEY_WEIGHT, KEY_PROBE, KEY_GROUP = 2.0, 0.75, 4
#: in a pyramid whose keyframe is weighed, each level (:func:`levels`) nearer the keyframe gets
#: LEVEL_WEIGHT times the share of the level below it (:func:`shares`): the time-dense flame at
#: 32:1 96.57 dB with equal shares, 97.79 at 1.2, 98.90 at 1.5, 98.68 at 2, 95.66 at 3, each
#: with time order's shares by level too (98.37 at 1.5 with them equal, as now: :func:`shares`);
#: at 128:1 64.76 with equal shares, 66.93 at 1.5
LEVEL_WEIGHT = 1.5
#: how many of x(t-1)'s smoothed copies :func:`predict` hands back to be kept (B x and B2 x: the
#: next timestep's x(t-2) terms smooth it once and twice)
KEPT_SMOOTHED = 2
#: the fit's cut-off: directions of the terms whose singular value is below RCOND times the
#: largest get no weight (the terms of a smooth field are nearly collinear: a guard against
#: coefficients of opposite signs so large that the float32 sum's rounding becomes noise)
RCOND = 1e-5
#: array (T, K, slabs, 3) int8 (format 11 on): each predicted stream's motion (z, y, x), whole
#: voxels a timestep: its history at t-j is moved by j times it (:func:`moved`) before the terms
#: are made, so a front that travels is predicted where it has gone. The time-dense flame (its
#: front one voxel further along z each dump) predicted from the moved history: a tenth of the
#: squared error, half of SZ3's bytes of the residual at 1e-3 of the range
MOTION_ARRAY = "stream_motion"
#: the largest motion, voxels a timestep along an axis, the encoder looks for (and a reader takes)
MAX_MOTION = 4
#: the neighbours' shifts (z, y, x) of TERMS[1:7]
_SHIFTS = ((-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1))


def coefs_of(format_version: int) -> int:
    """How many coefficients a predicted stream of a store of ``format_version`` has."""
    return COEFS_FORMAT_9 if format_version <= 9 else COEFS


def max_order_of(format_version: int) -> int:
    """How many timesteps back a prediction of a store of ``format_version`` may reach."""
    return MAX_ORDER_FORMAT_9 if format_version <= 9 else MAX_ORDER


def side_bytes(motion: Sequence[int]) -> int:
    """The bytes a predicted stream takes beside its residual's stream: its coefficients, and its
    motion where that is not zero."""
    return COEF_BYTES + (MOTION_BYTES if any(int(d) for d in motion) else 0)


def coding_order(steps: Sequence[int]) -> list[int]:
    """A group's timesteps (contiguous) in the order they are coded (format 12 on): its first (the
    keyframe), its last, then the timestep halfway between two coded ones (the earlier one where
    two are), the earlier half first: a pyramid, as a video coder's B-frames, so that most
    timesteps are predicted from timesteps on either side of them."""
    steps = [int(t) for t in steps]
    if len(steps) <= 2:
        return steps
    out = [steps[0], steps[-1]]
    spans = [(0, len(steps) - 1)]
    while spans:  # depth first, the earlier half first
        a, b = spans.pop()
        if b - a < 2:
            continue
        m = (a + b) // 2
        out.append(steps[m])
        spans += [(m, b), (a, m)]
    return out


def open_coding_order(steps: Sequence[int], after: int) -> list[int]:
    """A group's timesteps (contiguous) in the order an open group codes them (format 13 on): its
    keyframe, the next group's keyframe ``after`` (coded by that group, not this one: its values
    are a reference here), then the pyramid between the two (:func:`coding_order` of the group
    and ``after``). Each timestep lies between two keyframes, none is predicted from the keyframe
    alone across the whole group (on the time-dense flame at 32:1, equal bytes a stream, the
    group's mean PSNR 2.0 to 5.3 dB higher a variable than the closed pyramid's, whose group's
    last timestep is predicted from its keyframe alone)."""
    return coding_order([*[int(t) for t in steps], int(after)])


def references(order: Sequence[int], most: int | None = None) -> dict[int, list[int]]:
    """Each timestep's references in a group coded in ``order``: the ``most`` (:data:`MAX_ORDER`)
    timesteps coded before it nearest to it, nearest first (of two as near, the earlier)."""
    most = MAX_ORDER if most is None else int(most)
    out: dict[int, list[int]] = {}
    for i, t in enumerate(order):
        out[int(t)] = sorted((int(r) for r in order[:i]), key=lambda r: (abs(t - r), r > t))[:most]
    return out


def levels(order: Sequence[int], after: int | None = None) -> dict[int, int]:
    """Each timestep's level in a chain coded in ``order``: 0 the keyframe (and the next group's,
    ``after``, where the chain is open), else one more than the deeper of the two timesteps coded
    before it nearest it on either side (one side at a group's end): in a pyramid its depth (the
    group 0 to 7 closed: 0; 7 1; 3 2; 1 and 5 3; 2, 4 and 6 4), in time order t minus the keyframe."""
    out: dict[int, int] = {}
    for i, t in enumerate(int(t) for t in order):
        if i == 0 or t == after:
            out[t] = 0
            continue
        before = [int(r) for r in order[:i] if r < t]
        later = [int(r) for r in order[:i] if r > t]
        out[t] = 1 + max(out[r] for r in ([max(before)] if before else []) + ([min(later)] if later else []))
    return out


def shares(order: Sequence[int], after: int | None = None) -> dict[int, float]:
    """Each written timestep's factor on its stream's budget in a chain coded in ``order`` whose
    keyframe is weighed, so that the chain's bytes are its streams' shares: :data:`KEY_WEIGHT` the
    keyframe's; in time order the rest shared equally by the others, in a pyramid (``after``: the
    next group's keyframe, in ``order`` but written by its own group) the rest shared in proportion
    to :data:`LEVEL_WEIGHT` to the minus its level (:func:`levels`), the timesteps more others are
    predicted from the larger shares, as a video coder's quantizer steps up a level of its B-frames.
    (Time order's by level too, each timestep a level below the one before it: on the time-dense
    flame at 32:1 98.90 dB against 98.37, the turbulence 33.76 against 33.75, one encode each by
    hand; not measured by the bench, left out.)"""
    written = [int(t) for t in order if after is None or int(t) != after]
    out = dict.fromkeys(written, 1.0)
    if len(written) < 2:
        return out
    if [int(t) for t in order] == sorted(int(t) for t in order):  # time order
        weight = dict.fromkeys(written[1:], 1.0)
    else:
        level = levels(order, after)
        weight = {t: LEVEL_WEIGHT ** -(level[t] - 1) for t in written[1:]}
    rest = (len(written) - KEY_WEIGHT) / sum(weight.values())
    out.update({t: rest * w for t, w in weight.items()})
    out[written[0]] = KEY_WEIGHT
    return out


def implied_refs(pred: np.ndarray) -> np.ndarray:
    """The references of a store before format 12 as :data:`REFS_ARRAY` holds them: a stream
    predicted from j timesteps is from t-1, ..., t-j (offsets -1, ..., -j, the rest 0)."""
    pred = np.asarray(pred)
    offsets = -np.arange(1, MAX_ORDER + 1, dtype=np.int16)
    return np.where(np.arange(MAX_ORDER) < pred[..., None], offsets, 0).astype(np.int16)


def groups(timesteps: Sequence[int], every: int) -> list[list[int]]:
    """``timesteps`` (contiguous) cut into groups that each start at a keyframe: at a multiple
    of ``every`` and at the first timestep given (a block's first starts a group of its own)."""
    out: list[list[int]] = []
    for t in timesteps:
        if not out or t % max(1, every) == 0:
            out.append([])
        out[-1].append(int(t))
    return out


def smooth(values: np.ndarray, buffers: Sequence[np.ndarray] = ()) -> np.ndarray:
    """The 3x3x3 box mean of a (Z, Y, X) float32 slab, its edges repeated: one axis at a time, in
    float32, the same bits on every machine (numpy's elementwise sums, in a fixed order): along
    each axis ``((v[i-1] + v[i]) + v[i+1]) x third``, v[-1] = v[0] and v[n] = v[n-1] (format
    10's bits), written into two buffers in turn, the edges apart, with no padded copy.

    ``buffers``: two float32 arrays of the slab's shape, neither ``values``, to write into (the
    result is one of them; the values itself where every axis has one voxel); else two are made.
    A fresh megabyte costs numpy more than the sums written into it (its pages are faulted in
    anew: a 64^3 slab smoothed in 2.1 ms into new buffers, 0.8 ms into ones it had). The loop
    compiled by Numba (:mod:`cvr.codecs.kernels`: the same bits, plane by plane) runs where there
    is one; this code is the reference."""
    out = np.ascontiguousarray(values, dtype=np.float32)
    fast = kernels.compiled() if out.ndim == 3 else None
    if fast is not None:
        given = [b for b in buffers if b is not out][:1]
        if given and (given[0].shape != out.shape or given[0].dtype != np.float32 or not given[0].flags.c_contiguous):
            raise ValueError("smooth's buffers must be C-contiguous float32 arrays of the values' shape")
        return fast[0](out, given[0] if given else np.empty_like(out))
    return _smooth_numpy(out, buffers)


def _smooth_numpy(values: np.ndarray, buffers: Sequence[np.ndarray] = ()) -> np.ndarray:
    """:func:`smooth` in numpy's array arithmetic (the reference of the compiled loop)."""
    out = np.ascontiguousarray(values, dtype=np.float32)
    third, ndim = np.float32(1.0 / 3.0), out.ndim
    given = list(buffers)
    bufs: list[np.ndarray] = []
    for axis in range(ndim):
        n = out.shape[axis]
        if n == 1:
            continue
        if len(bufs) < 2:
            bufs.append(given.pop(0) if given else np.empty_like(out))
            if bufs[-1].shape != out.shape or bufs[-1].dtype != np.float32 or not bufs[-1].flags.c_contiguous:
                raise ValueError("smooth's buffers must be C-contiguous float32 arrays of the values' shape")
        res = bufs[0] if bufs[0] is not out else bufs[-1]

        def cut(a: int, b: int, axis: int = axis) -> tuple:
            return tuple(slice(a, b) if i == axis else slice(None) for i in range(ndim))

        # the inner sums over the flat arrays, a neighbour `step` values away: contiguous runs (a
        # strided slice along x ran 3x slower); the values at either edge of the axis come out
        # wrong there (their neighbour is in the next row) and are written again below
        flat, into, step = out.reshape(-1), res.reshape(-1), math.prod(out.shape[axis + 1 :])
        inner = into[step : flat.size - step]
        np.add(flat[: flat.size - 2 * step], flat[step : flat.size - step], out=inner)
        inner += flat[2 * step :]
        first, last = res[cut(0, 1)], res[cut(n - 1, n)]
        np.add(out[cut(0, 1)], out[cut(0, 1)], out=first)
        first += out[cut(1, 2)]
        np.add(out[cut(n - 2, n - 1)], out[cut(n - 1, n)], out=last)
        last += out[cut(n - 1, n)]
        res *= third
        out = res
    return out


def _shifted_times(values: np.ndarray, shift: tuple[int, int, int], w: np.float32, out: np.ndarray) -> np.ndarray:
    """``values`` (Z, Y, X) moved by ``shift`` voxels, the edge repeated (out[i] = values[i + shift]),
    times ``w``, written into ``out`` (of values' shape) with no shifted copy made. One nonzero
    shift, as :data:`_SHIFTS` has."""
    axis = next((a for a, d in enumerate(shift) if d != 0 and values.shape[a] > 1), None)
    if axis is None:
        return np.multiply(values, w, out=out)
    n, d = values.shape[axis], shift[axis]

    def cut(a: int, b: int) -> tuple:
        return tuple(slice(a, b) if i == axis else slice(None) for i in range(values.ndim))

    # over the flat arrays (contiguous runs), the edge of the axis, wrong there, written again
    flat, into, step = np.ascontiguousarray(values).reshape(-1), out.reshape(-1), math.prod(values.shape[axis + 1 :])
    if d > 0:  # out[i] = values[i + 1] w, the last one repeated
        np.multiply(flat[step:], w, out=into[: flat.size - step])
        np.multiply(values[cut(n - 1, n)], w, out=out[cut(n - 1, n)])
    else:  # out[i] = values[i - 1] w, the first one repeated
        np.multiply(flat[: flat.size - step], w, out=into[step:])
        np.multiply(values[cut(0, 1)], w, out=out[cut(0, 1)])
    return out


def _terms(history: Sequence[np.ndarray], needed: Sequence[bool] | None = None):
    """Each term of :data:`TERMS` but the constant, float32, in order (None for x(t-2)'s where
    the history is t-1 alone, and for a term not ``needed``: a smoothed copy is made only where
    it or one smoothed further is needed), made one at a time."""

    def want(*names: str) -> bool:
        return needed is None or any(needed[TERMS.index(n)] for n in names)

    x1 = np.asarray(history[0], dtype=np.float32)
    yield x1 if want("x1") else None
    for name, shift in zip(TERMS[1:7], _SHIFTS, strict=True):
        yield _shifted_times(x1, shift, np.float32(1.0), np.empty_like(x1)) if want(name) else None
    b = smooth(x1) if want("B x1", "B2 x1", "B3 x1") else None
    yield b if want("B x1") else None
    b = smooth(b) if want("B2 x1", "B3 x1") else None
    yield b if want("B2 x1") else None
    yield smooth(b) if want("B3 x1") else None
    if len(history) > 1:
        x2 = np.asarray(history[1], dtype=np.float32)
        yield x2 if want("x2") else None
        b = smooth(x2) if want("B x2", "B2 x2") else None
        yield b if want("B x2") else None
        yield smooth(b) if want("B2 x2") else None
    else:
        yield from (None, None, None)
    for j, name in ((2, "x3"), (3, "x4")):
        yield np.asarray(history[j], dtype=np.float32) if len(history) > j and want(name) else None


#: the terms of format 9's prediction, a fit of its own the writer tries beside all of them: at
#: a high rate a smooth field's residual from the smoothed terms is harder for the base to code
#: than its residual from these (the power-law kind at 8:1: 74.46 dB predicted from all the
#: terms of t-1 and t-2, 76.84 with these alone)
SIMPLE = ("x1", "x2", "B x1", "1")


def _factored(history: Sequence[np.ndarray], values: np.ndarray, only: Sequence[str] | None = None):
    """The terms of ``history`` kept (indices into :data:`TERMS`, the constant last) and R of the QR
    factorisation of [their values, 1, ``values``], a part of the slab at a time (each part's R
    stacked and factorised again, as accurate as one QR of the whole, and no (voxels x terms)
    matrix for a large slab): any subset of the terms is then fitted from R alone, exactly as from
    the voxels (:func:`_solve`)."""
    every = list(_terms(history, None if only is None else [name in only for name in TERMS[:-1]]))
    kept = [j for j, t in enumerate(every) if t is not None]
    flat = [every[j].reshape(-1) for j in kept]
    used = len(flat) + 1
    y = np.asarray(values, dtype=np.float32).reshape(-1)
    stacked = np.zeros((0, used + 1))
    step = 1 << 17
    for a in range(0, y.size, step):
        part = np.empty((min(step, y.size - a), used + 1))
        for j, f in enumerate(flat):
            part[:, j] = f[a : a + step]
        part[:, used - 1] = 1.0
        part[:, used] = y[a : a + step]
        stacked = np.linalg.qr(np.vstack([stacked, part]), mode="r")
    r = np.zeros((used + 1, used + 1))
    r[: stacked.shape[0]] = stacked[: used + 1]
    return [*kept, COEFS - 1], r


def _solve(r: np.ndarray, columns: Sequence[int]) -> tuple[np.ndarray, float]:
    """The least-squares coefficients of R's ``columns`` (positions among the factored terms) and
    the sum of squares the fit leaves, solved by SVD (a term that repeats another, as on a constant
    slab, gets the smallest coefficients that fit)."""
    a, b = r[:-1, list(columns)], r[:-1, -1]  # the last row: the part of the values no term reaches
    coef, *_ = np.linalg.lstsq(a, b, rcond=RCOND)
    return coef, float(np.sum((a @ coef - b) ** 2) + r[-1, -1] ** 2)


def _coefs(terms: Sequence[int], columns: Sequence[int], coef: np.ndarray) -> np.ndarray:
    """The float32 coefficients of :data:`TERMS`, ``coef`` at the factored ``terms``' ``columns``."""
    out = np.zeros(COEFS, dtype=np.float32)
    if not np.isfinite(coef).all():
        out[0] = 1.0
        return out
    for c, j in zip(coef, columns, strict=True):
        out[terms[j]] = c  # the terms the history has no timestep for, or left out, stay 0
    return out


def fit(history: Sequence[np.ndarray], values: np.ndarray, only: Sequence[str] | None = None) -> np.ndarray:
    """The float32 coefficients (:data:`TERMS`) of the least-squares prediction of ``values``
    from ``history`` (the decoded values at t-1, then t-2 and on where there are): a QR
    factorisation (:func:`_factored`), solved by SVD. The normal equations lose half the digits:
    near-collinear terms of a smooth field at a high rate (75 dB) gave worse predictions than
    format 9's four terms."""
    terms, r = _factored(history, values, only)
    columns = range(len(terms))
    return _coefs(terms, columns, _solve(r, columns)[0])


#: :func:`lean_fit`'s cost of each term a reader makes, in passes over the slab: a term's product and
#: sum 2, each smoothing of a timestep 9 (three axes, three passes each: :func:`smooth`); a smoothed
#: term needs every smoothing below it (B3 x1: three)
TERM_PASSES, SMOOTH_PASSES = 2, 9
_SMOOTHED = {"B x1": (0, 1), "B2 x1": (0, 2), "B3 x1": (0, 3), "B x2": (1, 1), "B2 x2": (1, 2)}
#: the share of the squared error of the prediction from all the terms that :func:`lean_fit` may add
#: by leaving terms out: 1 % (0.04 dB of the residual's energy); most streams' terms add less than
#: 0.5 % each (bench/lean_terms.py, docs/benchmarks/lean_terms.md; 0 keeps every term that helps)
LEAN_ERROR = 0.01


def passes_of(coef: np.ndarray) -> int:
    """What the prediction of coefficients ``coef`` (:data:`TERMS`) costs a reader, in passes over the slab."""
    return _passes([n for n, c in zip(TERMS[:-1], np.asarray(coef)[:-1], strict=True) if c != 0])


def _passes(names: Sequence[str]) -> int:
    """What predicting from the terms ``names`` costs a reader, in passes over the slab (:data:`TERM_PASSES`)."""
    deepest: dict[int, int] = {}
    for n in names:
        if n in _SMOOTHED:
            h, level = _SMOOTHED[n]
            deepest[h] = max(deepest.get(h, 0), level)
    return TERM_PASSES * len(names) + SMOOTH_PASSES * sum(deepest.values())


def fits(history: Sequence[np.ndarray], values: np.ndarray, more_error: float | None = None) -> list[np.ndarray]:
    """The coefficients of three predictions of ``values`` from ``history``, solved from one
    factorisation (:func:`_factored`): from all the terms (:func:`fit`'s), from fewer that a reader
    makes faster (:func:`lean_fit`'s) and from the terms of :data:`SIMPLE` alone."""
    terms, r = _factored(history, values)
    columns = list(range(len(terms)))
    everything = _solve(r, columns)
    simple = [c for c in columns if TERMS[terms[c]] in SIMPLE]
    return [_coefs(terms, columns, everything[0]), _lean(terms, r, everything, more_error),
            _coefs(terms, simple, _solve(r, simple)[0])]  # fmt: skip


def lean_fit(history: Sequence[np.ndarray], values: np.ndarray, more_error: float | None = None) -> np.ndarray:
    """The coefficients of a prediction from fewer terms that a reader makes faster: from all the
    terms, the one whose leaving out adds the least squared error for each pass over the slab it
    saves (:func:`_passes`) is left out, and again, while the squared error stays within ``1 +
    more_error`` (:data:`LEAN_ERROR` by default) times the prediction's from all of them (the
    constant always kept). Each fit is solved from the one factorisation (:func:`_factored`),
    exactly as from the voxels."""
    terms, r = _factored(history, values)
    columns = list(range(len(terms)))
    return _lean(terms, r, _solve(r, columns), more_error)


def _lean(terms: Sequence[int], r: np.ndarray, everything: tuple, more_error: float | None) -> np.ndarray:
    """:func:`lean_fit` from the factorisation, given the fit of all the terms (``everything``)."""
    names = [TERMS[j] for j in terms]
    columns = list(range(len(terms)))
    coef, full = everything
    limit = full * (1.0 + (LEAN_ERROR if more_error is None else more_error)) + 1e-30
    while len(columns) > 1:
        best = None
        for c in columns[:-1]:  # the constant (last) stays
            rest = [d for d in columns if d != c]
            saved = _passes([names[d] for d in columns[:-1]]) - _passes([names[d] for d in rest[:-1]])
            found, error = _solve(r, rest)
            score = (error - full) / max(saved, 1)
            if error <= limit and (best is None or score < best[0]):
                best = (score, rest, found)
        if best is None:
            break
        _, columns, coef = best
    return _coefs(terms, columns, coef)


def predict(history: Sequence[np.ndarray], coef: np.ndarray, smoothed: Sequence[Sequence[np.ndarray]] = (),
            keep: list | None = None) -> np.ndarray:  # fmt: skip
    """The prediction from ``history`` with ``coef``, float32, as encoder and reader compute it:
    each term times its coefficient, added in the order of :data:`TERMS` (format 9's four
    coefficients: ``c1 x(t-1) [+ c2 x(t-2)] + c3 B(x(t-1)) + c0``).

    ``smoothed``: for each entry of the history, the smoothed copies of it already made (B x, B2
    x, ...: :func:`smooth` once, twice), taken where the terms need them instead of made again
    (the same bits: the same function of the same values). ``keep``: a list, where given, that
    x(t-1)'s first :data:`KEPT_SMOOTHED` smoothed copies are appended to as they are made or
    taken (arrays of their own, not scratch), for a later prediction whose history holds the
    same values: in a pass over time, t-1's B x(t-1) and B2 x(t-1) are t's B x(t-2) and B2 x(t-2),
    two of a prediction's five smoothings."""
    c = np.asarray(coef, dtype=np.float32)
    if c.size == COEFS_FORMAT_9:
        out = history[0].astype(np.float32) * c[0]
        if len(history) > 1:
            out += history[1].astype(np.float32) * c[1]
        out += smooth(history[0]) * c[2]
        out += c[3]
        return out
    fast = kernels.compiled() if c.size == COEFS and np.ndim(history[0]) == 3 else None
    if fast is not None:
        return _predict_compiled(fast, history, c, smoothed, keep)
    return _predict_numpy(history, c, smoothed, keep)


def _smoothings(values: np.ndarray, needed: np.ndarray, made: Sequence[np.ndarray], keep: list | None) -> list:
    """``values`` smoothed once, twice, ... (len(needed) levels; None from the first level that
    neither it nor one further is ``needed``), each taken from ``made`` where it is there, the
    first :data:`KEPT_SMOOTHED` appended to ``keep`` where it is given."""
    out: list = []
    for level in range(len(needed)):
        if not needed[level:].any():
            return out + [None] * (len(needed) - level)
        values = made[level] if level < len(made) else smooth(values)
        if keep is not None and level < KEPT_SMOOTHED:
            keep.append(values)
        out.append(values)
    return out


def _predict_compiled(fast, history: Sequence[np.ndarray], c: np.ndarray, smoothed, keep: list | None) -> np.ndarray:
    """:func:`predict` by the compiled loop (:mod:`cvr.codecs.kernels`): the smoothed copies
    made (or taken) first, then every term summed row by row, in the same order: the same bits."""
    needed = c[:-1] != 0
    needed[10:13] &= len(history) > 1  # x(t-2)'s terms and the others only where the history reaches them
    needed[13] &= len(history) > 2
    needed[14] &= len(history) > 3
    x = [np.ascontiguousarray(h, dtype=np.float32) for h in history[:4]]
    made = [smoothed[h] if h < len(smoothed) else () for h in range(2)]
    ones = _smoothings(x[0], needed[7:10], made[0], keep)
    twos = _smoothings(x[1], needed[11:13], made[1], None) if len(x) > 1 else [None, None]
    terms = [x[0], *ones, x[1] if len(x) > 1 else None, *twos, *(x[j] if len(x) > j else None for j in (2, 3))]
    return fast[1](*(x[0] if t is None else t for t in terms), c, needed, np.empty(x[0].shape, dtype=np.float32))


def _predict_numpy(history: Sequence[np.ndarray], c: np.ndarray, smoothed, keep: list | None) -> np.ndarray:
    """:func:`predict` in numpy's array arithmetic, term by term (the reference of the compiled loop)."""
    # a term whose coefficient is 0 adds nothing (x + 0 t = x for finite t): not made at all.
    # Each term times its coefficient is written into one scratch buffer and added (the shifted
    # copies never made, the smoothed ones into three buffers in turn): five slabs of memory
    # where one each had taken twenty (a 64^3 slab of all 16 terms predicted in 6.9 ms on a
    # 2-core AMD EPYC, 11.5 before).
    needed = c[:-1] != 0
    shape = np.shape(history[0])
    out: np.ndarray | None = None
    scratch: np.ndarray | None = None
    pool: list[np.ndarray] = []

    def buffer() -> np.ndarray:
        return np.empty(shape, dtype=np.float32)

    def add(term: np.ndarray | None, j: int, shift: tuple | None = None) -> None:
        nonlocal out, scratch
        if term is None or not needed[j]:
            return
        if out is None:
            out = buffer()
            target = out
        else:
            scratch = buffer() if scratch is None else scratch
            target = scratch
        if shift is None:
            np.multiply(term, c[j], out=target)
        else:
            _shifted_times(term, shift, c[j], target)
        if target is scratch:
            out += scratch

    def smoothed_anew(values: np.ndarray, own: bool) -> np.ndarray:
        if own:  # an array of its own (kept): two fresh buffers, the result one of them
            return smooth(values, [buffer(), buffer()])
        free = [b for b in pool if b is not values][:2]
        while len(free) < 2:
            pool.append(buffer())
            free.append(pool[-1])
        return smooth(values, free)

    def add_smoothed(values: np.ndarray, first: int, last: int, h: int) -> None:
        """Terms first..last: history[h] ``values`` smoothed once, twice, ..., each made (or
        taken from ``smoothed``) while it or one smoothed further is needed."""
        made = smoothed[h] if h < len(smoothed) else ()
        for level, j in enumerate(range(first, last + 1)):
            if not needed[j : last + 1].any():
                return
            kept = keep is not None and h == 0 and level < KEPT_SMOOTHED
            values = made[level] if level < len(made) else smoothed_anew(values, kept)
            if kept:
                keep.append(values)
            add(values, j)

    x1 = np.asarray(history[0], dtype=np.float32)
    add(x1, 0)
    for j, shift in enumerate(_SHIFTS, start=1):
        add(x1, j, shift)
    add_smoothed(x1, 7, 9, 0)
    if len(history) > 1:
        x2 = np.asarray(history[1], dtype=np.float32)
        add(x2, 10)
        add_smoothed(x2, 11, 12, 1)
    for j in (2, 3):
        if len(history) > j:
            add(np.asarray(history[j], dtype=np.float32), 11 + j)
    if out is None:  # every coefficient of the history 0: the constant alone
        out = np.zeros(shape, dtype=np.float32)
    out += c[-1]
    return out


def moved(history: Sequence[np.ndarray], motion: Sequence[int],
          distances: Sequence[int] | None = None) -> list[np.ndarray]:  # fmt: skip
    """The history each moved by its distance in time times ``motion`` (z, y, x voxels a
    timestep), its edges repeated: the reference at distance j (t - r: 1 the timestep before, -1
    the one after; 1, 2, ... by default, t-1, t-2, ... as before format 12) at voxel i - j m is
    put at i (copies of values, no arithmetic: the same bits on every machine). No motion: the
    history as it is."""
    m = [int(d) for d in motion]
    if not any(m):
        return list(history)
    distances = range(1, len(history) + 1) if distances is None else [int(j) for j in distances]
    out = []
    for j, values in zip(distances, history, strict=True):
        v = np.asarray(values, dtype=np.float32)
        for axis, d in enumerate(m):
            if d:
                idx = np.clip(np.arange(v.shape[axis]) - j * d, 0, v.shape[axis] - 1)
                v = np.take(v, idx, axis=axis)
        out.append(np.ascontiguousarray(v))
    return out


def _moved_error(values: np.ndarray, past: np.ndarray, motion: Sequence[int]) -> float:
    """The mean squared difference of ``values`` and ``past`` moved by ``motion``, over the voxels
    whose source is inside the slab (views, no copies)."""
    here, there = [], []
    for d, n in zip(motion, values.shape, strict=True):
        d = int(d)
        if abs(d) >= n:
            return math.inf
        here.append(slice(max(0, d), n + min(0, d)))
        there.append(slice(max(0, -d), n - max(0, d)))
    every = (slice(None, None, 2),) * values.ndim if values.size >= 1 << 15 else ()  # every 8th voxel: enough
    diff = values[tuple(here)][every] - past[tuple(there)][every]
    return float(np.mean(np.square(diff, dtype=np.float64))) if diff.size else math.inf


def motion_of(past: np.ndarray, values: np.ndarray, largest: int | None = None,
              distance: int = 1) -> tuple[int, int, int]:  # fmt: skip
    """The motion (z, y, x whole voxels a timestep, each at most ``largest``, :data:`MAX_MOTION`
    by default) that moves ``past`` (the decoded values ``distance`` timesteps before, by
    ``distance`` times the motion) nearest ``values``: one axis at a time, z then y then x, each
    the best shift given the others; (0, 0, 0) unless a motion is nearer by more than a part in a
    thousand (a still field keeps its history as it is)."""
    largest = MAX_MOTION if largest is None else int(largest)
    j = int(distance)
    values = np.asarray(values, dtype=np.float32)
    past = np.asarray(past, dtype=np.float32)
    m = [0, 0, 0]
    still = best = _moved_error(values, past, m)
    for axis in range(values.ndim):
        for d in range(-largest, largest + 1):
            if d == m[axis] or values.shape[axis] <= 2 * abs(j * d):
                continue
            trial = list(m)
            trial[axis] = d
            e = _moved_error(values, past, [j * q for q in trial])
            if e < best:
                best, m = e, trial
    return tuple(m) if best < 0.999 * still else (0, 0, 0)


def fitted(history: Sequence[np.ndarray], values: np.ndarray, bound: float,
           distances: Sequence[int] | None = None) -> tuple:  # fmt: skip
    """The coefficients, motion and prediction of ``values`` from ``history`` (its references,
    at ``distances`` timesteps: 1, 2, ... by default), of all the terms or of the terms of
    :data:`SIMPLE` alone, each from the history as it is and, where :func:`motion_of` finds one,
    from it moved: the one whose SZ3 stream of the residual at ``bound`` is smallest (the smaller
    squared error where there is no bound), and where that is of all the terms, of the fewer a
    reader predicts faster within LEAN_ERROR of its squared error (:func:`lean_fit`); and that
    stream's bytes (None without a bound), for :func:`promising`. SZ3's bytes at the probe's
    bound are too noisy to choose between these two: at 128:1 a lean prediction's stream is often
    much larger or much smaller than all the terms', on streams of the same kind."""
    distances = list(range(1, len(history) + 1)) if distances is None else [int(j) for j in distances]
    motions = [(0, 0, 0)]
    if MAX_MOTION > 0 and np.ndim(values) == 3:
        found = motion_of(history[0], values, distance=distances[0])
        if any(found):
            motions.append(found)
    def cost_of(guess: np.ndarray) -> float:
        if bound > 0:
            from cvr.codecs.sz3 import sz3_compress

            return float(len(sz3_compress(values - guess, bound)))
        return float(np.sum((values.astype(np.float64) - guess) ** 2))

    best = None
    for m in motions:
        past = moved(history, m, distances)
        everything, lean, simple = fits(past, values)
        for c in (everything, simple):
            guess = predict(past, c)
            cost = cost_of(guess)
            if best is None or cost < best[0]:
                best = (cost, c, m, guess, past, lean if c is everything else None)
    cost, c, m, guess, past, lean = best
    if lean is not None and passes_of(lean) < passes_of(c):  # all the terms won: fewer, within LEAN_ERROR
        c, guess = lean, predict(past, lean)
        cost = cost_of(guess) if bound > 0 else cost  # the stream's bytes, for promising
    return c, m, guess, (int(cost) if bound > 0 else None)


def promising(values: np.ndarray, guess: np.ndarray, bound: float, residual_bytes: int | None = None) -> bool:
    """Whether coding ``values`` as their residual against ``guess`` may pay: SZ3's stream of the
    residual at ``bound`` (the stream's own) is smaller than its stream of the values at the same
    bound. Two SZ3 calls, so that a stream where time does not pay (sparse dumps: most of them)
    is not coded a second time with every base and SZ3's stream search. ``residual_bytes``: the
    residual's stream's bytes where :func:`fitted` has them already."""
    if not bound > 0:
        return True
    from cvr.codecs.sz3 import sz3_compress

    if residual_bytes is None:
        residual_bytes = len(sz3_compress(values - guess, bound))
    return residual_bytes < len(sz3_compress(values, bound))


def check_predictions(pred: np.ndarray, coef: np.ndarray, every: int, max_order: int = MAX_ORDER) -> str | None:
    """What is wrong with a store's prediction arrays (a sentence's end), or None: values 0 to
    ``max_order`` (the store's format's: :func:`max_order_of`), no prediction from before
    timestep 0, no stream whose decoding needs more than ``every - 1`` timesteps before it (its
    depth: the farthest timestep its prediction, and theirs, reach back to), and finite
    coefficients."""
    if pred.size == 0:
        return None
    if not np.isin(pred, range(max_order + 1)).all():
        return f"holds values other than 0 to {max_order}"
    depth = np.zeros(pred.shape, dtype=np.int64)
    for t in range(pred.shape[0]):
        if (pred[t] > t).any():
            return f"predicts a stream of timestep {t} from before timestep 0"
        for j in range(1, max_order + 1):
            uses = pred[t] >= j
            if uses.any():
                depth[t][uses] = np.maximum(depth[t][uses], j + depth[t - j][uses])
        if (depth[t] > max(0, every - 1)).any():
            return (f"makes a stream of timestep {t} need more than {every - 1} timesteps before it "
                    f"(codec.temporal.keyframe_every {every})")
    if not np.isfinite(coef[pred > 0]).all():
        return "has non-finite coefficients"
    return None


def check_references(pred: np.ndarray, refs: np.ndarray, coef: np.ndarray, every: int,
                     open_groups: bool = False) -> str | None:  # fmt: skip
    """What is wrong with a store's predictions of format 12 on (a sentence's end, after "array
    stream_pred"), or None: values 0 to :data:`MAX_ORDER`, each reference a timestep of the store
    other than the stream's own, no streams that need each other, no stream whose decoding needs
    more than ``every - 1`` other timesteps (its references, theirs, and on; ``every`` where
    ``open_groups``, format 13 on: a group's timesteps and the next group's keyframe), and
    finite coefficients."""
    if pred.size == 0:
        return None
    if not np.isin(pred, range(MAX_ORDER + 1)).all():
        return f"holds values other than 0 to {MAX_ORDER}"
    n = pred.shape[0]
    used = np.arange(MAX_ORDER) < pred[..., None].astype(np.int64)  # (T, K, S, MAX_ORDER)
    where = np.arange(n)[:, None, None, None] + refs.astype(np.int64)
    bad = used & ((refs == 0) | (where < 0) | (where >= n))
    if bad.any():
        t, k, s, j = (int(a[0]) for a in np.nonzero(bad))
        return (f"predicts stream (variable {k}, slab {s}) of timestep {t} from timestep {int(where[t, k, s, j])} "
                f"(array {REFS_ARRAY}), {'its own' if refs[t, k, s, j] == 0 else 'not in the store'}")
    # each (variable, slab) column of distinct references once: what a stream's decoding needs
    columns: dict = {}
    for k in range(pred.shape[1]):
        for s in range(pred.shape[2]):
            key = (pred[:, k, s].tobytes(), np.where(used[:, k, s], refs[:, k, s], 0).tobytes())
            columns.setdefault(key, (k, s))
    for k, s in columns.values():
        wrong = _check_column([[int(t + refs[t, k, s, j]) for j in range(int(pred[t, k, s]))] for t in range(n)],
                              every, every if open_groups else every - 1)  # fmt: skip
        if wrong:
            return wrong
    if not np.isfinite(coef[pred > 0]).all():
        return "has non-finite coefficients"
    return None


def _check_column(refs_of: list[list[int]], every: int, most: int) -> str | None:
    """The check of :func:`check_references` over one (variable, slab) column: ``refs_of[t]`` the
    timesteps stream t is predicted from, none needing more than ``most`` others. A walk depth
    first, without recursion (a damaged store may chain every timestep), each stream's needs
    found once."""
    needs: dict[int, set[int]] = {}
    for start in range(len(refs_of)):
        if start in needs:
            continue
        stack, path = [(start, iter(refs_of[start]))], {start}
        while stack:
            t, pending = stack[-1]
            r = next(pending, None)
            if r is None:
                need = set(refs_of[t]).union(*(needs[q] for q in refs_of[t]))
                if len(need) > max(0, most):
                    return (f"makes a stream of timestep {t} need more than {most} other timesteps "
                            f"(codec.temporal.keyframe_every {every})")  # fmt: skip
                needs[t] = need
                path.discard(t)
                stack.pop()
            elif r in path:
                return f"makes the streams of timesteps {r} and {t} each need the other (array {REFS_ARRAY})"
            elif r not in needs:
                path.add(r)
                stack.append((r, iter(refs_of[r])))
    return None
