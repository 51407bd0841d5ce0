"""The ROS 2 wire formats against independent implementations (issue 10): the type hashes
against rosbags' hash_rihs01, keys and liveliness tokens against zenoh-ros2-sdk's builders,
CDR against rosbags' own serializer; the attachment, QoS strings and the wheel pairing."""

import math
import struct

import msgspec
import pytest
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore
from zenoh_ros2_sdk import keyexpr as sdk_keys
from zenoh_ros2_sdk.entity import EndpointEntity, EntityKind, NodeEntity
from zenoh_ros2_sdk.utils import ros2_to_dds_type

from odos.config import load_config
from odos.errors import ConfigError
from odos.ros2 import (
    TRANSIENT_LOCAL_1,
    TYPE_HASHES,
    Attachment,
    AttachmentError,
    CdrError,
    PairingError,
    WheelPairer,
    bridge_key,
    dds_type_name,
    decode,
    encode,
    encode_attachment,
    endpoint_token,
    gid_of,
    node_token,
    rmw_zenoh_key,
    ros2_topics,
    source_timestamp_ns,
)
from schemas import Float32, Header, Odometry, Point, Pose, PoseWithCovariance, Time

STORE = get_typestore(Stores.ROS2_HUMBLE)


@pytest.mark.parametrize("ros_type", sorted(TYPE_HASHES))
def test_type_hashes_equal_rosbags_hash_rihs01(ros_type):
    assert TYPE_HASHES[ros_type] == STORE.hash_rihs01(ros_type)


def test_data_keys_equal_zenoh_ros2_sdk():
    for topic, ros_type in [
        ("/puzzlebot/odom", "nav_msgs/msg/Odometry"),
        ("/VelocityEncR", "std_msgs/msg/Float32"),
        ("/tf_static", "tf2_msgs/msg/TFMessage"),
    ]:
        assert dds_type_name(ros_type) == ros2_to_dds_type(ros_type)
        assert rmw_zenoh_key(7, topic, ros_type) == sdk_keys.topic_keyexpr(
            7, topic, ros2_to_dds_type(ros_type), STORE.hash_rihs01(ros_type)
        )
    assert rmw_zenoh_key(0, "/puzzlebot/odom", "nav_msgs/msg/Odometry") == (
        "0/puzzlebot/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc97dc7fb7502f8714462c526d369e35"
        "b603cfc34d946e3f2eda2766dfec6e0"
    )


def test_liveliness_tokens_equal_zenoh_ros2_sdk():
    node = NodeEntity(
        domain_id=0,
        session_id="abc123",
        node_id=4,
        node_name="localisation",
        namespace="/puzzlebot",
        enclave="%",
    )
    assert node_token(
        0, "abc123", 4, "/puzzlebot", "localisation"
    ) == sdk_keys.node_liveliness_keyexpr(node)
    qos = TRANSIENT_LOCAL_1.token()
    ep = EndpointEntity(
        node=node,
        entity_id=9,
        kind=EntityKind.PUBLISHER,
        name="/puzzlebot/tf_static",
        dds_type_name=ros2_to_dds_type("tf2_msgs/msg/TFMessage"),
        type_hash=STORE.hash_rihs01("tf2_msgs/msg/TFMessage"),
        qos=qos,
    )
    assert endpoint_token(
        0,
        "abc123",
        4,
        9,
        "MP",
        "/puzzlebot",
        "localisation",
        "/puzzlebot/tf_static",
        "tf2_msgs/msg/TFMessage",
        TRANSIENT_LOCAL_1,
    ) == sdk_keys.endpoint_liveliness_keyexpr(ep)


def test_qos_strings_are_rmw_zenohs():
    assert TRANSIENT_LOCAL_1.token() == ":1:,1:,:,:,,"  # tf_static: transient local, depth 1
    assert (
        ros2_topics(load_config(env={}).settings.ros2, "puzzlebot").odom.qos.token()
        == "::,10:,:,:,,"
    )
    assert (
        ros2_topics(load_config(env={}).settings.ros2, "p").right_wheel.qos.token()
        == "2::,5:,:,:,,"
    )  # best effort, as micro-ROS sensor data


def test_gid_is_xxh3_128_of_the_token_little_endian():
    import xxhash

    token = "@ros2_lv/0/z/0/1/MP/%/%/n/%odom/nav_msgs::msg::dds_::Odometry_/h/::,10:,:,:,,"
    assert gid_of(token) == xxhash.xxh3_128(token.encode()).digest()[::-1]
    assert len(gid_of(token)) == 16


def test_attachment_layout_and_refusals():
    a = Attachment(3, 1_700_000_000_123_456_789, bytes(range(16)))
    raw = a.encode()
    assert len(raw) == 33 and raw[:16] == struct.pack("<qq", 3, 1_700_000_000_123_456_789)
    assert raw[16] == 16 and Attachment.decode(raw) == a
    for bad, reason in [
        (None, "missing"),
        (raw[:20], "20 bytes"),
        (raw[:16] + b"\x08" + raw[17:], "GID length byte 8"),
    ]:
        with pytest.raises(AttachmentError, match=reason):
            Attachment.decode(bad)
        with pytest.raises(AttachmentError, match=reason):  # the receive path's own check
            source_timestamp_ns(bad)
    assert source_timestamp_ns(raw) == 1_700_000_000_123_456_789
    assert encode_attachment(3, 1_700_000_000_123_456_789, bytes(range(16))) == raw


def test_cdr_round_trip_equals_rosbags_and_bad_bytes_are_refused():
    odom = Odometry(
        header=Header(stamp=Time(sec=5, nanosec=7), frame_id="odom"),
        child_frame_id="base_footprint",
        pose=PoseWithCovariance(
            pose=Pose(position=Point(x=1.5, y=-2.0)), covariance=[float(i) for i in range(36)]
        ),
    )
    raw = encode(odom)
    assert raw[:4] == b"\x00\x01\x00\x00"
    theirs = STORE.deserialize_cdr(raw, "nav_msgs/msg/Odometry")  # rosbags reads ours
    assert theirs.pose.pose.position.x == 1.5 and theirs.child_frame_id == "base_footprint"
    assert list(theirs.pose.covariance) == [float(i) for i in range(36)]
    assert decode(bytes(STORE.serialize_cdr(theirs, "nav_msgs/msg/Odometry")), Odometry) == odom
    big_endian = bytes(STORE.serialize_cdr(theirs, "nav_msgs/msg/Odometry", little_endian=False))
    assert big_endian[:4] == b"\x00\x00\x00\x00" and decode(big_endian, Odometry) == odom
    with pytest.raises(CdrError, match="CDR header: 01020304"):
        decode(b"\x01\x02\x03\x04" + raw[4:], Odometry)
    with pytest.raises(CdrError, match="not a nav_msgs/msg/Odometry"):
        decode(raw[:40], Odometry)
    assert decode(encode(Float32(data=4.0)), Float32).data == 4.0


def test_pairing_joins_by_stamp_whatever_the_arrival_order():
    p = WheelPairer(0.005)
    # a burst: four rights, then the four lefts
    for k in range(4):
        assert p.add("right", 1_000_000_000 + k * 10_000_000, float(k)) is None
    pairs = [p.add("left", 1_000_000_000 + k * 10_000_000 + 40_000, -float(k)) for k in range(4)]
    assert [(x.right_speed, x.left_speed) for x in pairs] == [(0, 0), (1, -1), (2, -2), (3, -3)]
    assert pairs[-1].stamp_ns == 1_030_040_000  # the later of the two stamps
    assert p.counters["paired"] == 4 and not p.counters["unpaired right"]


def test_pairing_counts_a_partner_that_never_comes_and_refuses_bad_samples():
    p = WheelPairer(0.005)
    p.add("right", 1_000_000_000, 1.0)  # its left never comes
    p.add("right", 1_010_000_000, 2.0)
    pair = p.add("left", 1_010_001_000, 2.0)
    assert (pair.right_speed, pair.left_speed) == (2.0, 2.0)
    assert p.counters["unpaired right"] == 1
    assert p.take_dropped() == ["right"] and p.take_dropped() == []  # handed over once
    with pytest.raises(PairingError, match="non-finite speed: left wheel data nan"):
        p.add("left", 1_020_000_000, math.nan)
    with pytest.raises(PairingError, match="stamp not after the last pair: right wheel"):
        p.add("right", 1_005_000_000, 1.0)  # stamps going backwards
    assert p.counters["non-finite speed"] == 1 and p.counters["stamp not after the last pair"] == 1


@settings(max_examples=examples(100), deadline=None)
@given(
    jitter=st.lists(st.integers(-2_000_000, 2_000_000), min_size=2, max_size=40), order=st.randoms()
)
def test_pairing_never_mixes_samples_of_different_periods(jitter, order):
    """Whatever the arrival order within a period, each pair holds one period's right and left."""
    p = WheelPairer(0.005)
    events = []
    for k, j in enumerate(jitter):
        t = 1_000_000_000 + k * 20_000_000
        events.append([("right", t, float(k)), ("left", t + j, float(k))])
    pairs = []
    for period in events:
        order.shuffle(period)
        for side, t, v in period:
            pair = p.add(side, t, v)
            if pair:
                pairs.append(pair)
    assert len(pairs) == len(jitter)
    assert all(x.right_speed == x.left_speed for x in pairs)


def test_bridge_keys_that_would_land_in_odos_own_keys_are_refused():
    ok = load_config(flags={"ros2.format": "bridge"}, env={}).settings
    topics = ros2_topics(ok.ros2, ok.ns)
    assert [
        bridge_key("", t.name) for t in (topics.odom, topics.tf_static, topics.right_wheel)
    ] == ["odom", "tf_static", "VelocityEncR"]
    with pytest.raises(
        ConfigError,
        match=r"ros2.bridge_namespace: .* /puzzlebot/odom is the "
        r"Zenoh key 'puzzlebot/odom'.*set ros2.bridge_namespace",
    ):
        load_config(flags={"ros2.format": "bridge", "ros2.namespace": "/puzzlebot"}, env={})
    with pytest.raises(ConfigError, match="bridge namespace 'robot1'"):
        load_config(
            flags={"ros2.format": "bridge", "ros2.bridge_namespace": "robot1", "ns": "robot1"},
            env={},
        )
    fixed = load_config(
        flags={
            "ros2.format": "bridge",
            "ros2.namespace": "/puzzlebot",
            "ros2.bridge_namespace": "ros2",
        },
        env={},
    ).settings
    assert bridge_key("ros2", ros2_topics(fixed.ros2, fixed.ns).odom.name) == "ros2/puzzlebot/odom"


def test_domain_comes_from_ros_domain_id_or_the_key():
    from odos.ros2 import domain_id

    p = load_config(env={}).settings.ros2
    assert domain_id(p, env={}) == 0 and domain_id(p, env={"ROS_DOMAIN_ID": "42"}) == 42
    assert domain_id(msgspec.structs.replace(p, domain_id=5), env={"ROS_DOMAIN_ID": "42"}) == 5
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID: 'x'"):
        domain_id(p, env={"ROS_DOMAIN_ID": "x"})
