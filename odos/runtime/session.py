"""The one Zenoh session helper: maps odos's Zenoh parameters onto a zenoh.Config.

As in the zenoh-python examples: a JSON5 file (``--config``) first, then ``--mode``,
``--connect/-e`` and ``--listen/-l`` on top. Multicast scouting is off unless asked for: odos
talks through an explicit router, and scouting on a shared network finds strangers.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import sys
from collections.abc import Callable

import zenoh

from ..config import ConfigError, ZenohParameters

#: ``<protocol>/<address>[?<metadata>][#<config>]``, as Zenoh's endpoint parser wants it.
_ENDPOINT = re.compile(r"^[a-z][a-z0-9+-]*/[^/\s].*$")


#: How often a session tries to reach its router again after losing it (ms).
CONNECT_RETRY = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}


def zenoh_config(
    p: ZenohParameters,
    mode: str | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    timestamping: bool = False,
    ns: str | None = None,
) -> zenoh.Config:
    """A zenoh.Config from the parameters; ``mode``, ``listen``, ``connect`` override them.
    ``timestamping`` stamps every sample this session publishes (a Zenoh publication cache
    without miss detection needs it, and a subscriber then knows the sender's time). ``ns``:
    the robot the session acts for (a robot's TLS identity must be that robot's)."""
    try:
        conf = zenoh.Config.from_file(p.config) if p.config else zenoh.Config()
    except Exception as exc:  # zenoh raises ZError with the parser's text
        raise ConfigError(f"zenoh.config: cannot load {p.config!r}: {exc}") from None
    if p.config:
        _resolve_tls_files(conf, p.config, ns)
    mode = mode or p.mode
    listen = p.listen if listen is None else listen
    connect = p.connect if connect is None else connect
    check_endpoints("zenoh.connect (-e)", connect)
    check_endpoints("zenoh.listen (-l)", listen, listening=True)
    try:
        conf.insert_json5("mode", json.dumps(mode))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(p.multicast_scouting))
        if not p.config:  # a config file says for itself how to retry
            # a restarted router is found again within a second (Zenoh's default backs off to
            # 4 s between attempts, which made each router restart an outage of 10 s or more)
            conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
        if timestamping:
            conf.insert_json5(
                "timestamping/enabled", json.dumps({"router": True, "peer": True, "client": True})
            )
    except Exception as exc:
        raise ConfigError(f"zenoh: invalid endpoint or mode ({zenoh_reason(exc)})") from None
    return conf


#: The TLS file keys of a Zenoh config; a relative path is relative to the config file.
TLS_FILES = (
    "root_ca_certificate",
    "listen_certificate",
    "listen_private_key",
    "connect_certificate",
    "connect_private_key",
)


def _resolve_tls_files(conf: zenoh.Config, config: str, ns: str | None = None) -> None:
    """Relative TLS file names in a config file are taken relative to that file's folder (as
    `odos certs` writes them), so a certs folder works wherever it is mounted or copied; then
    the files are checked (odos.security.check_tls_files: a missing file, an expired or
    another identity's certificate is one line naming it, not "Unable to connect")."""
    folder = os.path.dirname(os.path.abspath(config))
    files = {}
    for key in TLS_FILES:
        path = f"transport/link/tls/{key}"
        value = json.loads(conf.get_json(path))
        if isinstance(value, str) and value:
            if not os.path.isabs(value):
                value = os.path.join(folder, value)
                conf.insert_json5(path, json.dumps(value))
            files[key] = value
    if files:
        from ..security import CertError, check_tls_files

        try:
            warnings = check_tls_files(files, config, ns=ns)
        except CertError as exc:
            raise ConfigError(f"zenoh.config: {exc}") from None
        for warning in warnings:
            print(f"warning: {warning}", file=sys.stderr, flush=True)


#: Zenoh's runtimes in an odos process: receiving, accepting and the network's own tasks run on
#: the application runtime's thread, sending keeps its own (a put that waits for room in the
#: queue never waits on itself). Zenoh's default, a runtime and threads for each, costs a
#: thread hand-off per message: measured on 2 cores, the suite 357 -> 321 CPU-s, 100 robots in
#: 4 localisation processes 128 -> 0 samples lost (README, Benchmarks). odos's callbacks never
#: block (a rule of the project), so one receiving thread is enough. ZENOH_RUNTIME, when a user
#: sets it, is theirs.
ZENOH_RUNTIME = "(rx: (handover: app), acc: (handover: app), net: (handover: app))"


_RUNTIMES = "app|acc|tx|rx|net"
_RUNTIME_FIELD = (
    rf"(?:(?:worker_threads|max_blocking_threads)\s*:\s*\d+|handover\s*:\s*(?:{_RUNTIMES}))"
)
_RUNTIME_ENTRY = (
    rf"(?:{_RUNTIMES})\s*:\s*\(\s*(?:{_RUNTIME_FIELD}(?:\s*,\s*{_RUNTIME_FIELD})*\s*,?)?\s*\)"
)
#: what Zenoh's runtime parameters look like (RON): checked before Zenoh reads them, since a
#: value it cannot parse makes it panic inside zenoh.open (a Rust backtrace, not one line)
_ZENOH_RUNTIME = re.compile(
    rf"\s*\(\s*(?:{_RUNTIME_ENTRY}(?:\s*,\s*{_RUNTIME_ENTRY})*\s*,?)?\s*\)\s*"
)


def check_zenoh_runtime(value: str) -> None:
    """Raise ConfigError unless ``value`` is a ZENOH_RUNTIME Zenoh can read."""
    if not _ZENOH_RUNTIME.fullmatch(value):
        raise ConfigError(
            f"ZENOH_RUNTIME={value[:80]!r} is not a Zenoh runtime configuration: "
            f"'(NAME: (FIELD: VALUE, ...), ...)', NAME one of app, acc, tx, rx, net, FIELD "
            f"worker_threads or max_blocking_threads (a number) or handover (a NAME); unset it "
            f"for odos's default, {ZENOH_RUNTIME}"
        )


class SubscriberMatch:
    """Whether any subscriber matches a publisher, true-ish: Zenoh's matching listener keeps a
    flag (no call into Zenoh per message), and a "no" is asked again of Zenoh's own status,
    since the listener's callback runs on another thread and can lag a subscriber that just
    appeared. False once the publisher is undeclared (a service stopping)."""

    def __init__(self, publisher, on_match: Callable[[], None] | None = None):
        """``on_match``: called (on Zenoh's thread: it must be short) each time a subscriber
        comes to match after none did."""
        self._publisher = publisher
        self._on_match = on_match
        self._flag = self._status()
        self._listener = publisher.declare_matching_listener(self._on_matching)
        self._flag = self._status()  # a change before the listener existed

    def _status(self) -> bool:
        try:
            status = self._publisher.matching_status
        except (zenoh.ZError, RuntimeError):  # undeclared (or being undeclared) while stopping
            return False
        return bool(getattr(status, "matching", status))

    def _on_matching(self, status) -> None:
        was, self._flag = self._flag, bool(status.matching)
        if self._flag and not was and self._on_match is not None:
            self._on_match()

    def __bool__(self) -> bool:
        return self._flag or self._status()

    def undeclare(self) -> None:
        with contextlib.suppress(Exception):
            self._listener.undeclare()


#: Protocols whose address is HOST:PORT.
_HOST_PORT = ("tcp", "udp", "tls", "quic", "ws")


def endpoint_parts(endpoint: str) -> tuple[str, str, str]:
    """(protocol, host, port) of ``<protocol>/<host>:<port>[?<metadata>][#<config>]``, as text;
    host or port '' where there is none (the one reading of an endpoint's address)."""
    protocol, _, address = endpoint.partition("/")
    host, colon, port = re.split(r"[?#]", address, maxsplit=1)[0].rpartition(":")
    return (protocol, host, port) if colon else (protocol, port, "")


def check_endpoints(key: str, endpoints: list[str] | None, listening: bool = False) -> None:
    """Raises ConfigError naming ``key`` (the parameter the endpoints came from) and the first
    endpoint that can never work: not ``<protocol>/<address>``, or a tcp/udp/tls/quic/ws one
    without a host, without a port or with a port outside 1-65535 (0 too, when
    ``listening``: any free port). Zenoh took tcp/127.0.0.1:99999 in a connect list and
    retried it forever, a robot's router silently cut off from the unit."""
    for endpoint in endpoints or ():
        if not _ENDPOINT.match(endpoint):
            raise ConfigError(
                f"{key}: {endpoint!r} is not a Zenoh endpoint; write <protocol>/<address>, "
                f"e.g. tcp/{endpoint.split('/')[-1] or '127.0.0.1:7447'}"
            )
        protocol, host, port = endpoint_parts(endpoint)
        if protocol not in _HOST_PORT:
            continue
        if "," in host or "," in port:
            raise ConfigError(
                f"{key}: {endpoint!r} is several endpoints in one; give each on its own "
                f"(-e A -e B, or a list)"
            )
        if ":" in host and not (host.startswith("[") and host.endswith("]")):
            raise ConfigError(
                f"{key}: {endpoint!r}: a host has one port"
                if "." in host
                else f"{key}: {endpoint!r}: an IPv6 address goes in brackets "
                f"({protocol}/[{host}]:{port})"
            )
        if not port or not host or host == "[]":
            raise ConfigError(
                f"{key}: {endpoint!r} has no {'port' if not port else 'host'}; write "
                f"{protocol}/HOST:PORT, e.g. {protocol}/127.0.0.1:7447"
            )
        lowest = 0 if listening else 1
        if not (port.isascii() and port.isdigit() and lowest <= int(port) <= 65535):
            raise ConfigError(f"{key}: {endpoint!r}: {port!r} is not a port ({lowest}-65535)")


def open_session(
    p: ZenohParameters,
    mode: str | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    timestamping: bool = False,
    ns: str | None = None,
) -> zenoh.Session:
    """Open a session; the caller closes it (a Node does so on shutdown). ``ns``: see
    zenoh_config."""
    # read by Zenoh when it starts its runtimes, at the process's first session
    check_zenoh_runtime(os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME))
    config = zenoh_config(
        p, mode=mode, listen=listen, connect=connect, timestamping=timestamping, ns=ns
    )
    try:
        return zenoh.open(config)
    except BaseException as exc:  # a Rust panic (pyo3's PanicException) is not an Exception:
        if type(exc).__name__ != "PanicException":  # made one, the callers' one line says it
            raise
        raise RuntimeError(f"Zenoh failed: {zenoh_reason(exc)[:300]}") from None


#: Host names of this machine's own loopback and wildcard addresses: a router listening on one
#: of them and joining the same port on another joins itself.
_LOCAL_HOSTS = {"localhost", "127.0.0.1", "[::1]", "0.0.0.0", "[::]"}


def same_endpoint(a: str, b: str) -> bool:
    """Whether two endpoints reach the same listener of this machine: equal, or one port on
    two of its loopback or wildcard names (tcp/localhost:7447 and tcp/127.0.0.1:7447)."""
    if a == b:
        return True
    (pa, ha, porta), (pb, hb, portb) = endpoint_parts(a), endpoint_parts(b)
    return pa == pb and porta == portb and {ha, hb} <= _LOCAL_HOSTS


def zenoh_reason(exc: Exception) -> str:
    """A Zenoh error without the Rust source location it carries (' at /root/.cargo/...')."""
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc)).strip()
