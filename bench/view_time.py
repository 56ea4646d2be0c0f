"""The viewer's timestep switch with time in the store and without it (issue 29), on the default
dataset (config/config.yaml's synthetic hydration, 10 x 4 x 64^3), through its HTTP server as
the page asks.

The default codec (corrected-sz3 with its learned correction, the config's defaults, which is
what ``encode.codec: auto`` keeps on this dataset) is encoded twice from the same raw.zarr: with
time (``encode.temporal.keyframe_every``, default 8) and without it (``keyframe_every: 1``). For
each store, a fresh viewer shows timestep 0, then:

- **step**: the slider moved one timestep on, through every timestep in turn (what a scientist
  scrubbing through time does): the first coarse frame after each switch and the full frame;
- **jump**: from timestep 0 straight to each timestep in a viewer opened afresh (the worst
  case: a timestep the farthest from its keyframe decodes the ones before it back to it).

Each figure is the median over the switches; "x" is the store with time over the one without.

    .venv/bin/python bench/view_time.py
    .venv/bin/python bench/view_time.py --size 256 --reuse

Writes bench/out/view_time.json and docs/benchmarks/view_time.md.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import statistics
import sys
import threading
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import OUT, machine, write_json

from cvr import config as cvr_config
from cvr import synth
from cvr.encode import encode
from cvr.formats.latent import LatentStore
from cvr.ingest import ingest
from cvr.normalise import normalise
from cvr.viewer import serve

WORK = OUT / "view_time"
DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks" / "view_time.md"


def get(url: str) -> dict:
    with urllib.request.urlopen(url) as r:
        r.read()
        return dict(r.headers)


def stores(reuse: bool) -> tuple[dict, dict[str, Path]]:
    """raw.zarr of the default dataset, and the default codec's store with time and without."""
    default = cvr_config.load({})
    every = default["encode"]["temporal"]["keyframe_every"]
    base = {"dataset": "synthetic", "results": str(WORK), "encode": {"codec": "corrected-sz3"}}
    cfg = cvr_config.load(base)
    d = cvr_config.dataset_dir(cfg)
    if not (reuse and (d / "stats.json").is_file()):
        shutil.rmtree(d, ignore_errors=True)
        synth.write(cfg, d / "input")
        ingest(cfg, d / "raw.zarr")
        normalise(cfg, d / "raw.zarr", d / "stats.json")
    out = {}
    for name, keyframes in (("time", every), ("alone", 1)):
        path = d / f"{name}.zarr"
        if not (reuse and path.is_dir()):
            shutil.rmtree(path, ignore_errors=True)
            c = cvr_config.load({**base, "encode": {**base["encode"], "temporal": {"keyframe_every": keyframes}}})
            encode(c, d / "raw.zarr", d / "stats.json", d / "no-model.pt", path)
        out[name] = path
    return {"keyframe_every": every, "shape": LatentStore(out["time"], device="cpu").shape}, out


def switch(base: str, t: int) -> tuple[float, float]:
    """Seconds to the first coarse frame of timestep ``t`` and to its full frame, as the page asks."""
    start = time.perf_counter()
    headers = get(f"{base}&t={t}&quick=1")
    first = time.perf_counter() - start
    while int(headers["X-Stride"]) > 2:
        headers = get(f"{base}&t={t}&refine=1&quick=1")
    get(f"{base}&t={t}&refine=1")
    return first, time.perf_counter() - start


def viewer(path: Path, size: int):
    server = serve(path, cvr_config.load({}), port=0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/frame?k=0&size={size}"


def measure(path: Path, size: int, timesteps: int) -> dict:
    server, base = viewer(path, size)
    switch(base, 0)  # the first timestep, the decoder, the renderer warmed
    step = [switch(base, t) for t in range(1, timesteps)]
    server.shutdown()
    server.server_close()
    jump = []
    for t in range(1, timesteps):
        server, base = viewer(path, size)
        switch(base, 0)
        jump.append(switch(base, t))
        server.shutdown()
        server.server_close()
    return {kind: {"first_s": statistics.median(s[0] for s in runs), "full_s": statistics.median(s[1] for s in runs),
                   "worst_first_s": max(s[0] for s in runs), "switches": runs}
            for kind, runs in (("step", step), ("jump", jump))}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512, help="the page's frame size")
    parser.add_argument("--reuse", action="store_true", help="keep the stores a run before wrote (same code)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    info, paths = stores(args.reuse)
    timesteps = info["shape"][0]
    results = {name: measure(path, args.size, timesteps) for name, path in paths.items()}
    here = machine()
    lines = ["# The viewer's timestep switch with time and without (bench/view_time.py)\n",
             f"Written by `.venv/bin/python bench/view_time.py` on {here['cpu']} "
             f"({here['cores']} cores): the default dataset ({' x '.join(map(str, info['shape']))}), "
             f"the default codec with a keyframe every {info['keyframe_every']} timesteps and without time, "
             f"{args.size}-pixel frames through the viewer's HTTP server. Medians over the switches "
             f"(worst first frame in brackets).\n",
             "| switch | first coarse frame with time, s | without, s | x | full frame with time, s | without, s | x |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for kind, label in (("step", "one timestep on"), ("jump", "from timestep 0, fresh viewer")):
        a, b = results["time"][kind], results["alone"][kind]
        lines.append(f"| {label} | {a['first_s']:.3f} ({a['worst_first_s']:.3f}) | {b['first_s']:.3f} "
                     f"({b['worst_first_s']:.3f}) | {a['first_s'] / b['first_s']:.2f} | {a['full_s']:.3f} | "
                     f"{b['full_s']:.3f} | {a['full_s'] / b['full_s']:.2f} |")  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text)
    DOC.write_text(text)
    write_json("view_time", {**info, "size": args.size, "results": results})


if __name__ == "__main__":
    main()
