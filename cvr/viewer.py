"""``cvr view``: a local web page that renders from latent.zarr as a person explores it.

Server-side rendering: the browser sends the camera, timestep, variable and transfer
function; the server decodes the volume from ``latent.zarr`` (coarse first: every 8th
z-slice, then 4th, 2nd, all, one pass per request) and ray casts it with cvr's renderer,
returning a PNG. The coarse passes and the frames while the camera moves are quick (half
the size, a ray step of one voxel, unshaded); the last pass and a camera at rest get a full
frame. The transfer function is the same JSON the
pipeline reads, saved and loaded from the page.

Endpoints: ``/`` the page, ``/info`` the store's variables, timesteps and the starting
transfer function, ``/frame?t=&k=&az=&el=&zoom=&size=&quick=&refine=`` a PNG (headers
``X-Stride``: the slices decoded so far, every n-th; ``X-Complete``: 1 once all are),
``POST /tf`` a transfer function to render with from now on.
"""

from __future__ import annotations

import io
import json
import logging
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlparse

import numpy as np
from PIL import Image

from cvr.errors import CvrError
from cvr.latent import LatentStore
from cvr.raycast import render, to_uint8
from cvr.render import load_transfer_function
from cvr.transfer_function import TransferFunction

log = logging.getLogger("cvr")

STRIDES = (8, 4, 2, 1)


class Session:
    """The store, the transfer function, and each (t, k)'s volume as far as it is decoded."""

    def __init__(self, latent_path, config: dict):
        self.store = LatentStore(latent_path, device=config["train"]["device"])
        self.config = config
        self.tf = load_transfer_function(config)
        self.spacing = self.store.attrs["spacing"]
        self.lock = threading.Lock()
        self.passes: dict[tuple[int, int], object] = {}  # (t, k) -> its progressive generator
        self.volumes: dict[tuple[int, int], tuple[int, np.ndarray]] = {}  # (t, k) -> (stride, volume)

    def info(self) -> dict:
        r = self.config["render"]
        return {"variables": self.store.variables, "timesteps": self.store.timesteps,
                "shape": list(self.store.shape[2:]), "transfer_function": self.tf.to_dict(),
                "azimuth": r["azimuth"], "elevation": r["elevation"]}  # fmt: skip

    def volume(self, t: int, k: int, refine: bool) -> tuple[int, np.ndarray]:
        """The volume of (t, k) decoded so far; ``refine`` decodes one more pass first."""
        key = (self.store.timestep_index(t), self.store.variable_index(k))
        if key not in self.volumes or (refine and self.volumes[key][0] > 1):
            if key not in self.passes:
                self.passes[key] = self.store.decode_progressive(*key, STRIDES)
                if len(self.passes) > 8:  # keep the memory of a few volumes only
                    oldest = next(iter(self.passes))
                    self.passes.pop(oldest)
                    self.volumes.pop(oldest, None)
            stride, vol = next(self.passes[key])
            self.volumes[key] = (stride, vol)
        return self.volumes[key]

    def frame(self, q: dict) -> tuple[bytes, int, float]:
        """PNG bytes of the frame a query asks for, the stride it shows, and the seconds it took."""
        start = time.perf_counter()
        t, k = int(q.get("t", 0)), int(q.get("k", 0))
        size = max(16, min(int(float(q.get("size", 384))), 1024))
        quick = q.get("quick", "0") == "1"
        with self.lock:
            stride, vol = self.volume(t, k, q.get("refine", "0") == "1")
            image = render(vol, self.tf, spacing=self.spacing, azimuth=float(q.get("az", 35)),
                           elevation=float(q.get("el", 25)), zoom=float(q.get("zoom", 1)),
                           size=(size // 2, size // 2) if quick else (size, size), step=1.0 if quick else 0.5,
                           shading=self.config["render"]["shading"] and not quick,
                           background=self.config["render"]["background"])  # fmt: skip
        buf = io.BytesIO()
        Image.fromarray(to_uint8(image)).save(buf, format="PNG", compress_level=1)
        return buf.getvalue(), stride, time.perf_counter() - start

    def set_tf(self, data: dict) -> None:
        tf = TransferFunction.from_dict(data, "the page's transfer function")
        with self.lock:
            self.tf = tf


def _handler(session: Session):
    page = resources.files("cvr").joinpath("viewer.html").read_text()

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, fmt, *args):  # requests at debug level, not on the console
            log.debug("view: " + fmt, *args)

        def _send(self, code: int, body: bytes, kind: str, headers: dict | None = None) -> None:
            self.send_response(code)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            for name, value in (headers or {}).items():
                self.send_header(name, value)
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self):
            url = urlparse(self.path)
            q = {k: v[-1] for k, v in parse_qs(url.query).items()}
            try:
                if url.path == "/":
                    self._send(200, page.encode(), "text/html; charset=utf-8")
                elif url.path == "/info":
                    self._send(200, json.dumps(session.info()).encode(), "application/json")
                elif url.path == "/frame":
                    png, stride, seconds = session.frame(q)
                    self._send(200, png, "image/png", {"X-Stride": str(stride), "X-Complete": str(int(stride == 1)),
                                                       "X-Seconds": f"{seconds:.4f}"})  # fmt: skip
                else:
                    self._send(404, b"not found", "text/plain")
            except (CvrError, ValueError) as e:
                self._send(400, str(e).encode(), "text/plain")

        def do_POST(self):
            if urlparse(self.path).path != "/tf":
                self._send(404, b"not found", "text/plain")
                return
            try:
                data = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))))
                session.set_tf(data)
                self._send(200, b"{}", "application/json")
            except (CvrError, ValueError) as e:
                self._send(400, str(e).encode(), "text/plain")

    return Handler


def serve(latent_path, config: dict, port: int = 8765, host: str = "127.0.0.1") -> ThreadingHTTPServer:
    """A server for ``latent_path`` on host:port (0: any free port); call ``serve_forever``."""
    session = Session(latent_path, config)
    try:
        server = ThreadingHTTPServer((host, port), _handler(session))
    except OSError as e:
        raise CvrError(f"port {port}: cannot listen there ({e.strerror}); choose another with --port.") from None
    server.daemon_threads = True
    return server


def view(latent_path, config: dict, port: int = 8765) -> None:
    server = serve(latent_path, config, port)
    address = f"http://{server.server_address[0]}:{server.server_address[1]}/"
    print(f"cvr view: {latent_path} at {address} (Ctrl-C stops it)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
