"""SIGTERM stops a process whose main thread is inside Event.wait(): the handler takes no lock.

With the handler every command had (``lambda *_: stop.set()``), a process looping on
``stop.wait(0)`` hung in its own handler 22 times in 30 (the Event's lock was held by the very
thread the handler interrupted); a router stopped that way stayed up for good. Real processes,
no Zenoh."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
from conftest import ROOT

CHILD = """
import sys, threading
from odos.runtime.signals import stop_on_signals
stop = threading.Event()
stop_on_signals(stop)
print("ready", flush=True)
while not stop.wait(0):  # the main thread takes and drops the Event's lock all the time
    pass
print("stopped", flush=True)
"""


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_signal_stops_a_process_waiting_on_its_event(sig):
    """SIGHUP too (an outside tester's: `odos up` given SIGHUP, a dropped SSH session, exited
    129 without stopping its children in order or saying "stopped")."""
    for _ in range(8):
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD], cwd=ROOT, stdout=subprocess.PIPE, text=True
        )
        try:
            assert child.stdout.readline() == "ready\n"
            child.send_signal(sig)
            assert child.wait(15) == 0  # hung in its handler: TimeoutExpired
            assert child.stdout.read() == "stopped\n"
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()


#: the program exec'd with SIGINT at its default, as a terminal starts it: a test run in the
#: background of a shell without job control inherits SIGINT ignored (POSIX), and a Python
#: started so ignores Ctrl-C until a handler of its own (the clean clone's CI run did: its
#: service waited for the router for good, its `odos nodes` said the router was not there)
AS_FROM_A_TERMINAL = (
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
    "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])"
)


def _loading(pid: int, library: str) -> bool:
    """Whether process ``pid`` has mapped ``library`` (its imports are under way), or ended."""
    try:
        with open(f"/proc/{pid}/maps") as maps:
            return library in maps.read()
    except OSError:
        return True


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("argv", "library"),
    [
        (["-m", "services.localisation", "-e", "tcp/127.0.0.1:9"], "_multiarray_umath"),
        (["-m", "odos.cli", "nodes", "-e", "tcp/127.0.0.1:9"], "msgspec/_core"),
    ],
    ids=["service", "cli"],
)
def test_ctrl_c_while_a_program_loads_is_a_quiet_130(argv, library):
    """An outside tester's: Ctrl-C in the first second of a service or an `odos` command
    (its imports, longer on a loaded robot computer) printed a KeyboardInterrupt traceback of
    whichever module was loading. The program's main is imported inside run_process: SIGINT
    once a library its imports load is mapped (numpy's, msgspec's) ends it with 130, or 0 if
    it was already stopping as a service does, and no traceback."""
    proc = subprocess.Popen(
        [sys.executable, "-c", AS_FROM_A_TERMINAL, *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 60
        while not _loading(proc.pid, library):
            assert time.monotonic() < deadline, f"{library} never loaded"
            time.sleep(0.001)  # a polling interval, not a wait for the event
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert b"Traceback" not in out, out.decode()
    assert proc.returncode in (130, 0), (proc.returncode, out.decode())


POOL_PROGRAM = """
import concurrent.futures
from odos.runtime.exiting import run_process

POOL = concurrent.futures.ThreadPoolExecutor(2)  # a library's pool, kept in a global


def main():
    return POOL.submit(lambda: 3).result()


run_process(main)
"""


@pytest.mark.timeout(120)
def test_a_program_with_a_thread_pool_ends_with_its_code():
    """An outside reviewer's: run_process joined the threads that are not daemons without
    threading's exit hooks, so a ThreadPoolExecutor's workers were never told to end and the
    process hung at its exit. It ends at once with main's code."""
    done = subprocess.run(
        [sys.executable, "-c", POOL_PROGRAM], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 3, done.stderr
    assert "Traceback" not in done.stderr
