"""SZ3 with a learned correction: cvr's codec for data it has not seen (after NeurLZ, 2024).

SZ3 codes each volume at an absolute error bound e_k per variable; a small 3D CNN, trained
at encode time on the dataset itself, sees every variable's SZ3-decoded volume and predicts
SZ3's error, in units of the bound. Its output passes through a clamp to [-1, 1], so the
correction moves no value by more than e_k and every decoded value stays within 2 e_k of
the original whatever the network does. The encoder keeps the correction only where it pays
for its weights' bytes on a sample of the data (SZ3 then gets fewer bytes, a looser bound);
else the store is SZ3 alone at the whole budget, never worse than SZ3 at the same bytes.

The network is fully convolutional with ``layers`` 3x3x3 convolutions, so a voxel's
correction depends on SZ3's values within ``layers`` voxels of it: slabs of z-slices decode
on their own, given ``halo`` slices of their neighbours. See docs/codec.md.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from cvr.codecs.base import fit_budget
from cvr.codecs.corrected_layout import LABEL, NAME, PLAIN_LABEL, slab_size, slabs  # noqa: F401 (re-exported)
from cvr.codecs.sz3 import ALGORITHMS, INTERPOLATING, LEVELWISE, smallest_order, sz3_compress, sz3_decompress
from cvr.models.fold import for_inference
from cvr.optim import Adam

log = logging.getLogger("cvr")


class CorrectionNet(nn.Module):
    """(N, K, Z, Y, X) SZ3-decoded volumes in [0, 1] to SZ3's error in units of the bound, in [-1, 1]."""

    def __init__(self, variables: int, channels: int = 8, layers: int = 3):
        super().__init__()
        mods: list[nn.Module] = []
        width = variables
        for _ in range(layers - 1):
            mods += [nn.Conv3d(width, channels, 3, padding=1), nn.LeakyReLU(0.1, inplace=True)]
            width = channels
        mods.append(nn.Conv3d(width, variables, 3, padding=1))
        self.body = nn.Sequential(*mods)
        self.variables, self.channels, self.layers = variables, channels, layers
        with torch.no_grad():  # starts as no correction at all
            mods[-1].weight.mul_(0.1)
            mods[-1].bias.zero_()

    @property
    def halo(self) -> int:
        return self.layers

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.body(x), -1.0, 1.0)

    def for_inference(self) -> nn.Module:
        """The same network with each convolution's leaky ReLU fused in (:mod:`cvr.models.fold`),
        for decoding and for the encoder's judgement of it; weights copied."""
        return _Clamped(for_inference(self.body), self.halo)

    def config(self) -> dict:
        return {"variables": self.variables, "channels": self.channels, "layers": self.layers}


class _Clamped(nn.Module):
    def __init__(self, body: nn.Module, halo: int):
        super().__init__()
        self.body, self.halo = body, halo

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.body(x), -1.0, 1.0)


#: the pieces a sample of part of the dataset is made of, so that it spans the dataset's time and space
SAMPLE_PIECES = 16

#: the R3 sequence's steps (Roberts, 2018): offsets spread evenly over a box's three axes
_R3 = tuple(1.0 / 1.2207440846057594 ** (d + 1) for d in range(3))

Box = tuple[int, slice, slice, slice]


def sample_boxes(shape: Sequence[int], slab: int, voxels: int, side: int) -> list[Box]:
    """(timestep, z, y, x) pieces of a (T, K, Z, Y, X) dataset, about ``voxels`` voxels (all
    variables) in all, that the encoder's plan codes with SZ3 and trains the correction on.

    Whole slabs, evenly spaced, where they are the whole dataset or ``SAMPLE_PIECES`` of them
    fit. Else, where a timestep is larger than the sample, boxes: ``SAMPLE_PIECES`` of them at
    timesteps spread over the run, each at its own place in the volume, their sides halved
    from a slab's (largest first, none below ``side`` or the volume's extent) until they fit.
    A sample of whole slabs would there be one timestep, and a correction trained on it can
    move other timesteps' values the wrong way."""
    t, k, z, y, x = (int(s) for s in shape)
    pairs = [(i, a, b) for i in range(t) for a, b in slabs(z, slab)]
    n = max(1, min(len(pairs), int(voxels) // (k * slab * y * x)))
    if n == len(pairs) or n >= SAMPLE_PIECES:
        chosen = [pairs[int(j)] for j in np.unique(np.linspace(0, len(pairs) - 1, n).round())]
        return [(i, slice(a, b), slice(0, y), slice(0, x)) for i, a, b in chosen]
    extent = (min(slab, z), y, x)
    smallest = [min(int(side), e) for e in extent]
    box = list(extent)
    per_box = int(voxels) // (k * SAMPLE_PIECES)
    while math.prod(box) > per_box:
        shrinkable = [d for d in range(3) if box[d] > smallest[d]]
        if not shrinkable:
            break
        d = max(shrinkable, key=lambda d: box[d])
        box[d] = max(smallest[d], -(-box[d] // 2))
    n = max(1, min(SAMPLE_PIECES, int(voxels) // (k * math.prod(box))))
    out = []
    for j in range(n):
        starts = [round(((0.5 + (j + 1) * _R3[d]) % 1.0) * (e - b))
                  for d, (e, b) in enumerate(zip((z, y, x), box, strict=True))]  # fmt: skip
        out.append((min(t - 1, (2 * j + 1) * t // (2 * n)),
                    *(slice(s, s + b) for s, b in zip(starts, box, strict=True))))  # fmt: skip
    return out


def _autocast(device: torch.device, precision: torch.dtype):
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == torch.bfloat16)


#: voxels (of one variable) the network sees in one pass: its activations, 8 channels of them,
#: then take tens of MB, not GB, whatever the slab's size
PASS_VOXELS = 1 << 21


@torch.inference_mode()
def correct(net: nn.Module, decoded: np.ndarray, vmin: np.ndarray, span: np.ndarray, bound: np.ndarray,
            device: torch.device, precision: torch.dtype, unit: bool = False) -> np.ndarray:  # fmt: skip
    """(K, Zs, Y, X) SZ3-decoded values plus the correction of ``net`` (a :class:`CorrectionNet`
    or its :meth:`~CorrectionNet.for_inference`), float32 in original units.

    ``decoded`` is in original units, or in [0, 1] units (``(v - vmin) / span``) where
    ``unit``; it carries the halo its caller wants cropped afterwards. The network pads with
    zeros at its edges, as at the volume's. It runs over runs of z-slices of at most
    :data:`PASS_VOXELS` voxels, each with ``net.halo`` slices of its neighbours: the same
    values as one pass over all, in bounded memory."""
    def per_variable(values) -> torch.Tensor:
        return torch.as_tensor(np.asarray(values, dtype=np.float32), device=device).view(-1, 1, 1, 1)

    x = torch.from_numpy(np.ascontiguousarray(decoded, dtype=np.float32)).to(device)
    lo, scale = per_variable(vmin), per_variable(span)
    u = x if unit else (x - lo) / scale
    # the original values, in torch (its threads, no numpy temporaries), then the correction added run by run
    out = torch.addcmul(lo, u, scale) if unit else x.clone()
    if not np.any(bound):  # no stream here keeps the correction: SZ3's values alone
        return out.cpu().numpy()
    dtype = torch.bfloat16 if precision == torch.bfloat16 else torch.float32
    z, plane = u.shape[1], u.shape[2] * u.shape[3]
    run, halo = max(1, PASS_VOXELS // max(1, plane)), int(net.halo)
    step = per_variable(bound)
    for a in range(0, z, run):
        b = min(z, a + run)
        lo_z, hi_z = max(0, a - halo), min(z, b + halo)
        with _autocast(device, precision):  # cast and made channels-last in one copy
            c = net(u[None, :, lo_z:hi_z].to(dtype=dtype, memory_format=torch.channels_last_3d))
        c = c[0, :, a - lo_z : b - lo_z].to(torch.float32, memory_format=torch.contiguous_format)
        out[:, a:b].addcmul_(c, step)
    return out.cpu().numpy()


def train(decoded: list[np.ndarray], original: list[np.ndarray], vmin: np.ndarray, span: np.ndarray,
          bounds: list[np.ndarray], settings: dict, device: torch.device, precision: torch.dtype,
          seed: int = 0, on_step: Callable[[int], None] | None = None) -> tuple[CorrectionNet, dict]:  # fmt: skip
    """A correction network for (K, Z, Y, X) volumes: SZ3's output in, SZ3's error out (in units
    of each volume's per-variable bound in ``bounds``).

    Random crops (``settings['crop']`` a side, clipped to the volume) of random volumes, Adam
    with a linear decay, ``settings['steps']`` steps or ``settings['minutes']``, whichever
    comes first. The weights are rounded to float16 at the end, as stored."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    k = decoded[0].shape[0]
    net = CorrectionNet(k, settings["channels"], settings["layers"]).to(device)
    net = net.to(memory_format=torch.channels_last_3d)
    opt = Adam(net.parameters(), lr=settings["learning_rate"])
    inputs = [torch.from_numpy(((d - vmin[:, None, None, None]) / span[:, None, None, None]).astype(np.float32))
              for d in decoded]  # fmt: skip
    targets = [torch.from_numpy(((o - d) / np.asarray(b, dtype=np.float32)[:, None, None, None]).astype(np.float32))
               for d, o, b in zip(decoded, original, bounds, strict=True)]  # fmt: skip
    steps, limit = int(settings["steps"]), 60.0 * float(settings["minutes"])
    batch = int(settings["batch"])
    start, done, losses = time.perf_counter(), 0, []
    net.train()
    while done < steps and time.perf_counter() - start < limit:
        xs, ys = [], []
        for _ in range(batch):
            i = int(rng.integers(len(inputs)))
            shape = inputs[i].shape[1:]
            side = [min(int(settings["crop"]), s) for s in shape]
            o = [int(rng.integers(s - c + 1)) for s, c in zip(shape, side, strict=True)]
            sel = (slice(None), *(slice(a, a + c) for a, c in zip(o, side, strict=True)))
            xs.append(inputs[i][sel])
            ys.append(targets[i][sel])
        if len({x.shape for x in xs}) > 1:  # volumes of different sizes: one crop a step
            xs, ys = xs[:1], ys[:1]
        xb = torch.stack(xs).to(device).contiguous(memory_format=torch.channels_last_3d)
        yb = torch.stack(ys).to(device)
        with _autocast(device, precision):
            out = net(xb)
        loss = torch.mean((out.float() - yb) ** 2)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        done += 1
        for g in opt.param_groups:
            spent = max(done / steps, (time.perf_counter() - start) / limit)
            g["lr"] = settings["learning_rate"] * max(0.05, 1.0 - spent)
        losses.append(float(loss.detach()))
        if on_step is not None:
            on_step(done)
    net.eval()
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(p.half().float())
    tail = losses[-max(1, len(losses) // 10):]
    return net, {"steps": done, "seconds": time.perf_counter() - start,
                 "stopped_by": "steps" if done >= steps else "minutes", "minutes": limit / 60.0,
                 "final_loss": float(np.mean(tail)) if tail else None}  # fmt: skip


def weight_bytes(net_config: dict) -> int:
    """float16 bytes of a network's weights, as stored."""
    k, c, n = net_config["variables"], net_config["channels"], net_config["layers"]
    widths = [k] + [c] * (n - 1) + [k]
    return 2 * sum(a * b * 27 + b for a, b in itertools.pairwise(widths))


def fit(encode: Callable[[float], bytes], budget: float, lo: float = 1e-12, hi: float = 1.0,
        iterations: int = 40) -> tuple[bytes, float]:  # fmt: skip
    """The largest stream within ``budget`` and its bound, found as the SZ3 baseline finds its
    own (:func:`cvr.codecs.base.fit_budget`: log bisection, done within 1 % below)."""
    blob, bound, _ = fit_budget(encode, budget, lo, hi, iterations)
    return blob, bound


#: bounds tried per SZ3 predictor around the bisection's: 0.85 to 1.2 times it, 4 % apart
#: (``bench/sz3_search.py``, 60 streams of four kinds at 8 to 256:1: 0.88 dB mean gain over
#: the bisection's stream for 27 SZ3 calls a stream; 17 bounds 2 % apart gain 0.93 for 51
#: calls, twice the encoding time on large volumes; the default predictor alone at 17 bounds
#: 0.78)
SEARCH_FACTORS = tuple(float(f) for f in np.geomspace(0.85, 1.2, 9))


def fit_best(volume: np.ndarray, budget: float, search: bool = True,
             levelwise: Sequence[str] = LEVELWISE, orders: bool = True) -> tuple[bytes, float]:  # fmt: skip
    """SZ3's stream of ``volume`` with the least squared error within ``budget`` bytes, and its bound.

    SZ3's size is not monotone in its bound, nor its error smooth: SZ3 tunes its predictor
    to the bound, so a bound 2 % looser can give a larger stream, or one 1 dB nearer the
    data; at a few tenths of a bit a value two streams of the same size can differ by 3 dB.
    So beside the stream :func:`fit` finds (the largest within budget, as the SZ3 baseline
    gets), streams at :data:`SEARCH_FACTORS` times its bound are tried with each of SZ3's
    predictors, and the one nearest the data that fits is kept; the bisection's own stream
    is among them, so the result is never worse than it. SZ3's interpolation with level-wise
    bounds (``levelwise``, by default :data:`cvr.codecs.sz3.LEVELWISE`) is bisected to a bound
    of its own first and searched around it the same way. Then ``orders``: the order of the axes
    (:data:`cvr.codecs.sz3.DIRECTIONS`) whose interpolation gives the smallest stream at the
    best stream's bound, where it is not SZ3's own, is searched the same way with each
    interpolating predictor (:func:`cvr.codecs.sz3.smallest_order`: 6 SZ3 calls more a
    stream, and 36 more where an order pays). Each
    stream names its predictor, settings and order, so all decode alike. ``search=False``:
    the bisection's stream alone."""
    blob, bound = fit(lambda e: sz3_compress(volume, e), budget)
    if not search or len(blob) > budget:
        return blob, bound

    def sse(stream: bytes) -> float:
        d = sz3_decompress(stream, volume.shape)
        return float(np.sum(np.square(d - volume, dtype=np.float64)))

    best = (sse(blob), blob, bound)
    centres = [(algorithm, bound) for algorithm in ALGORITHMS]
    for name in levelwise:  # a bound of its own: at the same bound its streams are larger
        own, own_bound = fit(lambda e, n=name: sz3_compress(volume, e, n), budget, bound / 4, min(1.0, bound * 64))
        if len(own) <= budget:
            centres.append((name, own_bound))
    def around(centres: list[tuple[str, float]], order: int = 0) -> None:
        nonlocal best
        for algorithm, centre in centres:
            for factor in SEARCH_FACTORS:
                stream = sz3_compress(volume, centre * factor, algorithm, order)
                if len(stream) <= budget and stream != blob:
                    err = sse(stream)
                    if err < best[0]:
                        best = (err, stream, centre * factor)

    around(centres)
    order = smallest_order(volume, best[2])[0] if orders else 0
    if order:
        around([(a, c) for a, c in centres if a in INTERPOLATING], order)
    return best[1], best[2]


def bisect_bound(size_at: Callable[[float], int], budget: float, lo: float, hi: float,
                 iterations: int = 24) -> float:  # fmt: skip
    """The smallest relative bound (log-space bisection) whose bytes fit ``budget``; ``hi`` if none does."""
    if size_at(lo) <= budget:
        return lo
    a, b = math.log(lo), math.log(hi)
    for _ in range(iterations):
        mid = (a + b) / 2
        if size_at(math.exp(mid)) <= budget:
            b = mid
        else:
            a = mid
    return math.exp(b)
