"""A flood of malformed messages on ``{ns}/wheels`` beside the robot's own 100 Hz samples:
odom's rate with and without the flood in the same run, and what refusing costs localisation.

    python -m bench.flood [--bad-per-s 10000] [--seconds 5]
"""

from __future__ import annotations

import argparse
import os
import threading
import time

import psutil

from schemas import Codec, Header, Time, WheelEncoders

from .common import Cluster, save, session, table

NS = "puzzlebot"


def run(bad_per_s: int, seconds: float) -> dict:
    with Cluster() as c:
        loc = c.service("localisation", "--ns", NS)
        tx, bad_tx, rx = session(c.endpoint), session(c.endpoint), session(c.endpoint)
        try:
            c.wait_alive(rx, NS, ["localisation"])
            odom: list[float] = []
            lock = threading.Lock()

            def on_odom(_sample) -> None:
                with lock:
                    odom.append(time.monotonic())

            sub = rx.declare_subscriber(f"{NS}/odom", on_odom)
            good = tx.declare_publisher(f"{NS}/wheels")
            bad = bad_tx.declare_publisher(f"{NS}/wheels")
            codec = Codec(WheelEncoders)
            stop = threading.Event()
            sent_bad = [0]

            def flood() -> None:
                # every message different garbage: truncated MessagePack, wrong types, NaN ...
                junk = [b"\x81\xa6header\xc0", b"\x00" * 40, b"\x83\xa1x\xcb\x7f\xf8" + b"\0" * 6]
                period = 1.0 / bad_per_s
                start = time.perf_counter()
                k = 0
                while not stop.is_set():
                    target = start + k * period
                    while (left := target - time.perf_counter()) > 0:
                        time.sleep(min(left, 0.0005))
                    bad.put(junk[k % 3] + k.to_bytes(4, "little"))
                    k += 1
                sent_bad[0] = k

            time.sleep(1.0)
            proc = psutil.Process(loc.pid)
            flooder = threading.Thread(target=flood, daemon=True) if bad_per_s else None
            if flooder:
                flooder.start()
            cpu0 = proc.cpu_times()
            t0 = time.monotonic()
            ticks = int(seconds * 100)
            start = time.perf_counter()
            for k in range(ticks):
                while (left := start + k / 100 - time.perf_counter()) > 0:
                    time.sleep(min(left, 0.001))
                good.put(
                    codec.encode(
                        WheelEncoders(
                            header=Header(stamp=Time.from_sec(time.time())),
                            right_ticks=10 * k,
                            left_ticks=9 * k,
                        )
                    )
                )
            elapsed = time.monotonic() - t0
            stop.set()
            if flooder:
                flooder.join(5)
            cpu1 = proc.cpu_times()
            time.sleep(0.5)
            with lock:
                in_window = [t for t in odom if t0 <= t <= t0 + elapsed + 0.05]
            sub.undeclare()
        finally:
            tx.close()
            bad_tx.close()
            rx.close()
    return {
        "bad_per_s": sent_bad[0] / elapsed if bad_per_s else 0.0,
        "odom_hz": len(in_window) / elapsed,
        "localisation_cpu_pct": (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / elapsed * 100,
        "load": os.getloadavg()[0],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bad-per-s", type=int, default=10_000)
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args(argv)
    quiet = run(0, args.seconds)
    flooded = run(args.bad_per_s, args.seconds)
    rows = [{"case": "no flood", **quiet}, {"case": "flood", **flooded}]
    for r in rows:
        r["odom / no flood"] = r["odom_hz"] / quiet["odom_hz"]
    print(
        table(
            rows,
            ["case", "bad_per_s", "odom_hz", "odom / no flood", "localisation_cpu_pct", "load"],
        )
    )
    print(f"written to {save('flood', {'rows': rows})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
