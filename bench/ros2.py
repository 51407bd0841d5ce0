"""ROS 2 on the wire against the native path, in one run (issue 10).

- native: WheelEncoders on ``puzzlebot/wheels`` -> localisation -> ``puzzlebot/odom``
  (MessagePack);
- ROS 2 (rmw_zenoh): the robot's two std_msgs/Float32 topics with rmw_zenoh's attachment ->
  localisation (pairs them itself, in-process: the library's subscribe_wheel_speeds) ->
  ``/puzzlebot/odom`` in CDR with attachment (the fixed-layout encoder). The same hops as the
  native path; encoder_bridge runs beside it, republishing the pairs on puzzlebot/wheels
  (in batches: encoder_bridge.ros2_copy_period). Timed from the pair's first message sent (the
  headline: it counts the robot's second put) and from its later one;
- ROS 2 output only: the same run's CDR odom against the MessagePack odom the same localisation
  publishes for the same wheel sample (what turning ros2.format on costs the output side).
And the CPU cost of one Odometry's CDR encoding against its MessagePack encoding, in-process.

    python -m bench.ros2 [--samples 1000]
"""

from __future__ import annotations

import os
import threading
import time
import timeit

from rosbags.typesys import Stores, get_typestore

from odos.ros2 import Attachment, encode, rmw_zenoh_key
from schemas import (
    Codec,
    Float32,
    Header,
    Odometry,
    Point,
    Pose,
    PoseWithCovariance,
    Time,
    WheelEncoders,
)

from .common import Cluster, percentiles, sample_args, save, session, table

STORE = get_typestore(Stores.ROS2_HUMBLE)
ODOM_KEY = rmw_zenoh_key(0, "/puzzlebot/odom", "nav_msgs/msg/Odometry")


def _stamp_of_cdr(raw: bytes) -> int:
    m = STORE.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


def _stamp_of_msgpack(raw: bytes) -> int:
    import msgspec

    s = msgspec.msgpack.decode(raw)["header"]["stamp"]
    return s["sec"] * 1_000_000_000 + s["nanosec"]


def measure(samples: int = 1000, gap_s: float = 0.004) -> dict:
    got: dict[str, list[float]] = {"native": [], "ros2": [], "ros2_last": [], "native_out": []}
    with Cluster() as c:
        # the native stack, and the ROS 2 stack under another namespace
        c.service("localisation", "--ns", "native")
        c.service("localisation", "-p", "ros2.format=rmw_zenoh")
        c.service("encoder_bridge", "-p", "ros2.format=rmw_zenoh")
        tx, rx = session(c.endpoint), session(c.endpoint)
        try:
            c.wait_alive(rx, "native", ["localisation"])
            c.wait_alive(rx, "puzzlebot", ["localisation", "encoder_bridge"])
            sent: dict[tuple[str, int], int] = {}
            sent_last: dict[tuple[str, int], int] = {}  # the ROS pair's later message
            lock = threading.Lock()

            def receiver(path: str, origin: str, stamp_of):
                def on(sample):
                    now = time.perf_counter_ns()
                    key = (origin, stamp_of(sample.payload.to_bytes()))
                    with lock:
                        t0 = sent.get(key)
                        if t0 is not None:
                            got[path].append((now - t0) / 1e9)
                        if path == "ros2" and key in sent_last:
                            got["ros2_last"].append((now - sent_last[key]) / 1e9)

                return on

            subs = [
                rx.declare_subscriber(
                    "native/odom", receiver("native", "native", _stamp_of_msgpack)
                ),
                rx.declare_subscriber(ODOM_KEY, receiver("ros2", "ros2", _stamp_of_cdr)),
                rx.declare_subscriber(
                    "puzzlebot/odom", receiver("native_out", "ros2", _stamp_of_msgpack)
                ),
            ]
            codec = Codec(WheelEncoders)
            wheels = tx.declare_publisher("native/wheels")
            right = tx.declare_publisher(rmw_zenoh_key(0, "/VelocityEncR", "std_msgs/msg/Float32"))
            left = tx.declare_publisher(rmw_zenoh_key(0, "/VelocityEncL", "std_msgs/msg/Float32"))
            gid = os.urandom(16)
            time.sleep(1.0)
            for i in range(samples + 50):
                # every payload is built before its clock starts: the paths are timed from the
                # first byte handed to Zenoh, not from the bench's own Python encoding them
                t_ns = time.time_ns()
                payload = codec.encode(
                    WheelEncoders(
                        header=Header(stamp=Time.from_nanoseconds(t_ns)),
                        right_speed=4.0,
                        left_speed=3.6,
                    )
                )
                with lock:
                    sent[("native", t_ns)] = time.perf_counter_ns()
                wheels.put(payload)
                time.sleep(gap_s)
                t_ns = time.time_ns()
                right_payload, left_payload = encode(Float32(data=4.0)), encode(Float32(data=3.6))
                right_attachment = Attachment(i + 1, t_ns, gid).encode()
                left_attachment = Attachment(i + 1, t_ns + 1000, gid).encode()
                with lock:  # the pair is stamped by its later sample: the left one
                    sent[("ros2", t_ns + 1000)] = time.perf_counter_ns()
                right.put(right_payload, attachment=right_attachment)
                with lock:
                    sent_last[("ros2", t_ns + 1000)] = time.perf_counter_ns()
                left.put(left_payload, attachment=left_attachment)
                time.sleep(gap_s)
            time.sleep(1.0)
            for s in subs:
                s.undeclare()
        finally:
            tx.close()
            rx.close()
    warm = 50
    stats = {k: percentiles(v[warm:]) for k, v in got.items()}
    odom = Odometry(
        header=Header(stamp=Time(sec=1, nanosec=2), frame_id="odom"),
        child_frame_id="base_footprint",
        pose=PoseWithCovariance(pose=Pose(position=Point(x=1.0, y=2.0))),
    )
    msgpack = Codec(Odometry)
    n = 2000
    cdr_s = min(timeit.repeat(lambda: encode(odom), number=n, repeat=5)) / n
    msgpack_s = min(timeit.repeat(lambda: msgpack.encode(odom), number=n, repeat=5)) / n
    stats["encode_us"] = {
        "cdr": cdr_s * 1e6,
        "msgpack": msgpack_s * 1e6,
        "ratio": cdr_s / msgpack_s,
    }
    return stats


def main(argv=None) -> int:
    stats = measure(sample_args(argv, __doc__, 1000).samples)
    native = stats["native"]["p50_us"]
    native_out = stats["native_out"]["p50_us"]
    rows = []
    for name, label, base in (
        ("native", "native: wheels -> localisation -> odom", native),
        ("ros2", "ROS 2: Float32 x2 -> localisation (pairing in-process) -> CDR odom", native),
        ("ros2_last", "the same, timed from the pair's later (left) message", native),
        ("native_out", "the ROS 2 run's MessagePack odom (same samples)", native_out),
        ("ros2", "the ROS 2 run's CDR odom (same samples)", native_out),
    ):
        s = stats.get(name, {})
        rows.append(
            {
                "path": label,
                "n": s.get("n"),
                "p50 us": s.get("p50_us"),
                "p95 us": s.get("p95_us"),
                "p99 us": s.get("p99_us"),
                "p50 / baseline": (s.get("p50_us") or float("nan")) / base,
            }
        )
    print(table(rows, ["path", "n", "p50 us", "p95 us", "p99 us", "p50 / baseline"]))
    e = stats["encode_us"]
    print(
        f"Odometry encoding: CDR {e['cdr']:.1f} us, MessagePack {e['msgpack']:.2f} us "
        f"(ratio {e['ratio']:.1f})"
    )
    print(f"written to {save('ros2', {'paths': stats, 'rows': rows})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
