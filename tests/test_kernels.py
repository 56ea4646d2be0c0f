"""The compiled loops of the predictions from time (cvr.codecs.kernels) give numpy's bits."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cvr.codecs import kernels, temporal


@pytest.fixture
def numpy_only(monkeypatch):
    """A function that runs its argument with the compiled loops set aside (numpy's arithmetic)."""

    def run(fn, *args, **kwargs):
        with monkeypatch.context() as m:
            m.setattr(kernels, "_COMPILED", False)
            return fn(*args, **kwargs)

    return run


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


def test_the_loops_compile_here():
    """Numba is a dependency: on a machine the suite runs on, the loops are compiled, not numpy's."""
    assert kernels.compiled() is not None


@pytest.mark.parametrize("shape", [(16, 16, 16), (1, 5, 7), (3, 1, 9), (4, 6, 1), (2, 2, 2), (1, 1, 1), (17, 33, 5)])
def test_smooth_gives_numpys_bits(shape, numpy_only):
    rng = np.random.default_rng(sum(shape))
    values = (rng.standard_normal(shape) * 10.0 ** rng.uniform(-4, 4, shape)).astype(np.float32)
    reference = numpy_only(temporal.smooth, values)
    assert np.array_equal(bits(temporal.smooth(values)), bits(reference))
    into = [np.empty(shape, np.float32), np.empty(shape, np.float32)]  # buffers given: the result one of them
    out = temporal.smooth(values, into)
    assert any(out is b for b in into) and np.array_equal(bits(out), bits(reference))


def test_predict_gives_numpys_bits_for_every_set_of_terms(numpy_only):
    """Random terms (each of the sixteen kept or not), histories of one to four timesteps, slabs
    with axes of one and two voxels, smoothed copies given and kept: the same bits, the same copies kept."""
    rng = np.random.default_rng(7)
    for trial in range(120):
        shape = (12, 10, 9) if trial % 4 == 0 else tuple(int(s) for s in rng.integers(1, 8, 3))
        history = [(rng.standard_normal(shape) * 10.0 ** rng.uniform(-3, 3)).astype(np.float32)
                   for _ in range(int(rng.integers(1, 5)))]  # fmt: skip
        coef = (rng.standard_normal(temporal.COEFS) * (rng.random(temporal.COEFS) < 0.6)).astype(np.float32)
        made = [[numpy_only(temporal.smooth, history[0])]] if trial % 2 else ()
        kept_numpy, kept = [], []
        reference = numpy_only(temporal.predict, history, coef, made, kept_numpy)
        got = temporal.predict(history, coef, made, kept)
        assert np.array_equal(bits(got), bits(reference)), (shape, len(history), coef)
        assert len(kept) == len(kept_numpy)
        assert all(np.array_equal(bits(a), bits(b)) for a, b in zip(kept, kept_numpy, strict=True))


def test_predict_of_the_constant_alone_and_of_a_term_the_history_lacks(numpy_only):
    history = [np.full((3, 4, 5), 2.0, np.float32)]
    coef = np.zeros(temporal.COEFS, np.float32)
    coef[-1] = 0.25
    assert np.array_equal(temporal.predict(history, coef), np.full((3, 4, 5), 0.25, np.float32))
    coef[10] = 3.0  # x(t-2) where the history is t-1 alone: no term
    assert np.array_equal(bits(temporal.predict(history, coef)), bits(numpy_only(temporal.predict, history, coef)))
    assert np.array_equal(temporal.predict(history, coef), np.full((3, 4, 5), 0.25, np.float32))


def test_without_the_loops_numpy_runs():
    """CVR_KERNELS=numpy: no compiled loops, and the prediction is the same."""
    code = ("import numpy as np\nfrom cvr.codecs import kernels, temporal\nassert kernels.compiled() is None\n"
            "h = [np.arange(60, dtype=np.float32).reshape(3, 4, 5)]\nc = np.zeros(16, np.float32); c[0] = 2; c[7] = 1\n"
            "print(temporal.predict(h, c).tobytes().hex())")  # fmt: skip
    plain = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env={**__import__("os").environ, kernels.ENV: "numpy"})  # fmt: skip
    assert plain.returncode == 0, plain.stderr
    h = [np.arange(60, dtype=np.float32).reshape(3, 4, 5)]
    c = np.zeros(16, np.float32)
    c[0], c[7] = 2, 1
    assert plain.stdout.strip() == temporal.predict(h, c).tobytes().hex()


def test_an_unknown_setting_is_warned_of_and_the_loops_compile():
    code = ("import logging\nlogging.basicConfig(level=logging.WARNING)\nfrom cvr.codecs import kernels\n"
            "print(kernels.compiled() is not None)")  # fmt: skip
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**__import__("os").environ, kernels.ENV: "fast"})  # fmt: skip
    assert got.returncode == 0, got.stderr
    assert got.stdout.strip() == "True"
    assert f"{kernels.ENV} is 'fast', which cvr does not know" in got.stderr
