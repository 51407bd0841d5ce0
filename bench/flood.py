"""A flood of malformed messages on ``{ns}/wheels`` beside the robot's own 100 Hz samples:
odom's rate with and without the flood in the same run, and what refusing costs localisation.

The flood comes from a process of its own (``--flooder``): sharing the benchmark's Python lock
with the robot's 100 Hz publisher, it delayed the good samples (their stamps bunched up and were
refused as too close), so the figure measured the benchmark. Localisation's own counters say
that every bad message it received was refused and every good one taken.

    python -m bench.flood [--bad-per-s 10000] [--seconds 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time

import psutil

from odos.runtime.node import answering
from schemas import Codec, Header, Time, WheelEncoders

from .common import Cluster, save, session, table

NS = "puzzlebot"


def junk(k: int) -> bytes:
    """The k-th bad message, each one different: truncated MessagePack, wrong types, NaN,
    unknown fields, a valid map of the wrong shape."""
    tail = k.to_bytes(4, "little")
    kinds = (
        b"\x81\xa6header\xc0" + tail,  # header: nil
        b"\x00" * 40 + tail,  # trailing bytes after an int
        b"\x83\xa1x\xcb\x7f\xf8" + b"\0" * 6 + tail,  # NaN under an unknown field
        b"\x82\xabright_ticks\xa3abc\xaaleft_ticks" + tail,  # a string for an int, truncated
    )
    return kinds[k % len(kinds)]


def flooder(endpoint: str, bad_per_s: int, seconds: float) -> int:
    """Put ``bad_per_s`` bad messages a second for ``seconds`` (a batch every millisecond);
    print how many were sent."""
    s = session(endpoint)
    try:
        pub = s.declare_publisher(f"{NS}/wheels")
        payloads = [junk(k) for k in range(4096)]
        start = time.perf_counter()
        sent = 0
        while (now := time.perf_counter() - start) < seconds:
            due = int(now * bad_per_s) + 1
            while sent < due:
                pub.put(payloads[sent % 4096])
                sent += 1
            time.sleep(0.001)
        print(sent, flush=True)
    finally:
        s.close()
    return 0


def run(bad_per_s: int, seconds: float) -> dict:
    with Cluster() as c:
        loc = c.service("localisation", "--ns", NS)
        tx, rx = session(c.endpoint), session(c.endpoint)
        try:
            c.wait_alive(rx, NS, ["localisation"])
            odom: list[float] = []
            lock = threading.Lock()

            def on_odom(_sample) -> None:
                with lock:
                    odom.append(time.monotonic())

            sub = rx.declare_subscriber(f"{NS}/odom", on_odom)
            good = tx.declare_publisher(f"{NS}/wheels")
            codec = Codec(WheelEncoders)
            time.sleep(1.0)
            proc = psutil.Process(loc.pid)
            flood = None
            if bad_per_s:
                # a little longer than the good samples, so the whole window is flooded
                flood = c.start(
                    "flooder",
                    [
                        "-m",
                        "bench.flood",
                        "--flooder",
                        c.endpoint,
                        "--bad-per-s",
                        str(bad_per_s),
                        "--seconds",
                        str(seconds + 1.0),
                    ],
                )
                time.sleep(0.5)
            cpu0 = proc.cpu_times()
            t0 = time.monotonic()
            ticks = int(seconds * 100)
            start = time.perf_counter()
            # stamped at its sampling instant, as a robot's timer does: a put this process
            # made late (the machine is shared) must not look like two samples 0.1 ms apart
            wall = time.time()
            for k in range(ticks):
                while (left := start + k / 100 - time.perf_counter()) > 0:
                    time.sleep(min(left, 0.001))
                good.put(
                    codec.encode(
                        WheelEncoders(
                            header=Header(stamp=Time.from_sec(wall + k / 100)),
                            right_ticks=10 * k,
                            left_ticks=9 * k,
                        )
                    )
                )
            elapsed = time.monotonic() - t0
            cpu1 = proc.cpu_times()
            sent = 0
            if flood is not None:
                flood.wait(30)
                sent = int(c.log(flood).split()[-1])
            time.sleep(0.5)
            with lock:
                in_window = [t for t in odom if t0 <= t <= t0 + elapsed + 0.05]
                late = len([t for t in odom if t > t0 + elapsed + 0.05])
            sub.undeclare()
            final = _counters(rx)
        finally:
            tx.close()
            rx.close()
    refused = final.get("rejected", 0)  # a fresh localisation: all its refusals are this run's
    cpu_s = cpu1.user + cpu1.system - cpu0.user - cpu0.system
    # the flooder's rate while it ran (its count over its own --seconds)
    bad_per_s = sent / (seconds + 1.0) if bad_per_s else 0.0
    return {
        "bad_per_s": bad_per_s,
        "refused_per_s_in_window": bad_per_s * min(1.0, refused / max(sent, 1)),
        "odom_hz": len(in_window) / elapsed,
        "localisation_cpu_pct": cpu_s / elapsed * 100,
        "cpu_s": cpu_s,
        "elapsed": elapsed,
        "refused": refused,
        "odom_late": late,
        "bad_sent": sent,
        "good_sent": ticks,
        # every refusal is of a malformed message, and every good sample is taken
        "malformed_counted": final.get(f"rejected {NS}/wheels: {WheelEncoders.ros_type}", 0),
        "received_good": final.get(f"received {NS}/wheels", 0),
        "load": os.getloadavg()[0],
    }


def _counters(s) -> dict:
    for _ in range(10):  # its info reply may take a moment (it just refused 50,000 messages)
        for info in answering(s, NS, "localisation"):
            return dict(info.counters)
    raise RuntimeError("localisation did not answer its info query")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bad-per-s", type=int, default=10_000)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--flooder", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.flooder:
        return flooder(args.flooder, args.bad_per_s, args.seconds)
    quiet = run(0, args.seconds)
    flooded = run(args.bad_per_s, args.seconds)
    rows = [{"case": "no flood", **quiet}, {"case": "flood", **flooded}]
    for r in rows:
        r["odom / no flood"] = r["odom_hz"] / quiet["odom_hz"]
    extra = flooded["cpu_s"] - quiet["cpu_s"] * flooded["good_sent"] / max(quiet["good_sent"], 1)
    in_window = flooded["refused_per_s_in_window"] * flooded["elapsed"]
    us_per_refusal = extra / max(in_window, 1) * 1e6
    print(
        table(
            rows,
            [
                "case",
                "bad_per_s",
                "odom_hz",
                "odom / no flood",
                "localisation_cpu_pct",
                "bad_sent",
                "refused",
                "malformed_counted",
                "received_good",
                "odom_late",
                "load",
            ],
        )
    )
    print(
        f"localisation CPU per refused message: {us_per_refusal:.1f} us "
        f"(the flood's extra CPU over the no-flood run / messages refused)"
    )
    print(f"written to {save('flood', {'rows': rows, 'us_per_refusal': us_per_refusal})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
