"""SIGTERM, SIGINT and SIGHUP set a ``threading.Event``, and the handler takes no lock.

A Python signal handler runs in the main thread between two bytecodes. If that thread is inside
``Event.wait()`` at that moment it may hold the Event's own lock, which is not reentrant, and a
handler that calls ``Event.set()`` waits for it forever. Seen: a router stopped by
PR_SET_PDEATHSIG (its ``odos up`` killed) hung in its handler for good, listening on its port; a
child of ``odos up`` that took the 10 s to SIGKILL made it say "stopped (with errors)". A
process waiting in ``while not stop.wait(0)`` hung 22 times in 30 that way.

So the handler only writes a byte to a pipe (a system call, no lock), and a daemon thread blocked
on the pipe's other end sets the event."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterable

#: SIGHUP too: a closed terminal or a dropped SSH session (a Wi-Fi drop to the robot computer)
#: stops `odos up`, `odos record` and the rest cleanly, the bag finished and the children
#: stopped in order, instead of killing them where they stand (exit 129, no "stopped" line)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def stop_on_signals(
    stop: threading.Event | None = None, signals: Iterable[int] = STOP_SIGNALS
) -> threading.Event:
    """From now on each of ``signals`` sets ``stop`` (a new Event if none is given), which is
    returned. Call it from the main thread, as ``signal.signal`` requires."""
    stop = stop if stop is not None else threading.Event()
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)  # the handler never waits, not even on a full pipe

    def watch() -> None:
        while os.read(read_fd, 64):
            stop.set()

    threading.Thread(target=watch, name="stop-signals", daemon=True).start()

    def handler(_signum, _frame) -> None:
        with contextlib.suppress(BlockingIOError):  # bytes already wait: the stop is on its way
            os.write(write_fd, b"\0")

    for sig in signals:
        signal.signal(sig, handler)
    return stop
