"""``stats.json``, written by ``cvr normalise``: per-variable min, max, mean, std and counts of
NaN/Inf; and the normalisation to [0, 1] and back that every stage uses."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cvr.outputs import read_json


def load_stats(path: str | Path) -> dict:
    return read_json(path, "statistics file")


def ranges(stats: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per-variable (min, max - min) as float32; a constant variable gets a span of 1.

    With span 1 the normalised constant is 0 and ``x * span + min`` gives it back exactly.
    """
    vmin = np.array([v["min"] for v in stats["variables"]], dtype=np.float32)
    vmax = np.array([v["max"] for v in stats["variables"]], dtype=np.float32)
    span = vmax - vmin
    return vmin, np.where(span > 0, span, np.float32(1.0)).astype(np.float32)


def to_unit(volume: np.ndarray, vmin: float, span: float) -> np.ndarray:
    """Original units to [0, 1]."""
    return ((volume - np.float32(vmin)) / np.float32(span)).astype(np.float32, copy=False)


def from_unit(volume: np.ndarray, vmin: float, span: float) -> np.ndarray:
    """[0, 1] to original units."""
    return (volume * np.float32(span) + np.float32(vmin)).astype(np.float32, copy=False)


def unit_to_original(unit: np.ndarray, vmin: np.float32, vmax: np.float32, span: np.float32) -> np.ndarray:
    """[0, 1] to original units in float32; a constant variable comes back exactly."""
    if vmax == vmin:
        return np.full(unit.shape, vmin, dtype=np.float32)
    return from_unit(unit, vmin, span)
