"""``stats.json``, written by ``cvr normalise``: per-variable min, max, mean, std and counts of
NaN/Inf; and the normalisation to [0, 1] and back that every stage uses.

The file is bound to the ``raw.zarr`` it was computed from (``raw_seal``: that store's seal,
:func:`cvr.integrity.seal`) and to its own contents (``sha256``), so a stale or edited
``stats.json`` is refused by name instead of normalising, and bounding errors, wrongly.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cvr.errors import CvrError
from cvr.outputs import read_json

FIELDS = ("min", "max", "mean", "std")


def _digest(stats: dict) -> str:
    from cvr.integrity import digest

    return digest({k: v for k, v in stats.items() if k != "sha256"})


def bind(stats: dict, raw_seal: str) -> dict:
    """``stats`` with the raw store's seal and its own digest added (what :func:`load_stats` checks)."""
    body = {**stats, "raw_seal": raw_seal}
    return {**body, "sha256": _digest(body)}


def load_stats(path: str | Path, raw=None) -> dict:
    """stats.json, checked: its own digest, the raw store it belongs to (``raw``: the group
    from :func:`cvr.formats.raw.open_raw`), and every figure a finite number with min <= max."""
    path = Path(path)
    stats = read_json(path, "statistics file")
    if "sha256" not in stats or "raw_seal" not in stats:
        raise CvrError(f"{path}: the statistics file carries no checksum (an older cvr's, or edited); run "
                       "`cvr normalise` again.")  # fmt: skip
    if _digest(stats) != stats["sha256"]:
        raise CvrError(f"{path}: the statistics file differs from what cvr normalise wrote (its checksum does not "
                       "match); run `cvr normalise` again.")  # fmt: skip
    variables = stats.get("variables")
    if not isinstance(variables, list) or not variables:
        raise CvrError(f"{path}: the statistics file has no list of variables.")
    for i, v in enumerate(variables):
        for field in FIELDS:
            value = v.get(field) if isinstance(v, dict) else None
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise CvrError(f"{path}: variable {i}'s {field} is {value!r}, not a finite number.")
        if v["min"] > v["max"]:
            raise CvrError(f"{path}: variable {i}'s min {v['min']} is above its max {v['max']}.")
    if raw is not None:
        from cvr.formats.raw import seal_of

        if stats["raw_seal"] != seal_of(raw):
            raise CvrError(f"{path}: the statistics were computed from another raw store than {raw.store} (or before "
                           "it was written again); run `cvr normalise` again.")  # fmt: skip
        k = raw["data"].shape[1]
        if len(variables) != k:
            raise CvrError(f"{path}: has {len(variables)} variables, the raw store {k}.")
    return stats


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
