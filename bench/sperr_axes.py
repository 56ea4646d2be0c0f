"""SPERR through hdf5plugin: the filter's rank order swap, and decoding with SPERR's C function.

SPERR's first dimension is its fastest-varying one. Without ``swap=True`` the filter hands it
HDF5's dimensions slowest first, so a C-ordered volume that is not a cube is coded as a
scrambled one. For boxes of several shapes cut from each kind of bench/kinds.py (scaled to
[0, 1]), this bench codes each with SPERR at several rates without and with the swap (cvr's
choice since it measured this) and prints the mean PSNR; then the decode speed of the same
streams through an HDF5 dataset (as cvr did), with SPERR's C function on one thread, and a
timestep's streams side by side on the decoding threads (``cvr.codecs.bases.decode_each``).

    .venv/bin/python bench/sperr_axes.py
    .venv/bin/python bench/sperr_axes.py --kinds powerlaw --rates 1

Writes bench/out/sperr_axes.json and docs/benchmarks/sperr_axes.md.
"""

from __future__ import annotations

import argparse
import io
import time

import numpy as np
from common import write_json
from kinds import KINDS

from cvr.codecs import bases, sperr
from cvr.cores import available_cores

#: boxes cut from a 64^3 volume: cubes (the same either way) and the shapes slabs and real grids have
SHAPES = ((64, 64, 64), (16, 64, 64), (64, 32, 48), (8, 64, 32), (40, 64, 56))


def code(volume: np.ndarray, rate: float, swap: bool) -> bytes:
    """The filter's chunk of ``volume`` at ``rate`` bits a voxel, with or without the swap."""
    import h5py
    import hdf5plugin

    with h5py.File(io.BytesIO(), "w") as f:
        dset = f.create_dataset("v", data=volume, chunks=volume.shape, **hdf5plugin.Sperr(rate=rate, swap=swap))
        return bytes(dset.id.read_direct_chunk((0,) * volume.ndim)[1])


def through_hdf5(stream: bytes, shape: tuple[int, ...]) -> np.ndarray:
    """The chunk read back through an HDF5 dataset, as cvr decoded SPERR before."""
    import h5py
    import hdf5plugin

    with h5py.File(io.BytesIO(), "w") as f:
        dset = f.create_dataset("v", shape=shape, dtype="float32", chunks=shape, **hdf5plugin.Sperr(rate=1.0))
        dset.id.write_direct_chunk((0,) * len(shape), stream)
        return dset[...]


def psnr(decoded: np.ndarray, volume: np.ndarray) -> float:
    mse = float(np.mean(np.square(decoded.astype(np.float64) - volume)))
    return 200.0 if mse == 0 else min(200.0, -10 * np.log10(mse))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="+", default=["powerlaw", "hydration", "flame"],
                   choices=list(KINDS))  # fmt: skip
    p.add_argument("--rates", nargs="+", type=float, default=[0.5, 1.0, 2.0])
    args = p.parse_args()
    results = {"rates": args.rates, "shapes": [list(s) for s in SHAPES], "kinds": {}}
    print("SPERR (hdf5plugin) at a rate (bits a voxel; float32: 32 / rate : 1), each box scaled to [0, 1]: "
          "mean PSNR over the first, middle and last timestep and every variable\n")  # fmt: skip
    print("| kind | shape | " + " | ".join(f"{r:g} bpv: no swap / swap (dB)" for r in args.rates) + " |")
    print("| --- | --- |" + " ---: |" * len(args.rates))
    streams_all = []
    for kind in args.kinds:
        data, _ = KINDS[kind]()
        data = np.asarray(data, dtype=np.float32)
        steps = sorted({0, data.shape[0] // 2, data.shape[0] - 1})
        rows = []
        for shape in SHAPES:
            row = {"shape": list(shape), "rates": []}
            for rate in args.rates:
                got = {False: [], True: []}
                for t in steps:
                    for k in range(data.shape[1]):
                        box = data[t, k, : shape[0], : shape[1], : shape[2]].astype(np.float64)
                        box = np.ascontiguousarray(((box - box.min()) / max(np.ptp(box), 1e-30)), dtype=np.float32)
                        for swap in (False, True):
                            stream = code(box, rate, swap)
                            got[swap].append(psnr(sperr.sperr_decompress(stream, shape), box))
                            if swap and rate == args.rates[len(args.rates) // 2]:
                                streams_all.append((stream, shape))
                row["rates"].append({"rate": rate, "psnr_no_swap": float(np.mean(got[False])),
                                     "psnr_swap": float(np.mean(got[True]))})  # fmt: skip
            rows.append(row)
            cells = " | ".join(f"{r['psnr_no_swap']:.2f} / {r['psnr_swap']:.2f} "
                               f"({r['psnr_swap'] - r['psnr_no_swap']:+.2f})" for r in row["rates"])  # fmt: skip
            print(f"| {kind} | {'x'.join(map(str, shape))} | {cells} |", flush=True)
        results["kinds"][kind] = rows
    # decode speed of the middle rate's streams (with the swap), best of 3
    voxels = sum(int(np.prod(s)) for _, s in streams_all)

    def timed(fn) -> float:
        best = float("inf")
        for _ in range(3):
            start = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - start)
        return voxels / best / 1e6

    hdf5 = timed(lambda: [through_hdf5(s, shape) for s, shape in streams_all])
    c_one = timed(lambda: [sperr.sperr_decompress(s, shape) for s, shape in streams_all])

    def side_by_side():
        for i in range(0, len(streams_all), 4):  # four streams at a time, as a timestep of four variables
            part = streams_all[i : i + 4]
            bases.decode_each(sperr.sperr_decompress, part, ["sperr"] * len(part))

    c_many = timed(side_by_side)
    results["decode_mvox_s"] = {"hdf5": hdf5, "c_one_thread": c_one, "c_side_by_side": c_many,
                                "threads": available_cores(), "streams": len(streams_all)}  # fmt: skip
    print(f"\ndecode, {len(streams_all)} streams at {args.rates[len(args.rates) // 2]:g} bpv (best of 3): "
          f"through HDF5 {hdf5:.1f} Mvox/s, SPERR's C function {c_one:.1f} ({c_one / hdf5:.2f}x), "
          f"four at a time on {available_cores()} decoding threads {c_many:.1f} ({c_many / hdf5:.2f}x)")
    write_json("sperr_axes", results)


if __name__ == "__main__":
    main()
