"""What the benchmarks share: processes on loopback, client sessions, percentiles, results."""

from __future__ import annotations

import json
import os
import platform
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from odos.config import ZenohParameters
from odos.runtime import ServiceGroup, open_session

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster(ServiceGroup):
    """A router on a free loopback port and service processes, all stopped on exit: the
    library's ServiceGroup with the benchmarks' defaults (quiet logs, no inherited ODOS_*)."""

    def __init__(self):
        super().__init__(
            tempfile.mkdtemp(prefix="odos-bench-"),
            env={"ODOS_LOG_LEVEL": "WARNING"},
            cwd=ROOT,
            clean_env=True,
        )
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"

    def __enter__(self):
        self.start_router(self.endpoint)
        return self

    def service(self, name: str, *extra: str):
        return self.start_service(name, "-e", self.endpoint, *extra)

    def null_relay(self, source: str = "bench/relay_in", target: str = "bench/relay_out"):
        """The baseline: a Python process that only republishes ``source`` on ``target``."""
        return self.start(
            "null_relay",
            ["-m", "bench.null_relay", "-e", self.endpoint, "--from", source, "--to", target],
        )


def session(endpoint: str) -> zenoh.Session:
    """A client session through the project's one session helper."""
    return open_session(ZenohParameters(connect=[endpoint]), mode="client", listen=[])


def percentiles(values_s) -> dict:
    a = np.asarray(values_s) * 1e6
    if a.size == 0:
        return {"n": 0, "p50_us": float("nan"), "p95_us": float("nan"), "p99_us": float("nan")}
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {"n": int(a.size), "p50_us": float(p50), "p95_us": float(p95), "p99_us": float(p99)}


def machine() -> dict:
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "system": platform.system(),
        "zenoh": zenoh.__version__ if hasattr(zenoh, "__version__") else "1.x",
        "date": time.strftime("%Y-%m-%d"),
    }


def save(name: str, result: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps({"machine": machine(), **result}, indent=2))
    return path


def table(rows: list[dict], columns: list[str]) -> str:
    widths = [max(len(c), *(len(_fmt(r.get(c))) for r in rows)) for c in columns]
    out = [
        "| " + " | ".join(c.ljust(w) for c, w in zip(columns, widths, strict=False)) + " |",
        "|" + "|".join("-" * (w + 2) for w in widths) + "|",
    ]
    for r in rows:
        out.append(
            "| "
            + " | ".join(_fmt(r.get(c)).ljust(w) for c, w in zip(columns, widths, strict=False))
            + " |"
        )
    return "\n".join(out)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:,.1f}" if abs(v) >= 10 else f"{v:.3f}"
    return "" if v is None else str(v)


def sample_args(argv, doc: str, default: int):
    """The --samples flag of the latency benchmarks."""
    import argparse

    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--samples", type=int, default=default)
    return ap.parse_args(argv)


def up_child(log_dir, service: str):
    """The running process (psutil) of ``service`` that `odos up --log-dir LOG_DIR` started; for
    the router the one that listens (its warm spare waits beside it with the same command line).
    Shared with the tests (tests/conftest.py)."""
    import psutil

    for p in psutil.process_iter(["cmdline"]):
        cmd = " ".join(p.info["cmdline"] or [])
        if f"services.{service}" not in cmd or str(log_dir) not in cmd:
            continue
        try:
            if service != "router" or any(
                c.status == psutil.CONN_LISTEN for c in p.net_connections("tcp")
            ):
                return p
        except psutil.Error:
            continue
    raise LookupError(service)
