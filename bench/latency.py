"""Latency, in one run: raw Zenoh one hop (publisher -> router -> subscriber, same payload size),
a null relay (one Python service that republishes the bytes), the localisation hop (wheels ->
odom) and two hops (wheels -> odom -> tf). p50/p95/p99 and the ratio of each to the raw hop and
to the null relay.

    python -m bench.latency [--samples 2000]
"""

from __future__ import annotations

import threading
import time

import msgspec

from schemas import Codec, Header, Time, WheelEncoders

from .common import Cluster, percentiles, sample_args, save, session, table


def measure(samples: int = 2000, gap_s: float = 0.003) -> dict:
    with Cluster() as c:
        c.service("localisation")
        c.service("tf_tree")
        c.null_relay()
        tx, rx = session(c.endpoint), session(c.endpoint)
        try:
            for name in ("localisation", "tf_tree"):
                c.wait_alive(rx, "puzzlebot", [name])
            c.wait_alive(rx, "puzzlebot", ["null_relay"])
            codec = Codec(WheelEncoders)
            sent: dict[tuple[str, int], int] = {}
            got: dict[str, list[float]] = {"raw": [], "relay": [], "odom": [], "tf": []}
            lock = threading.Lock()

            def stamp_ns(raw: bytes, path: str) -> int:
                d = msgspec.msgpack.decode(raw)
                s = (d["transforms"][0] if path == "tf" else d)["header"]["stamp"]
                return s["sec"] * 1_000_000_000 + s["nanosec"]

            def receiver(path: str, origin: str):
                def on(sample):
                    now = time.perf_counter_ns()
                    raw = sample.payload.to_bytes()
                    if path == "tf" and b"base_footprint" not in raw:
                        return  # the wheel joints' TF; the odom one is measured
                    key = (origin, stamp_ns(raw, path))
                    with lock:
                        t0 = sent.get(key)
                        if t0 is not None:
                            got[path].append((now - t0) / 1e9)

                return on

            subs = [
                rx.declare_subscriber("bench/raw", receiver("raw", "raw")),
                rx.declare_subscriber("bench/relay_out", receiver("relay", "relay")),
                rx.declare_subscriber("puzzlebot/odom", receiver("odom", "wheels")),
                rx.declare_subscriber("puzzlebot/tf", receiver("tf", "wheels")),
            ]
            pubs = {
                k: tx.declare_publisher(k)
                for k in ("bench/raw", "bench/relay_in", "puzzlebot/wheels")
            }
            time.sleep(1.0)
            for i in range(samples + 50):
                t = 1000.0 + i * 0.01
                msg = WheelEncoders(
                    header=Header(stamp=Time.from_sec(t)),
                    right_ticks=i * 10,
                    left_ticks=i * 9,
                    right_angle=i * 0.1,
                    left_angle=i * 0.09,
                    right_speed=4.0,
                    left_speed=3.6,
                )
                payload = codec.encode(msg)
                ns = msg.header.stamp.to_nanoseconds()
                for origin, key in (
                    ("raw", "bench/raw"),
                    ("relay", "bench/relay_in"),
                    ("wheels", "puzzlebot/wheels"),
                ):
                    with lock:
                        sent[(origin, ns)] = time.perf_counter_ns()
                    pubs[key].put(payload)
                    time.sleep(gap_s)
            time.sleep(1.0)
            for s in subs:
                s.undeclare()
        finally:
            tx.close()
            rx.close()
    warm = 50  # the first samples include connection set-up
    stats = {k: percentiles(v[warm:]) for k, v in got.items()}
    stats["payload_bytes"] = len(payload)
    return stats


def main(argv=None) -> int:
    stats = measure(sample_args(argv, __doc__, 2000).samples)
    raw, relay = stats["raw"]["p50_us"], stats["relay"]["p50_us"]
    rows = []
    for name, label in (
        ("raw", "raw Zenoh one hop"),
        ("relay", "null relay (1 Python service)"),
        ("odom", "wheels -> odom (localisation)"),
        ("tf", "wheels -> odom -> tf (2 services)"),
    ):
        s = stats[name]
        rows.append(
            {
                "path": label,
                "n": s["n"],
                "p50 us": s["p50_us"],
                "p95 us": s["p95_us"],
                "p99 us": s["p99_us"],
                "p50 / raw": s["p50_us"] / raw,
                "p50 / relay": s["p50_us"] / relay,
            }
        )
    print(f"latency, payload {stats['payload_bytes']} bytes")
    print(table(rows, ["path", "n", "p50 us", "p95 us", "p99 us", "p50 / raw", "p50 / relay"]))
    print(f"written to {save('latency', {'paths': stats, 'rows': rows})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
