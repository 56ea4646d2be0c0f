"""Kinds of simulation output for the benches, each made here from its physics.

- ``hydration``: cvr's synthetic Ca3SiO5 hydration (sharp phase boundaries, 1 % noise);
- ``powerlaw``: Gaussian random fields with a k^-11/3 spectrum drifting in time;
- ``turbulence``: decaying homogeneous turbulence from a pseudo-spectral Navier-Stokes solver
  (periodic box, RK2, 2/3 dealiasing): u, v, w and the vorticity magnitude;
- ``flame``: a premixed flame front from a reaction-diffusion solver (one-step Arrhenius
  kinetics, Lewis number 0.5, so that the front breaks into cells): temperature, fuel
  and the reaction rate (a thin, sharp sheet);
- ``nbody``: clumps of particles collapsing under gravity (REBOUND, from PyPI), deposited
  on the grid: mostly empty space with thin streams and dense knots.

Each returns (T, K, Z, Y, X) float32 and the variables' names; ``write_npy`` puts one .npy a
timestep into a folder, the README's user-data path.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cvr.synthetic import HydrationSeries


def hydration(shape=(64, 64, 64), variables=4, timesteps=6, seed=7):
    series = HydrationSeries(shape=shape, variables=variables, timesteps=timesteps, seed=seed)
    return np.stack([series.timestep(i) for i in range(timesteps)]), series.names


def powerlaw(shape=(64, 64, 64), variables=3, timesteps=6, slope=11 / 3, seed=0):
    rng = np.random.default_rng(seed)
    freqs = np.meshgrid(*[np.fft.fftfreq(n) for n in shape], indexing="ij", sparse=True)
    kk = np.sqrt(sum(f**2 for f in freqs))
    amplitude = np.where(kk > 0, kk, np.inf) ** (-(slope + 2) / 2)  # 3D: E(k) ~ k^2 |A|^2
    base = rng.normal(size=(variables, 2, *shape))
    phase = rng.uniform(0, 2 * np.pi, size=(variables, *shape))
    out = np.empty((timesteps, variables, *shape), dtype=np.float32)
    for t in range(timesteps):
        for k in range(variables):
            # the phases turn with frequency: large scales drift slowly, small ones fast
            turn = np.exp(1j * (phase[k] + 0.3 * t * (1 + 20 * kk)))
            field = np.fft.ifftn((base[k, 0] + 1j * base[k, 1]) * amplitude * turn).real
            out[t, k] = (field - field.mean()) / field.std() * (1 + k) + 10 * k
    return out, [f"f{k}" for k in range(variables)]


def turbulence(n=64, timesteps=6, seed=0, reynolds=400.0, turnovers=2.0, every=None):
    """Decaying turbulence in a (2 pi)^3 box from a random solenoidal field with its energy at k ~ 4:
    ``timesteps`` dumps spread over the last three quarters of ``turnovers`` eddy turnovers, or
    with ``every``, one dump every that many solver steps from a quarter of them on (time-dense)."""
    rng = np.random.default_rng(seed)
    k1 = np.fft.fftfreq(n, 1.0 / n)
    kr = np.fft.rfftfreq(n, 1.0 / n)
    kz, ky, kx = np.meshgrid(k1, k1, kr, indexing="ij")
    kvec = np.stack([kz, ky, kx])
    k2 = kz**2 + ky**2 + kx**2
    k2_safe = np.where(k2 == 0, 1.0, k2)
    keep = (np.abs(kz) < n / 3) & (np.abs(ky) < n / 3) & (np.abs(kx) < n / 3)
    nu = 1.0 / reynolds

    def project(a):
        return a - kvec * (np.sum(kvec * a, axis=0) / k2_safe)

    kmag = np.sqrt(k2)
    spectrum = kmag**4 * np.exp(-2.0 * (kmag / 4.0) ** 2)
    u_hat = (rng.normal(size=(3, *k2.shape)) + 1j * rng.normal(size=(3, *k2.shape))) * np.sqrt(spectrum / (
        4 * np.pi * k2_safe))
    u_hat = project(u_hat * keep)
    u = np.fft.irfftn(u_hat, s=(n, n, n), axes=(1, 2, 3))
    u_hat *= 1.0 / np.sqrt(np.mean(u**2))  # u_rms = 1 per component

    def rhs(uh):
        u = np.fft.irfftn(uh, s=(n, n, n), axes=(1, 2, 3))
        w = np.fft.irfftn(1j * np.cross(kvec, uh, axis=0), s=(n, n, n), axes=(1, 2, 3))
        nl = np.fft.rfftn(np.cross(u, w, axis=0), axes=(1, 2, 3)) * keep
        return project(nl) - nu * k2 * uh

    dx = 2 * np.pi / n
    t_end = turnovers * 2 * np.pi / 4.0  # eddy turnovers of the energetic scale (u_rms = 1)
    outputs = np.linspace(0.25 * t_end, t_end, timesteps) if every is None else np.full(timesteps, np.inf)
    out = np.empty((timesteps, 4, n, n, n), dtype=np.float32)
    t, i, steps = 0.0, 0, -1  # steps: solver steps since the first dump (time-dense), -1 before it
    while i < timesteps:
        u = np.fft.irfftn(u_hat, s=(n, n, n), axes=(1, 2, 3))
        # time-dense: land on a quarter of the run, where the dumps every `every` steps begin
        start = 0.25 * t_end if every is not None and steps < 0 else np.inf
        dt = min(0.4 * dx / max(np.abs(u).max(), 1e-6), start - t, outputs[i] - t)
        half = u_hat + 0.5 * dt * rhs(u_hat)
        u_hat = u_hat + dt * rhs(half)
        t += dt
        if every is not None:
            steps = 0 if steps < 0 and t >= 0.25 * t_end - 1e-9 else steps + (steps >= 0)
        if t >= outputs[i] - 1e-9 or (every is not None and steps >= 0 and steps % every == 0):
            u = np.fft.irfftn(u_hat, s=(n, n, n), axes=(1, 2, 3))
            w = np.fft.irfftn(1j * np.cross(kvec, u_hat, axis=0), s=(n, n, n), axes=(1, 2, 3))
            out[i, :3] = u
            out[i, 3] = np.sqrt(np.sum(w**2, axis=0))
            i += 1
    return out, ["u", "v", "w", "vorticity"]


def flame(n=64, timesteps=6, seed=0, lewis=0.5, beta=10.0, alpha=0.8, dx=0.5, every=None):
    """A premixed flame travelling along z into fresh gas, its front wrinkled at the start:
    ``timesteps`` dumps spread over its crossing, or with ``every``, one dump every that many
    solver steps from a fifth of it on (time-dense)."""
    rng = np.random.default_rng(seed)
    z = np.arange(n)[:, None, None] * dx  # lengths in flame thicknesses
    bumps = np.zeros((n, n))
    for _ in range(6):
        ky, kx = rng.integers(1, 4, size=2)
        bumps += 0.8 * np.cos(2 * np.pi * (ky * np.arange(n)[:, None] + kx * np.arange(n)[None, :]) / n
                              + rng.uniform(0, 2 * np.pi))  # fmt: skip
    front = 0.2 * n * dx + bumps[None]
    temp = (1.0 / (1.0 + np.exp((z - front) / 0.5))).astype(np.float64)
    fuel = 1.0 - temp
    dt = 0.5 * dx**2 / (6 * max(1.0, 1.0 / lewis))  # half the explicit scheme's limit
    t_end = 0.45 * n * dx  # the flame speed is about 1
    outputs = np.linspace(0.2 * t_end, t_end, timesteps)
    if every is not None:  # the first dump a fifth of the way, then one every `every` steps
        outputs = 0.2 * t_end + dt * every * np.arange(timesteps)

    def laplacian(f):
        g = np.pad(f, ((1, 1), (0, 0), (0, 0)), mode="edge")  # no flux through the z walls
        lap = g[2:] + g[:-2] - 2 * f
        lap += np.roll(f, 1, 1) + np.roll(f, -1, 1) + np.roll(f, 1, 2) + np.roll(f, -1, 2) - 4 * f
        return lap / dx**2

    def rate_constant(temp):
        return beta**2 / (2 * lewis) * np.exp(beta * (temp - 1) / (1 + alpha * (temp - 1)))

    out = np.empty((timesteps, 3, n, n, n), dtype=np.float32)
    t, i = 0.0, 0
    while i < timesteps:
        burnt = fuel * -np.expm1(-dt * rate_constant(temp))  # the reaction step integrated exactly: stable
        temp, fuel = temp + dt * laplacian(temp) + burnt, fuel + dt * laplacian(fuel) / lewis - burnt
        t += dt
        if t >= outputs[i] - 1e-9:
            out[i] = np.stack([temp, fuel, fuel * rate_constant(temp)])
            i += 1
    return out, ["temperature", "fuel", "reaction_rate"]


def nbody(n=64, timesteps=6, seed=0, particles=10_000, clumps=8):
    """Clumps of particles falling together under their own gravity (REBOUND's tree code,
    leapfrog), deposited on the grid: mostly empty space with thin, sharp streams and dense
    knots. ``density`` counts the particles a voxel holds (of unit total mass), ``momentum``
    the magnitude of their summed momentum. ``pip install rebound`` (the bench extra)."""
    try:
        import rebound
    except ImportError:
        raise SystemExit("the nbody kind needs REBOUND: pip install rebound (or pip install -e '.[bench]')") from None
    rng = np.random.default_rng(seed)
    sim = rebound.Simulation()
    sim.root_size, sim.boundary, sim.gravity = 24.0, "open", "tree"
    sim.integrator, sim.softening, sim.opening_angle2, sim.dt = "leapfrog", 0.01, 0.5, 0.01
    centers = rng.uniform(-2.0, 2.0, size=(clumps, 3))
    pos = np.concatenate([c + rng.normal(size=(particles // clumps, 3)) * 0.25 for c in centers])
    vel = rng.normal(size=pos.shape) * 0.05
    mass = 1.0 / len(pos)
    for (x, y, z), (vx, vy, vz) in zip(pos, vel, strict=True):
        sim.add(m=mass, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz)
    edges = [np.linspace(-3.0, 3.0, n + 1)] * 3
    out = np.empty((timesteps, 2, n, n, n), dtype=np.float32)
    state = np.zeros((len(pos), 6))
    for i, t in enumerate(np.linspace(0.5, 3.0, timesteps)):
        sim.integrate(float(t))
        sim.serialize_particle_data(xyzvxvyvz=state)
        zyx = state[:, [2, 1, 0]]
        out[i, 0] = np.histogramdd(zyx, bins=edges)[0] * mass
        momentum = [np.histogramdd(zyx, bins=edges, weights=state[:, 3 + a] * mass)[0] for a in range(3)]
        out[i, 1] = np.sqrt(sum(m**2 for m in momentum))
    return out, ["density", "momentum"]


def turbulence_dense(n=64, timesteps=16, seed=0):
    """``turbulence`` dumped every 4 solver steps: consecutive timesteps share most of their structure."""
    return turbulence(n=n, timesteps=timesteps, seed=seed, every=4)


def flame_dense(n=64, timesteps=16, seed=0):
    """``flame`` dumped every 40 solver steps (its explicit diffusion step is small): time-dense."""
    return flame(n=n, timesteps=timesteps, seed=seed, every=40)


KINDS = {"hydration": hydration, "powerlaw": powerlaw, "turbulence": turbulence, "flame": flame, "nbody": nbody,
         "turbulence_dense": turbulence_dense, "flame_dense": flame_dense}
#: the kinds dumped every few solver steps (issue 29's), beside the sparse dumps above
TIME_DENSE = ("turbulence_dense", "flame_dense")


def write_npy(data: np.ndarray, folder: Path, stem: str = "step") -> Path:
    """One (K, Z, Y, X) .npy a timestep, as a simulation would leave them."""
    folder.mkdir(parents=True, exist_ok=True)
    for i, volume in enumerate(data):
        np.save(folder / f"{stem}{i:04d}.npy", volume)
    return folder


if __name__ == "__main__":
    import argparse
    import time

    p = argparse.ArgumentParser(description="Make each kind and print its shape and ranges; with a kind and "
                                            "--out, write that kind as one .npy a timestep (step_0000.npy, ...)")
    p.add_argument("kind", nargs="?", choices=list(KINDS))
    p.add_argument("--out", type=Path, help="the folder to write the kind's timesteps into")
    p.add_argument("--size", type=int, default=64, help="voxels along each axis (default 64)")
    p.add_argument("--timesteps", type=int, default=6)
    args = p.parse_args()
    if args.out is not None:
        if args.kind is None:
            p.error("--out needs a kind")
        import inspect

        make = KINDS[args.kind]
        sized = {"n": args.size} if "n" in inspect.signature(make).parameters else {"shape": (args.size,) * 3}
        data, names = make(timesteps=args.timesteps, **sized)
        write_npy(data, args.out, stem="step_")
        print(f"wrote {len(data)} timesteps of {args.kind} ({', '.join(names)}, {'x'.join(map(str, data.shape[2:]))}) "
              f"to {args.out}/step_*.npy")
        raise SystemExit(0)
    for name, make in KINDS.items():
        start = time.perf_counter()
        data, names = make()
        print(f"{name}: {data.shape} {names} in {time.perf_counter() - start:.1f} s; "
              f"ranges {[f'{data[:, k].min():.3g}..{data[:, k].max():.3g}' for k in range(data.shape[1])]}")
