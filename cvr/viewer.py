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
``X-Stride``: the slices decoded so far, every n-th; ``X-Complete``: 1 once all are;
``X-Legend``: the colour bar's [low, high, title] as percent-escaped JSON),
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
from urllib.parse import parse_qs, quote, urlparse

import numpy as np

from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.legend import legend_text, with_legend
from cvr.metadata import times_text
from cvr.raycast import render
from cvr.transfer_function import TransferFunction, load_transfer_function, variable_window, windowed

log = logging.getLogger("cvr")

STRIDES = (8, 4, 2, 1)
MAX_BODY = 1 << 20  # bytes of a POSTed transfer function
REQUEST_SECONDS = 10  # a client that sends nothing for this long is dropped
BODY_SECONDS = 2  # a POST body that stops arriving for this long is answered 408


def _number(q: dict, key: str, default: float, lo: float, hi: float) -> float:
    """A finite number in [lo, hi] from the query, or ValueError naming the parameter."""
    text = q.get(key)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"parameter {key} must be a number, got {text[:40]!r}") from None
    if not (np.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"parameter {key} must be a finite number in {lo:g}..{hi:g}, got {text[:40]!r}")
    return value


def _integer(q: dict, key: str, default: int) -> int:
    text = q.get(key)
    if text is None:
        return default
    if not text.lstrip("-").isdigit() or len(text) > 9:
        raise ValueError(f"parameter {key} must be an integer, got {text[:40]!r}")
    return int(text)


class Session:
    """The store, the transfer function, and each (t, k)'s volume as far as it is decoded."""

    def __init__(self, latent_path, config: dict):
        self.store = LatentStore(latent_path, device=config["train"]["device"])
        self.config = config
        self.tf = load_transfer_function(config)
        self.spacing = self.store.attrs["spacing"]
        self.lock = threading.Lock()
        self.closed = False  # set by the server's close: no frame is rendered after it
        self.passes: dict[tuple[int, int], object] = {}  # (t, k) -> its progressive generator
        self.volumes: dict[tuple[int, int], tuple[int, np.ndarray]] = {}  # (t, k) -> (stride, volume)
        self.windows: dict[int, tuple[float, float]] = {}  # k -> render.window's span (variable_window)

    def info(self) -> dict:
        r = self.config["render"]
        return {"variables": self.store.variables, "timesteps": self.store.timesteps,
                "times": times_text(self.store.metadata.get("time")),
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
            if key[1] not in self.windows:  # as the previews draw it: one window a variable
                self.windows[key[1]] = variable_window(self.store, key[1], self.config["render"]["window"])
            window = self.windows[key[1]]
            self.volumes[key] = (stride, windowed(vol, window))
        return self.volumes[key]

    def frame(self, q: dict) -> tuple[bytes, int, float, tuple[float, float, str]]:
        """PNG bytes of the frame a query asks for (with the previews' colour bar: the window's
        ends in the data's units, the variable and its units), the stride it shows, the seconds
        it took, and the colour bar's (low, high, title)."""
        start = time.perf_counter()
        t, k = _integer(q, "t", 0), _integer(q, "k", 0)
        size = int(_number(q, "size", 384, 16, 1024))
        azimuth, elevation = _number(q, "az", 35, -1e6, 1e6), _number(q, "el", 25, -90, 90)
        zoom = _number(q, "zoom", 1, 0.05, 50)
        quick = q.get("quick", "0") == "1"
        with self.lock:
            if self.closed:
                raise CvrError("the viewer is closing.")
            stride, vol = self.volume(t, k, q.get("refine", "0") == "1")
            k = self.store.variable_index(k)
            legend = legend_text(self.store, k, self.windows[k])
            image = render(vol, self.tf, spacing=self.spacing, azimuth=azimuth, elevation=elevation, zoom=zoom,
                           size=(size // 2, size // 2) if quick else (size, size), step=1.0 if quick else 0.5,
                           shading=self.config["render"]["shading"] and not quick,
                           background=self.config["render"]["background"])  # fmt: skip
            picture = with_legend(image, self.tf, legend)
        buf = io.BytesIO()
        picture.save(buf, format="PNG", compress_level=1)
        return buf.getvalue(), stride, time.perf_counter() - start, legend

    def set_tf(self, data: dict) -> None:
        tf = TransferFunction.from_dict(data, "the page's transfer function")
        with self.lock:
            self.tf = tf


class _Handler(BaseHTTPRequestHandler):
    """The viewer's requests; :func:`_handler` makes one for a session (its page, the port it is on)."""

    session: Session
    page: str

    def port_of(self) -> int:
        raise NotImplementedError

    def log_message(self, fmt, *args):  # requests at debug level, not on the console
        log.debug("view: " + fmt, *args)

    def _host_ok(self) -> bool:
        """Only pages served from this address: a web page elsewhere whose name is made to
        resolve here (DNS rebinding) sends its own Host, and is refused."""
        port = self.port_of()
        allowed = {f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}"}
        if self.headers.get("Host", "") in allowed:
            return True
        self._send(403, b"forbidden: this viewer answers only to 127.0.0.1 and localhost", "text/plain")
        return False

    def _fail(self, e: Exception) -> None:
        if isinstance(e, (CvrError, ValueError)):
            self._send(400, str(e).encode(), "text/plain")
        else:  # a fault of the server's, not the request's: say so, and stay up
            log.warning("view: %s on %s: %s", type(e).__name__, self.path[:200], e)
            self._send(500, b"internal error; see the cvr view log", "text/plain")

    def _send(self, code: int, body: bytes, kind: str, headers: dict | None = None) -> None:
        self.send_response(code)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for name, value in (headers or {}).items():
            self.send_header(name, value)
        try:
            self.end_headers()
            self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):  # the client went away: nobody left to answer
            self.close_connection = True

    def do_GET(self):
        if not self._host_ok():
            return
        url = urlparse(self.path)
        q = {k: v[-1] for k, v in parse_qs(url.query).items()}
        try:
            if url.path == "/":
                self._send(200, self.page.encode(), "text/html; charset=utf-8")
            elif url.path == "/info":
                self._send(200, json.dumps(self.session.info()).encode(), "application/json")
            elif url.path == "/frame":
                png, stride, seconds, legend = self.session.frame(q)
                self._send(200, png, "image/png", {"X-Stride": str(stride), "X-Complete": str(int(stride == 1)),
                                                   "X-Seconds": f"{seconds:.4f}",
                                                   "X-Legend": quote(json.dumps(legend))})  # fmt: skip
            else:
                self._send(404, b"not found", "text/plain")
        except Exception as e:  # any request answers, and the server stays up
            self._fail(e)

    def do_POST(self):
        if not self._host_ok():
            return
        if urlparse(self.path).path != "/tf":
            self._send(404, b"not found", "text/plain")
            return
        length = self.headers.get("Content-Length", "")
        if not length.isdigit():
            self._send(411, b"a POST needs a Content-Length of 0 or more bytes", "text/plain")
            return
        if int(length) > MAX_BODY:
            self._send(413, f"a transfer function is at most {MAX_BODY} bytes".encode(), "text/plain")
            return
        try:
            self.connection.settimeout(BODY_SECONDS)
            try:
                body = self.rfile.read(int(length))
            except TimeoutError:
                self._send(408, b"the body ended before its Content-Length", "text/plain")
                self.close_connection = True
                return
            if len(body) < int(length):
                self._send(400, b"the body is shorter than its Content-Length", "text/plain")
                self.close_connection = True
                return
            try:
                data = json.loads(body)
            except RecursionError:
                raise ValueError("the JSON body is nested too deeply") from None
            except UnicodeDecodeError:
                raise ValueError("the body is not UTF-8 JSON") from None
            self.session.set_tf(data)
            self._send(200, b"{}", "application/json")
        except Exception as e:
            self._fail(e)



def _handler(session: Session, port_of):
    page = resources.files("cvr").joinpath("viewer.html").read_text()
    return type("Handler", (_Handler,), {"session": session, "page": page, "port_of": lambda self: port_of(),
                                         # a stalled client does not hold a thread for ever
                                         "timeout": REQUEST_SECONDS})  # fmt: skip


class _Server(ThreadingHTTPServer):
    session: Session

    def server_close(self):
        """Closed once the frame being rendered is done (a request thread is a daemon: one cut off
        inside torch at the interpreter's exit aborts the process), and none after it."""
        super().server_close()
        with self.session.lock:
            self.session.closed = True

    def handle_error(self, request, client_address):
        """A client that disconnects mid-answer is the client's business: a debug line, no traceback."""
        import sys

        error = sys.exc_info()[1]
        if isinstance(error, (BrokenPipeError, ConnectionResetError, TimeoutError)):
            log.debug("view: %s from %s", type(error).__name__, client_address)
            return
        log.warning("view: %s from %s: %s", type(error).__name__, client_address, error)


def serve(latent_path, config: dict, port: int = 8765, host: str = "127.0.0.1") -> ThreadingHTTPServer:
    """A server for ``latent_path`` on host:port (0: any free port); call ``serve_forever``."""
    if not 0 <= int(port) <= 65535:
        raise CvrError(f"port {port}: must be 0 (any free port) to 65535.")
    session = Session(latent_path, config)
    holder: list[ThreadingHTTPServer] = []
    try:
        server = _Server((host, port), _handler(session, lambda: holder[0].server_address[1]))
        holder.append(server)
    except OSError as e:
        raise CvrError(f"port {port}: cannot listen there ({e.strerror}); choose another with --port.") from None
    server.daemon_threads = True  # idle connections do not hold the exit; server_close waits for a frame's render
    server.session = session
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
