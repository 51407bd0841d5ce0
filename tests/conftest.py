"""Fixtures that start real parts: a Zenoh router on a free loopback port and the services as
subprocesses, through the library's one process-group helper (odos.runtime.ServiceGroup).
Multicast scouting is off everywhere (the services' default, and set here for the test
clients); every test that talks to Zenoh runs under pytest-timeout.

tests/unit/ needs no Zenoh; tests/system/ starts a router and processes."""

from __future__ import annotations

import atexit
import contextlib
import importlib
import json
import os
import pkgutil
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import msgspec
import pytest
import zenoh
from hypothesis import settings

from bench.common import up_child  # noqa: F401 (the tests' one lookup of odos up's children)
from odos.config import ZenohParameters
from odos.runtime import ForkedProcess, ForkServer, ServiceGroup, open_session
from schemas import SERVICE_NAMES

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
MRCLAM = SHARED / "datasets" / "mrclam7"
SERVICES = SERVICE_NAMES  # the one list (schemas.SERVICES)


# Property tests: no deadline (a shared machine's timing is no property of the code), and under
# `--hypothesis-profile=full` (make test-full) every test's full number of examples.
settings.register_profile("odos", deadline=None)
settings.register_profile("full", deadline=None)
settings.load_profile("odos")


def pytest_addoption(parser):
    parser.addoption(
        "--long",
        action="store_true",
        help="also run the tests marked long (soaks, repeated fault runs): `make bench` does",
    )
    parser.addoption(
        "--cpu-report",
        metavar="PATH",
        help="append one JSON line per test module to PATH: its CPU seconds (the pytest process "
        "plus every child it reaped: routers, services, CLI calls) and wall seconds; a figure "
        "that does not depend on the machine's load as wall time does (`python -m bench.suite_cpu "
        "PATH` sums it up)",
    )


def _module_of(item) -> str:
    return item.nodeid.split("::", 1)[0]


_cpu_start: dict[str, tuple[float, float, int]] = {}
_started = [0]  # processes this pytest process started (under --cpu-report)


def pytest_configure(config):
    if config.getoption("--cpu-report"):
        popen_init = subprocess.Popen.__init__

        def counted(self, *args, **kwargs):
            _started[0] += 1
            popen_init(self, *args, **kwargs)

        subprocess.Popen.__init__ = counted
        fork_start = ForkServer.start

        def forked(self, *args, **kwargs):
            _started[0] += 1
            return fork_start(self, *args, **kwargs)

        ForkServer.start = forked


def _fork_server_cpu() -> float:
    """CPU seconds of the fork server and the children it reaped (the processes it forked are
    its children, not this process's)."""
    import psutil

    if not _fork_server:
        return 0.0
    t = psutil.Process(_fork_server[0].pid).cpu_times()
    return t.user + t.system + t.children_user + t.children_system


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Under --cpu-report: a module's CPU from its first test's setup to its last test's teardown
    (which closes its module-scoped routers and services, so their CPU is reaped by then)."""
    path = item.config.getoption("--cpu-report")
    if not path:
        yield
        return
    module = _module_of(item)
    if module not in _cpu_start:
        t = os.times()
        cpu = t.user + t.system + t.children_user + t.children_system + _fork_server_cpu()
        _cpu_start[module] = (cpu, t.elapsed, _started[0])
    yield
    if nextitem is None or _module_of(nextitem) != module:
        t = os.times()
        cpu0, wall0, started0 = _cpu_start[module]
        cpu = t.user + t.system + t.children_user + t.children_system + _fork_server_cpu() - cpu0
        line = {
            "module": module,
            "cpu_s": round(cpu, 2),
            "wall_s": round(t.elapsed - wall0, 2),
            "processes": _started[0] - started0,  # started by the tests themselves
        }
        with open(path, "a") as out:
            out.write(json.dumps(line) + "\n")


def pytest_collection_modifyitems(config, items):
    """A test marked ``long`` (a repeated fault run, a soak) runs under --long (`make bench`);
    `make test` lists it as skipped with that reason, so it is never silently lost."""
    # the slowest modules first, then the other system modules, then the unit ones: a long
    # module started last is the tail a worker runs alone while the others idle (the order is
    # the same on every xdist worker: it is stable)
    items.sort(key=_start_order)
    if config.getoption("--long"):
        return
    skip = pytest.mark.skip(reason="a long fault run: `make bench` runs it (pytest --long)")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)


#: The modules costing the most CPU seconds, the slowest first (`pytest --cpu-report`, one module
#: after the other, 2026-12-17: 35 s down to 15 s each); `make test` starts them first.
SLOWEST_MODULES = (
    "tests/system/test_tools.py",
    "tests/unit/test_gyro_fusion.py",
    "tests/system/test_security_tools.py",
    "tests/system/test_cli_ros_names.py",
    "tests/system/test_identity.py",
    "tests/system/test_up.py",
    "tests/system/test_deploy.py",
    "tests/system/test_web_view.py",
    "tests/system/test_threads.py",
    "tests/system/test_imu.py",
    "tests/system/test_hung_and_restored.py",
    "tests/system/test_faults.py",
    "tests/system/test_calibration_live.py",
)


def _start_order(item) -> tuple[int, int]:
    module = _module_of(item)
    if module in SLOWEST_MODULES:
        return (0, SLOWEST_MODULES.index(module))
    return (1 if "tests/system/" in module else 2, 0)


def examples(full: int) -> int:
    """How many examples a property test runs: ``full`` under --hypothesis-profile=full, a fifth
    of it (at least 10) in `make test`."""
    return full if settings.default is settings.get_profile("full") else max(10, full // 5)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: The simulated Puzzlebot's wheel and gyro rates in the tests' stacks (started by
#: :func:`service_group` or ``odos up`` through :func:`odos_popen`/:func:`odos_cli`). A stack at
#: the 100 Hz default burns about a third of a core while its tests wait for other facts (a CLI
#: call, a restart), and `make test` runs up to four at once on two cores (issue 21). A test that
#: checks a rate reads it from here; one whose point is the 100 Hz default passes
#: ``-p encoder_bridge.rate_hz=100`` (flags beat the environment).
SIM_RATE_HZ = 50.0
SIM_ENV = {
    "ODOS_ENCODER_BRIDGE_RATE_HZ": f"{SIM_RATE_HZ:g}",
    "ODOS_ENCODER_BRIDGE_IMU_RATE_HZ": f"{SIM_RATE_HZ:g}",
}


def _preloaded_modules() -> list[str]:
    """What the tests' fork server imports once: odos first (its OPENBLAS_NUM_THREADS=1 before
    numpy), the heavy dependencies and every module of odos, schemas and the services that
    imports here (but the ``__main__`` ones, which are what a start runs)."""
    names = ["odos", "numpy", "msgspec", "zenoh"]
    for package in ("schemas", "odos", "services"):
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            if info.name.endswith("__main__"):
                continue
            try:  # an optional extra missing (cryptography without [secure]): not preloaded
                importlib.import_module(info.name)
            except ImportError:
                continue
            names.append(info.name)
    return names


_fork_server: list[ForkServer] = []
_fork_server_lock = threading.Lock()


def fork_server() -> ForkServer:
    """This pytest process's fork server (odos.runtime.forkserver), started on first use and
    again if it died: every service and CLI call of the tests is a process of its own, forked
    from an interpreter that imported this checkout's odos once, instead of a Python start each
    (~600 starts, 0.2-0.5 CPU-s each on this machine). ``odos up``'s own children come from
    its own fork server, as a user's do; a call whose environment a start would read otherwise
    (ForkServer.fits) starts cold. Its environment is the tests' with no ODOS_* variable."""
    with _fork_server_lock:
        if _fork_server and _fork_server[0].alive():
            return _fork_server[0]
        if _fork_server:
            _fork_server.pop().close()
        env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
        forks = ForkServer(_preloaded_modules(), env=env, module_path=ROOT)
        elsewhere = [
            file
            for name, file in forks.modules.items()
            if name.split(".")[0] in ("odos", "schemas", "services")
            and not file.startswith(str(ROOT))
        ]
        if elsewhere:  # another checkout on the path: its code would be what the tests run
            forks.close()
            raise RuntimeError(f"the fork server imported odos from elsewhere: {elsewhere[:3]}")
        _fork_server.append(forks)
        atexit.register(forks.close)
        return forks


def service_group(tmp: Path, cold: bool = False) -> ServiceGroup:
    """A group whose processes run from the checkout with no ODOS_* variable of the caller's
    (but the tests' simulator rates, :data:`SIM_ENV`), forked from :func:`fork_server`;
    ``cold``: each a Python start of its own (a test of what a start does: a sitecustomize)."""
    forks = None if cold else fork_server()
    return ServiceGroup(tmp, cwd=ROOT, clean_env=True, env=SIM_ENV, fork_server=forks)


@pytest.fixture
def processes(tmp_path):
    with service_group(tmp_path) as group:
        yield group


def start_router(group: ServiceGroup, *args: str) -> str:
    """A router on a free loopback port; returns its endpoint once it accepts connections."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    group.start_router(endpoint, *args)
    return endpoint


@contextlib.contextmanager
def replay_stack(tmp: Path, log: Path, *bridge_args: str, loc_args: tuple[str, ...] = ()):
    """A router, localisation and encoder_bridge replaying the wheel ``log`` live
    (``bridge_args``, ``loc_args``: more flags for the bridge and localisation); yields (a
    client session, a Recorder of puzzlebot/odom made before any sample flows)."""
    group = service_group(tmp)
    endpoint = start_router(group)
    with group, client(endpoint) as peer:
        odom = Recorder(peer, "puzzlebot/odom")
        group.start_service("localisation", "-e", endpoint, *loc_args)
        group.start_service(
            "encoder_bridge", "-e", endpoint, "-p", "encoder_bridge.source=replay",
            "-p", f"encoder_bridge.replay_file={log}", *bridge_args,
        )  # fmt: skip
        yield peer, odom


@pytest.fixture
def router(processes) -> str:
    return start_router(processes)


def client(endpoint: str) -> zenoh.Session:
    """A client session through the project's one session helper (multicast scouting off)."""
    return open_session(ZenohParameters(connect=[endpoint]), mode="client", listen=[])


def cli_env(
    env: dict | None = None, unset: tuple[str, ...] = (), args: tuple[str, ...] = ()
) -> dict[str, str]:
    """The environment of a CLI call in the tests: the caller's without any ODOS_* variable (a
    developer's own settings never leak into a test), without ``unset``, plus ``env``; for
    ``odos up`` (``args``), the tests' simulator rates first (:data:`SIM_ENV`)."""
    full = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_") and k not in unset}
    if args[:1] == ("up",):
        full.update({k: v for k, v in SIM_ENV.items() if k not in unset})
    full.update(env or {})
    return full


def odos_cli(
    *args: str,
    timeout: float = 60,
    input: str | None = None,
    env: dict | None = None,
    unset: tuple[str, ...] = (),
    cwd: Path | None = None,
    cold: bool = False,
) -> subprocess.CompletedProcess:
    """The one CLI runner of the tests: ``odos ARGS`` as a user runs it (text, captured); in
    ``cwd``, as the installed ``odos`` command runs there (nothing in that folder imported).
    Forked from :func:`fork_server`; ``cold``: a Python start of its own."""
    forks = fork_server()
    if cold or not forks.fits(cli_env(env, unset, args)):
        return subprocess.run(
            [sys.executable, *(["-P"] if cwd else []), "-m", "odos.cli", *args],
            cwd=cwd or ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
            input=input,
            env=cli_env(env, unset, args),
        )
    proc = forks.start(
        "odos.cli",
        args,
        env=cli_env(env, unset, args),
        cwd=cwd or ROOT,
        module_path=None if cwd else str(ROOT),
        stdin=subprocess.PIPE if input is not None else subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        out, err = proc.communicate(input, timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise
    return subprocess.CompletedProcess(["odos", *args], proc.returncode, out, err)


def odos_popen(*args: str, env: dict | None = None, **kwargs) -> ForkedProcess | subprocess.Popen:
    """``odos ARGS`` in the background (a long-running command: up, view, topic hz), with the
    same clean environment as :func:`odos_cli`, forked as it is; ``kwargs`` as Popen's (pipes,
    text)."""
    full = cli_env(env, args=args)
    if not fork_server().fits(full):
        return subprocess.Popen(
            [sys.executable, "-m", "odos.cli", *args], cwd=ROOT, env=full, **kwargs
        )
    return fork_server().start(
        "odos.cli", args, env=full, cwd=ROOT, module_path=str(ROOT), **kwargs
    )


def process_gone(proc) -> bool:
    """Whether a psutil.Process has ended (gone, or a zombie its parent has not reaped)."""
    import psutil

    try:
        return not proc.is_running() or proc.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def wait_for(condition, timeout: float = 15.0, what: str = "the condition", every: float = 0.02):
    """Poll ``condition()`` until it returns something true, and return that: the one way the
    tests wait for a fact (a counter, a message count, a file), never for a fixed time. On
    timeout, a TimeoutError saying what was awaited and what was last seen."""
    deadline = time.monotonic() + timeout
    last = None
    while True:
        last = condition()
        if last:
            return last
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what}: not within {timeout} s (last seen: {last!r})")
        time.sleep(every)


def wait_counters(session, ns: str, service: str, done, timeout: float = 15.0) -> dict:
    """A service's counters (its info queryable) once ``done(counters)`` holds."""
    seen: dict = {}

    def check():
        try:
            seen.update(node_info(session, ns, service)["counters"])
        except LookupError:
            return None
        return dict(seen) if done(seen) else None

    try:
        return wait_for(check, timeout, f"{service}'s counters", every=0.05)
    except TimeoutError as exc:
        raise TimeoutError(f"{exc}; counters: {seen}") from None


class Recorder:
    """The one listener of the tests: subscribes to a key expression and keeps every sample.

    Per key (:meth:`get`, :meth:`wait`): (arrival s, data, encoding). Over every key, in arrival
    order (:attr:`items`, :meth:`wait_all`): data. ``data`` is the decoded MessagePack, or with
    ``decode=False`` (CDR from a ROS peer) the pair (payload bytes, attachment bytes or None)."""

    def __init__(self, session: zenoh.Session, key: str, decode: bool = True):
        self.samples: dict[str, list] = defaultdict(list)
        self.items: list = []
        self.decode = decode
        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        payload = sample.payload.to_bytes()
        if self.decode:
            data = msgspec.msgpack.decode(payload)
        else:
            att = sample.attachment
            data = (payload, att.to_bytes() if att is not None else None)
        with self.lock:
            self.samples[str(sample.key_expr)].append(
                (time.monotonic(), data, str(sample.encoding))
            )
            self.items.append(data)
            self.changed.notify_all()

    def wait_all(self, n: int, timeout: float = 15.0) -> list:
        """Until ``n`` samples have arrived on any key of the expression; their data."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while len(self.items) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{len(self.items)} of {n} samples in {timeout} s")
                self.changed.wait(left)
            return list(self.items)

    def get(self, key: str) -> list:
        with self.lock:
            return list(self.samples.get(key, []))

    def wait(self, key: str, n: int, timeout: float = 15.0) -> list:
        """Until ``n`` samples of ``key`` have arrived (a condition, not a sleep)."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while len(self.samples.get(key, [])) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(
                        f"{key}: {len(self.samples.get(key, []))} of {n} samples in {timeout} s"
                    )
                self.changed.wait(left)
            return list(self.samples[key])

    def close(self) -> None:
        self.sub.undeclare()


def wait_routed(endpoint: str, key: str, timeout: float = 10.0) -> None:
    """Until the router routes ``key`` to a subscriber: a publisher in a fresh session (so no
    local subscriber counts) sees a match. Replaces a sleep after declaring a subscriber."""
    with client(endpoint) as probe:
        pub = probe.declare_publisher(key)
        deadline = time.monotonic() + timeout
        while not pub.matching_status.matching:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no subscriber on {key} reached the router in {timeout} s")
            time.sleep(0.02)
        pub.undeclare()


def wait_alive(
    group: ServiceGroup, session: zenoh.Session, ns: str, services, timeout: float = 20.0
) -> None:
    group.wait_alive(session, ns, services, timeout)


def node_info(session: zenoh.Session, ns: str, service: str) -> dict:
    for r in session.get(f"odos/info/{ns}/{service}/*", timeout=3.0):
        if r.ok is not None:
            return msgspec.msgpack.decode(r.ok.payload.to_bytes())
    raise LookupError(f"no info from {service}")


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """Router + the four services (simulated Puzzlebot on its square) for a whole module."""
    with service_group(tmp_path_factory.mktemp("pipeline")) as group:
        endpoint = start_router(group)
        for name in SERVICES:
            group.start_service(name, "-e", endpoint)
        session = client(endpoint)
        group.wait_alive(session, "puzzlebot", SERVICES)
        yield endpoint, session, group
        session.close()
