"""``odos up``: the router and the four services as separate processes, a live pose, a clean stop.

Each child runs ``python -m services.<name>`` with the same parameters; logs go to --log-dir.
The command waits for every liveliness token, shows x, y, theta and the odom rate, and on Ctrl-C,
SIGTERM or --duration stops the services (then the router) with SIGTERM, killing any that do not
exit within 5 s. A service that dies makes it stop the rest and exit 1. Children are told to die
with their parent (PR_SET_PDEATHSIG), so even a killed `odos up` leaves no process behind.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

from schemas import Codec, Keys, Odometry

from ..runtime import alive, terminate
from .common import CliError, add_zenoh, client_session, load

SERVICES = ("encoder_bridge", "localisation", "tf_tree", "joint_states")


def _die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _endpoint_address(endpoint: str) -> tuple[str, int] | None:
    proto, _, rest = endpoint.partition("/")
    if proto != "tcp":
        return None
    host, _, port = rest.rpartition(":")
    return host.strip("[]"), int(port)


def wait_for_port(endpoint: str, timeout: float, proc: subprocess.Popen) -> None:
    addr = _endpoint_address(endpoint)
    deadline = time.monotonic() + timeout
    while addr and time.monotonic() < deadline:
        if proc.poll() is not None:
            raise CliError(f"the router exited with code {proc.returncode} before listening on "
                           f"{endpoint} (is the port in use? try -l tcp/127.0.0.1:OTHER)")
        try:
            with socket.create_connection(addr, timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    if addr:
        raise CliError(f"the router did not listen on {endpoint} within {timeout:.0f} s")


class Supervisor:
    def __init__(self, passthrough: list[str], log_dir: Path):
        self.passthrough = passthrough
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, extra: list[str]) -> subprocess.Popen:
        log = self.log_dir / f"{name}.log"
        self.logs[name] = log
        fh = open(log, "wb")
        cmd = [sys.executable, "-m", f"services.{name}", *extra, *self.passthrough]
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, preexec_fn=_die_with_parent)
        fh.close()
        self.procs[name] = proc
        return proc

    def dead(self) -> list[tuple[str, int]]:
        return [(n, p.returncode) for n, p in self.procs.items() if p.poll() is not None]

    def tail(self, name: str, lines: int = 8) -> str:
        try:
            return "\n".join(self.logs[name].read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop(self) -> None:
        """The services first, then the router (so they can undeclare through it)."""
        terminate(p for n, p in self.procs.items() if n != "router")
        terminate(p for n, p in self.procs.items() if n == "router")


def add_parser(sub) -> None:
    p = sub.add_parser("up", help="run the router and the four services, show the live pose",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n  odos up\n  odos up --duration 10\n"
                              "  odos up --params-file deploy/odos.toml --ns robot1")
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after S seconds (0: run until Ctrl-C)")
    p.add_argument("--no-router", action="store_true",
                   help="use the router at --connect instead of starting one")
    p.add_argument("--log-dir", default="", help="where the services' logs go (default: a temp dir)")
    p.add_argument("--startup-timeout", type=float, default=30.0, metavar="S")
    add_zenoh(p)
    p.set_defaults(func=run)


def _passthrough(args: argparse.Namespace) -> list[str]:
    out = []
    if args.params_file:
        out += ["--params-file", args.params_file]
    if args.ns:
        out += ["--ns", args.ns]
    for item in args.param or []:
        out += ["-p", item]
    return out


def run(args: argparse.Namespace) -> int:
    loaded = load(args)
    s = loaded.settings
    if args.duration < 0 or not math.isfinite(args.duration):
        raise CliError(f"--duration: {args.duration} is not a number of seconds >= 0")
    endpoint = s.zenoh.connect[0] if args.no_router else (s.zenoh.listen or s.router.listen)[0]
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="odos-logs-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    sup = Supervisor(_passthrough(args), log_dir)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    code = 0
    session = None
    try:
        if not args.no_router:
            wait_for_port(endpoint, 10.0, sup.start("router", ["-l", endpoint]))
        for name in SERVICES:
            sup.start(name, ["-e", endpoint])
        loaded.settings.zenoh.connect = [endpoint]
        session = client_session(loaded)
        _wait_alive(session, s.ns, sup, args.startup_timeout, stop)
        print(f"odos up: router at {endpoint}, ns {s.ns}, logs in {log_dir}", flush=True)
        code = _show_pose(session, Keys(s.ns), sup, stop, args.duration)
    except CliError as exc:
        print(f"odos up: error: {exc}", file=sys.stderr)
        code = 1
    finally:
        if session is not None:
            session.close()
        sup.stop()
    dead = [(n, c) for n, c in sup.dead() if c not in (0, -signal.SIGTERM)]
    if dead and code == 0:
        code = 1
    print(f"odos up: stopped ({'clean' if code == 0 else 'with errors'})", flush=True)
    return code


def _wait_alive(session, ns: str, sup: Supervisor, timeout: float, stop: threading.Event) -> None:
    wanted = set(SERVICES)
    deadline = time.monotonic() + timeout
    while wanted and time.monotonic() < deadline and not stop.is_set():
        _check_dead(sup)
        wanted -= {service for _, service, _ in alive(session, ns)}
        if wanted:
            time.sleep(0.1)
    if wanted and not stop.is_set():
        raise CliError(f"no liveliness from {', '.join(sorted(wanted))} within {timeout:.0f} s; "
                       f"see the logs in {sup.log_dir}")


def _check_dead(sup: Supervisor) -> None:
    dead = sup.dead()
    if dead:
        name, rc = dead[0]
        raise CliError(f"{name} exited with code {rc}:\n{sup.tail(name)}")


def _show_pose(session, keys: Keys, sup: Supervisor, stop: threading.Event,
               duration: float) -> int:
    codec = Codec(Odometry)
    arrivals: deque = deque(maxlen=200)
    latest: list = [None]

    def on_odom(sample) -> None:
        arrivals.append(time.monotonic())
        latest[0] = sample.payload.to_bytes()

    sub = session.declare_subscriber(keys.odom, on_odom)
    tty = sys.stdout.isatty()
    start = time.monotonic()
    last_print = 0.0
    try:
        while not stop.wait(0.2):
            _check_dead(sup)
            now = time.monotonic()
            if duration and now - start >= duration:
                break
            if latest[0] is None or (not tty and now - last_print < 1.0):
                continue
            last_print = now
            msg = codec.decode(latest[0])
            p = msg.pose.pose
            yaw = 2 * math.atan2(p.orientation.z, p.orientation.w)
            recent = [t for t in arrivals if now - t < 2.0]
            rate = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 else 0.0
            line = (f"x {p.position.x:+8.3f} m  y {p.position.y:+8.3f} m  "
                    f"theta {math.degrees(math.atan2(math.sin(yaw), math.cos(yaw))):+7.1f} deg  "
                    f"v {msg.twist.twist.linear.x:+6.3f} m/s  w {msg.twist.twist.angular.z:+6.3f}"
                    f" rad/s  {rate:6.1f} Hz")
            print(("\r" + line) if tty else line, end="" if tty else "\n", flush=True)
    except CliError as exc:
        print(f"\nodos up: error: {exc}", file=sys.stderr)
        return 1
    finally:
        sub.undeclare()
        if tty:
            print()
    return 0


