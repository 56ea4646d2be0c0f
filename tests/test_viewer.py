"""The viewer end to end in headless Chromium: the page loads, the time slider and a new
transfer-function point each change the image, and the server's frames come coarse first."""

import json
import shutil
import threading
import urllib.request

import pytest

from cvr.viewer import serve
from tests.conftest import tiny_config

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture
def server(pipeline):
    cfg = tiny_config(pipeline["config"]["results"])
    srv = serve(pipeline["dir"] / "latent.zarr", cfg, port=0)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()


def get(url):
    with urllib.request.urlopen(url) as r:
        return r.read(), dict(r.headers)


def test_frames_come_coarse_first_then_refined_to_every_slice(server, pipeline):
    info = json.loads(get(f"{server}/info")[0])
    assert len(info["timesteps"]) == 3 and len(info["variables"]) == 2
    strides = [get(f"{server}/frame?t=1&k=0&size=64&refine=1")[1]["X-Stride"] for _ in range(5)]
    assert strides == ["8", "4", "2", "1", "1"]
    png, headers = get(f"{server}/frame?t=1&k=0&size=64")
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and headers["X-Complete"] == "1"
    # the colour bar's ends in the data's units: within the variable's range, low under high
    from urllib.parse import unquote

    from cvr.formats.latent import LatentStore

    low, high, title = json.loads(unquote(get(f"{server}/frame?t=1&k=1&size=128")[1]["X-Legend"]))
    store = LatentStore(pipeline["dir"] / "latent.zarr", device="cpu")
    vmin, vmax = float(store.vmin[1]), float(store.vmin[1] + store.span[1])
    assert vmin - 1e-6 <= low < high <= vmax + 1e-6 and title.startswith(info["variables"][1])
    req = urllib.request.Request(f"{server}/tf", data=b'{"points": []}', method="POST")
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req)
    assert err.value.code == 400  # a transfer function without points is refused
    err.value.close()


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_the_page_in_headless_chromium(server, tmp_path):
    playwright = pytest.importorskip("playwright.sync_api")
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--headless=new"])
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 800}, accept_downloads=True)
            page.goto(server)
            page.wait_for_function("document.getElementById('frame').dataset.complete === '1'", timeout=60000)
            frames = int(page.get_attribute("#frame", "data-frames"))
            assert frames == 4  # every 8th slice, 4th, 2nd, all
            # under the transfer function: its axis's ends in the data's units, and the variable
            variable = page.evaluate("info.variables[0]")
            assert page.text_content("#legend-title").startswith(variable)
            low, high = (float(page.text_content(f"#legend-{end}")) for end in ("low", "high"))
            assert low < high
            first = page.locator("#frame").screenshot()
            page.screenshot(path=str(tmp_path / "page.png"))

            # the time slider: a new timestep, coarse first then complete, and another image
            page.eval_on_selector("#time", "el => { el.value = 2; el.dispatchEvent(new Event('input')); }")
            done = "document.getElementById('frame').dataset.complete === '1'"
            page.wait_for_function(f"+document.getElementById('frame').dataset.frames >= {frames + 4} && {done}",
                                   timeout=60000)  # fmt: skip
            second = page.locator("#frame").screenshot()
            assert second != first

            # a new control point on the transfer function: an opaque one at intensity ~128
            frames = int(page.get_attribute("#frame", "data-frames"))
            box = page.locator("#tf").bounding_box()
            page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + 8)
            page.wait_for_function(f"+document.getElementById('frame').dataset.frames > {frames}", timeout=60000)
            page.wait_for_timeout(300)
            third = page.locator("#frame").screenshot()
            assert third != second
            points = page.evaluate("state.points.length")
            assert points == 6  # the default function's five and the new one

            # saving writes the same JSON the pipeline reads
            with page.expect_download() as download:
                page.click("#save")
            saved = tmp_path / "tf.json"
            download.value.save_as(saved)
            from cvr.transfer_function import TransferFunction

            assert len(TransferFunction.load(saved).intensity) == 6
        finally:
            browser.close()
