"""The bench's simulators (bench/kinds.py) finish and dump what they are asked for, sparse and
time-dense, at small sizes (the sparse turbulence once looped forever: its first dump's time
capped every later step at zero)."""

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"

CHECK = """
import sys
sys.path.insert(0, {bench!r})
import numpy as np
import kinds
data, names = getattr(kinds, {kind!r})({args})
assert data.shape[:2] == ({timesteps}, len(names)), data.shape
assert data.dtype == np.float32 and np.isfinite(data).all()
assert all(np.any(data[t] != data[t - 1]) for t in range(1, len(data))), "two dumps alike"
"""


@pytest.mark.parametrize("kind, args, timesteps", [
    ("turbulence", "n=16, timesteps=3", 3),
    ("turbulence", "n=16, timesteps=3, every=2", 3),
    ("flame", "n=16, timesteps=3", 3),
    ("flame", "n=16, timesteps=3, every=5", 3),
    ("powerlaw", "shape=(16, 16, 16), timesteps=2", 2),
    ("hydration", "shape=(16, 16, 16), timesteps=2", 2),
])  # fmt: skip
def test_each_kind_finishes_with_the_timesteps_asked_for(kind, args, timesteps):
    code = CHECK.format(bench=str(BENCH), kind=kind, args=args, timesteps=timesteps)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
