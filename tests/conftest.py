"""Fixtures that start real parts: a Zenoh router on a free loopback port and the services as
subprocesses. Multicast scouting is off everywhere (the services' default, and set here for the
test clients); every test that talks to Zenoh runs under pytest-timeout."""

from __future__ import annotations

import os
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

from services.runtime import alive, open_session, terminate
from services.runtime.parameters import ZenohParameters

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
MRCLAM = SHARED / "datasets" / "mrclam7"
SERVICES = ("encoder_bridge", "localisation", "tf_tree", "joint_states")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, proc: subprocess.Popen, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listens on {port}")


class Processes:
    """Started subprocesses, stopped with SIGTERM (then SIGKILL) at teardown."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, args: list[str], name: str = "", env: dict | None = None) -> subprocess.Popen:
        name = name or args[0]
        log = open(self.tmp / f"{name}-{len(self.procs)}.log", "wb")
        full_env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
        full_env.update(env or {})
        proc = subprocess.Popen([sys.executable, *args], stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, cwd=ROOT, env=full_env)
        log.close()
        self.procs.append((name, proc))
        return proc

    def service(self, name: str, endpoint: str, *extra: str, env: dict | None = None):
        return self.start(["-m", f"services.{name}", "-e", endpoint, *extra], name=name, env=env)

    def log(self, proc: subprocess.Popen) -> str:
        for i, (name, p) in enumerate(self.procs):
            if p is proc:
                return (self.tmp / f"{name}-{i}.log").read_text(errors="replace")
        return ""

    def stop_all(self) -> None:
        terminate([p for _, p in reversed(self.procs)], timeout=10)


@pytest.fixture
def processes(tmp_path):
    procs = Processes(tmp_path)
    yield procs
    procs.stop_all()


def start_router(procs: Processes) -> str:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = procs.start(["-m", "services.router", "-l", endpoint], name="router")
    wait_port(port, proc)
    return endpoint


@pytest.fixture
def router(processes) -> str:
    return start_router(processes)


def client(endpoint: str) -> zenoh.Session:
    """A client session through the project's one session helper (multicast scouting off)."""
    return open_session(ZenohParameters(connect=[endpoint]), mode="client", listen=[])


class Recorder:
    """Subscribes to a key expression and keeps every sample: (arrival s, key, raw dict)."""

    def __init__(self, session: zenoh.Session, key: str):
        self.samples: dict[str, list] = defaultdict(list)
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        data = msgspec.msgpack.decode(sample.payload.to_bytes())
        with self.lock:
            self.samples[str(sample.key_expr)].append((time.monotonic(), data, str(sample.encoding)))

    def get(self, key: str) -> list:
        with self.lock:
            return list(self.samples.get(key, []))

    def wait(self, key: str, n: int, timeout: float = 15.0) -> list:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.get(key)
            if len(got) >= n:
                return got
            time.sleep(0.05)
        raise TimeoutError(f"{key}: {len(self.get(key))} of {n} samples in {timeout} s")

    def close(self) -> None:
        self.sub.undeclare()


def wait_alive(session: zenoh.Session, ns: str, services, timeout: float = 20.0) -> None:
    wanted = set(services)
    deadline = time.monotonic() + timeout
    while wanted and time.monotonic() < deadline:
        wanted -= {service for _, service, _ in alive(session, ns)}
        time.sleep(0.1)
    if wanted:
        raise TimeoutError(f"not alive: {wanted}")


def node_info(session: zenoh.Session, ns: str, service: str) -> dict:
    for r in session.get(f"odos/info/{ns}/{service}/*", timeout=3.0):
        if r.ok is not None:
            return msgspec.msgpack.decode(r.ok.payload.to_bytes())
    raise LookupError(f"no info from {service}")


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """Router + the four services (simulated Puzzlebot on its square) for a whole module."""
    procs = Processes(tmp_path_factory.mktemp("pipeline"))
    try:
        endpoint = start_router(procs)
        for name in SERVICES:
            procs.service(name, endpoint)
        session = client(endpoint)
        wait_alive(session, "puzzlebot", SERVICES)
        yield endpoint, session, procs
        session.close()
    finally:
        procs.stop_all()
