"""The fixed-layout CDR encoders of the hot types give the bytes rosbags' serializer gives, and
rosbags' deserializer (an independent implementation) reads back every field."""

from __future__ import annotations

import math
import struct

import pytest
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from odos.ros2 import cdr
from odos.ros2.cdr_fixed import decode_float32
from schemas import (
    Float32,
    Header,
    JointState,
    Odometry,
    Point,
    Pose,
    PoseWithCovariance,
    Quaternion,
    TFMessage,
    Time,
    Transform,
    TransformStamped,
    Twist,
    TwistWithCovariance,
    Vector3,
)

finite = st.floats(-1e6, 1e6, allow_nan=False)
names = st.text(st.characters(codec="utf-8", exclude_characters="\0"), max_size=12)
stamps = st.builds(Time, sec=st.integers(-(2**31), 2**31 - 1), nanosec=st.integers(0, 999_999_999))
headers = st.builds(Header, stamp=stamps, frame_id=names)


def vec(x):
    return Vector3(x=x[0], y=x[1], z=x[2])


odometries = st.builds(
    lambda h, child, p, c1, c2, t: Odometry(
        header=h,
        child_frame_id=child,
        pose=PoseWithCovariance(
            pose=Pose(
                position=Point(x=p[0], y=p[1], z=p[2]),
                orientation=Quaternion(x=p[3], y=p[4], z=p[5], w=p[6]),
            ),
            covariance=c1,
        ),
        twist=TwistWithCovariance(
            twist=Twist(linear=vec(t[:3]), angular=vec(t[3:])), covariance=c2
        ),
    ),
    headers,
    names,
    st.lists(finite, min_size=7, max_size=7),
    st.lists(finite, min_size=36, max_size=36),
    st.lists(finite, min_size=36, max_size=36),
    st.lists(finite, min_size=6, max_size=6),
)
transforms = st.builds(
    lambda h, child, v: TransformStamped(
        header=h,
        child_frame_id=child,
        transform=Transform(
            translation=vec(v[:3]), rotation=Quaternion(x=v[3], y=v[4], z=v[5], w=v[6])
        ),
    ),
    headers,
    names,
    st.lists(finite, min_size=7, max_size=7),
)
tf_messages = st.builds(TFMessage, transforms=st.lists(transforms, max_size=4))
joint_states = st.integers(0, 4).flatmap(
    lambda n: st.builds(
        JointState,
        header=headers,
        name=st.lists(names, min_size=n, max_size=n),
        position=st.lists(finite, min_size=n, max_size=n),
        velocity=st.lists(finite, max_size=n),
        effort=st.lists(finite, max_size=3),
    )
)


@settings(max_examples=examples(60), deadline=None)
@given(msg=st.one_of(odometries, tf_messages, joint_states))
def test_fixed_layout_bytes_are_rosbags_bytes_and_read_back(msg):
    fast = cdr.encode(msg)
    assert fast == cdr.encode_generic(msg)
    back = cdr.decode(fast, type(msg))  # rosbags' deserializer underneath
    assert back == msg


def test_float32_fast_path_reads_both_endiannesses_and_leaves_odd_input_to_rosbags():
    le = b"\x00\x01\x00\x00" + struct.pack("<f", 4.5)
    be = b"\x00\x00\x00\x00" + struct.pack(">f", -2.25)
    assert decode_float32(le) == 4.5 and decode_float32(be) == -2.25
    assert cdr.decode(le, Float32).data == 4.5
    assert math.isnan(cdr.decode(b"\x00\x01\x00\x00" + struct.pack("<f", math.nan), Float32).data)
    assert decode_float32(b"\x00\x01\x00\x00\x01") is None
    with pytest.raises(cdr.CdrError):
        cdr.decode(b"\x00\x01\x00\x00\x01", Float32)
    with pytest.raises(cdr.CdrError):
        cdr.decode(b"\x07\x07\x00\x00" + struct.pack("<f", 4.0), Float32)
