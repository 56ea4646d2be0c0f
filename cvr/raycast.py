"""A ray caster: orthographic camera, trilinear sampling, front-to-back compositing with
early ray termination.

Volumes are (Z, Y, X) arrays with values in [0, 1]; ``spacing`` is the voxel size along
(z, y, x). The camera orbits the volume's centre: azimuth turns about the z axis (which
points up in the image), elevation lifts the eye above the x-y plane.
"""

from __future__ import annotations

import numpy as np

from cvr.transfer_function import TransferFunction


def camera_rays(shape, spacing, azimuth, elevation, width, height, zoom=1.0):
    """Ray origins and the shared direction, in world (x, y, z) coordinates."""
    nz, ny, nx = shape
    sz, sy, sx = spacing
    extent = np.array([(nx - 1) * sx, (ny - 1) * sy, (nz - 1) * sz], dtype=np.float64)
    centre = extent / 2
    a, e = np.radians(azimuth), np.radians(elevation)
    eye = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    forward = -eye
    up = np.array([0.0, 0.0, 1.0]) if abs(np.sin(e)) < 0.999 else np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    radius = 0.5 * np.linalg.norm(extent) * 1.02 / zoom
    aspect = width / height
    s = ((np.arange(width) + 0.5) / width * 2 - 1) * radius * max(aspect, 1.0)
    t = (1 - (np.arange(height) + 0.5) / height * 2) * radius * max(1 / aspect, 1.0)
    ss, tt = np.meshgrid(s, t)
    origins = centre + ss[..., None] * right + tt[..., None] * true_up - 2 * radius * forward
    return origins.reshape(-1, 3), forward, extent


def _box_interval(origins, direction, extent):
    """Entry and exit distance of each ray through the box [0, extent]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / direction
        t0 = (0.0 - origins) * inv
        t1 = (extent - origins) * inv
    lo = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1))
    hi = np.where(np.isnan(t0), np.inf, np.maximum(t0, t1))
    # axes the ray runs parallel to: inside the slab or not at all
    flat = direction == 0
    inside = (origins >= 0) & (origins <= extent)
    lo = np.where(flat, np.where(inside, -np.inf, np.inf), lo)
    hi = np.where(flat, np.where(inside, np.inf, -np.inf), hi)
    return lo.max(axis=1), hi.min(axis=1)


def trilinear(volume: np.ndarray, zyx: np.ndarray) -> np.ndarray:
    """Values of ``volume`` at fractional (z, y, x) index positions (N, 3), clamped inside."""
    shape = np.array(volume.shape)
    pos = np.clip(zyx, 0, shape - 1)
    base = np.minimum(np.floor(pos).astype(np.int64), np.maximum(shape - 2, 0))
    frac = pos - base
    flat = volume.ravel()
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    out = np.zeros(len(pos), dtype=np.float64)
    for dz in (0, 1):
        wz = frac[:, 0] if dz else 1 - frac[:, 0]
        for dy in (0, 1):
            wy = frac[:, 1] if dy else 1 - frac[:, 1]
            for dx in (0, 1):
                wx = frac[:, 2] if dx else 1 - frac[:, 2]
                corner = np.minimum(base + np.array([dz, dy, dx]), shape - 1) @ strides
                out += wz * wy * wx * flat[corner]
    return out


def render(
    volume: np.ndarray,
    tf: TransferFunction,
    spacing=(1.0, 1.0, 1.0),
    azimuth: float = 35.0,
    elevation: float = 25.0,
    size: tuple[int, int] = (256, 256),
    step: float = 0.5,
    background=(1.0, 1.0, 1.0),
    zoom: float = 1.0,
    termination: float = 0.99,
) -> np.ndarray:
    """Render ``volume`` to an (H, W, 3) float image in [0, 1].

    ``step`` is the distance between samples in voxels of the finest spacing; opacities
    are corrected so the image does not depend on it: alpha' = 1 - (1 - alpha)^step.
    """
    width, height = size
    spacing = np.asarray(spacing, dtype=np.float64)
    origins, direction, extent = camera_rays(volume.shape, spacing, azimuth, elevation, width, height, zoom)
    t_in, t_out = _box_interval(origins, direction, extent)
    delta = step * spacing.min()
    colour = np.zeros((len(origins), 3))
    alpha = np.zeros(len(origins))
    active = np.flatnonzero(t_in <= t_out)
    # samples on planes perpendicular to the view, shared by all rays: no entry-depth rings
    t = np.ceil(np.maximum(t_in, 0.0) / delta) * delta
    volume = np.asarray(volume, dtype=np.float32)
    xyz_to_zyx = np.array([2, 1, 0])
    while active.size:
        pos = origins[active] + t[active, None] * direction
        zyx = pos[:, xyz_to_zyx] / spacing
        rgb, a = tf(trilinear(volume, zyx))
        a = 1.0 - (1.0 - a) ** step
        weight = (1.0 - alpha[active]) * a
        colour[active] += weight[:, None] * rgb
        alpha[active] += weight
        t[active] += delta
        active = active[(t[active] <= t_out[active]) & (alpha[active] < termination)]
    image = colour + (1.0 - alpha)[:, None] * np.asarray(background, dtype=np.float64)
    return image.reshape(height, width, 3)


def to_uint8(image: np.ndarray) -> np.ndarray:
    return (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)
