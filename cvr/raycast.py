"""A ray caster: orthographic or perspective camera, trilinear sampling, optional gradient
(Phong) shading, front-to-back compositing with early ray termination.

Volumes are (Z, Y, X) arrays with values in [0, 1]; ``spacing`` is the voxel size along
(z, y, x), so anisotropic voxels keep their true aspect. The camera orbits the volume's
centre: azimuth turns about the z axis (which points up in the image), elevation lifts the
eye above the x-y plane, zoom magnifies. At zoom 1 the whole bounding sphere of the volume
fits the shorter side of the image, in either projection.

Sampling runs in torch (``grid_sample``, trilinear, on the GPU where there is one): all
rays advance together, ``chunk`` steps at a time, and rays that are opaque or have left
the box drop out between chunks. Samples lie on planes (orthographic) or spheres
(perspective) a fixed step apart, shared by all rays, so that no entry-depth rings show.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from cvr.transfer_function import TransferFunction

LUT_SIZE = 4096  # transfer-function table entries; linear between them


@dataclass(frozen=True)
class Camera:
    azimuth: float = 35.0
    elevation: float = 25.0
    zoom: float = 1.0
    projection: str = "orthographic"  # or "perspective"
    fov: float = 30.0  # perspective: vertical field of view in degrees (of the shorter side)
    width: int = 256
    height: int = 256

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit vectors (towards the eye, right, up) in world (x, y, z)."""
        a, e = np.radians(self.azimuth), np.radians(self.elevation)
        eye = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        up = np.array([0.0, 0.0, 1.0]) if abs(np.sin(e)) < 0.999 else np.array([0.0, 1.0, 0.0])
        right = np.cross(-eye, up)
        right /= np.linalg.norm(right)
        return eye, right, np.cross(right, -eye)


def extent_of(shape, spacing) -> np.ndarray:
    """World size (x, y, z) of a (Z, Y, X) volume, from first to last voxel centre."""
    nz, ny, nx = shape
    sz, sy, sx = spacing
    return np.array([(nx - 1) * sx, (ny - 1) * sy, (nz - 1) * sz], dtype=np.float64)


def camera_rays(shape, spacing, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray origins (N, 3), unit directions (N, 3) and the box extent, in world (x, y, z)."""
    extent = extent_of(shape, spacing)
    centre = extent / 2
    eye, right, up = camera.basis()
    radius = 0.5 * np.linalg.norm(extent) * 1.02  # the bounding sphere, a hair larger
    w, h = camera.width, camera.height
    short = min(w, h)
    s = ((np.arange(w) + 0.5) - w / 2) / (short / 2)  # -1..1 across the shorter side
    t = (h / 2 - (np.arange(h) + 0.5)) / (short / 2)
    ss, tt = (a.reshape(-1) for a in np.meshgrid(s, t))
    if camera.projection == "orthographic":
        half = radius / camera.zoom
        origins = centre + (ss[:, None] * right + tt[:, None] * up) * half + 2 * radius * eye
        directions = np.broadcast_to(-eye, origins.shape).copy()
    elif camera.projection == "perspective":
        tan_half = np.tan(np.radians(camera.fov) / 2)
        distance = radius / np.sin(np.radians(camera.fov) / 2)  # the bounding sphere fills the view
        origins = np.broadcast_to(centre + distance * eye, (ss.size, 3)).copy()
        directions = -eye + (ss[:, None] * right + tt[:, None] * up) * tan_half / camera.zoom
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    else:
        raise ValueError(f"unknown projection {camera.projection!r}")
    return origins, directions, extent


def _box_interval(origins, directions, extent):
    """Entry and exit distance of each ray through the box [0, extent]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / directions
        t0 = (0.0 - origins) * inv
        t1 = (extent - origins) * inv
    lo = np.minimum(t0, t1)
    hi = np.maximum(t0, t1)
    # axes a ray runs parallel to: inside the slab or not at all
    flat = directions == 0
    inside = (origins >= 0) & (origins <= extent)
    lo = np.where(flat, np.where(inside, -np.inf, np.inf), lo)
    hi = np.where(flat, np.where(inside, np.inf, -np.inf), hi)
    return lo.max(axis=1), hi.min(axis=1)


def _lut(tf: TransferFunction, device) -> torch.Tensor:
    """The transfer function as a (1, 4, 1, LUT_SIZE) image: RGBA at evenly spaced values in [0, 1]."""
    rgb, alpha = tf(np.linspace(0.0, 1.0, LUT_SIZE))
    table = np.concatenate([rgb, alpha[:, None]], axis=1).astype(np.float32)
    return torch.from_numpy(table.T.copy()).reshape(1, 4, 1, LUT_SIZE).to(device)


def _classify(values: torch.Tensor, lut: torch.Tensor) -> torch.Tensor:
    """(S, A) values in [0, 1] to (4, S, A) RGBA, linear between table entries (a 1D texture lookup)."""
    x = values.reshape(1, 1, -1, 1) * 2 - 1
    grid = torch.cat([x, torch.zeros_like(x)], dim=-1)
    out = F.grid_sample(lut, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out.reshape(4, *values.shape)


def _device(device) -> torch.device:
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def _grid_volume(volume: np.ndarray, spacing: np.ndarray, shading: bool, dev) -> torch.Tensor:
    """(1, C, Z, Y, X) on ``dev``: the values, and with ``shading`` the gradient in world units per
    axis (z, y, x); none across an axis one voxel thin."""
    channels = [np.asarray(volume, dtype=np.float32)]
    if shading:
        channels += [np.gradient(channels[0], h, axis=a) if n > 1 else np.zeros_like(channels[0])
                     for a, (n, h) in enumerate(zip(channels[0].shape, spacing, strict=True))]  # fmt: skip
    return torch.from_numpy(np.stack(channels)[None]).to(dev)


def _shade(rgb: torch.Tensor, gradient: torch.Tensor, light: torch.Tensor) -> torch.Tensor:
    """Samples lit by a headlight along their gradient (3, S, A as z, y, x), Phong-style."""
    gz, gy, gx = gradient  # (S, A) each
    # element by element: torch's norm over the first axis of a (3, S, A) tensor took 40 % of a frame on a CPU
    norm = torch.sqrt(gx * gx + gy * gy + gz * gz)
    inv = 1.0 / norm.clamp_min(1e-12)
    lx, ly, lz = light.T[:, None, :]  # (1, A) each, light as (x, y, z)
    cos = ((gx * inv) * lx + (gy * inv) * ly + (gz * inv) * lz).abs()[None]
    lit = rgb * (0.3 + 0.7 * cos) + 0.25 * cos**24
    return torch.where(norm[None] > 1e-6, lit.clamp(0, 1), rgb)


def _rays(origins: np.ndarray, directions: np.ndarray, extent: np.ndarray, delta: float, dev):
    """Each ray in grid_sample's coordinates: start + k * advance at sample plane k, for k from
    its first plane inside the box (k0) to its last (k1); the rays that meet the box; the light."""
    t_in, t_out = _box_interval(origins, directions, extent)
    first = np.ceil(np.maximum(t_in, 0.0) / delta)  # index of each ray's first sample plane
    last = np.floor(t_out / delta)
    # world (x, y, z) to grid_sample's (x, y, z) in [-1, 1] (align_corners: -1 and 1 are the end voxels)
    scale = torch.from_numpy(np.where(extent > 0, 2.0 / np.where(extent > 0, extent, 1), 0.0)).float().to(dev)
    active = torch.from_numpy(np.flatnonzero(t_in <= t_out)).to(dev)
    o = torch.from_numpy(origins).float().to(dev)
    d = torch.from_numpy(directions).float().to(dev)
    k0 = torch.from_numpy(first).float().to(dev)
    k1 = torch.from_numpy(last).float().to(dev)
    return o * scale - 1, d * scale * delta, k0, k1, active, -d  # headlight: light comes from the eye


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
    projection: str = "orthographic",
    fov: float = 30.0,
    shading: bool = False,
    device=None,
    chunk: int = 16,
) -> np.ndarray:
    """Render ``volume`` to an (H, W, 3) float image in [0, 1]; ``size`` is (width, height).

    ``step`` is the distance between samples in voxels of the finest spacing; opacities
    are corrected so the image does not depend on it: alpha' = 1 - (1 - alpha)^step.
    ``shading`` lights each sample by a headlight, Phong-style, along its gradient
    (ambient 0.3, diffuse 0.7, specular 0.25 with exponent 24).
    """
    camera = Camera(azimuth, elevation, zoom, projection, fov, int(size[0]), int(size[1]))
    dev = _device(device)
    spacing = np.asarray(spacing, dtype=np.float64)
    origins, directions, extent = camera_rays(volume.shape, spacing, camera)
    n = origins.shape[0]
    colour = torch.zeros((n, 3), dtype=torch.float32, device=dev)
    transmit = torch.ones(n, dtype=torch.float32, device=dev)
    grid_volume = _grid_volume(volume, spacing, shading, dev)
    lut = _lut(tf, dev)
    start, advance, k0, k1, active, light = _rays(origins, directions, extent, step * spacing.min(), dev)
    offset = 0
    while active.numel():
        steps = torch.arange(offset, offset + chunk, device=dev, dtype=torch.float32)
        k = k0[active][None, :] + steps[:, None]  # (S, A) sample plane indices
        inside = k <= k1[active][None, :]
        grid = start[active][None] + k[..., None] * advance[active][None]  # (S, A, 3)
        samples = F.grid_sample(grid_volume, grid.reshape(1, chunk, -1, 1, 3), mode="bilinear",
                                padding_mode="border", align_corners=True)[0, :, :, :, 0]  # (C, S, A)  # fmt: skip
        rgba = _classify(samples[0], lut)
        rgb, a = rgba[:3], rgba[3]
        a = torch.where(inside, 1.0 - (1.0 - a) ** step, 0.0)
        if shading:
            rgb = _shade(rgb, samples[1:], light[active])
        # front to back: each sample weighted by what is left of the ray before it
        before = torch.cumprod(torch.cat([torch.ones_like(a[:1]), 1 - a[:-1]]), dim=0) * transmit[active][None]
        colour.index_add_(0, active, (rgb * (before * a)[None]).sum(1).T)
        transmit[active] = before[-1] * (1 - a[-1])
        offset += chunk
        alive = (k0[active] + offset <= k1[active]) & (transmit[active] > 1 - termination)
        active = active[alive]
    # in float64, so that a ray that met nothing is the background exactly
    image = colour.cpu().double().numpy() + transmit.cpu().double().numpy()[:, None] * np.asarray(background, float)
    return image.reshape(camera.height, camera.width, 3)


def to_uint8(image: np.ndarray) -> np.ndarray:
    return (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)
