"""Time in a corrected store (format 9 on): a stream coded from the timesteps before it.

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

**Random access stays bounded**: every ``keyframe_every``-th timestep (and the first of each
block of timesteps a cluster job codes) is a keyframe, coded on its own, so decoding any
timestep decodes at most ``keyframe_every - 1`` others. Decoder and encoder compute the
prediction with the one function here (:func:`predict`), in float32, in the same order, so
both get the same bits.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: array (T, K, slabs) uint8: 0 a stream coded on its own, 1 its residual against a prediction
#: from timestep t-1, 2 from t-1 and t-2
PRED_ARRAY = "stream_pred"
#: array (T, K, slabs, 4) float32: each predicted stream's coefficients c1, c2, c3, c0
COEF_ARRAY = "stream_coef"
#: the coefficients a predicted stream has, and their bytes (float32)
COEFS = 4
COEF_BYTES = 4 * COEFS


def groups(timesteps: Sequence[int], every: int) -> list[list[int]]:
    """``timesteps`` (contiguous) cut into groups that each start at a keyframe: at a multiple
    of ``every`` and at the first timestep given (a block's first starts a group of its own)."""
    out: list[list[int]] = []
    for t in timesteps:
        if not out or t % max(1, every) == 0:
            out.append([])
        out[-1].append(int(t))
    return out


def smooth(values: np.ndarray) -> np.ndarray:
    """The 3x3x3 box mean of a (Z, Y, X) float32 slab, its edges repeated: one axis at a time, in
    float32, the same bits on every machine (numpy's elementwise sums, in a fixed order)."""
    out = np.asarray(values, dtype=np.float32)
    third, ndim = np.float32(1.0 / 3.0), out.ndim
    for axis in range(ndim):
        n = out.shape[axis]
        if n == 1:
            continue

        def cut(a: int, b: int, axis: int = axis) -> tuple:
            return tuple(slice(a, b) if i == axis else slice(None) for i in range(ndim))

        padded = np.concatenate([out[cut(0, 1)], out, out[cut(n - 1, n)]], axis=axis)
        out = ((padded[cut(0, n)] + padded[cut(1, n + 1)]) + padded[cut(2, n + 2)]) * third
    return out


def fit(history: Sequence[np.ndarray], values: np.ndarray) -> np.ndarray:
    """The float32 coefficients (c1, c2, c3, c0) of the least-squares prediction of ``values``
    from ``history`` (the decoded values at t-1, then t-2 where there is one)."""
    two = len(history) > 1
    columns = [history[0], *([history[1]] if two else []), smooth(history[0])]
    a = np.stack([c.reshape(-1).astype(np.float64) for c in columns] + [np.ones(values.size)], axis=1)
    coef, *_ = np.linalg.lstsq(a, values.reshape(-1).astype(np.float64), rcond=None)
    out = np.zeros(COEFS, dtype=np.float32)
    if not np.isfinite(coef).all():
        out[0] = 1.0
        return out
    out[0] = coef[0]
    if two:
        out[1] = coef[1]
    out[2], out[3] = coef[-2], coef[-1]
    return out


def predict(history: Sequence[np.ndarray], coef: np.ndarray) -> np.ndarray:
    """The prediction ``c1 x(t-1) [+ c2 x(t-2)] + c3 B(x(t-1)) + c0``, float32, as encoder and
    reader compute it."""
    c = np.asarray(coef, dtype=np.float32)
    out = history[0].astype(np.float32) * c[0]
    if len(history) > 1:
        out += history[1].astype(np.float32) * c[1]
    out += smooth(history[0]) * c[2]
    out += c[3]
    return out


def promising(values: np.ndarray, guess: np.ndarray, bound: float) -> bool:
    """Whether coding ``values`` as their residual against ``guess`` may pay: SZ3's stream of the
    residual at ``bound`` (the stream's own) is smaller than its stream of the values at the same
    bound. Two SZ3 calls, so that a stream where time does not pay (sparse dumps: most of them)
    is not coded a second time with every base and SZ3's stream search."""
    if not bound > 0:
        return True
    from cvr.codecs.sz3 import sz3_compress

    return len(sz3_compress(values - guess, bound)) < len(sz3_compress(values, bound))


def check_predictions(pred: np.ndarray, coef: np.ndarray, every: int) -> str | None:
    """What is wrong with a store's prediction arrays (a sentence's end), or None: values 0 to
    2, no prediction from before timestep 0, no stream whose decoding needs more than
    ``every - 1`` timesteps before it (its depth: the farthest timestep its prediction, and
    theirs, reach back to), and finite coefficients."""
    if pred.size == 0:
        return None
    if not np.isin(pred, (0, 1, 2)).all():
        return "holds values other than 0, 1 and 2"
    depth = np.zeros(pred.shape, dtype=np.int64)
    for t in range(pred.shape[0]):
        if (pred[t] > t).any():
            return f"predicts a stream of timestep {t} from before timestep 0"
        for j in (1, 2):
            uses = pred[t] >= j
            if uses.any():
                depth[t][uses] = np.maximum(depth[t][uses], j + depth[t - j][uses])
        if (depth[t] > max(0, every - 1)).any():
            return (f"makes a stream of timestep {t} need more than {every - 1} timesteps before it "
                    f"(codec.temporal.keyframe_every {every})")
    if not np.isfinite(coef[pred > 0]).all():
        return "has non-finite coefficients"
    return None
