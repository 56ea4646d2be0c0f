"""How this process's C allocator keeps the memory it frees, for the base codecs' decoding.

Decoding a stream allocates and frees buffers of a volume's size again and again: SPERR's own
(its wavelet coefficients, its output), the predictions from time's terms, the values handed back.
glibc's malloc gives a block of a megabyte or more its own pages (mmap) and returns them when it
is freed, or trims the top of its heap once more than twice that lies free there, so that each
stream's buffers are page-faulted in anew, and with two threads decoding side by side each
mapping taken or given back stops the other thread's page faults in the kernel. On the power-law
kind's stores (6 timesteps x 3 variables x 64^3, the bases SPERR and time) a pass over time took
9,000 page faults and a quarter of its CPU time in the kernel.

:func:`keep_freed_memory` raises both thresholds once per process (glibc's malloc only; nothing
elsewhere): blocks up to :data:`MMAP_THRESHOLD` come from the heap, and up to
:data:`TRIM_THRESHOLD` of freed memory stays with the process for the next stream, not given
back to the system. The process's peak memory is what it was (freed blocks are reused, not
added to); what it holds between passes may stay up to that peak. ``CVR_MALLOC=system``
leaves the allocator as it is. (``bench/decode_time.py`` measures the pass both ways.)
"""

from __future__ import annotations

import ctypes
import logging
import os
import platform
import threading

#: glibc's mallopt parameters (malloc.h) and the values set: the largest mmap threshold glibc
#: accepts on a 64-bit machine (half its 64 MiB heap), and a trim threshold of 256 MiB
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD, TRIM_THRESHOLD = 32 << 20, 256 << 20
#: the environment variable that, set to ``system``, leaves the allocator alone
ENV = "CVR_MALLOC"

_DONE: bool | None = None
_LOCK = threading.Lock()


def keep_freed_memory() -> bool:
    """The allocator's thresholds raised, once per process (later calls return at once); True
    where they are, False where the allocator is not glibc's, ``CVR_MALLOC=system``, or glibc
    refused a value. Any other value of ``CVR_MALLOC``
    is warned of, once, and cvr's thresholds set."""
    global _DONE
    if _DONE is not None:
        return _DONE
    with _LOCK:
        if _DONE is None:
            _DONE = _raise_thresholds()
    return _DONE


def _raise_thresholds() -> bool:
    value = os.environ.get(ENV, "").strip().lower()
    if value == "system":
        return False
    if value:  # a tuning knob, not the data: said once, and cvr's thresholds set as without it
        logging.getLogger(__name__).warning("%s is %r, which cvr does not know: it sets its own thresholds (%s=system "
                                            "leaves glibc's).", ENV, os.environ[ENV], ENV)  # fmt: skip
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    # the trim threshold first: glibc's mmap threshold then stays fixed (no longer moved by frees)
    return bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)) and bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD))
