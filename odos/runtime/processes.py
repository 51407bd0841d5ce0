"""The one process-group helper: ``odos up``, the tests and the benchmarks start, watch and stop
their processes through :class:`ServiceGroup`.

Each process gets its own log file; a router is waited for until its port accepts connections,
services until their liveliness tokens are seen; stopping is SIGTERM, services before the router
(so they can undeclare through it), then SIGKILL for whatever has not exited in time.
"""

from __future__ import annotations

import contextlib
import ctypes
import itertools
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterable, Mapping
from pathlib import Path

import zenoh

from schemas import CONTAINER, ROUTER, SERVICES, liveliness_key, parse_instance_key

from ..config import OdosError
from .forkserver import ForkedProcess, ForkServer, ForkServerError
from .session import endpoint_parts


class ProcessGroupError(OdosError):
    """A process of the group died, or did not come up in time; the message says which."""


def terminate(procs: Iterable[subprocess.Popen], timeout: float = 5.0) -> list[subprocess.Popen]:
    """SIGTERM every process still running, wait up to ``timeout`` seconds in all, then SIGKILL
    what is left; returns those it had to SIGKILL (a -9 of another is someone else's)."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    # every one looked at in each round, not waited for one after the other: the end of a
    # child whose fork server cannot say it (stopped) is read after a grace of its own
    # (forkserver.UNSAID_S), and one after the other those added up past the timeout
    deadline = time.monotonic() + timeout
    left = procs
    while True:
        left = [p for p in left if p.poll() is None]
        if not left or time.monotonic() >= deadline:
            break
        time.sleep(0.01)
    for p in left:
        p.kill()
    while [p for p in left if p.poll() is None]:
        time.sleep(0.01)
    return left


def alive(
    session: zenoh.Session,
    ns: str = "*",
    service: str = "*",
    timeout: float = 1.0,
    ignored: Counter | None = None,
) -> list[tuple[str, str, str]]:
    """(ns, service, instance) of every liveliness token seen through the router. A token that
    does not have the shape odos gives its tokens (a stranger's, or one naming a pid) is left out
    and counted in ``ignored`` under its key, never parsed further."""
    found = []
    for reply in session.liveliness().get(liveliness_key(ns, service, "*"), timeout=timeout):
        if reply.ok is None:
            continue
        key = str(reply.ok.key_expr)
        parsed = parse_instance_key(key)
        if parsed is None:
            if ignored is not None:
                ignored[key[:120]] += 1
            continue
        found.append(parsed)
    return found


def endpoint_address(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a tcp/ or tls/ endpoint, None for other protocols."""
    proto, host, port = endpoint_parts(endpoint)
    if proto not in ("tcp", "tls"):
        return None
    return host.strip("[]"), int(port)


def exposed_without_tls(endpoints: Iterable[str]) -> list[str]:
    """The endpoints that listen beyond loopback (another address, 0.0.0.0, [::], a host name
    other than localhost) without TLS: anyone on that network may join unauthenticated."""
    import ipaddress

    out = []
    for endpoint in endpoints:
        proto, _, rest = endpoint.partition("/")
        if proto == "tls":
            continue
        host = rest.split("#")[0].rpartition(":")[0].strip("[]") or rest
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback:
            out.append(endpoint)
    return out


def exposure_warning(endpoints: Iterable[str]) -> str | None:
    """One warning line for endpoints that listen beyond loopback without --secure."""
    exposed = exposed_without_tls(endpoints)
    if not exposed:
        return None
    return (
        f"warning: listening on {', '.join(exposed)} beyond loopback without --secure: anyone on "
        f"that network can read and drive the robot (make identities with `odos certs DIR`, "
        f"then --secure DIR; on a laptop listen on tcp/127.0.0.1:7447)"
    )


def port_in_use(endpoint: str) -> bool:
    """Whether something already accepts connections at a tcp/tls endpoint."""
    addr = endpoint_address(endpoint)
    if addr is None:
        return False
    try:
        with socket.create_connection(addr, timeout=0.2):
            return True
    except OSError:
        return False


def tls_refusal_hint(endpoints: Iterable[str]) -> str:
    """Why a session could not open, when a TLS endpoint accepts connections but Zenoh said
    "Unable to connect": the TLS handshake failed; else ''. (A monitor.json5 of another
    `odos certs` folder was told to start a router that was running.)"""
    for endpoint in endpoints:
        if endpoint.startswith("tls/") and port_in_use(endpoint):
            return (
                f"a router listens at {endpoint} but the TLS handshake failed: its certificate "
                f"and this identity's are not of one CA (another `odos certs` folder?)"
            )
    return ""


#: Where this process's odos, services and schemas come from (a checkout, or site-packages).
CODE_ROOT = str(Path(__file__).resolve().parents[2])

#: ServiceGroup puts its pid here; a child that finds it asks the kernel for SIGTERM when that
#: parent dies (see die_with_parent).
PARENT_ENV = "ODOS_PARENT_PID"

#: A warm spare (ServiceGroup.keep_spare) finds this set: it starts, imports and checks its
#: configuration like any process, then waits for a line on its stdin before it opens its session
#: (``standby_until_told``). A router restarted from a cold start takes one Python start, 2-5 s
#: on a loaded 2-core machine; a spare told to go listens within a few tens of ms.
STANDBY_ENV = "ODOS_STANDBY"


def standby_until_told() -> bool:
    """In a process started as a warm spare: wait until the group promotes it (a line on stdin);
    False when the group went away first (stdin closed: the caller exits). True at once in a
    process that is no spare."""
    if os.environ.get(STANDBY_ENV) != "1":
        return True
    die_with_parent()  # a spare of a killed odos up goes with it
    return sys.stdin.readline() != ""


def die_with_parent() -> None:
    """In a child of a ServiceGroup: SIGTERM when the parent dies (PR_SET_PDEATHSIG), so even a
    killed `odos up` leaves no process behind. Set by the child itself after exec, not in a
    preexec_fn: forking a process whose Zenoh threads hold locks and running Python in the fork
    before exec can deadlock. A parent already gone by then makes the child exit at once."""
    parent = os.environ.get(PARENT_ENV, "")
    if not parent.isdigit():
        return
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(parent):
        os._exit(0)


def _promote(spare: subprocess.Popen) -> bool:
    """Tell a waiting spare to go (see standby_until_told); False if it is gone."""
    if spare.poll() is not None:
        return False
    try:
        spare.stdin.write(b"go\n")
        spare.stdin.close()
    except OSError:
        return False
    return True


#: What a service's start imports: odos, its heavy dependencies and each service's module. A
#: group's fork server imports them once (a cold start costs 0.3-0.45 CPU-s each here).
SERVICE_MODULES = (
    "odos",
    "numpy",
    "msgspec",
    "zenoh",
    *(f"services.{s.name}.service" for s in (ROUTER, *SERVICES, CONTAINER)),
)


class ServiceGroup:
    """Processes started together and stopped together (a context manager)."""

    def __init__(
        self,
        log_dir: str | Path,
        env: Mapping[str, str] | None = None,
        cwd: str | Path | None = None,
        clean_env: bool = False,
        fork_server: ForkServer | None = None,
        fork_services: bool = False,
    ):
        """``env`` is added to the environment; ``clean_env`` first drops the ODOS_* variables
        of this process but the log level (tests, benchmarks and ``odos up``'s children take
        their settings from what they are given, never from a stray variable). With a
        ``fork_server``, a ``-m MODULE`` child is forked from it (a start of a few ms instead of
        a Python start: see odos.runtime.forkserver); any other command starts cold.
        ``fork_services``: the group starts a fork server of its own (SERVICE_MODULES, the
        group's environment), closed by ``stop`` after the processes; where it cannot start,
        ``fork_note`` says why and every process starts cold. Its children die with it (a
        parent death signal): killed, they are restarted as any killed process, cold."""
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        base = {
            k: v
            for k, v in os.environ.items()
            if not (clean_env and k.startswith("ODOS_") and k != "ODOS_LOG_LEVEL")
        }
        self.env = {**base, **(env or {})}
        if cwd is None:
            self.env["PYTHONPATH"] = os.pathsep.join(
                p for p in (CODE_ROOT, self.env.get("PYTHONPATH", "")) if p
            )
        self.cwd = cwd
        self.fork_server = fork_server
        self._own_fork_server = False
        self.fork_note = ""
        if fork_services and fork_server is None:
            try:
                self.fork_server = ForkServer(SERVICE_MODULES, env=self.env, cwd=cwd)
                self._own_fork_server = True
            except ForkServerError as exc:
                self.fork_note = str(exc)
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.forced: list[subprocess.Popen] = []  # stop(): the children it had to SIGKILL
        self.logs: dict[int, Path] = {}
        self._specs: dict[int, tuple[str, list[str], Mapping[str, str] | None, str]] = {}
        self._started = itertools.count()
        self._lock = threading.Lock()
        #: pid of a running process -> its warm spare, started and waiting (keep_spare)
        self.spares: dict[int, subprocess.Popen] = {}

    def __enter__(self) -> ServiceGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- starting ---------------------------------------------------------------------------

    def start(
        self,
        name: str,
        args: list[str],
        env: Mapping[str, str] | None = None,
        child: str = "",
    ) -> subprocess.Popen:
        """``python ARGS`` with its output in ``<log_dir>/<name>-<n>.log``. ``child`` names this
        one among several processes of one service (a fleet's localisation processes), kept
        across respawns (see child); default: the name."""
        with self._lock:
            proc = self._launch(name, args, env)
            self.procs.append((name, proc))
            self._specs[proc.pid] = (name, list(args), env, child or name)
        return proc

    def _launch(self, name: str, args: list[str], env, standby: bool = False):
        log = self.log_dir / f"{name}-{next(self._started)}.log"
        extra = {STANDBY_ENV: "1"} if standby else {}
        # in the user's own directory (cwd None) nothing there may shadow odos (a checkout
        # named odos beside them made every child import that folder): -P, and the code this
        # process runs first on the path; a given cwd (a tree, the tests' root) is imported
        # from, as before
        safe = ["-P"] if self.cwd is None else []
        full_env = {**self.env, **(env or {}), **extra}
        stdin = subprocess.PIPE if standby else subprocess.DEVNULL
        with open(log, "wb") as fh:
            proc = self._forked(args, full_env, stdin, fh)
            if proc is None:
                proc = subprocess.Popen(
                    [sys.executable, *safe, *args],
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    stdin=stdin,
                    cwd=self.cwd,
                    env={**full_env, PARENT_ENV: str(os.getpid())},
                    # its own session (a Ctrl-C to the terminal reaches odos up alone, which
                    # stops the children in order); no preexec_fn: see die_with_parent
                    start_new_session=True,
                )
        self.logs[proc.pid] = log
        return proc

    def _forked(self, args: list[str], env: dict, stdin, log) -> ForkedProcess | None:
        """``python -m MODULE ...`` forked from the group's fork server; None for a cold start:
        no server, a script, what a Python start reads differently (PYTHONPATH), or a server
        gone."""
        forks = self.fork_server
        if forks is None or args[:1] != ["-m"] or len(args) < 2 or not forks.fits(env):
            return None
        try:
            return forks.start(
                args[1],
                args[2:],
                env={**env, PARENT_ENV: str(forks.pid)},  # the server is its parent
                cwd=self.cwd,
                stdin=stdin,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                module_path=None if self.cwd is None else str(Path(self.cwd).resolve()),
            )
        except ForkServerError:
            return None

    def keep_spare(self, proc: subprocess.Popen) -> subprocess.Popen:
        """Start a warm spare of ``proc`` (same command and environment, waiting: see
        STANDBY_ENV): when ``proc`` dies, respawn promotes the spare instead of a cold start,
        and starts the next spare. For the router, which every service waits for."""
        name, args, env, _ = self._specs[proc.pid]
        with self._lock:
            spare = self._launch(name, args, env, standby=True)
            self.spares[proc.pid] = spare
        return spare

    def renew_spares(self) -> list[str]:
        """Start a new warm spare for each one that died waiting (killed from outside, the OOM
        killer): without it the next death of its process was a cold start. Returns the names
        of the processes whose spare was renewed."""
        renewed = []
        for pid, spare in list(self.spares.items()):
            if spare.poll() is None:
                continue
            proc = next((p for _, p in self.procs if p.pid == pid), None)
            if proc is None or proc.poll() is not None:
                continue  # its process died too: respawn promotes nothing and starts a spare
            terminate([spare])
            self.keep_spare(proc)
            renewed.append(self._specs[pid][0])
        return renewed

    def child(self, proc: subprocess.Popen) -> str:
        """Which child ``proc`` is (the same for every respawn of it): its own health file and
        its own death count in Respawner."""
        return self._specs[proc.pid][3]

    def respawn(self, proc: subprocess.Popen) -> subprocess.Popen:
        """Start a dead process again, with the same command and environment, in its place."""
        name, args, env, child = self._specs[proc.pid]
        had_spare = proc.pid in self.spares
        spare = self.spares.pop(proc.pid, None)
        if spare is not None and not _promote(spare):
            terminate([spare])  # it died, or cannot be told: a cold start instead
            spare = None
        if spare is None:
            new = self.start(name, args, env=env, child=child)
        else:
            new = spare
            with self._lock:
                self.procs.append((name, new))
                self._specs[new.pid] = (name, list(args), env, child)
        with self._lock:
            self.procs = [(n, p) for n, p in self.procs if p is not proc]
        if had_spare:
            self.keep_spare(new)
        return new

    def start_service(
        self, service: str, *args: str, env: Mapping[str, str] | None = None, child: str = ""
    ) -> subprocess.Popen:
        return self.start(service, ["-m", f"services.{service}", *args], env=env, child=child)

    def start_router(self, endpoint: str, *args: str, timeout: float = 15.0) -> subprocess.Popen:
        """A router listening on ``endpoint``; returns once the port accepts connections."""
        proc = self.start_service("router", "-l", endpoint, *args)
        self.wait_for_port(endpoint, proc, timeout)
        return proc

    # --- waiting ----------------------------------------------------------------------------

    def wait_for_port(self, endpoint: str, proc: subprocess.Popen, timeout: float = 15.0) -> None:
        addr = endpoint_address(endpoint)
        deadline = time.monotonic() + timeout
        while addr and time.monotonic() < deadline:
            if proc.poll() is not None:
                raise ProcessGroupError(
                    f"the router exited with code {proc.returncode} before listening on "
                    f"{endpoint}:\n{self.tail(proc)}"
                )
            if port_in_use(endpoint):
                return
            time.sleep(0.05)
        if addr:
            raise ProcessGroupError(f"nothing listens on {endpoint} after {timeout:.0f} s")

    def wait_alive(
        self,
        session: zenoh.Session,
        ns: str,
        services: Iterable[str],
        timeout: float = 30.0,
        count: int = 1,
        stop: threading.Event | None = None,
    ) -> None:
        """Until every service has ``count`` liveliness tokens in ``ns``; raises when one of the
        group's processes dies first or the time runs out."""
        wanted = set(services)
        deadline = time.monotonic() + timeout
        while wanted and not (stop is not None and stop.is_set()):
            self.check_running()
            seen: dict[str, int] = {}
            for _, service, _ in alive(session, ns):
                seen[service] = seen.get(service, 0) + 1
            wanted = {s for s in wanted if seen.get(s, 0) < count}
            if not wanted:
                return
            if time.monotonic() > deadline:
                raise ProcessGroupError(
                    f"no liveliness from {', '.join(sorted(wanted))} within {timeout:.0f} s; "
                    f"see the logs in {self.log_dir}"
                )
            time.sleep(0.1)

    def ended(self) -> list[tuple[str, subprocess.Popen]]:
        """The children that have ended, each its own process (a fleet's localisation
        processes share a name)."""
        return [(n, p) for n, p in self.procs if p.poll() is not None]

    def check_running(self) -> None:
        for name, proc in self.procs:
            if proc.poll() is not None:
                raise ProcessGroupError(
                    f"{name} exited with code {proc.returncode}:\n{self.tail(proc)}"
                )

    # --- logs and stopping ------------------------------------------------------------------

    def log(self, proc: subprocess.Popen) -> str:
        path = self.logs.get(proc.pid)
        return path.read_text(errors="replace") if path and path.exists() else ""

    def tail(self, proc: subprocess.Popen, lines: int = 8) -> str:
        return "\n".join(self.log(proc).splitlines()[-lines:])

    def stop(self, timeout: float = 10.0) -> None:
        """The spares, the services (newest first), then the routers. ``self.forced``: the
        processes that had to be SIGKILLed after ``timeout``."""
        terminate(list(self.spares.values()), timeout=timeout)
        forced = terminate([p for (n, p) in reversed(self.procs) if n != "router"], timeout)
        forced += terminate([p for (n, p) in reversed(self.procs) if n == "router"], timeout)
        self.forced = forced
        if self._own_fork_server:
            self.fork_server.close()


#: exit codes of a process killed from outside (Popen: minus the signal)
KILLED_FROM_OUTSIDE = {-signal.SIGKILL, -signal.SIGTERM, -signal.SIGINT, -signal.SIGHUP}


class Respawner:
    """ROS 2 launch's respawn, with backoff, and a watchdog for hung processes.

    A process killed from outside (SIGKILL, SIGTERM, SIGINT, SIGHUP: kill -9, the watchdog
    below, the OOM killer) or that ran at least ``CRASH_LOOP_S`` before it died is started
    again at once: it is no crash loop, and a router that must come back within seconds cannot
    wait for a backoff grown by earlier kills. One that exits or crashes (a segfault) sooner is
    started again after 0.1 s, 0.2 s, 0.4 s, ... (at most ``max_delay_s``); one that died
    ``max_restarts`` times within ``window_s``, or exited with code 2 (invalid configuration:
    it would only die again), is given up on, and ``check`` raises ProcessGroupError. Names
    in ``keep_trying`` (the router: every service needs it) are never given up on while they
    can be started, and wait at most ``keep_trying_delay_s``.

    Deaths are counted per child (ServiceGroup.child: a fleet's localisation processes each
    their own), never summed over the processes of one service.

    Kills from outside (and a clean exit 0, a service's own way out of a SIGTERM) are never
    counted towards giving up, as ROS 2 launch's respawn never gives up.

    ``health`` maps a child to the health file its process rewrites every second (see
    Node.health_path): a process whose file, once written by it, has not changed for
    ``hung_after_s`` (the monotonic clock) stopped answering (SIGSTOP, a stuck handler, a dead
    lock); it is killed (``on_hung`` says so first) and restarted like one that died."""

    def __init__(
        self,
        group: ServiceGroup,
        max_restarts: int = 5,
        window_s: float = 60.0,
        max_delay_s: float = 5.0,
        on_restart=None,
        health: Mapping[str, str] | None = None,
        hung_after_s: float = 4.0,
        on_hung=None,
        keep_trying: Iterable[str] = (),
        keep_trying_delay_s: float = 0.5,
        on_spare_renewed=None,
    ):
        self.group = group
        self.on_spare_renewed = on_spare_renewed
        self.max_restarts, self.window_s, self.max_delay_s = max_restarts, window_s, max_delay_s
        self.deaths: dict[str, list[float]] = {}
        self.due: dict[int, float] = {}  # pid of a dead process -> when to start it again
        self.on_restart = on_restart
        self.health = dict(health or {})
        self.hung_after_s = hung_after_s
        self.on_hung = on_hung
        self.keep_trying = set(keep_trying)
        self.keep_trying_delay_s = keep_trying_delay_s
        #: pid -> (its health file's mtime last seen, None: no file; the monotonic time it
        #: last changed; whether this process wrote it)
        self._health_seen: dict[int, tuple[float | None, float, bool]] = {}
        self._born: dict[int, float] = {}  # pid -> monotonic time its process was first seen

    #: s: a process that exits by itself sooner after its start is in a crash loop (backoff)
    CRASH_LOOP_S = 10.0

    def check(self) -> None:
        now = time.monotonic()
        for name in self.group.renew_spares():
            if self.on_spare_renewed is not None:
                self.on_spare_renewed(name)
        for name, proc in list(self.group.procs):
            code = proc.poll()
            born = self._born.setdefault(proc.pid, now)
            if code is None:
                self._watch(self.group.child(proc), proc)
                continue
            child = self.group.child(proc)
            if proc.pid not in self.due:
                # killed from outside (kill -9, the watchdog, the OOM killer, a stop) is no
                # crash, and is never counted towards giving up (ROS 2 launch's respawn never
                # gives up); a segfault or an abort soon after the start is
                killed = code in KILLED_FROM_OUTSIDE
                # a service stopped by SIGTERM exits 0 through its own handler: not counted
                # either, but one that exits 0 soon after its start waits 1 s (no hot loop)
                counted = not killed and code != 0
                recent = [t for t in self.deaths.get(child, []) if now - t < self.window_s]
                if counted:
                    recent.append(now)
                self.deaths[child] = recent
                if code == 2 or (len(recent) > self.max_restarts and name not in self.keep_trying):
                    why = (
                        "invalid configuration, or another instance of it in its namespace"
                        if code == 2
                        else f"{len(recent)} deaths in {self.window_s:.0f} s"
                    )
                    raise ProcessGroupError(
                        f"{child} exited with code {code} ({why}); giving up:"
                        f"\n{self.group.tail(proc)}"
                    )
                cap = self.keep_trying_delay_s if name in self.keep_trying else self.max_delay_s
                crash_loop = not killed and now - born < self.CRASH_LOOP_S
                backoff = min(cap, 0.1 * 2 ** (len(recent) - 1)) if counted else min(cap, 1.0)
                delay = backoff if crash_loop else 0.0
                self.due[proc.pid] = now + delay
            if now >= self.due[proc.pid]:
                del self.due[proc.pid]
                self._health_seen.pop(proc.pid, None)
                self._born.pop(proc.pid, None)
                if self.health.get(child):  # a killed process leaves its file behind
                    with contextlib.suppress(OSError):
                        os.remove(self.health[child])
                new = self.group.respawn(proc)
                self._born[new.pid] = time.monotonic()
                if self.on_restart is not None:
                    self.on_restart(child, code, new)

    def _watch(self, child: str, proc) -> None:
        """Kill a running process whose health file stopped being rewritten: its mtime has not
        changed for hung_after_s of this process's monotonic time. Never the wall clock
        against the file's time: an NTP step of +30 s made every child look hung at once, a
        step back hid a stopped one for an hour."""
        path = self.health.get(child)
        if not path:
            return
        now = time.monotonic()
        try:
            written: float | None = os.stat(path).st_mtime
        except OSError:
            written = None  # not written yet (starting), or removed
        seen = self._health_seen.get(proc.pid)
        if seen is None:  # first look: a file already there is an earlier process's
            self._health_seen[proc.pid] = (written, now, False)
            return
        last, changed_at, ours = seen
        if written != last:
            self._health_seen[proc.pid] = (written, now, written is not None)
            return
        age = now - changed_at
        if not ours or written is None or age <= self.hung_after_s:
            return
        if self.on_hung is not None:
            self.on_hung(child, age)
        with contextlib.suppress(OSError):
            os.remove(path)  # the new process writes its own; this one's would look hung
        proc.kill()  # SIGKILL works on a stopped process too
        proc.wait()
