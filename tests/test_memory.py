"""The allocator keeps what it frees for the next stream (cvr.memory): no page faulted in anew
for buffers of a volume's size allocated and freed again, as decoding does stream after stream;
``CVR_MALLOC=system`` leaves glibc's malloc as it is."""

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                                reason="the thresholds are glibc's malloc's")  # fmt: skip

#: three 4 MiB buffers made and freed, twenty times: what a pass's streams do to the allocator;
#: then one stream decoded through cvr.codecs.bases, which sets the thresholds on its first call
CHURN = """
import resource
import numpy as np
from cvr import memory

def churn():
    buffers = [np.ones(1 << 20, dtype=np.float32) for _ in range(3)]
    del buffers

if {tune}:
    from cvr.codecs import bases, sz3
    volume = np.linspace(0, 1, 16 ** 3, dtype=np.float32).reshape(16, 16, 16)
    bases.decode("sz3", sz3.sz3_compress(volume, 1e-3), volume.shape)
churn()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    churn()
print(memory.keep_freed_memory(), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(tune: bool, **env) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", CHURN.format(tune=tune)], capture_output=True, text=True, cwd=ROOT,
                         env={**os.environ, **env}, stdin=subprocess.DEVNULL, check=True)  # fmt: skip
    kept, faults = out.stdout.split()
    return kept, int(faults)


def test_a_decoded_stream_keeps_freed_buffers_so_no_page_is_faulted_in_again():
    kept, faults = _faults(True)
    assert kept == "True"
    # 20 x 12 MiB allocated and freed: 61,440 pages, each faulted in anew where the memory went back
    assert faults < 500


def test_cvr_malloc_system_leaves_the_allocator_alone():
    kept, faults = _faults(True, CVR_MALLOC="system")
    assert kept == "False"
    assert faults > 10_000  # glibc's own thresholds: the freed buffers went back, and came again


def test_an_unknown_cvr_malloc_is_said_once_and_cvr_sets_its_thresholds():
    out = subprocess.run([sys.executable, "-c", "from cvr import memory; print(memory.keep_freed_memory(), "
                          "memory.keep_freed_memory())"], capture_output=True, text=True, cwd=ROOT,
                         env={**os.environ, "CVR_MALLOC": "sytem"}, stdin=subprocess.DEVNULL, check=True)  # fmt: skip
    assert out.stdout.split() == ["True", "True"]
    assert out.stderr.count("CVR_MALLOC is 'sytem', which cvr does not know") == 1
