"""The benchmarks' robots: processes that publish N robots' wheel samples at 100 Hz and time
each robot's output, so that the benchmark's own Python is not what a fleet figure measures.

One Python publisher reached only 4.4-7.5 k of the 20 k samples/s of 200 robots, sharing its
lock with the odom subscriber: the fleet figure measured the benchmark. Here each driver process
takes a group of robots (``ROBOTS_PER_DRIVER``), with a session to publish and one to receive
(a sample a session sends to itself would not cross the router), one encode per tick for all
its robots, and no lock or shared dict per sample: the send and receive times go into arrays
(CLOCK_MONOTONIC, the same clock in every process), read by the benchmark at the end.

Robot i of N sends its k-th sample at ``start + (k + i/N) / rate`` (robots on their own phases,
not one burst a period), stamped ``1000 + k / rate`` s.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from schemas import Codec, Header, Time, WheelEncoders

ROBOTS_PER_DRIVER = 50
ROOT = Path(__file__).resolve().parent.parent
STAMP0_S = 1000.0


class _Head(msgspec.Struct):
    """The header of any stamped message; msgspec skips every other field unparsed."""

    header: Header


def drivers_for(n: int, per_driver: int = ROBOTS_PER_DRIVER) -> list[tuple[int, int]]:
    """The robots [a, b) of each driver."""
    count = max(1, math.ceil(n / per_driver))
    size = math.ceil(n / count)
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def drive(
    endpoint: str,
    tx_endpoint: str,
    first: int,
    last: int,
    n: int,
    rate: float,
    ticks: int,
    start_ns: int,
    out_key: str,
    out: Path,
) -> None:
    """Publish robots [first, last) of n; time every output on ``out_key`` (``{ns}``: each
    robot's own, else one key counted by the first driver only)."""
    from .common import session

    tx, rx = session(tx_endpoint), session(endpoint)
    robots = last - first
    sent = np.zeros((robots, ticks), dtype=np.int64)
    recv = np.zeros((robots, ticks), dtype=np.int64)
    counted: list[int] = []  # when each output on a key of no robot arrived
    head = msgspec.msgpack.Decoder(_Head)
    now = time.perf_counter_ns
    subs = []
    try:
        if "{ns}" in out_key:
            for j in range(robots):
                row = recv[j]

                def on_out(sample, row=row) -> None:
                    t = now()
                    st = head.decode(sample.payload.to_bytes()).header.stamp
                    k = round((st.sec + st.nanosec * 1e-9 - STAMP0_S) * rate)
                    if 0 <= k < ticks and row[k] == 0:
                        row[k] = t

                subs.append(rx.declare_subscriber(out_key.format(ns=f"robot{first + j}"), on_out))
        elif first == 0:

            def on_any(_sample) -> None:
                counted.append(now())

            subs.append(rx.declare_subscriber(out_key, on_any))
        pubs = [tx.declare_publisher(f"robot{i}/wheels") for i in range(first, last)]
        codec = Codec(WheelEncoders)
        period = 1e9 / rate
        offsets = [int(i / n * period) for i in range(first, last)]
        print("ready", flush=True)
        for k in range(ticks):
            payload = codec.encode(
                WheelEncoders(
                    header=Header(stamp=Time.from_sec(STAMP0_S + k / rate)),
                    right_ticks=k * 10,
                    left_ticks=k * 9,
                )
            )
            base = start_ns + int(k * period)
            row = sent[:, k]
            for j, pub in enumerate(pubs):
                left = base + offsets[j] - now()
                if left > 500_000:  # a wake-up per half millisecond at most: the samples due
                    time.sleep(left / 1e9)  # in it go together (each timed when it goes)
                row[j] = now()
                pub.put(payload)
        time.sleep(1.0)  # the last outputs
    finally:
        for s in subs:
            s.undeclare()
        tx.close()
        rx.close()
    np.savez(out, sent=sent, recv=recv, counted=np.array(counted, dtype=np.int64), first=[first])


@dataclass
class Result:
    """The drivers' records: ``sent`` and ``recv`` (ns, 0: not received), robots x ticks."""

    sent: np.ndarray
    recv: np.ndarray
    counted: np.ndarray  # arrival times (ns) of the outputs on a key of no robot

    def counted_in(self, open_ns: int, close_ns: int) -> int:
        return int(((self.counted >= open_ns) & (self.counted < close_ns)).sum())

    def window(self, open_ns: int, close_ns: int) -> np.ndarray:
        """The samples sent in [open_ns, close_ns)."""
        return (self.sent >= open_ns) & (self.sent < close_ns)

    def latencies_s(self, mask: np.ndarray) -> np.ndarray:
        got = mask & (self.recv > 0)
        return (self.recv[got] - self.sent[got]) / 1e9


class Drivers:
    """Start the driver processes in ``group`` (a ServiceGroup), wait until each is ready,
    then ``start_ns`` is when robot 0's first sample goes."""

    def __init__(
        self,
        group,
        endpoint: str,
        n: int,
        ticks: int,
        rate: float = 100.0,
        out_key: str = "{ns}/odom",
        per_driver: int = ROBOTS_PER_DRIVER,
        lead_s: float = 1.0,
        tx_endpoint: str = "",
    ):
        """``tx_endpoint``: where the robots publish (default: ``endpoint``, where the outputs
        are received)."""
        self.ticks, self.rate = ticks, rate
        self.dir = Path(group.log_dir)
        self.procs = []
        self.files = []
        parts = drivers_for(n, per_driver)
        # started first, each opens its sessions and subscribers; the start is a common instant
        self.start_ns = time.perf_counter_ns() + int((lead_s + 1.5 * len(parts)) * 1e9)
        for j, (a, b) in enumerate(parts):
            out = self.dir / f"driver-{j}.npz"
            self.files.append(out)
            self.procs.append(
                group.start(
                    "driver",
                    [
                        # this tree's driver, even in a group running another tree (bench.cost's
                        # baseline), whose folder python -m would search first
                        "-c",
                        f"import sys; sys.path.insert(0, {str(ROOT)!r}); "
                        "from bench.drive import main; sys.exit(main(sys.argv[1:]))",
                        endpoint,
                        tx_endpoint or endpoint,
                        str(a),
                        str(b),
                        str(n),
                        str(rate),
                        str(ticks),
                        str(self.start_ns),
                        out_key,
                        str(out),
                    ],
                )
            )
        self.group = group

    def at(self, tick: int) -> int:
        """When tick ``tick`` begins (ns, perf_counter_ns's clock)."""
        return self.start_ns + int(tick * 1e9 / self.rate)

    def sleep_until(self, t_ns: int) -> None:
        while (left := t_ns - time.perf_counter_ns()) > 0:
            time.sleep(min(left / 1e9, 0.1))

    def result(self, timeout: float = 120.0) -> Result:
        for p in self.procs:
            p.wait(timeout)
            if p.returncode:
                raise RuntimeError(f"a driver failed: {self.group.tail(p)}")
        parts = [np.load(f) for f in self.files]
        parts.sort(key=lambda z: int(z["first"][0]))
        return Result(
            sent=np.concatenate([z["sent"] for z in parts]),
            recv=np.concatenate([z["recv"] for z in parts]),
            counted=np.concatenate([z["counted"] for z in parts]),
        )

    def cpu_s(self) -> float:
        """The drivers' own CPU so far (the benchmark's cost, not the system's)."""
        import psutil

        total = 0.0
        for p in self.procs:
            try:
                t = psutil.Process(p.pid).cpu_times()
            except psutil.NoSuchProcess:
                continue
            total += t.user + t.system
        return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name in (
        "endpoint",
        "tx_endpoint",
        "first",
        "last",
        "n",
        "rate",
        "ticks",
        "start_ns",
        "out_key",
        "out",
    ):
        ap.add_argument(name)
    a = ap.parse_args(argv)
    drive(
        a.endpoint,
        a.tx_endpoint,
        int(a.first),
        int(a.last),
        int(a.n),
        float(a.rate),
        int(a.ticks),
        int(a.start_ns),
        a.out_key,
        Path(a.out),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
