"""What the benchmarks share: processes on loopback, client sessions, percentiles, results."""

from __future__ import annotations

import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from odos.runtime import alive, open_session, terminate
from odos.config import ZenohParameters

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """A router on a free loopback port and service processes, all stopped on exit."""

    def __init__(self):
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.logs = Path(tempfile.mkdtemp(prefix="odos-bench-"))
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def __enter__(self):
        self.start("router", ["-m", "services.router", "-l", self.endpoint])
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    break
            except OSError:
                time.sleep(0.05)
        return self

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.logs / f"{name}-{len(self.procs)}.log", "wb")
        env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
        env["ODOS_LOG_LEVEL"] = "WARNING"
        p = subprocess.Popen([sys.executable, *args], stdout=log, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, cwd=ROOT, env=env)
        log.close()
        self.procs.append((name, p))
        return p

    def service(self, name: str, *extra: str) -> subprocess.Popen:
        return self.start(name, ["-m", f"services.{name}", "-e", self.endpoint, *extra])

    def __exit__(self, *exc):
        terminate([p for _, p in reversed(self.procs)], timeout=10)


def session(endpoint: str) -> zenoh.Session:
    """A client session through the project's one session helper."""
    return open_session(ZenohParameters(connect=[endpoint]), mode="client", listen=[])


def wait_alive(s: zenoh.Session, ns: str, service: str, count: int = 1, timeout=60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        n = len(alive(s, ns, service))
        if n >= count:
            return
        time.sleep(0.2)
    raise TimeoutError(f"{service} in {ns} not alive")


def percentiles(values_s) -> dict:
    a = np.asarray(values_s) * 1e6
    if a.size == 0:
        return {"n": 0, "p50_us": float("nan"), "p95_us": float("nan"), "p99_us": float("nan")}
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {"n": int(a.size), "p50_us": float(p50), "p95_us": float(p95), "p99_us": float(p99)}


def machine() -> dict:
    return {"python": platform.python_version(), "machine": platform.machine(),
            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "system": platform.system(), "zenoh": zenoh.__version__ if hasattr(zenoh, "__version__")
            else "1.x", "date": time.strftime("%Y-%m-%d")}


def save(name: str, result: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps({"machine": machine(), **result}, indent=2))
    return path


def table(rows: list[dict], columns: list[str]) -> str:
    widths = [max(len(c), *(len(_fmt(r.get(c))) for r in rows)) for c in columns]
    out = ["| " + " | ".join(c.ljust(w) for c, w in zip(columns, widths)) + " |",
           "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    for r in rows:
        out.append("| " + " | ".join(_fmt(r.get(c)).ljust(w) for c, w in zip(columns, widths))
                   + " |")
    return "\n".join(out)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:,.1f}" if abs(v) >= 10 else f"{v:.3f}"
    return "" if v is None else str(v)
