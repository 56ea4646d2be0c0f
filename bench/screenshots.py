"""Screenshots of the report and the viewer in headless Chromium, on a CF NetCDF source with
units (issue 30), and the checks of what a person reads in them.

A small CF case (dims time, z, y, x; ``theta`` in K with a standard name, ``qv`` in kg kg-1;
real coordinates with an origin; datetime times; global attrs) runs through the whole DAG
(config/ci.yaml's tiny settings, the input overlaid: every stage, the report included); then
Chromium (Debian's, through Playwright) opens ``report.html`` and ``cvr view`` on the store and
saves a full-page screenshot of each. The checks, on the text the pages show:

- the report: no ``inf`` or ``nan`` figure, no "SZ3's bytes spent on the bytes shared ..." line,
  the variables' units beside their names, every image of the report loaded;
- the viewer: the transfer function's axis named with the variable and its units, and its ends
  in the data's units (within the variable's range);
- the images themselves carry a colour bar titled with the variable and its units (drawn by
  cvr.legend.with_legend: the title is checked against cvr.legend.legend_text).

    .venv/bin/python bench/screenshots.py            # about 3 minutes on 2 cores
    .venv/bin/python bench/screenshots.py --reuse    # the screenshots again, from the last run

Writes bench/out/screenshots.json (and docs/benchmarks/), docs/benchmarks/screenshots.md and the two PNGs beside it
(docs/benchmarks/screenshots/).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import DOCS, OUT, ROOT, machine, write_json

WORK = OUT / "screenshots"
PICTURES = DOCS / "screenshots"
DOC = DOCS / "screenshots.md"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def cf_case(path: Path, t: int = 4, z: int = 24, y: int = 32, x: int = 40) -> None:
    """A CF NetCDF file: a warm bubble of potential temperature rising through a stratified
    column, and the water vapour it carries."""
    zc = 500.0 + 25.0 * np.arange(z)
    yc = -3000.0 + 250.0 * np.arange(y)
    xc = 1000.0 + 250.0 * np.arange(x)
    zz, yy, xx = np.meshgrid(zc, yc, xc, indexing="ij")
    theta, qv = [], []
    for i in range(t):
        bubble = np.exp(-(((zz - 650 - 40 * i) / 90) ** 2 + ((yy - 1000) / 1500) ** 2 + ((xx - 6000) / 1500) ** 2))
        theta.append(300 + 0.004 * (zz - 500) + 2.0 * bubble)
        qv.append(0.012 * np.exp(-(zz - 500) / 2000) * (1 + 0.5 * bubble))
    ds = xr.Dataset(
        {"theta": (("time", "z", "y", "x"), np.asarray(theta, dtype=np.float32),
                   {"units": "K", "standard_name": "air_potential_temperature", "long_name": "potential temperature"}),
         "qv": (("time", "z", "y", "x"), np.asarray(qv, dtype=np.float32),
                {"units": "kg kg-1", "standard_name": "humidity_mixing_ratio", "long_name": "water vapour"})},
        coords={"time": pd.date_range("2024-07-01T06:00", periods=t, freq="30min"),
                "z": ("z", zc, {"units": "m", "standard_name": "altitude", "axis": "Z"}),
                "y": ("y", yc, {"units": "m", "standard_name": "projection_y_coordinate", "axis": "Y"}),
                "x": ("x", xc, {"units": "m", "standard_name": "projection_x_coordinate", "axis": "X"})},
        attrs={"institution": "cvr bench", "title": "a warm bubble", "Conventions": "CF-1.8"},
    )  # fmt: skip
    ds.to_netcdf(path)


def run_dag(work: Path) -> Path:
    """The whole DAG on the CF case; the dataset's results folder."""
    work.mkdir(parents=True, exist_ok=True)
    source = work / "bubble.nc"
    cf_case(source)
    overlay = work / "bubble.yaml"
    overlay.write_text(yaml.safe_dump({"dataset": "bubble", "results": str(work / "results"),
                                       "synthetic": {"enabled": False},
                                       "input": {"files": [str(source)], "format": "netcdf"},
                                       # images large enough for their colour bars (ci.yaml's 64 px get none)
                                       "render": {"variables": [0, 1], "image_size": 256,
                                                  "animation": {"image_size": 128}}}))  # fmt: skip
    snakemake = Path(sys.executable).with_name("snakemake")
    proc = subprocess.run([str(snakemake), "--nolock", "--cores", "2", "--configfile", str(ROOT / "config" / "ci.yaml"),
                           str(overlay)], cwd=ROOT, capture_output=True, text=True)  # fmt: skip
    if proc.returncode != 0:
        sys.exit(f"bench/screenshots.py: the DAG failed:\n{proc.stderr[-3000:]}")
    return work / "results" / "bubble"


def screenshots(results: Path) -> dict:
    from playwright.sync_api import sync_playwright

    from cvr import config as cvr_config
    from cvr.formats.latent import LatentStore
    from cvr.legend import legend_text
    from cvr.transfer_function import variable_window
    from cvr.viewer import serve

    store = LatentStore(results / "latent.zarr", device="cpu")
    units = {v: store.metadata.get("variables", {}).get(v, {}).get("units") for v in store.variables}
    titles = [legend_text(store, k, variable_window(store, k))[2] for k in range(len(store.variables))]
    PICTURES.mkdir(parents=True, exist_ok=True)
    checks = []
    server = serve(results / "latent.zarr", cvr_config.load({}), port=0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--headless=new"])
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto((results / "report.html").as_uri())
            page.wait_for_load_state("load")
            text = page.inner_text("body")
            page.screenshot(path=str(PICTURES / "report.png"), full_page=True)
            broken = page.evaluate("[...document.images].filter(i => !i.complete || !i.naturalWidth).length")
            figures = re.findall(r"(?<![\w.])(inf|nan)(?![\w])", text, re.I)
            checks += [
                ("report: no inf or nan figure", not figures, ", ".join(sorted(set(figures))) or "none"),
                ("report: the codec's line reads as a sentence (no 'spent on the bytes')",
                 "spent on the bytes" not in text, ""),
                ("report: every image loaded", broken == 0, f"{broken} of {page.evaluate('document.images.length')}"
                                                            " not loaded"),
                *((f"report: {v} named with its units ({u})", f"{v} ({u})" in text, "") for v, u in units.items() if u),
            ]  # fmt: skip
            page = browser.new_page(viewport={"width": 1200, "height": 800})
            page.goto(f"http://127.0.0.1:{server.server_address[1]}")
            page.wait_for_function("document.getElementById('frame').dataset.complete === '1'", timeout=120000)
            page.screenshot(path=str(PICTURES / "viewer.png"))
            title = page.text_content("#legend-title")
            low, high = (float(page.text_content(f"#legend-{end}")) for end in ("low", "high"))
            vmin, vmax = float(store.vmin[0]), float(store.vmin[0] + store.span[0])
            checks += [
                ("viewer: the transfer function's axis names the variable and its units", title == titles[0], title),
                ("viewer: its ends in the data's units, within the variable's range",
                 vmin - 1e-6 * abs(vmin) <= low < high <= vmax + 1e-6 * abs(vmax), f"{low:g} to {high:g}"),
            ]  # fmt: skip
            browser.close()
    finally:
        server.shutdown()
        server.server_close()
    from PIL import Image

    for name in ("report.png", "viewer.png"):  # 256 colours: a fraction of the bytes, the text as sharp
        with Image.open(PICTURES / name) as im:
            small = im.convert("RGB").quantize(256)
        small.save(PICTURES / name, optimize=True)
    checks.append(("images: colour bars titled " + ", ".join(titles), all(f"({u})" in t for t, u in
                                                                         zip(titles, units.values(), strict=True) if u),
                   ""))  # fmt: skip
    return {"checks": [{"check": c, "ok": bool(ok), "seen": seen} for c, ok, seen in checks], "titles": titles}


def write_doc(result: dict) -> None:
    rows = "\n".join(f"| {c['check']} | {'yes' if c['ok'] else '**no**'} | {c['seen']} |" for c in result["checks"])
    m = result["machine"]
    DOC.write_text(f"""# The report and the viewer in headless Chromium

Written by `bench/screenshots.py` (a CF NetCDF case with units through the whole DAG of
config/ci.yaml, then the report and `cvr view` in Debian's Chromium). {m["cpu"]}, {m["cores"]} cores.

| check | passed | seen |
| --- | --- | --- |
{rows}

The report (full page):

![the report](screenshots/report.png)

The viewer, after its full frame:

![the viewer](screenshots/viewer.png)
""")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reuse", action="store_true", help="the screenshots again, from the last run's results")
    args = ap.parse_args()
    if CHROMIUM is None:
        sys.exit("bench/screenshots.py: needs Debian's chromium (apt-get install chromium).")
    results = WORK / "results" / "bubble"
    if not (args.reuse and (results / "report.html").exists()):
        shutil.rmtree(WORK, ignore_errors=True)
        results = run_dag(WORK)
    result = {**screenshots(results), "machine": machine()}
    write_json("screenshots", result)
    write_doc(result)
    for c in result["checks"]:
        print(f"{'ok ' if c['ok'] else 'NO '} {c['check']}  {c['seen']}")
    print(f"wrote {DOC} and {PICTURES}/")
    if not all(c["ok"] for c in result["checks"]):
        sys.exit(1)


if __name__ == "__main__":
    main()
