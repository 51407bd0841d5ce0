"""The running system: a real router and the four services as processes (issue 2)."""

import math

import msgspec
import numpy as np
import pytest
from conftest import SIM_RATE_HZ, Recorder, node_info, wait_counters

from schemas import Codec, JointState, WheelEncoders

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(90)]


def stamp(raw) -> int:
    return raw["header"]["stamp"]["sec"] * 1_000_000_000 + raw["header"]["stamp"]["nanosec"]


def yaw_of(q) -> float:
    return 2 * math.atan2(q["z"], q["w"])


@pytest.fixture(scope="module")
def recorded(pipeline):
    endpoint, session, _ = pipeline
    rec = Recorder(session, "puzzlebot/**")
    rec.wait("puzzlebot/odom", 400, timeout=30)
    rec.wait("puzzlebot/joint_states", 300, timeout=30)
    rec.close()
    return rec


def test_odom_has_ros_frames_and_the_encoder_rate(recorded):
    odom = recorded.get("puzzlebot/odom")
    assert odom[0][2] == "application/msgpack;nav_msgs/msg/Odometry"
    for _, raw, _ in odom:
        assert raw["header"]["frame_id"] == "odom"
        assert raw["child_frame_id"] == "base_footprint"
        q = raw["pose"]["pose"]["orientation"]
        assert q["x"] == 0 and q["y"] == 0 and q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1)
    stamps = np.array([stamp(r) for _, r, _ in odom])
    periods = np.diff(stamps) / 1e9
    # the simulator's rate, from the samples' stamps
    assert np.median(periods) == pytest.approx(1 / SIM_RATE_HZ, abs=1e-6)
    assert np.all(periods > 0)


def test_odom_matches_ground_truth_within_what_the_noise_explains(recorded):
    truth = {stamp(r): r for _, r, _ in recorded.get("puzzlebot/ground_truth")}
    checked = 0
    for _, raw, _ in recorded.get("puzzlebot/odom"):
        gt = truth.get(stamp(raw))
        if gt is None:
            continue
        p, g = raw["pose"]["pose"]["position"], gt["pose"]["position"]
        cov = np.array(raw["pose"]["covariance"]).reshape(6, 6)
        sigma = math.sqrt(cov[0, 0] + cov[1, 1])
        err = math.hypot(p["x"] - g["x"], p["y"] - g["y"])
        # 4 sigma of the propagated covariance plus one tick of quantisation per wheel
        assert err <= 4 * sigma + 2 * (2 * math.pi / 1632) * 0.05, (err, sigma)
        dyaw = yaw_of(raw["pose"]["pose"]["orientation"]) - yaw_of(gt["pose"]["orientation"])
        dyaw = math.atan2(math.sin(dyaw), math.cos(dyaw))
        assert abs(dyaw) <= 4 * math.sqrt(cov[5, 5]) + 2 * (2 * math.pi / 1632) * 0.05 / 0.19
        checked += 1
    assert checked > 300
    last = recorded.get("puzzlebot/odom")[-1][1]
    assert last["pose"]["pose"]["position"]["x"] > 0.1  # it moved along the square


def test_tf_carries_odom_to_base_footprint_at_the_odom_stamp(recorded):
    odom = {stamp(r): r for _, r, _ in recorded.get("puzzlebot/odom")}
    matched = 0
    wheels_seen = set()
    for _, msg, enc in recorded.get("puzzlebot/tf"):
        assert enc == "application/msgpack;tf2_msgs/msg/TFMessage"
        for t in msg["transforms"]:
            if t["child_frame_id"] == "base_footprint":
                assert t["header"]["frame_id"] == "odom"
                o = odom.get(stamp(t))
                if o is not None:
                    assert t["transform"]["translation"]["x"] == o["pose"]["pose"]["position"]["x"]
                    assert t["transform"]["rotation"] == o["pose"]["pose"]["orientation"]
                    matched += 1
            else:
                assert t["header"]["frame_id"] == "base_link"
                wheels_seen.add(t["child_frame_id"])
    assert matched > 300
    assert wheels_seen == {"wheel_right_link", "wheel_left_link"}


def test_joint_states_are_the_wheel_speeds_of_the_odom_twist(recorded):
    odom = {stamp(r): r for _, r, _ in recorded.get("puzzlebot/odom")}
    checked = 0
    for _, js, _ in recorded.get("puzzlebot/joint_states"):
        assert js["name"] == ["wheel_right_joint", "wheel_left_joint"]
        o = odom.get(stamp(js))
        if o is None:
            continue
        v, w = o["twist"]["twist"]["linear"]["x"], o["twist"]["twist"]["angular"]["z"]
        # the measured wheel speeds (tick increments over integer-ns intervals) and the inverse
        # kinematics of odom's twist (the same increments over float-second intervals)
        assert js["velocity"][0] == pytest.approx((v + w * 0.19 / 2) / 0.05, rel=1e-6, abs=1e-9)
        assert js["velocity"][1] == pytest.approx((v - w * 0.19 / 2) / 0.05, rel=1e-6, abs=1e-9)
        checked += 1
    assert checked > 200
    positions = np.array([js["position"] for _, js, _ in recorded.get("puzzlebot/joint_states")])
    assert positions[-1, 0] > positions[0, 0]  # wheels turn forward on the square


def test_joint_positions_are_the_measured_encoder_angles(recorded):
    """Like joint_state_broadcaster: the encoders' positions, not an integral of the twist."""
    wheels = {stamp(r): r for _, r, _ in recorded.get("puzzlebot/wheels")}
    checked = 0
    for _, js, _ in recorded.get("puzzlebot/joint_states"):
        w = wheels.get(stamp(js))
        if w is None:
            continue
        assert js["position"][0] == pytest.approx(w["right_ticks"] * 2 * math.pi / 1632, abs=1e-9)
        assert js["position"][1] == pytest.approx(w["left_ticks"] * 2 * math.pi / 1632, abs=1e-9)
        checked += 1
    assert checked > 200


def test_a_late_subscriber_receives_the_statics(pipeline):
    _, session, _ = pipeline
    replies = [r for r in session.get("puzzlebot/tf_static", timeout=3.0) if r.ok is not None]
    assert len(replies) == 1
    msg = msgspec.msgpack.decode(replies[0].ok.payload.to_bytes())
    by_child = {t["child_frame_id"]: t for t in msg["transforms"]}
    assert by_child["odom"]["header"]["frame_id"] == "map"
    assert by_child["base_link"]["header"]["frame_id"] == "base_footprint"
    assert by_child["base_link"]["transform"]["translation"]["z"] == 0.05
    assert {
        "chassis",
        "caster_link",
        "base_laser",
        "camera_link",
        "camera_link_optical",
        "imu_link",
    } <= set(by_child)
    assert by_child["imu_link"]["header"]["frame_id"] == "base_link"


def test_bad_input_is_counted_skipped_and_the_pipeline_keeps_running(pipeline):
    _, session, _ = pipeline
    before = node_info(session, "puzzlebot", "localisation")["counters"].get("rejected", 0)
    wheels = Codec(WheelEncoders)
    good = msgspec.to_builtins(WheelEncoders(right_speed=1.0, left_speed=1.0))
    nan = dict(good, right_speed=float("nan"))
    inf = dict(good, left_speed=float("-inf"))
    bad_payloads = [
        b"\xc1not msgpack",
        msgspec.msgpack.encode(nan),
        msgspec.msgpack.encode(inf),
        Codec(JointState).encode(JointState(name=["x"], position=[1.0])),
        msgspec.msgpack.encode({"header": "not a header"}),
    ]
    for payload in bad_payloads:
        session.put("puzzlebot/wheels", payload)
    # a sample whose encoding names another type is refused as the wrong type
    session.put(
        "puzzlebot/wheels",
        wheels.encode(WheelEncoders()),
        encoding="application/msgpack;sensor_msgs/msg/JointState",
    )
    session.put("puzzlebot/odom", b"garbage")
    session.put("puzzlebot/joint_states", b"garbage")
    counters = wait_counters(
        session,
        "puzzlebot",
        "localisation",
        lambda c: c.get("rejected", 0) - before >= len(bad_payloads) + 1,
    )
    assert counters["rejected"] - before == len(bad_payloads) + 1
    # each service counts its own: waited for, not read once (they answer at their own pace)
    wait_counters(session, "puzzlebot", "tf_tree", lambda c: c.get("rejected", 0) >= 2)
    wait_counters(session, "puzzlebot", "joint_states", lambda c: c.get("rejected", 0) >= 1)
    # still running, still right
    rec = Recorder(session, "puzzlebot/**")
    try:
        rec.wait("puzzlebot/odom", 50)
        truth = {stamp(r): r for _, r, _ in rec.get("puzzlebot/ground_truth")}
        paired = [
            (raw, truth[stamp(raw)])
            for _, raw, _ in rec.get("puzzlebot/odom")[-20:]
            if stamp(raw) in truth
        ]
        assert len(paired) >= 10, len(paired)  # compared against the truth, not skipped
        for raw, gt in paired:
            assert abs(raw["pose"]["pose"]["position"]["x"] - gt["pose"]["position"]["x"]) < 0.05
    finally:
        rec.close()
    assert node_info(session, "puzzlebot", "localisation")["counters"].get("handler errors", 0) == 0
