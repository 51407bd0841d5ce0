"""The bad-input set of issue 12, sent from an outside client to the running pipeline: each
plausible-but-false message is refused or bounded, counted under its reason, and the pose, the
TF tree and the joint states stay right (checked against the simulator's ground truth)."""

from __future__ import annotations

import math
import time

import msgspec
import pytest
import zenoh
from conftest import Recorder, node_info

from schemas import (
    Codec,
    Header,
    Odometry,
    Point,
    Pose,
    PoseWithCovariance,
    Quaternion,
    Time,
    Twist,
    TwistWithCovariance,
    Vector3,
    WheelEncoders,
)

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]

#: the attacker's puts must all arrive, so that every one of them is seen refused
BLOCK = {"congestion_control": zenoh.CongestionControl.BLOCK}


def odom_error(rec: Recorder) -> float:
    """The latest odom's distance to the ground truth at the same stamp."""
    truth = {
        tuple(s[1]["header"]["stamp"].values()): s[1]["pose"]["position"]
        for s in rec.get("puzzlebot/ground_truth")[-400:]
    }
    for s in reversed(rec.get("puzzlebot/odom")):
        g = truth.get(tuple(s[1]["header"]["stamp"].values()))
        if g is not None:
            p = s[1]["pose"]["pose"]["position"]
            return math.hypot(p["x"] - g["x"], p["y"] - g["y"])
    raise LookupError("no odom with a ground truth at its stamp")


def counters(session, service):
    return node_info(session, "puzzlebot", service)["counters"]


def settle(rec: Recorder, n: int = 60) -> None:
    rec.wait("puzzlebot/odom", len(rec.get("puzzlebot/odom")) + n)


def test_plausible_lies_are_refused_and_the_pose_stays_true(pipeline):
    _, session, _ = pipeline
    rec = Recorder(session, "puzzlebot/**")
    try:
        settle(rec, 100)
        assert odom_error(rec) < 0.02
        wheels = Codec(WheelEncoders)
        now = time.time()
        lies = [
            WheelEncoders(header=Header(stamp=Time(sec=0)), right_ticks=10, left_ticks=10),
            WheelEncoders(header=Header(stamp=Time(sec=-(2**31))), right_ticks=10, left_ticks=10),
            WheelEncoders(
                header=Header(stamp=Time.from_sec(now + 100)), right_ticks=10, left_ticks=10
            ),
            WheelEncoders(
                header=Header(stamp=Time.from_sec(now)), right_ticks=2**64 - 1, left_ticks=2**64 - 1
            ),
        ]
        for lie in lies:
            session.put("puzzlebot/wheels", wheels.encode(lie), **BLOCK)
        stale = wheels.encode(lies[0])
        for _ in range(2000):  # a stale sample replayed in a flood
            session.put("puzzlebot/wheels", stale, **BLOCK)
        # a bare or wildcard query must not reach set_pose
        list(session.get("**", timeout=2))
        list(session.get("puzzlebot/localisation/set_pose", timeout=2))
        settle(rec)
        c = counters(session, "localisation")
        assert c.get("resets", 0) == 0 and c.get("resynchronised", 0) == 0

        def refused(prefix):
            return sum(
                v
                for k, v in c.items()
                if k.startswith(f"rejected puzzlebot/localisation/set_pose: {prefix}")
            )

        assert refused("set_pose needs x, y and yaw") == 1  # the bare query
        assert refused("the query names '**'") == 1  # the wildcard one
        assert sum(v for k, v in c.items() if "off the stream's clock" in k) >= 2003
        assert sum(v for k, v in c.items() if "outside the 32-bit counter" in k) == 1
        assert odom_error(rec) < 0.02  # still on the true path, not back at the origin
    finally:
        rec.close()


def test_crafted_odometry_cannot_break_the_tf_tree_or_the_joint_states(pipeline):
    _, session, _ = pipeline
    rec = Recorder(session, "puzzlebot/**")
    try:
        settle(rec)
        codec = Codec(Odometry)

        def odom(parent, child, vx=0.1):
            return codec.encode(
                Odometry(
                    header=Header(stamp=Time.from_sec(time.time()), frame_id=parent),
                    child_frame_id=child,
                    pose=PoseWithCovariance(
                        pose=Pose(position=Point(x=4.59), orientation=Quaternion())
                    ),
                    twist=TwistWithCovariance(twist=Twist(linear=Vector3(x=vx))),
                )
            )

        for payload in (
            odom("base_footprint", "odom"),  # a loop
            odom("odom", "base_link"),  # re-parents a URDF frame
            odom("odom", "base_footprint", vx=1.7e308),
        ):  # infinite wheel speed
            session.put("puzzlebot/odom", payload, **BLOCK)
        for k in range(300):  # unique frame ids, which would grow the buffer
            session.put("puzzlebot/odom", odom("odom", f"ghost{k}"), **BLOCK)
        settle(rec)
        deadline = time.monotonic() + 10
        while (
            counters(session, "tf_tree").get(
                "rejected puzzlebot/odom: odometry frames not the configured ones", 0
            )
            < 302
        ):
            assert time.monotonic() < deadline, counters(session, "tf_tree")
            time.sleep(0.1)
        ghost = [r for r in session.get("puzzlebot/tf/lookup?target=odom&source=ghost7", timeout=3)]
        assert ghost and ghost[0].err is not None  # never entered the buffer
        assert "LookupException" in ghost[0].err.payload.to_string()
        replies = [
            r.ok
            for r in session.get(
                "puzzlebot/tf/lookup?target=base_footprint&source=base_link", timeout=3
            )
            if r.ok
        ]
        t = msgspec.msgpack.decode(replies[0].payload.to_bytes())["transform"]["translation"]
        assert (t["x"], t["z"]) == (0.0, 0.05)  # the URDF's, not the crafted 4.59
        # the wheels report ticks, so joint_states publish the measured positions and an odom
        # twist (even 1.7e308 m/s) cannot move them
        positions = rec.get("puzzlebot/joint_states")[-1][1]["position"]
        assert all(math.isfinite(p) and abs(p) < 1e4 for p in positions)
    finally:
        rec.close()


def test_absurd_commands_are_clamped_and_garbage_never_kills_a_service(pipeline):
    _, session, procs = pipeline
    rec = Recorder(session, "puzzlebot/odom")
    try:
        settle(rec)
        twist = Codec(Twist)
        for v in (1e307, 1e6):
            session.put("puzzlebot/cmd_vel", twist.encode(Twist(linear=Vector3(x=v))))
        session.put("puzzlebot/wheels", b"\x81\xa6header" + b"\x91" * 20000)  # deep nesting
        session.put("puzzlebot/wheels", b"\xda" + b"x" * 10_000_000)  # 10 MB
        settle(rec, 30)
        v = max(s[1]["twist"]["twist"]["linear"]["x"] for s in rec.get("puzzlebot/odom")[-30:])
        assert v < 1.05  # encoder_bridge.max_linear_speed 1 m/s (measured through the ticks)
        assert counters(session, "encoder_bridge")["cmd_vel clamped"] >= 2
        assert all(p.poll() is None for _, p in procs.procs)  # nothing died
        log = "".join(procs.log(p) for _, p in procs.procs)
        assert "Traceback" not in log and max(len(line) for line in log.splitlines()) < 1000
    finally:
        rec.close()
