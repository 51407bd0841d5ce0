"""The page's HTTP server: the standard library's ThreadingHTTPServer, Server-Sent Events for the
live stream (a browser's EventSource reconnects by itself and says which event it saw last, so
a page continues after a dropped link or a restarted ``odos view`` without a reload), JSON for
the rest. Every asset comes from this package (no CDN). No middleware here: set_pose is a
callable handed in by the command.

Access: on a loopback address only requests naming a loopback host are served (a web page
elsewhere cannot reach it through DNS rebinding); on any other address every request needs the
token printed in the URL (query ``token=`` or the cookie the page gets). A state-changing
request must be a same-origin JSON POST."""

from __future__ import annotations

import hmac
import ipaddress
import json
import secrets
import threading
import time
from collections.abc import Callable
from http import HTTPStatus
from http.cookies import SimpleCookie
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

from ..errors import OdosError
from ..trajectory.series import FieldPathError
from .buffers import PATH_POINTS
from .model import LiveModel

#: files served from odos/web/static, with their content types
STATIC = {
    "app.js": "text/javascript; charset=utf-8",
    "app.css": "text/css; charset=utf-8",
    "uplot/uPlot.iife.min.js": "text/javascript; charset=utf-8",
    "uplot/uPlot.min.css": "text/css; charset=utf-8",
    "uplot/LICENSE": "text/plain; charset=utf-8",
    "uplot/VERSION": "text/plain; charset=utf-8",
}
UPDATE_PERIOD_S = 0.2  # 5 updates a second: live to the eye, cheap on Wi-Fi
TF_EVERY_S = 1.0
NODES_EVERY_S = 2.0
MAX_WINDOW_S = 600.0


class WebError(OdosError):
    """The page cannot be served (address taken, a bad --http)."""


class ActionError(OdosError):
    """A page's request that could not be carried out (the message is shown on the page)."""


def parse_http(spec: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6) -> (host, port)."""
    host, sep, port = spec.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise WebError(f"--http {spec!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    return host, int(port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _static(name: str) -> bytes:
    return resources.files("odos.web").joinpath("static", name).read_bytes()


class WebServer:
    """The page, its assets and its API over one LiveModel."""

    def __init__(
        self,
        model: LiveModel,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        set_pose: Callable[[str, float, float, float], str] | None = None,
        page_config: dict | None = None,
        token: str | None = None,
        require_token: bool | None = None,
    ):
        self.model = model
        self.host, self.port = host, port
        self.loopback = is_loopback(host)
        # off loopback a token is required (``require_token`` forces it, e.g. to test it)
        need = not self.loopback if require_token is None else require_token
        self.token = (token or secrets.token_urlsafe(18)) if need else None
        self.set_pose = set_pose
        self.page_config = page_config or {}
        self.epoch = secrets.token_hex(4)  # a page seeing another epoch takes its paths anew
        self.stopping = threading.Event()
        self.httpd: ThreadingHTTPServer | None = None
        self.thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        base = f"http://{host}:{self.port}/"
        return base + (f"?token={self.token}" if self.token else "")

    def start(self) -> None:
        handler = type("Handler", (_Handler,), {"web": self})
        try:
            httpd = ThreadingHTTPServer((self.host, self.port), handler)
        except OSError as exc:
            raise WebError(
                f"cannot serve the page on {self.host}:{self.port} ({exc.strerror or exc}); "
                f"pick another with --http HOST:PORT"
            ) from None
        httpd.daemon_threads = True
        self.httpd = httpd
        self.port = httpd.server_address[1]
        self.thread = threading.Thread(target=httpd.serve_forever, name="odos-web", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.stopping.set()
        if self.httpd is not None:
            self.httpd.shutdown()
            self.httpd.server_close()
        if self.thread is not None:
            self.thread.join(5)

    def config(self) -> dict:
        return self.page_config | {
            "epoch": self.epoch,
            "may_set_pose": self.set_pose is not None,
            "namespaces": self.model.namespaces(),
            "default_ns": self.model.default_ns,
            "update_period_s": UPDATE_PERIOD_S,
            "path_points": PATH_POINTS,
        }


class _Handler(BaseHTTPRequestHandler):
    web: WebServer
    protocol_version = "HTTP/1.1"
    server_version = "odos-view"

    def log_message(self, format, *args):  # noqa: A002 (the base class's name)
        pass  # no line per request on the terminal

    # --- access ----------------------------------------------------------------------------------

    def _query(self) -> dict[str, str]:
        return {k: v[-1] for k, v in parse_qs(urlsplit(self.path).query).items()}

    def _allowed(self) -> bool:
        web = self.web
        if web.token is None:
            host = (self.headers.get("Host") or "").rsplit(":", 1)[0].strip("[]")
            return is_loopback(host)
        given = self._query().get("token")
        if given is None:
            cookie = SimpleCookie(self.headers.get("Cookie") or "")
            given = cookie["odos_token"].value if "odos_token" in cookie else ""
        return hmac.compare_digest(given.encode(), web.token.encode())

    def _send(self, status: int, body: bytes, ctype: str, extra: dict | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, data, status: int = 200) -> None:
        self._send(status, _to_json(data).encode(), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json({"error": message}, status)

    # --- routes ----------------------------------------------------------------------------------

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        route = urlsplit(self.path).path
        if route.startswith("/static/"):
            name = route[len("/static/") :]
            if name not in STATIC:
                return self._error(HTTPStatus.NOT_FOUND, f"no asset {name}")
            return self._send(200, _static(name), STATIC[name])
        if route == "/favicon.ico":
            return self._send(204, b"", "image/x-icon")
        if not self._allowed():
            return self._error(HTTPStatus.FORBIDDEN, "open the URL odos view printed (its token)")
        if route in ("/", "/index.html"):
            extra = {}
            if self.web.token:
                extra["Set-Cookie"] = (
                    f"odos_token={self.web.token}; HttpOnly; SameSite=Strict; Path=/"
                )
            return self._send(200, _static("index.html"), "text/html; charset=utf-8", extra)
        if route == "/api/config":
            return self._json(self.web.config())
        if route == "/api/stream":
            return self._stream()
        if route == "/api/series":
            return self._series()
        if route == "/api/tf":
            q = self._query()
            ns = q.get("ns") or self.web.model.default_ns
            return self._json({"tf": self.web.model.tf_rows(ns, time.time())})
        return self._error(HTTPStatus.NOT_FOUND, f"no page {route}")

    def do_POST(self) -> None:  # noqa: N802
        route = urlsplit(self.path).path
        if not self._allowed():
            return self._error(HTTPStatus.FORBIDDEN, "open the URL odos view printed (its token)")
        origin = self.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != self.headers.get("Host"):
            return self._error(HTTPStatus.FORBIDDEN, f"cross-origin request from {origin}")
        if not (self.headers.get("Content-Type") or "").startswith("application/json"):
            return self._error(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "send JSON")
        try:
            length = int(self.headers.get("Content-Length") or 0)
            if length > 4096:
                return self._error(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, "request over 4 KiB")
            body = json.loads(self.rfile.read(length) or b"{}")
            if not isinstance(body, dict):
                raise ValueError("not an object")
        except ValueError as exc:
            return self._error(HTTPStatus.BAD_REQUEST, f"not JSON ({exc})")
        model = self.web.model
        try:
            if route == "/api/fields":
                s = model.add_field(str(body.get("spec", "")))
                return self._json({"added": s.describe()})
            if route == "/api/fields/remove":
                return self._json({"removed": model.remove_field(str(body.get("spec", "")))})
            if route == "/api/set_pose":
                return self._set_pose(body)
        except (FieldPathError, ActionError) as exc:
            return self._error(HTTPStatus.BAD_REQUEST, str(exc))
        return self._error(HTTPStatus.NOT_FOUND, f"no action {route}")

    def _set_pose(self, body: dict) -> None:
        if self.web.set_pose is None:
            return self._error(
                HTTPStatus.FORBIDDEN, "this connection may not set_pose (secured: --as operator)"
            )
        try:
            x, y, yaw = (float(body[k]) for k in ("x", "y", "yaw"))
        except (KeyError, TypeError, ValueError):
            raise ActionError("set_pose needs numbers x, y (m) and yaw (rad)") from None
        if not all(map(_finite, (x, y, yaw))):
            raise ActionError("set_pose: x, y and yaw must be finite")
        ns = str(body.get("ns") or self.web.model.default_ns)
        if ns not in self.web.model.namespaces():
            raise ActionError(f"set_pose: no robot {ns!r} is live")
        return self._json({"result": self.web.set_pose(ns, x, y, yaw)})

    def _view(self, q: dict) -> tuple[str, float, int]:
        model = self.web.model
        ns = q.get("ns") or ""
        if not ns:
            live = model.namespaces()
            ns = model.default_ns if model.default_ns in live or not live else live[0]
        try:
            window = min(max(float(q.get("window", 30)), 1.0), MAX_WINDOW_S)
            width = min(max(int(float(q.get("width", 800))), 50), 4000)
        except ValueError:
            window, width = 30.0, 800
        return ns, window, width

    def _series(self) -> None:
        q = self._query()
        ns, _, width = self._view(q)
        try:
            t0, t1 = float(q["t0"]), float(q["t1"])
        except (KeyError, ValueError):
            return self._error(HTTPStatus.BAD_REQUEST, "t0 and t1 (s) needed")
        return self._json({"series": self.web.model.series_window(ns, t0, t1, width)})

    def _stream(self) -> None:
        web, model = self.web, self.web.model
        ns, window, width = self._view(self._query())
        cursor: dict = {}
        q = self._query()
        # the browser's own reconnect sends Last-Event-ID; the page's (after a change) ``last``
        last_id = (self.headers.get("Last-Event-ID") or q.get("last") or "").split("|")
        if len(last_id) == 4 and last_id[0] == web.epoch and last_id[1] == ns:
            try:  # the page holds these path points already: send only what follows
                for name, part in zip(("odom", "truth"), last_id[2:], strict=True):
                    gen, seq = part.split(":")
                    cursor[name] = (int(gen), int(seq))
            except ValueError:
                cursor = {}
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        last_tf = last_nodes = 0.0
        try:
            self.wfile.write(b"retry: 1000\n\n")
            while not web.stopping.is_set():
                now = time.time()
                frame = model.frame(ns, cursor, now, window, width)
                frame["epoch"] = web.epoch
                if now - last_tf >= TF_EVERY_S:
                    frame["tf"] = model.tf_rows(ns, now)
                    frame["namespaces"] = model.namespaces()
                    frame["status"] = model.status()
                    last_tf = now
                if now - last_nodes >= NODES_EVERY_S:
                    frame["nodes"] = model.nodes_rows(now)
                    last_nodes = now
                ids = [f"{g}:{s}" for g, s in (cursor.get(k, (-1, 0)) for k in ("odom", "truth"))]
                event_id = "|".join([web.epoch, ns, *ids])
                data = _to_json(frame)
                self.wfile.write(f"id: {event_id}\ndata: {data}\n\n".encode())
                self.wfile.flush()
                web.stopping.wait(UPDATE_PERIOD_S)
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            pass  # the page went away; it reconnects by itself


def _to_json(data) -> str:
    """JSON that a browser parses: a non-finite number (which JSON cannot hold) becomes null."""
    try:
        return json.dumps(data, separators=(",", ":"), allow_nan=False)
    except ValueError:
        return json.dumps(_finite_only(data), separators=(",", ":"), allow_nan=False)


def _finite_only(data):
    if isinstance(data, float):
        return data if _finite(data) else None
    if isinstance(data, dict):
        return {k: _finite_only(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_finite_only(v) for v in data]
    return data


def _finite(v: float) -> bool:
    return v == v and abs(v) != float("inf")
