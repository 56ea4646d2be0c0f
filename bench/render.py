"""Rendering speed: ms per 512x512 frame of a 100^3 volume, and the time from a timestep
switch to the first coarse frame and to the full frame, decoded from latent.zarr.

Makes a synthetic hydration-like series of 100^3 voxels (2 variables, 3 timesteps) under
bench/out/render/, trains each preset briefly (--steps; decode speed does not depend on
how well a model is trained, and the renderer's work depends only a little on the values),
encodes it with quantized latents, then

* times the ray caster alone on one decoded volume, for several ray steps, with and
  without shading, orthographic and perspective (best of --repeats);
* switches timestep: decodes progressively (every 8th z-slice, then 4th, 2nd, all) and
  renders a frame after each pass, timing the first (coarse) frame and the last (full)
  from the moment of the switch.

    .venv/bin/python bench/render.py
    .venv/bin/python bench/render.py --presets jain2017 --size 256

Prints tables and writes bench/out/render.json.
"""

from __future__ import annotations

import argparse
import logging
import time

import torch
from common import OUT, best_of, ingested, write_json

from cvr import config as cvr_config
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.parallel import available_cores
from cvr.raycast import render
from cvr.train import train
from cvr.transfer_function import TransferFunction


def dataset(preset: str, steps: int):
    cfg = cvr_config.load({
        "dataset": "render", "results": str(OUT),
        "synthetic": {"shape": [100, 100, 100], "variables": 2, "timesteps": 3, "seed": 11},
        "model": {"preset": preset},
        "train": {"max_steps": steps, "max_minutes": 30.0, "eval_every": max(50, steps // 4)},
    })  # fmt: skip
    d = ingested(cfg)
    model = d / preset / "model.pt"
    if not model.exists():
        train(cfg, d / "raw.zarr", d / "stats.json", model.parent)
    latent = d / preset / "latent.zarr"
    if not latent.exists():
        encode(cfg, d / "raw.zarr", d / "stats.json", model, latent)
    return latent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["jain2017", "shuffle"])
    parser.add_argument("--steps", type=int, default=400, help="training steps of each preset's model")
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--switch-step", type=float, default=0.5, help="ray step of the timestep-switch frames")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(available_cores())
    tf = TransferFunction.load("hydration")
    size = (args.size, args.size)
    results = {"size": size, "threads": torch.get_num_threads(), "frame_ms": {}, "switch": {}}

    first = LatentStore(dataset(args.presets[0], args.steps), device="auto")
    volume = first.decode_volume(0, 0, "unit")
    spacing = first.attrs["spacing"]
    render(volume, tf, spacing=spacing, size=(64, 64))  # warm up
    cases = [("orthographic", False, 1.0), ("orthographic", False, 0.5), ("orthographic", False, 0.25),
             ("orthographic", True, 1.0), ("orthographic", True, 0.5), ("orthographic", True, 0.25),
             ("perspective", True, 0.5)]  # fmt: skip
    print(f"ms per {size[0]}x{size[1]} frame of a {volume.shape} volume ({results['threads']} threads, "
          f"best of {args.repeats}):")  # fmt: skip
    print(f"{'projection':<14}{'shading':>8}{'step':>6}{'ms':>9}")
    for projection, shading, step in cases:
        def frame(p=projection, s=shading, st=step):
            return render(volume, tf, spacing=spacing, size=size, step=st, shading=s, projection=p)

        seconds = best_of(frame, args.repeats, warm_up=False)
        key = f"{projection}_{'shaded' if shading else 'flat'}_step{step:g}"
        results["frame_ms"][key] = seconds * 1000
        print(f"{projection:<14}{'on' if shading else 'off':>8}{step:>6g}{seconds * 1000:>9.0f}")

    print(f"\ntimestep switch -> frames from latent.zarr (shaded, step {args.switch_step:g}, {size[0]}x{size[1]}):")
    print(f"{'preset':<10}{'decode all, s':>14}{'first coarse frame, s':>23}{'full frame, s':>15}{'passes':>8}")
    for preset in args.presets:
        store = LatentStore(dataset(preset, args.steps), device="auto")
        store.decode_volume(0, 0, "unit")  # warm up the decoder
        decode_all = best_of(lambda s=store: s.decode_volume(1, 0, "unit"), args.repeats, warm_up=False)
        marks = []
        start = time.perf_counter()
        for stride, unit in store.decode_progressive(2, 0, (8, 4, 2, 1)):
            render(unit, tf, spacing=spacing, size=size, step=args.switch_step, shading=True)
            marks.append((stride, time.perf_counter() - start))
        results["switch"][preset] = {"decode_volume_s": decode_all, "passes": marks,
                                     "first_frame_s": marks[0][1], "full_frame_s": marks[-1][1]}  # fmt: skip
        print(f"{preset:<10}{decode_all:>14.2f}{marks[0][1]:>23.2f}{marks[-1][1]:>15.2f}{len(marks):>8}")
    write_json("render", results)


if __name__ == "__main__":
    main()
