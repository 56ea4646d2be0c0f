"""Device and precision: CUDA when present, CPU otherwise."""

from __future__ import annotations

from functools import cache

import torch

from cvr.errors import CvrError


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


@cache
def cpu_has_amx() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return "amx_bf16" in f.read()
    except OSError:
        return False


def resolve_precision(name: str, device: torch.device) -> torch.dtype:
    """The autocast dtype of training: bf16 where the hardware makes it fast."""
    if name == "fp32":
        return torch.float32
    if name == "bf16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float32
    return torch.bfloat16 if cpu_has_amx() else torch.float32
