"""Training data from raw.zarr: normalised, padded z-slices sampled at random within a memory
budget (:class:`SliceSource`), prefetched in a background thread for a GPU (:class:`Prefetcher`),
and a fixed validation sample (:func:`validation_slices`)."""

from __future__ import annotations

import queue
import threading

import numpy as np
import torch

from cvr.formats.stats import ranges
from cvr.models.io import load_group
from cvr.slices import group_of, groups


class SliceSource:
    """Normalised, padded z-slices of raw.zarr, or random crops of them, sampled at random
    within a memory budget.

    A sample is one z-slice of one group of variables (one variable, or all K when they
    are coded jointly): (V, Yp, Xp), or a (V, crop, crop) window of it where ``crop`` is
    given and the slice is larger along that axis. Crops lie inside the data (never in the
    padding), so a step costs the same whatever the slices' size; :attr:`valid` is the part
    of a sample the loss sees. Holds a pool of whole (t, group) volumes in memory,
    as many as ``cache_mb`` allows; when the pool is smaller than the dataset it swaps one
    volume for another every ``rotate_every`` batches, so memory stays bounded whatever T is.
    """

    def __init__(self, raw, stats, multiple, cache_mb, rng, joint=False, rotate_every=8, crop: int | None = None):
        self.data = raw["data"]
        self.t, self.k, self.z, self.y, self.x = self.data.shape
        if crop is not None and crop % multiple:
            raise ValueError(f"crop {crop} is not a multiple of the model's downsampling {multiple}")
        # per axis: a crop where the data is at least a crop wide, else the whole padded slice
        cropped = [crop is not None and n >= crop for n in (self.y, self.x)]
        padded = [-(-n // multiple) * multiple for n in (self.y, self.x)]
        self.window = tuple(crop if c else p for c, p in zip(cropped, padded, strict=True))
        self.valid = tuple(crop if c else n for c, n in zip(cropped, (self.y, self.x), strict=True))
        self.vmin, self.span = ranges(stats)
        self.groups = groups(self.k, joint)
        self.multiple = multiple
        self.rng = rng
        self.rotate_every = rotate_every
        self.n_volumes = self.t * len(self.groups)
        volume_bytes = self.z * (self.y + multiple) * (self.x + multiple) * 4 * len(self.groups[0])
        self.pool_size = int(max(1, min(self.n_volumes, cache_mb * 2**20 // volume_bytes)))
        self.pool_ids = [int(i) for i in rng.choice(self.n_volumes, self.pool_size, replace=False)]
        self.pool: dict[int, np.ndarray] = {}  # filled at the first batch (after a restore, if any)
        self.batches = 0

    def epoch_steps(self, batch: int) -> float:
        """Steps of ``batch`` samples that see as many voxels as the dataset holds: one epoch."""
        per_sample = len(self.groups[0]) * self.valid[0] * self.valid[1]
        return self.t * self.k * self.z * self.y * self.x / (batch * per_sample)

    def load(self, volume_id: int) -> np.ndarray:
        t, g = divmod(volume_id, len(self.groups))
        variables = self.groups[g]
        return load_group(self.data, t, variables, self.vmin, self.span, self.multiple)

    def batch(self, n: int) -> np.ndarray:
        if not self.pool:
            self.pool = {i: self.load(i) for i in self.pool_ids}
        ids = self.rng.integers(0, self.pool_size, size=n)
        zs = self.rng.integers(0, self.z, size=n)
        wy, wx = self.window
        if wy < self.y or wx < self.x:  # crops: offsets within the data
            oy = self.rng.integers(0, self.y - wy + 1, size=n) if wy < self.y else np.zeros(n, dtype=int)
            ox = self.rng.integers(0, self.x - wx + 1, size=n) if wx < self.x else np.zeros(n, dtype=int)
            out = np.stack([self.pool[self.pool_ids[i]][z, :, a : a + wy, b : b + wx]
                            for i, z, a, b in zip(ids, zs, oy, ox, strict=True)])  # fmt: skip
        else:
            out = np.stack([self.pool[self.pool_ids[i]][z] for i, z in zip(ids, zs, strict=True)])
        self.batches += 1
        if self.pool_size < self.n_volumes and self.batches % self.rotate_every == 0:
            self._rotate()
        return out

    def _rotate(self):
        outside = sorted(set(range(self.n_volumes)) - set(self.pool_ids))
        new = int(self.rng.choice(outside))
        slot = int(self.rng.integers(0, self.pool_size))
        del self.pool[self.pool_ids[slot]]
        self.pool_ids[slot] = new
        self.pool[new] = self.load(new)

    def state(self) -> dict:
        return {"pool_ids": list(self.pool_ids), "batches": self.batches}

    def restore(self, state: dict) -> None:
        self.pool_ids = list(state["pool_ids"])
        self.pool = {}
        self.batches = state["batches"]


class Prefetcher:
    """Batches made in a background thread, ``depth`` ahead, in pinned memory: the slice pool's
    rotation (a volume read from Zarr) and the batch assembly overlap the GPU's work.

    Used on CUDA only; on a CPU the cores are busy training and batches come in line, so a
    resumed run draws exactly the batches it would have drawn.
    """

    def __init__(self, source: SliceSource, n: int, depth: int = 3):
        self.source, self.n = source, n
        self.queue: queue.Queue = queue.Queue(maxsize=depth)
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._fill, daemon=True)
        self.thread.start()

    def _fill(self) -> None:
        while not self.stopped.is_set():
            try:
                item = torch.from_numpy(self.source.batch(self.n))
                item = item.pin_memory() if torch.cuda.is_available() else item
            except Exception as e:  # handed to the training loop, which raises it
                item = e
            while not self.stopped.is_set():
                try:
                    self.queue.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if isinstance(item, Exception):
                return

    def batch(self) -> torch.Tensor:
        item = self.queue.get()
        if isinstance(item, Exception):
            raise item
        return item

    def close(self) -> None:
        self.stopped.set()
        self.thread.join(timeout=5)


def validation_slices(raw, stats, multiple, n, seed, joint=False, window: tuple[int, int] | None = None) -> np.ndarray:
    """A fixed random sample of (t, group, z) slices, (n, V, Yp, Xp), read one volume at a time
    and only its slices kept (memory: one volume and the sample, whatever T is).

    ``window``: (wy, wx), training's (:attr:`SliceSource.window`): where it is smaller than the
    padded slice along an axis, each slice is cut to a window of it at a fixed random offset inside
    the data, so that an evaluation costs the same whatever the slices' size (whole slices of 1024
    x 1024 had made the default 128 of them 134 million voxels, minutes an evaluation)."""
    data = raw["data"]
    t, k, z, y, x = data.shape
    gs = groups(k, joint)
    rng = np.random.default_rng([seed, 99])
    picks = rng.integers(0, [t, k, z], size=(n, 3))
    picks[:, 1] = [group_of(int(v), joint)[0] for v in picks[:, 1]]
    padded = [-(-d // multiple) * multiple for d in (y, x)]
    wy, wx = padded if window is None else (min(int(window[0]), padded[0]), min(int(window[1]), padded[1]))
    # the windows' offsets, drawn after the picks (the picks are as before), within the data
    oy = rng.integers(0, y - wy + 1, size=n) if wy < padded[0] else np.zeros(n, dtype=int)
    ox = rng.integers(0, x - wx + 1, size=n) if wx < padded[1] else np.zeros(n, dtype=int)
    vmin, span = ranges(stats)
    out = []
    for tt, gg in sorted({(int(a), int(b)) for a, b, _ in picks}):
        vol = load_group(data, tt, gs[gg], vmin, span, multiple)
        out.extend(vol[zz, :, oy[i] : oy[i] + wy, ox[i] : ox[i] + wx].copy()  # copies: the volume goes
                   for i, (a, b, zz) in enumerate(picks) if a == tt and b == gg)  # fmt: skip
        del vol
    return np.stack(out)
