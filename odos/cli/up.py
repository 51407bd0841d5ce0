"""``odos up``: the router and the four services as separate processes, a live pose, a clean stop.

Each child runs ``python -m services.<name> --params-file <log-dir>/odos.toml``: the effective
configuration this command loaded (flags, environment, TOML), written once, so no flag is dropped
on the way. Logs go to --log-dir. It refuses a port another router holds, waits for its own
router's token (by the instance id the router writes in its health file, never a pid) and every
service's, shows x, y, theta and the odom rate, and on Ctrl-C, SIGTERM or --duration stops the
services (then the router) with SIGTERM, killing any that do not exit within 5 s. A service or
the router that dies is restarted with backoff (ros2 launch's respawn), and so is one that stops
answering (its own health file in --log-dir not rewritten for 4 s: SIGSTOP, a stuck handler),
after it is killed; a service that keeps dying by itself (a crash loop: kills from outside are
not counted), or exits with an invalid configuration, makes it stop the rest and exit 1; the
router is started again as long as it can be. Children ask the kernel to
be told when their parent dies (PR_SET_PDEATHSIG, set by each child after exec: no preexec_fn),
so even a killed `odos up` leaves no process behind."""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

import msgspec

from schemas import ROUTER, Codec, DecodeError, Keys, Odometry, is_instance
from schemas import SERVICE_NAMES as SERVICES
from schemas import SERVICES as SERVICE_ROLES

from ..config import LoadedConfig, Settings, to_toml
from ..ros2 import bridge_key, domain_id, rmw_zenoh_key, ros2_topics
from ..runtime import (
    KILLED_FROM_OUTSIDE,
    ProcessGroupError,
    Respawner,
    ServiceGroup,
    alive,
    exposure_warning,
    health_path,
    port_in_use,
    process_health_path,
)
from ..runtime.session import check_endpoints
from ..runtime.signals import stop_on_signals
from ..tf import wrap_angle, yaw_of
from .common import CliError, add_zenoh, client_session, load


def add_parser(sub) -> None:
    p = sub.add_parser(
        "up",
        help="run the router and the four services, show the live pose",
        description="Run the router and the services, each its own process:\n"
        + "".join(f"  {s.name:<15} {s.role}\n" for s in (ROUTER, *SERVICE_ROLES)),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples (a laptop: loopback only):\n  odos up\n  odos up --duration 10\n"
        "  odos up -l tcp/127.0.0.1:7448 --ns robot1\n"
        "  odos certs ~/odos-secure && odos up --secure ~/odos-secure\n"
        "(deploy/odos.toml is the containers' config: its router listens on 0.0.0.0)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="S",
        help="stop after S seconds (0: run until Ctrl-C)",
    )
    p.add_argument(
        "--no-router",
        action="store_true",
        help="use the router at --connect instead of starting one",
    )
    p.add_argument(
        "--log-dir", default="", help="where the services' logs go (default: a temp dir)"
    )
    p.add_argument("--startup-timeout", type=float, default=30.0, metavar="S")
    p.add_argument(
        "--compose",
        action="store_true",
        help="run localisation, tf_tree and joint_states as components of one process "
        "(services.container: odom handed over in-process: 0.47x the CPU per wheel sample of "
        "separate processes on a quiet machine, 0.44-0.62x loaded, measured by bench.cost); "
        "default: a process per service, so one crash or hang takes down one service",
    )
    p.add_argument(
        "--cold-starts",
        action="store_true",
        help="start each service as a Python start of its own; default: forked from one "
        "interpreter that imported odos once (0.3-0.45 CPU-s less a start or restart here, "
        "and the stack's memory shared: 0.78x its PSS)",
    )
    p.add_argument(
        "--ros2",
        choices=["off", "rmw_zenoh", "bridge"],
        dest="param:ros2.format",
        help="ROS 2 on the wire (the key ros2.format): rmw_zenoh for ROS nodes and "
        "RViz with rmw_zenoh_cpp, bridge for a zenoh-bridge-ros2dds",
    )
    # --secure DIR (from the zenoh flags): TLS, identities and the router's ACL from `odos certs`
    add_zenoh(p)
    p.set_defaults(func=run)


LOCK_FILE = "odos-up.lock"


def hold_log_dir(log_dir: Path, endpoint: str):
    """The log folder's lock (flock on LOCK_FILE, released by the kernel when this process
    ends, even by SIGKILL: no stale lock), or CliError naming the odos up that holds it. Two
    stacks on one folder overwrote each other's configuration, logs, health and state files:
    the second's children joined the first's router and the health watchdog was fooled."""
    import fcntl

    fh = open(log_dir / LOCK_FILE, "a+")  # noqa: SIM115 (held open for the whole run)
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        holder = fh.read().strip() or "another odos up"
        fh.close()
        raise CliError(
            f"--log-dir {log_dir} is in use by {holder}; give each odos up its own --log-dir"
        ) from None
    except OSError as exc:  # NFS without lockd (ENOLCK), some FUSE file systems
        fh.close()
        raise CliError(
            f"--log-dir {log_dir}: cannot be locked ({exc.strerror}); use a local folder"
        ) from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"odos up (router {endpoint}, pid {os.getpid()} on {os.uname().nodename})\n")
    fh.flush()
    return fh


def child_settings(settings: Settings, endpoint: str, log_dir: Path | None = None) -> Settings:
    """What every child runs with: the effective configuration, connected to the router; a
    restarted localisation continues from the state it keeps in the log folder, and each child
    keeps its own health file there (unless health_file is set: each derives its own from it)."""
    zenoh_p = msgspec.structs.replace(settings.zenoh, connect=[endpoint], listen=[])
    out = msgspec.structs.replace(settings, zenoh=zenoh_p)
    if log_dir is not None and not settings.health_file:
        out = msgspec.structs.replace(out, health_file=str(log_dir / "health"))
    if log_dir is not None and not settings.localisation.state_file:
        out = msgspec.structs.replace(
            out,
            localisation=msgspec.structs.replace(
                settings.localisation, state_file=str(log_dir / "localisation.state")
            ),
        )
    return out


def run(args: argparse.Namespace) -> int:
    loaded = load(args)
    s = loaded.settings
    if args.duration < 0 or not math.isfinite(args.duration):
        raise CliError(f"--duration: {args.duration} is not a number of seconds >= 0")
    robots = s.localisation.robots
    if robots and s.ns not in robots:  # else it waited 30 s for a localisation of --ns
        shown = ", ".join(robots[:3]) + (f" ... {robots[-1]}" if len(robots) > 3 else "")
        raise CliError(
            f"--ns {s.ns} is not one of localisation.namespaces ({shown}): the simulator, "
            f"tf_tree and joint_states run for --ns; give --ns {robots[0]}"
        )
    if robots and not args.compose:  # said, so that a missing robot20/odom tf is no riddle
        print(
            f"odos up: tf_tree and joint_states run for --ns {s.ns} only; --compose runs them "
            f"for every robot of localisation.namespaces",
            file=sys.stderr,
            flush=True,
        )
    # every child would refuse them: refused before any starts. The router's port is the one
    # its children connect to: never 0 (any free port) here
    for key, endpoints, listening in (
        ("zenoh.listen (-l)", s.zenoh.listen, False),
        ("router.listen", s.router.listen, False),
        ("zenoh.connect (-e)", s.zenoh.connect, False),
        ("router.connect", s.router.connect, False),
    ):
        check_endpoints(key, endpoints, listening)
    endpoint = s.zenoh.connect[0] if args.no_router else (s.zenoh.listen or s.router.listen)[0]
    if args.secure and not args.no_router and not s.zenoh.listen:
        endpoint = "tls/127.0.0.1:" + endpoint.rsplit(":", 1)[1]  # TLS only when secured
    secure = ["--secure", args.secure] if args.secure else []
    if not args.no_router and (warning := exposure_warning([endpoint])):
        print(warning, file=sys.stderr, flush=True)
    if not args.no_router and port_in_use(endpoint):
        raise CliError(
            f"{endpoint} is in use: another router? use -l tcp/127.0.0.1:PORT "
            f"(make run ARGS='-l tcp/127.0.0.1:7448'), or --no-router -e {endpoint} "
            f"to join it"
        )
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="odos-logs-"))
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
        (log_dir / ".odos-write-test").touch()
        (log_dir / ".odos-write-test").unlink()
    except OSError as exc:
        raise CliError(
            f"--log-dir {log_dir}: not a folder odos can write ({exc.strerror}); give another "
            f"--log-dir, or none for a temporary one"
        ) from None
    lock = hold_log_dir(log_dir, endpoint)  # until the stack stops (or this process is killed)
    # every child reads this one file: nothing the user set can be dropped on the way
    params = log_dir / "odos.toml"
    params.write_text(
        to_toml(
            child_settings(s, endpoint, log_dir),
            title=f"effective configuration of `odos up` (ns {s.ns})",
        )
    )
    # each child forked from one interpreter that imported odos once (a few ms of CPU each,
    # where a Python start costs 0.3-0.45 CPU-s here, and a robot's respawn no less)
    forked = not args.cold_starts
    env = {"ODOS_PARAMS_FILE": str(params)}
    group = ServiceGroup(log_dir, env=env, clean_env=True, fork_services=forked)
    if group.fork_note:
        print(f"odos up: each service starts on its own ({group.fork_note})", file=sys.stderr)
    stop = stop_on_signals()  # SIGTERM, SIGINT; the handler itself takes no lock
    code = 0
    session = None
    children = child_settings(s, endpoint, log_dir)
    health_file = children.health_file
    health = {  # each child's own health file, named by the first namespace it serves
        name: process_health_path(children, name) for name in ("router", *SERVICES, "container")
    }
    try:
        if not args.no_router:
            started = time.time()
            router = group.start_router(endpoint, "--params-file", str(params), *secure)
            # a warm spare waits beside it: a killed router is replaced within tens of ms,
            # not after a Python start (seconds on a loaded robot computer)
            group.keep_spare(router)
        if args.compose and args.secure:
            raise CliError(
                "--compose and --secure: each service has its own identity and ACL rules; "
                "secured, run them as separate processes"
            )
        fleet = s.localisation.fleet_processes()
        if len(fleet) > 1:  # localisation.robots_per_process robots in each process
            apart = ["encoder_bridge"] + ([] if args.compose else ["tf_tree", "joint_states"])
            for name in apart:
                group.start_service(name, "--params-file", str(params), *secure)
            service = "container" if args.compose else "localisation"
            for robots in fleet:
                # its own child: its own health file and its own count of deaths
                child = f"{service} {robots[0]}..{robots[-1]}"
                health[child] = health_path(health_file, robots[0], service)
                group.start_service(
                    service,
                    "--params-file",
                    str(params),
                    "-p",
                    "localisation.namespaces=" + ",".join(robots),
                    *secure,
                    child=child,
                )
        else:
            for name in ["encoder_bridge", "container"] if args.compose else SERVICES:
                # with --secure, each with its own identity
                group.start_service(name, "--params-file", str(params), *secure)
        session = client_session(LoadedConfig(child_settings(s, endpoint)))
        if not args.no_router:
            _wait_own_router(
                session, s.ns, health["router"], started, group, args.startup_timeout, stop
            )
        group.wait_alive(session, s.ns, SERVICES, args.startup_timeout, stop=stop)
        print(
            f"odos up: router at {endpoint}, ns {s.ns}, logs and configuration in {log_dir}",
            flush=True,
        )
        respawner = Respawner(
            group,
            on_restart=lambda name, code, _: print(
                f"odos up: {name} exited with code {code}; restarted", file=sys.stderr, flush=True
            ),
            health=health,
            on_hung=lambda name, age: print(
                f"odos up: {name} stopped answering (health file not rewritten for {age:.1f} "
                f"s); killing and restarting it",
                file=sys.stderr,
                flush=True,
            ),
            keep_trying=("router",),  # every service needs it: as long as it can be started
            on_spare_renewed=lambda name: print(
                f"odos up: the {name}'s warm spare ended; a new one waits",
                file=sys.stderr,
                flush=True,
            ),
        )
        waiting = ros2_waiting_text(s) if s.encoder_source == "ros2" else ""
        code = _show_pose(session, Keys(s.ns), respawner, stop, args.duration, waiting)
    except (CliError, ProcessGroupError) as exc:
        print(f"odos up: error: {exc}", file=sys.stderr)
        code = 1
    finally:
        # a child that ended before the stop (killed a moment before, not restarted yet) did
        # not end "while stopping"; a startup error has said its own line already
        before = group.ended()  # each process, not each name: a fleet's share one
        if session is not None:
            session.close()
        group.stop()
        lock.close()  # the folder is free once every child has stopped
    lines, errors = stop_report(before if code == 0 else [], group.ended(), group.forced)
    for line in lines:  # which one, so that "with errors" is never a riddle
        print(f"odos up: {line}", file=sys.stderr)
    if errors and code == 0:
        code = 1
    print(f"odos up: stopped ({'clean' if code == 0 else 'with errors'})", flush=True)
    return code


def stop_report(before: list, after: list, forced: list) -> tuple[list[str], int]:
    """What the stop says of each child process, and how many of them were errors. ``before``
    and ``after``: the (name, Popen) that had ended before the stop and after it; ``forced``:
    those the stop had to SIGKILL. Each process is judged on its own (a fleet's localisation
    processes share a name: one killed before hid another that hung at the stop). Killed from
    outside (what odos up restarts without counting) is said, not counted."""
    lines, errors = [], 0
    for name, proc in before:
        killed = proc.returncode in KILLED_FROM_OUTSIDE
        errors += not killed and proc.returncode != 0
        how = "was killed (code" if killed else "had ended (code"
        lines.append(f"{name} {how} {proc.returncode}) before the stop")
    for name, proc in after:
        code = proc.returncode
        if any(proc is p for _, p in before) or code in (0, -signal.SIGTERM):
            continue
        if code == -signal.SIGKILL and not any(proc is p for p in forced):  # kill -9 meanwhile
            lines.append(f"{name} was killed (code -9) as the stack stopped")
            continue
        errors += 1
        lines.append(f"{name} ended with code {code} while stopping")
    return lines, errors


def _wait_own_router(
    session,
    ns: str,
    health: str,
    started: float,
    group: ServiceGroup,
    timeout: float,
    stop: threading.Event,
) -> None:
    """The liveliness token of the router this command started, by its instance id (its Zenoh
    session id, which it writes in its health file): a router that another program runs on the
    same port does not count, and neither does a pid (every container is pid 1)."""
    deadline = time.monotonic() + timeout
    while not stop.is_set():
        group.check_running()
        instance = _instance_in(health, started)
        if instance and any(
            service == "router" and i == instance for _, service, i in alive(session, ns)
        ):
            return
        if time.monotonic() > deadline:
            raise CliError(
                f"the router started here (instance {instance or '?'}) is not the one at the "
                f"endpoint"
            )
        time.sleep(0.05)


def _instance_in(health: str, since: float) -> str:
    """The instance id in a health file written since ``since`` (``service pid instance t``)."""
    try:
        if os.stat(health).st_mtime < since - 1.0:
            return ""
        with open(health) as fh:
            parts = fh.read(200).split()
    except OSError:
        return ""
    return parts[2] if len(parts) == 4 and is_instance(parts[2]) else ""


class ArrivalRate:
    """Arrival times of a stream: appended on a Zenoh thread, read on the main thread, so every
    access takes the lock (iterating a deque another thread appends to raises)."""

    def __init__(self, window_s: float = 2.0, maxlen: int = 200):
        self.window_s = window_s
        self._times: deque = deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, t: float) -> None:
        with self._lock:
            self._times.append(t)

    def rate(self, now: float) -> float:
        """Samples per second over the last window_s seconds."""
        with self._lock:
            recent = [t for t in self._times if now - t < self.window_s]
        return (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 else 0.0


def ros2_waiting_text(s: Settings) -> str:
    """What odos up waits for when the wheels come from ROS 2: the topics, the format and the
    keys they travel on, and how to run without a robot."""
    topics = ros2_topics(s.ros2, s.ns)
    link = (
        (lambda t: rmw_zenoh_key(domain_id(s.ros2), t.name, t.ros_type))
        if s.ros2.format == "rmw_zenoh"
        else (lambda t: bridge_key(s.ros2.bridge_namespace, t.name))
    )
    right, left = topics.right_wheel, topics.left_wheel
    return (
        f"odos up: waiting for the robot's wheel speeds: ROS 2 {right.name} and {left.name} "
        f"({right.ros_type}, rad/s, {s.ros2.format} format; keys {link(right)} and "
        f"{link(left)}). No robot? simulate instead: odos up --ros2 {s.ros2.format} "
        f"-p encoder_bridge.source=sim"
    )


def _show_pose(
    session,
    keys: Keys,
    respawner: Respawner,
    stop: threading.Event,
    duration: float,
    waiting: str = "",
) -> int:
    """The live pose; until the first wheel pair arrives, ``waiting`` (what it waits for)."""
    codec = Codec(Odometry)
    arrivals = ArrivalRate()
    latest: list = [None]
    wheels_seen = threading.Event()
    # only while waiting, and undeclared at the first pair: a wheel callback at 100 Hz costs
    # this supervisor CPU for as long as it runs
    wheel_sub = None
    if waiting:
        wheel_sub = session.declare_subscriber(keys.wheels, lambda _s: wheels_seen.set())
        print(waiting, flush=True)

    def on_odom(sample) -> None:
        arrivals.add(time.monotonic())
        latest[0] = sample.payload.to_bytes()

    sub = session.declare_subscriber(keys.odom, on_odom)
    tty = sys.stdout.isatty()
    start = time.monotonic()
    last_print = 0.0
    try:
        while not stop.wait(0.2):
            respawner.check()  # a service (or the router) that died is started again
            now = time.monotonic()
            if duration and now - start >= duration:
                break
            if waiting and wheels_seen.is_set():
                print("odos up: the first wheel pair arrived", flush=True)
                waiting = ""
                wheel_sub.undeclare()
                wheel_sub = None
            if latest[0] is None or (not tty and now - last_print < 1.0):
                continue
            last_print = now
            try:
                msg = codec.decode(latest[0])
            except DecodeError:  # a stranger's garbage on the key must not stop the display
                latest[0] = None
                continue
            p = msg.pose.pose
            yaw = yaw_of(p.orientation)
            rate = arrivals.rate(now)
            line = (
                f"x {p.position.x:+8.3f} m  y {p.position.y:+8.3f} m  "
                f"theta {math.degrees(wrap_angle(yaw)):+7.1f} deg  "
                f"v {msg.twist.twist.linear.x:+6.3f} m/s  w {msg.twist.twist.angular.z:+6.3f}"
                f" rad/s  {rate:6.1f} Hz"
            )
            print(("\r" + line) if tty else line, end="" if tty else "\n", flush=True)
    except ProcessGroupError as exc:
        print(f"\nodos up: error: {exc}", file=sys.stderr)
        return 1
    finally:
        sub.undeclare()
        if wheel_sub is not None:
            wheel_sub.undeclare()
        if tty:
            print()
    return 0
