import math

import msgspec
import pytest

import schemas as s
from schemas import Codec, DecodeError, Keys


def test_odometry_is_a_plain_messagepack_map_with_ros_field_names():
    msg = s.Odometry(
        header=s.Header(stamp=s.Time(sec=12, nanosec=5), frame_id="odom"),
        child_frame_id="base_footprint",
        pose=s.PoseWithCovariance(pose=s.Pose(position=s.Point(x=1.5, y=-2.0))),
    )
    raw = msgspec.msgpack.decode(Codec(s.Odometry).encode(msg))  # untyped: any decoder sees this
    assert raw["header"]["frame_id"] == "odom"
    assert raw["header"]["stamp"] == {"sec": 12, "nanosec": 5}
    assert raw["child_frame_id"] == "base_footprint"
    assert raw["pose"]["pose"]["position"]["x"] == 1.5
    assert raw["pose"]["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert len(raw["pose"]["covariance"]) == 36
    assert set(raw["twist"]) == {"twist", "covariance"}


@pytest.mark.parametrize("cls", list(s.MESSAGE_TYPES.values()))
def test_every_message_round_trips_and_names_its_type(cls):
    if cls is s.NodeInfo:
        msg = cls(service="a", ns="b", host="h", pid=1, version="0", started=0.0)
    elif cls is s.SetPose:  # no defaults: a request must say where the robot is
        msg = cls(x=1.0, y=2.0, yaw=0.5)
        with pytest.raises(s.DecodeError, match="missing required field"):
            Codec(cls).decode(b"\x80")  # an empty map must not mean the origin
    else:
        msg = cls()
    codec = Codec(cls)
    assert codec.decode(codec.encode(msg)) == msg
    assert codec.encoding == "application/msgpack;" + cls.ros_type
    assert s.type_from_encoding(codec.encoding) is cls


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_rejected_naming_field_and_value(bad):
    raw = msgspec.to_builtins(s.Odometry())
    raw["pose"]["pose"]["position"]["y"] = bad
    with pytest.raises(DecodeError) as exc:
        Codec(s.Odometry).decode(msgspec.msgpack.encode(raw))
    assert exc.value.field == "pose.pose.position.y"
    assert "pose.pose.position.y" in str(exc.value) and "not a finite number" in str(exc.value)


def test_wrong_type_and_garbage_are_decode_errors():
    with pytest.raises(DecodeError, match="unknown field `name`"):
        Codec(s.Odometry).decode(Codec(s.JointState).encode(s.JointState(name=["a"])))
    with pytest.raises(DecodeError, match="undecodable"):
        Codec(s.WheelEncoders).decode(b"\xc1\xff")
    raw = {"header": {"stamp": {"sec": 1, "nanosec": 2_000_000_000}}}
    with pytest.raises(DecodeError) as exc:
        Codec(s.WheelEncoders).decode(msgspec.msgpack.encode(raw))
    assert exc.value.field == "header.stamp.nanosec" and exc.value.value == 2_000_000_000


def test_time_conversions():
    t = s.Time.from_sec(1248446188.323)  # a double resolves 0.24 us at this magnitude
    assert t.sec == 1248446188 and abs(t.nanosec - 323_000_000) < 250
    assert s.Time.from_sec(-1.5) == s.Time(sec=-2, nanosec=500_000_000)
    assert s.Time.from_nanoseconds(3_000_000_001).to_sec() == pytest.approx(3.000000001)
    with pytest.raises(ValueError):
        s.Time.from_sec(math.nan)


def test_keys_follow_the_namespace():
    k = Keys()
    assert (k.wheels, k.odom, k.tf, k.tf_static, k.joint_states, k.cmd_vel, k.ground_truth) == (
        "puzzlebot/wheels",
        "puzzlebot/odom",
        "puzzlebot/tf",
        "puzzlebot/tf_static",
        "puzzlebot/joint_states",
        "puzzlebot/cmd_vel",
        "puzzlebot/ground_truth",
    )
    assert Keys("robot1").odom == "robot1/odom"
    with pytest.raises(ValueError, match="namespace"):
        Keys("bad ns*")
