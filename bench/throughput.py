"""Throughput: the highest wheel-sample rate localisation sustains with no loss and no growing
backlog, against a null relay (same runtime, republishes the bytes) in the same run.

    python -m bench.throughput [--seconds 2] [--rates 1000,2000,4000,8000,16000]
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from schemas import Codec, Header, Time, WheelEncoders

from .common import Cluster, save, session, table


def _run_rate(tx, rx, in_key: str, out_key: str, rate: float, seconds: float, t_base: float):
    codec = Codec(WheelEncoders)
    n = int(rate * seconds)
    # stamps 1 ms apart whatever the send rate (the integrator refuses dt < min_dt)
    payloads = [
        codec.encode(
            WheelEncoders(
                header=Header(stamp=Time.from_sec(t_base + i * 1e-3)), right_ticks=i, left_ticks=i
            )
        )
        for i in range(n)
    ]
    arrivals: list[float] = []
    lock = threading.Lock()

    def on(_):
        now = time.perf_counter()
        with lock:
            arrivals.append(now)

    sub = rx.declare_subscriber(out_key, on)
    pub = tx.declare_publisher(in_key)
    time.sleep(0.3)
    start = time.perf_counter()
    sent_at = np.empty(n)
    batch = max(1, int(rate / 1000))  # paced in 1 ms batches
    for i in range(0, n, batch):
        target = start + i / rate
        while time.perf_counter() < target:
            pass
        for j in range(i, min(i + batch, n)):
            sent_at[j] = time.perf_counter()
            pub.put(payloads[j])
    send_s = time.perf_counter() - start
    deadline = time.perf_counter() + 3.0
    while time.perf_counter() < deadline:
        with lock:
            if len(arrivals) >= n:
                break
        time.sleep(0.01)
    sub.undeclare()
    pub.undeclare()
    with lock:
        got = list(arrivals)
    received = len(got)
    # backlog: how far behind the last delivery is compared with the last send
    lag_end = (got[-1] - sent_at[-1]) if got else float("inf")
    delivered = received / (got[-1] - sent_at[0]) if received > 1 else 0.0
    return {
        "rate_hz": rate,
        "sent": n,
        "received": received,
        "loss": n - received,
        "achieved_send_hz": n / send_s,
        "delivered_hz": delivered,
        "lag_at_end_ms": lag_end * 1e3,
    }


def measure(rates, seconds: float) -> dict:
    results = {"localisation": [], "null_relay": []}
    with Cluster() as c:
        c.service("localisation")
        c.null_relay()
        tx, rx = session(c.endpoint), session(c.endpoint)
        try:
            c.wait_alive(rx, "puzzlebot", ["localisation"])
            c.wait_alive(rx, "puzzlebot", ["null_relay"])
            t_base = 1000.0
            for rate in rates:
                for name, (ik, ok) in (
                    ("null_relay", ("bench/relay_in", "bench/relay_out")),
                    ("localisation", ("puzzlebot/wheels", "puzzlebot/odom")),
                ):
                    results[name].append(_run_rate(tx, rx, ik, ok, rate, seconds, t_base))
                    t_base += rate * seconds * 1e-3 + 10.0
                    time.sleep(0.5)
        finally:
            tx.close()
            rx.close()
    return results


def sustained(rows) -> float:
    """Highest offered rate with no loss and no growing backlog: everything arrived, at 90 % or
    more of the rate it was sent at (a backlog that grows shows as a lower delivered rate)."""
    ok = [
        r["rate_hz"]
        for r in rows
        if r["loss"] == 0 and r["delivered_hz"] >= 0.9 * r["achieved_send_hz"]
    ]
    return max(ok) if ok else 0.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--rates", default="1000,4000,8000,16000,24000,32000")
    args = ap.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    res = measure(rates, args.seconds)
    rows = []
    for name in ("null_relay", "localisation"):
        for r in res[name]:
            rows.append({"service": name, **r})
    print(
        table(
            rows,
            [
                "service",
                "rate_hz",
                "sent",
                "received",
                "loss",
                "achieved_send_hz",
                "delivered_hz",
                "lag_at_end_ms",
            ],
        )
    )
    loc, relay = sustained(res["localisation"]), sustained(res["null_relay"])
    summary = {
        "localisation_sustained_hz": loc,
        "null_relay_sustained_hz": relay,
        "ratio": loc / relay if relay else float("nan"),
    }
    print(
        f"sustained: localisation {loc:.0f} Hz, null relay {relay:.0f} Hz, "
        f"ratio {summary['ratio']:.2f}"
    )
    print(f"written to {save('throughput', {'runs': res, 'summary': summary})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
