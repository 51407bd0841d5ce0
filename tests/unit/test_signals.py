"""SIGTERM stops a process whose main thread is inside Event.wait(): the handler takes no lock.

With the handler every command had (``lambda *_: stop.set()``), a process looping on
``stop.wait(0)`` hung in its own handler 22 times in 30 (the Event's lock was held by the very
thread the handler interrupted); a router stopped that way stayed up for good. Real processes,
no Zenoh."""

from __future__ import annotations

import signal
import subprocess
import sys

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
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_a_process_waiting_on_its_event(sig):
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
