"""Child processes and who is alive: shared by `odos up`, the tests and the benchmarks."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Iterable

import zenoh


def terminate(procs: Iterable[subprocess.Popen], timeout: float = 5.0) -> None:
    """SIGTERM every process still running, wait up to ``timeout`` seconds in all, then SIGKILL
    what is left."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def alive(session: zenoh.Session, ns: str = "*", service: str = "*",
          timeout: float = 1.0) -> list[tuple[str, str, int]]:
    """(ns, service, pid) of every liveliness token seen through the router."""
    found = []
    for reply in session.liveliness().get(f"odos/alive/{ns}/{service}/*", timeout=timeout):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            found.append(("/".join(parts[2:-2]), parts[-2], int(parts[-1])))
    return found
