"""``odos view``'s page: a live view in any browser, served by odos itself (no CDN, no app).

- buffers: bounded series (ring) decimated to a plot's pixels, the path as numbered points;
- model: what the page shows, per robot namespace (the series of odos.trajectory.series, the
  same definitions as ``odos plot``), fed raw samples;
- server: the standard library's HTTP server, Server-Sent Events for the stream;
- static/: the page, and uPlot (vendored, MIT) for the time plots.
No middleware: the command (odos.cli.view_web) wires Zenoh to the model."""

from .buffers import PathTrack, SeriesBuffer, decimate
from .model import STALE_AFTER_S, LiveModel
from .server import ActionError, WebError, WebServer, is_loopback, parse_http

__all__ = [
    "PathTrack",
    "SeriesBuffer",
    "decimate",
    "STALE_AFTER_S",
    "LiveModel",
    "ActionError",
    "WebError",
    "WebServer",
    "is_loopback",
    "parse_http",
]
