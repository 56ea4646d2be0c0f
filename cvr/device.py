"""Device and precision: CUDA when present, CPU otherwise; bf16 only where it can run.

Whether bf16 can run is asked of torch itself: on a CPU, oneDNN's own check (bf16
convolutions need AVX-512 BW/VL/DQ or AVX-NE-CONVERT; an AVX2-only CPU has none), on CUDA
``torch.cuda.is_bf16_supported()``. Whether it is *fast* (what ``auto`` picks) is stricter:
CUDA with bf16, or a CPU with AMX. Setting ``CVR_NO_BF16=1`` makes cvr act as on a CPU
without bf16 kernels (the tests run the bf16 paths so, on any machine).
"""

from __future__ import annotations

import os
from functools import cache

import torch

from cvr.errors import CvrError

#: set to 1 (or any non-empty value but 0): cvr acts as if this machine had no bf16 kernels
NO_BF16_ENV = "CVR_NO_BF16"


def resolve_device(name: str = "auto") -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise CvrError(f"device {name!r} was asked for but CUDA is not available here.")
    if name != "cpu" and not name.startswith("cuda"):
        raise CvrError(f"device {name!r} is not one of auto, cpu, cuda or cuda:N.")
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise CvrError(f"device {name!r} is not one of auto, cpu, cuda or cuda:N.") from None
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise CvrError(f"device {name!r}: this machine has {torch.cuda.device_count()} CUDA devices.")
    return device


def _bf16_disabled() -> bool:
    return os.environ.get(NO_BF16_ENV, "") not in ("", "0")


@cache
def cpu_has_amx() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return "amx_bf16" in f.read()
    except OSError:
        return False


@cache
def _cpu_bf16_kernels() -> bool:
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch without oneDNN
        return False


def bf16_runs(device: torch.device) -> bool:
    """Whether bf16 arithmetic can run on ``device`` at all (torch's own capability checks)."""
    if _bf16_disabled():
        return False
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return device.type == "cpu" and _cpu_bf16_kernels()


def bf16_fast(device: torch.device) -> bool:
    """Whether bf16 runs on ``device`` and is faster than fp32 there (CUDA, or a CPU with AMX)."""
    return bf16_runs(device) and (device.type == "cuda" or cpu_has_amx())


def resolve_precision(name: str, device: torch.device) -> torch.dtype:
    """The autocast dtype: fp32, bf16 (refused in one sentence where it cannot run), or auto
    (bf16 where the hardware makes it fast, fp32 elsewhere)."""
    if name == "fp32":
        return torch.float32
    if name == "bf16":
        if not bf16_runs(device):
            why = f"{NO_BF16_ENV} is set" if _bf16_disabled() else (
                "this GPU has none" if device.type == "cuda" else
                "this CPU has none: they need AVX-512 (BW, VL, DQ) or AVX-NE-CONVERT")  # fmt: skip
            raise CvrError(f"precision bf16 was asked for, but {device.type} cannot run bf16 kernels here ({why}); "
                           "use fp32 or auto.")  # fmt: skip
        return torch.bfloat16
    if name != "auto":
        raise CvrError(f"precision {name!r} is not one of auto, fp32 or bf16.")
    return torch.bfloat16 if bf16_fast(device) else torch.float32
