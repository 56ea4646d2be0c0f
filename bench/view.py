"""The viewer's latency: timestep switch to the first coarse frame and to the full frame, and
frames per second while rotating, measured through its HTTP server as the page asks.

Uses bench/render.py's 100^3 series (made and encoded if needed) and the page's own frame
size and requests: 512 pixels, the coarse passes and rotation as quick frames (256, a ray
step of 1 voxel, unshaded), the last pass as a full frame (512, step 0.5, shaded).

    .venv/bin/python bench/view.py
    .venv/bin/python bench/view.py --preset shuffle --rotate-frames 30

Prints the figures and writes bench/out/view.json.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time

import torch
from common import write_json
from render import dataset
from view_time import get, switch

from cvr import config as cvr_config
from cvr.parallel import available_cores
from cvr.viewer import serve


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["jain2017", "shuffle"])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--rotate-frames", type=int, default=20)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(available_cores())
    results = {"size": args.size, "threads": torch.get_num_threads(), "presets": {}}
    print(f"cvr view through HTTP, {args.size}x{args.size} frames ({results['threads']} threads):")
    print(f"{'preset':<10}{'first coarse frame, s':>23}{'full frame, s':>15}{'rotating, frames/s':>20}")
    for preset in args.presets:
        latent = dataset(preset, args.steps)
        server = serve(latent, cvr_config.load({}), port=0)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        base = f"http://127.0.0.1:{server.server_address[1]}/frame?k=0&size={args.size}"
        get(f"{base}&t=0")  # warm up: the first timestep, the decoder, the renderer
        switches = [switch(base, t) for t in (1, 2)]  # as the page asks: quick coarse passes, the last in full
        start = time.perf_counter()
        for i in range(args.rotate_frames):
            get(f"{base}&t=2&quick=1&az={35 + 3 * i}")
        fps = args.rotate_frames / (time.perf_counter() - start)
        server.shutdown()
        server.server_close()
        first = min(s[0] for s in switches)
        full = min(s[1] for s in switches)
        results["presets"][preset] = {"first_frame_s": first, "full_frame_s": full, "rotate_fps": fps,
                                      "switches": switches}  # fmt: skip
        print(f"{preset:<10}{first:>23.2f}{full:>15.2f}{fps:>20.1f}")
    write_json("view", results)
    print(json.dumps(results["presets"]))


if __name__ == "__main__":
    main()
