"""Transfer functions: control points on an intensity axis 0-255, each with a colour and an
opacity, linearly interpolated between adjacent points (the paper's Fig. 5).

JSON format::

    {"name": "hydration",
     "points": [{"intensity": 0, "color": [0.0, 0.0, 0.0], "opacity": 0.0},
                {"intensity": 255, "color": "#ffeecc", "opacity": 0.8}]}

Colours are [r, g, b] in 0-1 or "#rrggbb". Below the first and above the last point the
end values hold. Opacity is per voxel of distance along the ray.

``TransferFunction.load`` also reads ParaView's colour-map export (File > Export Color Map,
or the colour-map editor's "Save to JSON"): a list of maps, each with ``RGBPoints``
(x, r, g, b, ...) and optionally ``Points`` (the opacity function: x, opacity, midpoint,
sharpness, ...). Its x range is mapped onto 0-255; colours are interpolated in RGB (ParaView
may interpolate in Lab or diverging space, so a diverging map's middle can differ
slightly); a map without ``Points`` gets an opacity ramp from 0 to 1. ``PRESETS`` names a
few transfer functions ready to use by name instead of a path. :func:`fitted_window` says which
values the intensity axis spans (``render.window``), :func:`windowed` puts them on it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cvr.errors import CvrError


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _colour(value, where: str) -> list[float]:
    if isinstance(value, str):
        text = value.lstrip("#")
        if len(text) != 6:
            raise CvrError(f"{where}: colour {value!r} is not #rrggbb.")
        try:
            return [int(text[i : i + 2], 16) / 255.0 for i in (0, 2, 4)]
        except ValueError:
            raise CvrError(f"{where}: colour {value!r} is not #rrggbb.") from None
    if isinstance(value, list) and len(value) == 3 and all(isinstance(c, int | float) and 0 <= c <= 1 for c in value):
        return [float(c) for c in value]
    raise CvrError(f"{where}: colour must be [r, g, b] in 0-1 or #rrggbb, got {value!r}.")


@dataclass(frozen=True)
class TransferFunction:
    intensity: np.ndarray  # (P,) increasing, in 0-255
    rgb: np.ndarray  # (P, 3) in 0-1
    opacity: np.ndarray  # (P,) in 0-1
    name: str = ""

    @classmethod
    def from_dict(cls, data: dict, source: str = "transfer function") -> TransferFunction:
        points = data.get("points") if isinstance(data, dict) else None
        if not isinstance(points, list) or not points:
            raise CvrError(f"{source}: needs a non-empty list 'points'.")
        rows = []
        for i, p in enumerate(points):
            where = f"{source}, point {i}"
            if not isinstance(p, dict) or not {"intensity", "color", "opacity"} <= p.keys():
                raise CvrError(f"{where}: needs intensity, color and opacity.")
            inten, alpha = p["intensity"], p["opacity"]
            if not isinstance(inten, int | float) or not 0 <= inten <= 255:
                raise CvrError(f"{where}: intensity must be a number in 0-255, got {inten!r}.")
            if not isinstance(alpha, int | float) or not 0 <= alpha <= 1:
                raise CvrError(f"{where}: opacity must be a number in 0-1, got {alpha!r}.")
            rows.append((float(inten), _colour(p["color"], where), float(alpha)))
        rows.sort(key=lambda r: r[0])
        inten = np.array([r[0] for r in rows])
        if np.any(np.diff(inten) == 0):
            raise CvrError(f"{source}: two control points share an intensity.")
        return cls(inten, np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
                   str(data.get("name", "")))  # fmt: skip

    @classmethod
    def from_paraview(cls, data, source: str = "ParaView colour map") -> TransferFunction:
        """The first map of a ParaView colour-map JSON export."""
        entry = data[0] if isinstance(data, list) and data else data
        if not isinstance(entry, dict) or "RGBPoints" not in entry:
            raise CvrError(f"{source}: not a ParaView colour map (no RGBPoints).")
        rgb_points = entry["RGBPoints"]
        if (not isinstance(rgb_points, list) or len(rgb_points) < 8 or len(rgb_points) % 4
                or not all(_number(v) for v in rgb_points)):  # fmt: skip
            raise CvrError(f"{source}: RGBPoints must be numbers x, r, g, b for at least two points.")
        table = np.array(rgb_points, dtype=np.float64).reshape(-1, 4)
        xs, colours = table[:, 0], np.clip(table[:, 1:], 0, 1)
        lo, hi = float(xs.min()), float(xs.max())
        if hi <= lo or np.any(np.diff(xs) < 0):
            raise CvrError(f"{source}: RGBPoints x values must increase.")
        opacity_x, opacity = np.array([lo, hi]), np.array([0.0, 1.0])
        if entry.get("Points"):
            points = entry["Points"]
            if not isinstance(points, list) or len(points) % 4 or not all(_number(v) for v in points):
                raise CvrError(f"{source}: Points must be numbers x, opacity, midpoint, sharpness.")
            o = np.array(points, dtype=np.float64).reshape(-1, 4)
            opacity_x, opacity = o[:, 0], np.clip(o[:, 1], 0, 1)
        at = np.unique(np.concatenate([xs, np.clip(opacity_x, lo, hi)]))
        rows = [
            {"intensity": float((x - lo) / (hi - lo) * 255),
             "color": [float(np.interp(x, xs, colours[:, c])) for c in range(3)],
             "opacity": float(np.interp(x, opacity_x, opacity))}
            for x in at
        ]  # fmt: skip
        return cls.from_dict({"name": str(entry.get("Name", "")), "points": rows}, source)

    @classmethod
    def load(cls, path: str | Path) -> TransferFunction:
        """A cvr JSON file, a ParaView colour-map export, or the name of one of ``PRESETS``."""
        if str(path) in PRESETS:
            return cls.from_dict(PRESETS[str(path)], f"preset {path}")
        path = Path(path)
        if not path.is_file():
            raise CvrError(f"{path}: transfer function file not found (nor a preset: {', '.join(PRESETS)}).")
        try:
            with open(path) as f:
                data = json.load(f)
        except json.JSONDecodeError as e:
            raise CvrError(f"{path}: not valid JSON ({e.msg}).") from None
        except UnicodeDecodeError:
            raise CvrError(f"{path}: not a text file; a transfer function is JSON.") from None
        except RecursionError:
            raise CvrError(f"{path}: nested too deeply to be a transfer function.") from None
        if isinstance(data, list) or (isinstance(data, dict) and "RGBPoints" in data):
            return cls.from_paraview(data, str(path))
        return cls.from_dict(data, str(path))

    def save(self, path: str | Path) -> Path:
        from cvr.outputs import write_json

        write_json(path, self.to_dict(), "transfer-function")
        return Path(path)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "points": [
                {"intensity": float(i), "color": [float(c) for c in rgb], "opacity": float(a)}
                for i, rgb, a in zip(self.intensity, self.rgb, self.opacity, strict=True)
            ],
        }

    def __call__(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Colours (..., 3) and opacities (...) of ``values`` in [0, 1] (scaled to 0-255)."""
        s = np.clip(values, 0.0, 1.0) * 255.0
        rgb = np.stack([np.interp(s, self.intensity, self.rgb[:, c]) for c in range(3)], axis=-1)
        return rgb, np.interp(s, self.intensity, self.opacity)


def _points(*rows) -> list[dict]:
    return [{"intensity": i, "color": c, "opacity": a} for i, c, a in rows]


PRESETS: dict[str, dict] = {
    # the default run's: clear below the pore phase, blue to orange to cream through the solids
    "hydration": {"name": "hydration", "points": _points(
        (0, [0.05, 0.05, 0.15], 0.0), (90, [0.15, 0.25, 0.65], 0.0), (140, [0.30, 0.55, 0.85], 0.05),
        (190, [0.90, 0.55, 0.20], 0.35), (255, [1.00, 0.90, 0.60], 0.85))},
    # a grey ramp: opacity and brightness rise together, for a first look at any field
    "grey": {"name": "grey", "points": _points((0, [0, 0, 0], 0.0), (255, [1, 1, 1], 0.6))},
    # ParaView's default "Cool to Warm", with a V of opacity that shows both tails
    "cool-warm": {"name": "cool-warm", "points": _points(
        (0, [0.230, 0.299, 0.754], 0.5), (64, [0.552, 0.690, 0.996], 0.12), (128, [0.865, 0.865, 0.865], 0.0),
        (192, [0.958, 0.604, 0.482], 0.12), (255, [0.706, 0.016, 0.150], 0.5))},
    # matplotlib's viridis at 6 points, opacity rising with the value
    "viridis": {"name": "viridis", "points": _points(
        (0, [0.267, 0.005, 0.329], 0.0), (51, [0.254, 0.265, 0.530], 0.02), (102, [0.164, 0.471, 0.558], 0.06),
        (153, [0.134, 0.659, 0.518], 0.15), (204, [0.478, 0.821, 0.318], 0.35), (255, [0.993, 0.906, 0.144], 0.7))},
    # a thin shell at mid value: an isosurface-like view of one level set
    "shell": {"name": "shell", "points": _points(
        (0, [1, 1, 1], 0.0), (115, [0.9, 0.5, 0.2], 0.0), (128, [0.9, 0.5, 0.2], 0.9), (141, [0.9, 0.5, 0.2], 0.0),
        (255, [1, 1, 1], 0.0))},
}  # fmt: skip


def load_transfer_function(config: dict) -> TransferFunction:
    """``render.transfer_function``: a preset's name, a cvr JSON file or a ParaView export."""
    return TransferFunction.load(config["render"]["transfer_function"])


#: percentiles of a variable's values that the transfer function's ends are put at (render.window: fit)
WINDOW_PERCENTILES = (0.5, 99.5)
#: voxels a window is measured on, at most (evenly strided): a percentile needs no more
WINDOW_SAMPLE = 1 << 20


def fitted_window(unit, mode: str = "fit") -> tuple[float, float]:
    """The part [lo, hi] of [0, 1] (the dataset's min to max) that the transfer function's 0-255
    spans: all of it for ``range``; for ``fit`` the 0.5th to 99.5th percentile of ``unit``'s
    values (an array, or a list of them: their values together), or, where one value (an empty
    background) fills nearly all of them, of the others."""
    if mode == "range":
        return 0.0, 1.0
    parts = [np.asarray(u, dtype=np.float32).ravel() for u in (unit if isinstance(unit, list) else [unit])]
    total = sum(p.size for p in parts)
    sample = np.concatenate([p[:: max(1, total // WINDOW_SAMPLE)] for p in parts]) if parts else np.zeros(0)
    sample = sample[np.isfinite(sample)]
    if sample.size == 0:
        return 0.0, 1.0
    lo, hi = (float(v) for v in np.percentile(sample, WINDOW_PERCENTILES))
    if hi - lo < 0.01:  # mostly one value: the structures are the rest
        background = float(np.median(sample))
        rest = sample[np.abs(sample - background) > 1e-6]
        if rest.size:
            lo, hi = (float(v) for v in np.percentile(rest, WINDOW_PERCENTILES))
            lo, hi = min(lo, background), max(hi, background)
    if not hi - lo > 1e-6:
        return 0.0, 1.0
    return max(0.0, lo), min(1.0, hi)


#: z-slices of each timestep a variable's window is fitted on (evenly spaced)
WINDOW_SLICES = 16


def variable_window(store, k: int, mode: str = "fit") -> tuple[float, float]:
    """The window of variable ``k`` of a store (:class:`cvr.formats.latent.LatentStore`), one for
    every image of it: fitted on up to :data:`WINDOW_SLICES` z-slices of its first, middle and
    last timesteps together, so that a field which grows over the run (nothing but noise at its
    first timestep) is seen at its last, and every timestep is drawn on the same scale."""
    if mode == "range":
        return 0.0, 1.0
    t, _, z = store.shape[:3]
    zs = np.arange(0, z, max(1, z // WINDOW_SLICES))
    return fitted_window([store.decode_slices(i, k, zs) for i in sorted({0, t // 2, t - 1})], mode)


def windowed(unit: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    """``unit`` rescaled so that ``window`` spans [0, 1] (beyond it: the transfer function's ends)."""
    lo, hi = window
    if (lo, hi) == (0.0, 1.0):
        return unit
    return np.clip((unit - np.float32(lo)) / np.float32(hi - lo), 0.0, 1.0).astype(np.float32)
