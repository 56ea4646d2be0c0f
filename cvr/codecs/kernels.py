"""Compiled loops of the predictions from time (:mod:`cvr.codecs.temporal`): the box mean
(:func:`cvr.codecs.temporal.smooth`) and the sum of the terms (:func:`cvr.codecs.temporal.predict`),
compiled by Numba on first use and cached on disk.

numpy makes each of these a dozen passes over the slab, each writing a megabyte (a 64^3 slab):
a box mean is nine, a prediction of thirteen terms some thirty. These loops make the same
float32 operations in the same order, voxel by voxel (no fused multiply-add: Numba without
``fastmath`` lets LLVM contract nothing), so they give the same bits as the numpy code, which
stays the reference (tests/test_kernels.py compares the two bit for bit on this machine); a
box mean goes plane by plane (its two intermediate planes stay in the cache), a prediction row
by row. On a 2-core AMD EPYC (AVX2), a 64^3 box mean 0.13 to 0.20 ms against numpy's 0.36 to
0.53, a prediction of 15 terms 1.3 to 2.3 ms against 2.9 to 4.6, in two runs of
``python bench/kernels.py`` (docs/benchmarks/kernels.md). Loading Numba and LLVM costs a
decoding process about 100 MB of memory.

Where Numba is not installed or cannot compile (``CVR_KERNELS=numpy`` forces this), the numpy
code runs: the same values, slower. Any other value of ``CVR_KERNELS`` is warned of, once.
"""

from __future__ import annotations

import logging
import os
import threading

import numpy as np

ENV = "CVR_KERNELS"
log = logging.getLogger(__name__)
_LOCK = threading.Lock()
#: the compiled functions (smooth_into, combine), False where there are none, None before the first look
_COMPILED = None


def compiled():
    """(smooth_into, combine), Numba's, or None where the numpy code runs instead."""
    global _COMPILED
    if _COMPILED is not None:
        return _COMPILED or None
    with _LOCK:
        if _COMPILED is None:
            _COMPILED = False
            value = os.environ.get(ENV, "").strip().lower()
            if value not in ("", "numpy"):  # a tuning knob, not the data: said once, and the loops compiled
                log.warning("%s is %r, which cvr does not know: it compiles the predictions' loops (%s=numpy "
                            "runs them in numpy).", ENV, os.environ[ENV], ENV)  # fmt: skip
            if value != "numpy":
                try:
                    _COMPILED = _build()
                except Exception as e:  # no Numba, or one that cannot compile here: numpy's loops
                    log.info("the predictions from time run in numpy (%s: %s)", type(e).__name__, e)
    return _COMPILED or None


def _build():
    import numba

    jit = numba.njit(cache=True, nogil=True, boundscheck=False)

    @jit
    def smooth_into(v, out):
        """temporal.smooth's box mean of ``v`` into ``out``: along z, then y, then x,
        ``((a + b) + c) * third``, the edge repeated, an axis of one voxel left as it is."""
        nz, ny, nx = v.shape
        third = np.float32(1.0 / 3.0)
        pz = np.empty((ny, nx), np.float32)
        py = np.empty((ny, nx), np.float32)
        for z in range(nz):
            za, zc = max(z - 1, 0), min(z + 1, nz - 1)
            for y in range(ny):
                for x in range(nx):
                    pz[y, x] = v[z, y, x] if nz == 1 else ((v[za, y, x] + v[z, y, x]) + v[zc, y, x]) * third
            for y in range(ny):
                ya, yc = max(y - 1, 0), min(y + 1, ny - 1)
                for x in range(nx):
                    py[y, x] = pz[y, x] if ny == 1 else ((pz[ya, x] + pz[y, x]) + pz[yc, x]) * third
            for y in range(ny):
                if nx == 1:
                    out[z, y, 0] = py[y, 0]
                    continue
                out[z, y, 0] = ((py[y, 0] + py[y, 0]) + py[y, 1]) * third
                for x in range(1, nx - 1):
                    out[z, y, x] = ((py[y, x - 1] + py[y, x]) + py[y, x + 1]) * third
                out[z, y, nx - 1] = ((py[y, nx - 2] + py[y, nx - 1]) + py[y, nx - 1]) * third
        return out

    @jit
    def combine(x1, sx1, s2x1, s3x1, x2, sx2, s2x2, x3, x4, c, needed, out):
        """temporal.predict's sum into ``out``, row by row: each needed term of TERMS times its
        coefficient, added in TERMS' order (the first one set, not added), then the constant.
        Written out term by term: a helper function taking the arrays counted references to
        them at every row, which made the loop twice as slow."""
        nz, ny, nx = out.shape
        for z in range(nz):
            za, zc = max(z - 1, 0), min(z + 1, nz - 1)
            for y in range(ny):
                ya, yc = max(y - 1, 0), min(y + 1, ny - 1)
                first = True
                if needed[0]:  # x1
                    w = c[0]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = x1[z, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + x1[z, y, x] * w
                    first = False
                if needed[1]:  # x1[z-1]
                    w = c[1]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = x1[za, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + x1[za, y, x] * w
                    first = False
                if needed[2]:  # x1[z+1]
                    w = c[2]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = x1[zc, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + x1[zc, y, x] * w
                    first = False
                if needed[3]:  # x1[y-1]
                    w = c[3]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = x1[z, ya, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + x1[z, ya, x] * w
                    first = False
                if needed[4]:  # x1[y+1]
                    w = c[4]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = x1[z, yc, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + x1[z, yc, x] * w
                    first = False
                if needed[5]:  # x1[x-1]: out[x] = x1[x - 1], the first repeated
                    w = c[5]
                    for x in range(nx):
                        v = x1[z, y, max(x - 1, 0)] * w
                        out[z, y, x] = v if first else out[z, y, x] + v
                    first = False
                if needed[6]:  # x1[x+1]: out[x] = x1[x + 1], the last repeated
                    w = c[6]
                    for x in range(nx):
                        v = x1[z, y, min(x + 1, nx - 1)] * w
                        out[z, y, x] = v if first else out[z, y, x] + v
                    first = False
                if needed[7]:  # B x1
                    w = c[7]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = sx1[z, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + sx1[z, y, x] * w
                    first = False
                if needed[8]:  # B2 x1
                    w = c[8]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = s2x1[z, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + s2x1[z, y, x] * w
                    first = False
                if needed[9]:  # B3 x1
                    w = c[9]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = s3x1[z, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + s3x1[z, y, x] * w
                    first = False
                if needed[10]:  # x2
                    w = c[10]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = x2[z, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + x2[z, y, x] * w
                    first = False
                if needed[11]:  # B x2
                    w = c[11]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = sx2[z, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + sx2[z, y, x] * w
                    first = False
                if needed[12]:  # B2 x2
                    w = c[12]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = s2x2[z, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + s2x2[z, y, x] * w
                    first = False
                if needed[13]:  # x3
                    w = c[13]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = x3[z, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + x3[z, y, x] * w
                    first = False
                if needed[14]:  # x4
                    w = c[14]
                    if first:
                        for x in range(nx):
                            out[z, y, x] = x4[z, y, x] * w
                    else:
                        for x in range(nx):
                            out[z, y, x] = out[z, y, x] + x4[z, y, x] * w
                    first = False
                k = c[15]
                if first:
                    for x in range(nx):
                        out[z, y, x] = np.float32(0.0) + k
                else:
                    for x in range(nx):
                        out[z, y, x] = out[z, y, x] + k
        return out

    # compiled (or read from the cache) here, once, on a slab of every case the loops branch on
    tiny = np.ones((2, 2, 2), np.float32)
    smooth_into(tiny, np.empty_like(tiny))
    combine(*([tiny] * 9), np.ones(16, np.float32), np.ones(15, np.bool_), np.empty_like(tiny))
    return smooth_into, combine
