"""Transfer functions: control points on an intensity axis 0-255, each with a colour and an
opacity, linearly interpolated between adjacent points (the paper's Fig. 5).

JSON format::

    {"name": "hydration",
     "points": [{"intensity": 0, "color": [0.0, 0.0, 0.0], "opacity": 0.0},
                {"intensity": 255, "color": "#ffeecc", "opacity": 0.8}]}

Colours are [r, g, b] in 0-1 or "#rrggbb". Below the first and above the last point the
end values hold. Opacity is per voxel of distance along the ray.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cvr.errors import CvrError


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
    def load(cls, path: str | Path) -> TransferFunction:
        path = Path(path)
        if not path.is_file():
            raise CvrError(f"{path}: transfer function file not found.")
        try:
            with open(path) as f:
                data = json.load(f)
        except json.JSONDecodeError as e:
            raise CvrError(f"{path}: not valid JSON ({e.msg}).") from None
        return cls.from_dict(data, str(path))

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
