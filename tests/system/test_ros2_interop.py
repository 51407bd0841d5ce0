"""ROS 2 on the wire, proven against an independent ROS 2 peer (issue 10): zenoh-ros2-sdk for
keys, attachments, tokens and a real ROS 2 publisher, rosbags for CDR, and zenoh-ext
AdvancedSubscribers configured as rmw_zenoh_cpp (and zenoh-bridge-ros2dds) configure their
transient-local subscriptions. None of it is odos code.

The peer drives the wheel topics for a known motion (straight, then a spin in place) and checks
odom, tf, joint_states and a late tf_static subscriber against the analytic pose, computed from
the stamps the peer's own samples carried."""

from __future__ import annotations

import math
import os
import random
import struct
import subprocess
import sys
import time

import msgspec
import pytest
import zenoh
import zenoh.ext
from conftest import (
    ROOT,
    SERVICES,
    Recorder,
    cli_env,
    client,
    node_info,
    service_group,
    start_router,
    wait_counters,
    wait_for,
)
from rosbags.typesys import Stores, get_typestore
from zenoh_ros2_sdk import keyexpr as sdk_keys
from zenoh_ros2_sdk.attachment import Attachment as SdkAttachment
from zenoh_ros2_sdk.utils import ros2_to_dds_type

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]

STORE = get_typestore(Stores.ROS2_HUMBLE)
R, B = 0.05, 0.19  # the Puzzlebot's nominal wheel radius and separation (odos's defaults), m
STRAIGHT = (4.0, 4.0)  # rad/s right, left
SPIN = (4.0, -4.0)


def rmw_key(topic: str, ros_type: str, domain: int = 0) -> str:
    """The peer's own idea of an rmw_zenoh key (the SDK's builder, rosbags' hash)."""
    return sdk_keys.topic_keyexpr(
        domain, topic, ros2_to_dds_type(ros_type), STORE.hash_rihs01(ros_type)
    )


def cdr(ros_type: str, **fields) -> bytes:
    cls = STORE.types[ros_type]
    return bytes(STORE.serialize_cdr(cls(**fields), ros_type))


def put_wheel_pair(pubs: dict, seq, gid: bytes, t_ns: int, wr: float, wl: float) -> None:
    """One wheel pair as the robot sends it: right at ``t_ns``, left 1 us later (the pair's
    stamp), each with zenoh-ros2-sdk's own rmw_zenoh attachment."""
    for side, speed, t in (("right", wr, t_ns), ("left", wl, t_ns + 1000)):
        att = SdkAttachment(next(seq), t, gid).to_bytes()
        pubs[side].put(cdr("std_msgs/msg/Float32", data=speed), attachment=att)


def analytic_pose(pairs: list[tuple[int, float, float]]) -> tuple[float, float, float]:
    """Exact dead reckoning of (stamp ns, wR, wL) pairs, each speed the mean over the interval
    that ends at its stamp; the first pair is the reference. Straight and spin-in-place segments
    only, so the closed form is exact."""
    x = y = th = 0.0
    for (t0, _, _), (t1, wr, wl) in zip(pairs, pairs[1:], strict=False):
        dt = (t1 - t0) / 1e9
        v, w = R * (wr + wl) / 2, R * (wr - wl) / B
        assert v == 0 or w == 0
        x += v * dt * math.cos(th)
        y += v * dt * math.sin(th)
        th += w * dt
    return x, y, (th + math.pi) % (2 * math.pi) - math.pi


def late_static_subscriber(session, key: str, got: list):
    """A transient-local subscription as rmw_zenoh_cpp declares it for /tf_static (history with
    late-publisher detection, depth samples, heartbeat recovery, subscriber detection)."""
    return zenoh.ext.declare_advanced_subscriber(
        session,
        key,
        lambda s: got.append(s.payload.to_bytes()),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        subscriber_detection=True,
    )


def odos_stack(tmp, *params):
    group = service_group(tmp)
    endpoint = start_router(group)
    for name in SERVICES:
        group.start_service(name, "-e", endpoint, *params)
    return group, endpoint


def frames(tf_payload: bytes) -> dict[str, tuple[str, object]]:
    msg = STORE.deserialize_cdr(tf_payload, "tf2_msgs/msg/TFMessage")
    return {t.child_frame_id: (t.header.frame_id, t.transform) for t in msg.transforms}


@pytest.fixture
def sdk_env(monkeypatch):
    """zenoh-ros2-sdk's session: a client of our router, no listener, no scouting."""
    import zenoh_ros2_sdk.session as sdk_session

    monkeypatch.setenv(
        "ZENOH_CONFIG_OVERRIDE",
        'mode="client";listen/endpoints=[];scouting/multicast/enabled=false',
    )
    yield
    if sdk_session.ZenohSession._instance is not None:
        sdk_session.ZenohSession._instance.close()


def test_rmw_zenoh_ros2_peer_drives_the_wheels_and_reads_odom_tf_joint_states(tmp_path, sdk_env):
    from zenoh_ros2_sdk import ROS2Publisher, get_topic_names_and_types

    # the peer stamps each side as it sends it, one after the other from one Python thread: on
    # a loaded machine the two sends of a pair came more than 5 ms (and, at load 10, 9 ms) apart
    # and the pair was refused (counted "unpaired"). The pairer joins each side to the closest
    # pending one of the other, and this peer's sides alternate, so a window of 50 ms still pairs
    # each right with its own left (the next right is sent after it)
    group, endpoint = odos_stack(
        tmp_path, "-p", "ros2.format=rmw_zenoh", "-p", "ros2.wheel_pair_window=0.05"
    )
    port = int(endpoint.rsplit(":", 1)[1])
    with group, client(endpoint) as peer:
        group.wait_alive(peer, "puzzlebot", SERVICES)
        odom = Recorder(peer, rmw_key("/puzzlebot/odom", "nav_msgs/msg/Odometry"), decode=False)
        tf = Recorder(peer, rmw_key("/puzzlebot/tf", "tf2_msgs/msg/TFMessage"), decode=False)
        joints = Recorder(
            peer, rmw_key("/puzzlebot/joint_states", "sensor_msgs/msg/JointState"), decode=False
        )
        right_seen = Recorder(peer, rmw_key("/VelocityEncR", "std_msgs/msg/Float32"), decode=False)
        left_seen = Recorder(peer, rmw_key("/VelocityEncL", "std_msgs/msg/Float32"), decode=False)
        # a real ROS 2 publisher of the robot's topics (the SDK computes its own type hash)
        pubs = [
            ROS2Publisher(
                topic=t,
                msg_type="std_msgs/msg/Float32",
                msg_definition="float32 data",
                router_ip="127.0.0.1",
                router_port=port,
            )
            for t in ("/VelocityEncR", "/VelocityEncL")
        ]
        assert pubs[0].type_hash == STORE.hash_rihs01("std_msgs/msg/Float32")
        wait_for(lambda: all(p.pub.matching_status.matching for p in pubs), what="matching")
        n = 0
        for wr, wl, steps in ((*STRAIGHT, 60), (*SPIN, 60)):
            for _ in range(steps):
                pubs[0].publish(data=wr)
                pubs[1].publish(data=wl)
                n += 1
                time.sleep(0.01)
        rights, lefts = right_seen.wait_all(n), left_seen.wait_all(n)
        got = odom.wait_all(n)
        tf.wait_all(n)
        joints.wait_all(n)
        # the peer's view: its own stamps, paired by sequence number
        pairs = []
        for (rp, ra), (lp, la) in zip(rights, lefts, strict=False):
            r, l_ = SdkAttachment.from_bytes(ra), SdkAttachment.from_bytes(la)
            assert r.sequence_id == l_.sequence_id
            wr = STORE.deserialize_cdr(rp, "std_msgs/msg/Float32").data
            wl = STORE.deserialize_cdr(lp, "std_msgs/msg/Float32").data
            pairs.append((max(r.timestamp_ns, l_.timestamp_ns), wr, wl))
        x, y, yaw = analytic_pose(pairs)
        last = STORE.deserialize_cdr(got[-1][0], "nav_msgs/msg/Odometry")
        q = last.pose.pose.orientation
        assert (last.header.frame_id, last.child_frame_id) == ("odom", "base_footprint")
        assert last.pose.pose.position.x == pytest.approx(x, abs=1e-6)
        assert last.pose.pose.position.y == pytest.approx(y, abs=1e-6)
        assert 2 * math.atan2(q.z, q.w) == pytest.approx(yaw, abs=1e-6)
        # it really moved: the straight part's distance over the peer's own stamps (a loaded
        # machine stretches the 10 ms sleeps, so no wall-clock duration is assumed)
        straight_s = (pairs[59][0] - pairs[0][0]) / 1e9
        assert x == pytest.approx(R * 4.0 * straight_s, rel=0.2) and abs(yaw) > 1.0
        assert last.twist.twist.angular.z == pytest.approx(R * 8.0 / B, rel=1e-6)
        # every sample carries rmw_zenoh's 33-byte attachment: sequence from 1, one GID
        atts = [SdkAttachment.from_bytes(a) for _, a in got]
        assert [a.sequence_id for a in atts] == list(range(1, len(atts) + 1))
        assert {len(a.gid) for a in atts} == {16} and len({a.gid for a in atts}) == 1
        assert abs(atts[-1].timestamp_ns - time.time_ns()) < 30e9
        # tf at the odom's pose and stamp; joint_states with the wheel speeds
        # the newest that has it, in a snapshot (more tf arrives meanwhile: reading the list's
        # last item twice read two different messages once, a KeyError)
        last_tf = next(
            f for f in (frames(p) for p, _ in reversed(list(tf.items))) if "base_footprint" in f
        )
        parent, transform = last_tf["base_footprint"]
        assert parent == "odom" and transform.translation.x == pytest.approx(x, abs=1e-6)
        js = STORE.deserialize_cdr(joints.items[-1][0], "sensor_msgs/msg/JointState")
        assert list(js.name) == ["wheel_right_joint", "wheel_left_joint"]
        assert list(js.velocity) == pytest.approx(list(SPIN), abs=1e-9)
        # a subscriber that joins late still gets the whole static tree (tf2's static listener)
        statics: list[bytes] = []
        sub = late_static_subscriber(
            peer, rmw_key("/puzzlebot/tf_static", "tf2_msgs/msg/TFMessage"), statics
        )
        wait_for(lambda: statics, what="late tf_static")
        sub.undeclare()
        tree = frames(statics[0])
        assert tree["odom"][0] == "map" and tree["base_link"][0] == "base_footprint"
        assert tree["base_link"][1].translation.z == pytest.approx(0.05)
        assert {"caster_link", "base_laser", "camera_link_optical"} <= set(tree)
        # the ROS graph, as `ros2 topic list -t` sees it through the SDK's discovery
        topics = dict(
            get_topic_names_and_types(
                domain_id=0, router_ip="127.0.0.1", router_port=port, timeout=1.0
            )
        )
        for name, ros_type in [
            ("/puzzlebot/odom", "nav_msgs/msg/Odometry"),
            ("/puzzlebot/tf", "tf2_msgs/msg/TFMessage"),
            ("/puzzlebot/tf_static", "tf2_msgs/msg/TFMessage"),
            ("/puzzlebot/joint_states", "sensor_msgs/msg/JointState"),
            ("/VelocityEncR", "std_msgs/msg/Float32"),
            ("/cmd_vel", "geometry_msgs/msg/Twist"),
        ]:
            assert ros_type in topics.get(name, []), (name, topics)
        for p in pubs:
            p.close()


def ntp_stamp(session, t_ns: int):
    return zenoh.Timestamp(
        zenoh.NTP64(t_ns // 1_000_000_000, t_ns % 1_000_000_000), session.new_timestamp().get_id()
    )


def test_bridge_format_reads_the_robots_topics_and_serves_ddss_laptop(tmp_path):
    group, endpoint = odos_stack(tmp_path, "-p", "ros2.format=bridge")
    with group, client(endpoint) as bridge:
        group.wait_alive(bridge, "puzzlebot", SERVICES)
        odom = Recorder(bridge, "odom", decode=False)  # /odom through a bridge with no namespace
        cmd = Recorder(bridge, "cmd_vel", decode=False)
        pubs = {k: bridge.declare_publisher(k) for k in ("VelocityEncR", "VelocityEncL")}
        wait_for(lambda: all(p.matching_status.matching for p in pubs.values()), what="matching")
        # a bridge with timestamping on stamps each sample: the robot's time, exact here (and
        # never ahead of the wall clock: Zenoh's HLC does not take stamps from the future)
        t0 = time.time_ns()
        sent = []
        for k, (wr, wl) in enumerate([STRAIGHT] * 50 + [SPIN] * 50):
            t = t0 + k * 10_000_000
            time.sleep(max(0.0, (t - time.time_ns()) / 1e9))
            pubs["VelocityEncR"].put(
                cdr("std_msgs/msg/Float32", data=wr), timestamp=ntp_stamp(bridge, t)
            )
            pubs["VelocityEncL"].put(
                cdr("std_msgs/msg/Float32", data=wl), timestamp=ntp_stamp(bridge, t + 1_000)
            )
            sent.append((t + 1_000, wr, wl))
        got = odom.wait_all(len(sent))
        assert all(att is None for _, att in got)  # the bridge format has no attachment
        x, y, yaw = analytic_pose(sent)
        last = STORE.deserialize_cdr(got[-1][0], "nav_msgs/msg/Odometry")
        q = last.pose.pose.orientation
        # the stamps crossed as NTP64 (2^-32 s resolution): well under a micrometre here
        assert last.pose.pose.position.x == pytest.approx(x, abs=1e-6)
        assert 2 * math.atan2(q.z, q.w) == pytest.approx(yaw, abs=1e-6)
        assert last.header.stamp.sec * 10**9 + last.header.stamp.nanosec == pytest.approx(
            sent[-1][0], abs=1000
        )
        # a late DDS reader behind the laptop's bridge: transient-local tf_static
        statics: list[bytes] = []
        sub = zenoh.ext.declare_advanced_subscriber(
            bridge,
            "tf_static",
            lambda s: statics.append(s.payload.to_bytes()),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
            subscriber_detection=True,
        )
        wait_for(lambda: statics, what="late tf_static through the bridge")
        sub.undeclare()
        assert frames(statics[0])["odom"][0] == "map"
        # odos's own cmd_vel is offered to the robot on /cmd_vel
        bridge.put(
            "puzzlebot/cmd_vel",
            msgspec.msgpack.encode(
                {
                    "linear": {"x": 0.1, "y": 0.0, "z": 0.0},
                    "angular": {"x": 0.0, "y": 0.0, "z": 0.3},
                }
            ),
            encoding="application/msgpack;geometry_msgs/msg/Twist",
        )
        twist = STORE.deserialize_cdr(cmd.wait_all(1)[0][0], "geometry_msgs/msg/Twist")
        assert (twist.linear.x, twist.angular.z) == (0.1, 0.3)


def test_bad_ros_input_is_counted_and_never_half_integrated(tmp_path):
    # the stamps are t0 + a few ms whenever the samples are sent (seconds later on a loaded
    # machine): a wide clock_tolerance keeps them on the stream's clock
    group, endpoint = odos_stack(
        tmp_path, "-p", "ros2.format=rmw_zenoh", "-p", "localisation.clock_tolerance=60"
    )
    with group, client(endpoint) as peer:
        group.wait_alive(peer, "puzzlebot", SERVICES)
        odom = Recorder(peer, rmw_key("/puzzlebot/odom", "nav_msgs/msg/Odometry"), decode=False)
        keys = {
            s: rmw_key(t, "std_msgs/msg/Float32")
            for s, t in (("right", "/VelocityEncR"), ("left", "/VelocityEncL"))
        }
        pubs = {s: peer.declare_publisher(k) for s, k in keys.items()}
        wait_for(lambda: all(p.matching_status.matching for p in pubs.values()), what="matching")
        gid = os.urandom(16)
        seq = iter(range(1, 1000))
        t0 = time.time_ns()

        def put(side, speed, t_ns, attachment=None, payload=None):
            att = (
                SdkAttachment(next(seq), t_ns, gid).to_bytes() if attachment is None else attachment
            )
            pubs[side].put(
                payload if payload is not None else cdr("std_msgs/msg/Float32", data=speed),
                attachment=None if att == b"" else att,
            )

        def rejected():
            return node_info(peer, "puzzlebot", "encoder_bridge")["counters"].get("rejected", 0)

        put("right", 4.0, t0)
        put("left", 4.0, t0 + 1000)  # a good pair: the reference
        odom.wait_all(1)
        good = SdkAttachment(1, t0, gid).to_bytes()
        bad = [
            ("right", dict(attachment=b"")),  # no attachment
            ("right", dict(attachment=good[:20])),  # malformed attachment
            ("right", dict(payload=b"\x07\x07\x00\x00" + struct.pack("<f", 4.0))),  # CDR header
            ("right", dict(payload=b"\x00\x01\x00\x00\x01")),  # truncated CDR
            ("right", dict(speed=math.nan)),  # NaN speed
        ]
        for side, kw in bad:
            put(side, kw.pop("speed", 4.0), t0 + 10_000_000, **kw)
        wait_for(lambda: rejected() >= len(bad), what="bad input counted")
        put("right", 4.0, t0 + 20_000_000)  # its left never comes ...
        put("right", 4.0, t0 + 30_000_000)  # ... and the next right finds no partner either
        put("left", 4.0, t0 + 30_001_000)  # a good pair
        odom.wait_all(2)
        # encoder_bridge takes its copy in batches (ros2_copy_period): this stage first
        wait_counters(peer, "puzzlebot", "encoder_bridge", lambda c: c["published"] >= 2)
        put("right", 4.0, t0 + 5_000_000)  # stamps going backwards
        put("left", 4.0, t0 + 5_001_000)
        wait_for(lambda: rejected() >= len(bad) + 3, what="backwards stamps counted")
        counters = node_info(peer, "puzzlebot", "encoder_bridge")["counters"]
        assert counters["rejected"] == len(bad) + 3  # 5 bad, 1 unpaired, 2 backwards
        assert counters["published"] == 2  # only the two good pairs reached localisation
        time.sleep(0.3)  # nothing else may arrive (this is the assertion, not a sync)
        assert len(odom.items) == 2
        last = STORE.deserialize_cdr(odom.items[-1][0], "nav_msgs/msg/Odometry")
        # dt = 30 ms between the two pairs (stamps as float seconds: ~1e-8 m of rounding)
        assert last.pose.pose.position.x == pytest.approx(R * 4.0 * 0.030, abs=1e-7)
        # counted under named reasons; logged once per reason (the limiter)
        by_reason = {
            k[len("rejected ") :]: v for k, v in counters.items() if k.startswith("rejected /")
        }
        assert by_reason == {
            "/VelocityEncR: attachment": 2,  # missing, then malformed
            "/VelocityEncR: CDR header": 1,
            "/VelocityEncR: not a std_msgs/msg/Float32 in CDR (N bytes": 1,
            "/VelocityEncR: non-finite speed": 1,
            "/VelocityEncR: unpaired right sample": 1,
            "/VelocityEncR: stamp not after the last pair": 1,
            "/VelocityEncL: stamp not after the last pair": 1,
        }
        log = group.log(next(p for n, p in group.procs if n == "encoder_bridge"))
        for reason in (
            "attachment: missing",
            "CDR header: 07070000",
            "not a std_msgs/msg/Float32 in CDR",
            "non-finite speed: right wheel",
            "unpaired right sample",
            "stamp not after the last pair: right wheel",
        ):
            assert reason in log, reason
        assert "attachment: 20 bytes" not in log  # the same reason again: counted, not logged
        assert "Traceback" not in log


def test_a_configuration_whose_bridge_keys_collide_is_refused(tmp_path):
    import subprocess
    import sys

    from conftest import ROOT, odos_cli

    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.localisation",
            "-p",
            "ros2.format=bridge",
            "-p",
            "ros2.namespace=/puzzlebot",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert (
        "ros2.bridge_namespace" in proc.stderr
        and "set ros2.bridge_namespace = 'ros2'" in proc.stderr
    )
    assert odos_cli("config", "show", "-p", "ros2.format=bridge").returncode == 0


def test_one_wheel_pair_stamped_a_day_ahead_does_not_lock_odom(tmp_path):
    """Issue 19, point 3: the pair a day ahead is refused against the receipt time; the genuine
    pairs around it are integrated as if it had never come (the analytic pose of those)."""
    group, endpoint = odos_stack(tmp_path, "-p", "ros2.format=rmw_zenoh")
    with group, client(endpoint) as peer:
        group.wait_alive(peer, "puzzlebot", SERVICES)
        odom = Recorder(peer, rmw_key("/puzzlebot/odom", "nav_msgs/msg/Odometry"), decode=False)
        pubs = {
            s: peer.declare_publisher(rmw_key(t, "std_msgs/msg/Float32"))
            for s, t in (("right", "/VelocityEncR"), ("left", "/VelocityEncL"))
        }
        wait_for(lambda: all(p.matching_status.matching for p in pubs.values()), what="matching")
        gid = os.urandom(16)
        seq = iter(range(1, 1000))

        def put_pair(t_ns, wr, wl):
            put_wheel_pair(pubs, seq, gid, t_ns, wr, wl)

        t0 = time.time_ns()
        genuine = []
        for k in range(20):
            if k == 10:  # a robot whose clock glitched once: a day ahead
                put_pair(t0 + k * 20_000_000 + 86_400 * 10**9, 4.0, 4.0)
            t = t0 + k * 20_000_000
            time.sleep(max(0.0, (t - time.time_ns()) / 1e9))
            put_pair(t, *STRAIGHT)
            genuine.append((t + 1000, *STRAIGHT))
        got = odom.wait_all(len(genuine))
        last = STORE.deserialize_cdr(got[-1][0], "nav_msgs/msg/Odometry")
        x, _, _ = analytic_pose(genuine)
        assert last.pose.pose.position.x == pytest.approx(x, abs=1e-6)
        assert last.header.stamp.sec * 10**9 + last.header.stamp.nanosec == pytest.approx(
            genuine[-1][0], abs=1000
        )
        counters = wait_counters(  # its copy of the pairs comes in batches (ros2_copy_period)
            peer, "puzzlebot", "encoder_bridge", lambda c: c["published"] >= len(genuine)
        )
        assert counters["published"] == len(genuine)
        off = {k: v for k, v in counters.items() if "off the stream's clock" in k}
        assert list(off.values()) == [1, 1], counters  # the right and the left of that pair
        log = group.log(next(p for n, p in group.procs if n == "encoder_bridge"))
        assert "off the stream's clock" in log and "Traceback" not in log


def test_random_bytes_on_a_wheel_topic_are_one_counter_and_one_log_line(tmp_path):
    """Eight random bytes a sample with a valid attachment (the soak's finding): each refusal
    named its bytes in its kind ('CDR header 517c5d90'), so 50,000 of them made 44,000 counters,
    a 2 MB info reply and a log line each. Now one counter, one line, and odom never moved."""
    group, endpoint = odos_stack(tmp_path, "-p", "ros2.format=rmw_zenoh")
    with group, client(endpoint) as peer:
        group.wait_alive(peer, "puzzlebot", SERVICES)
        odom = Recorder(peer, rmw_key("/puzzlebot/odom", "nav_msgs/msg/Odometry"), decode=False)
        pub = peer.declare_publisher(
            rmw_key("/VelocityEncR", "std_msgs/msg/Float32"),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        wait_for(lambda: pub.matching_status.matching, what="matching")
        rng = random.Random(7)
        gid, t0, n = os.urandom(16), time.time_ns(), 2000
        for i in range(n):  # a first byte other than 0: never a CDR header
            payload = bytes([rng.randrange(1, 256)]) + rng.randbytes(7)
            pub.put(payload, attachment=SdkAttachment(i + 1, t0 + i * 1000, gid).to_bytes())
        counters = wait_counters(
            peer, "puzzlebot", "localisation", lambda c: c.get("rejected", 0) >= n
        )
        kinds = sorted(k for k in counters if k.startswith("rejected /VelocityEncR"))
        assert kinds == ["rejected /VelocityEncR: CDR header"], kinds[:5]
        assert counters["rejected /VelocityEncR: CDR header"] == n
        log = group.log(next(p for name, p in group.procs if name == "localisation"))
        assert log.count("rejected input on /VelocityEncR") == 1, log[-2000:]
        assert "Traceback" not in log and not odom.items


def test_a_burst_from_a_second_publisher_a_day_ahead_never_takes_the_stream_over(tmp_path):
    """The soak's finding: while the robot streamed at 50 Hz, a second publisher (its own gid)
    sent 12 consistent pairs stamped a day ahead, 0.5 ms apart; five in a row looked like a
    restarted robot, localisation resynchronised to them and published odom a day ahead with
    their speeds. A run must now also last (two of the stream's intervals, 20 ms at least) with
    no genuine sample between: the burst is refused whole, odom stays the robot's."""
    group, endpoint = odos_stack(tmp_path, "-p", "ros2.format=rmw_zenoh")
    with group, client(endpoint) as peer, client(endpoint) as stranger:
        group.wait_alive(peer, "puzzlebot", SERVICES)
        odom = Recorder(peer, rmw_key("/puzzlebot/odom", "nav_msgs/msg/Odometry"), decode=False)
        topics = (("right", "/VelocityEncR"), ("left", "/VelocityEncL"))
        keys = {s: rmw_key(t, "std_msgs/msg/Float32") for s, t in topics}
        robot = {s: peer.declare_publisher(k) for s, k in keys.items()}
        fake = {s: stranger.declare_publisher(k) for s, k in keys.items()}
        everyone = [*robot.values(), *fake.values()]
        wait_for(lambda: all(p.matching_status.matching for p in everyone), what="matching")
        seq = iter(range(1, 10_000))
        robot_gid, fake_gid = os.urandom(16), os.urandom(16)

        def put_pair(pubs, gid, t_ns, wr, wl):
            put_wheel_pair(pubs, seq, gid, t_ns, wr, wl)

        t0 = time.time_ns()
        genuine = []
        for k in range(40):
            t = t0 + k * 20_000_000
            time.sleep(max(0.0, (t - time.time_ns()) / 1e9))
            put_pair(robot, robot_gid, t, *STRAIGHT)
            genuine.append((t + 1000, *STRAIGHT))
            if k == 20:  # right after a genuine pair: the burst, within one of its intervals
                for j in range(12):
                    put_pair(fake, fake_gid, t + 86_400 * 10**9 + j * 500_000, 2.0, -2.0)
        got = odom.wait_all(len(genuine))
        stamps = []
        for raw, _ in got:
            m = STORE.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
            stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
        assert max(stamps) <= genuine[-1][0] + 1000, "odom stamped a day ahead"
        last = STORE.deserialize_cdr(got[-1][0], "nav_msgs/msg/Odometry")
        x, _, _ = analytic_pose(genuine)
        assert last.pose.pose.position.x == pytest.approx(x, abs=1e-6)
        assert abs(last.pose.pose.orientation.z) < 1e-9  # none of the stranger's spin
        counters = node_info(peer, "puzzlebot", "localisation")["counters"]
        assert not any("resynchronised" in k for k in counters), counters


def test_an_impossible_wheel_pair_is_refused_under_the_robots_topics(tmp_path):
    """A pair at 10,000 rad/s (finite, fresh stamps) is refused by localisation, counted and
    logged under the robot's two topics it came from, not under {ns}/wheels, a key localisation
    does not read when the wheels come from ROS 2 (the soak's finding); odom never moves."""
    group, endpoint = odos_stack(tmp_path, "-p", "ros2.format=rmw_zenoh")
    with group, client(endpoint) as peer:
        group.wait_alive(peer, "puzzlebot", SERVICES)
        odom = Recorder(peer, rmw_key("/puzzlebot/odom", "nav_msgs/msg/Odometry"), decode=False)
        topics = (("right", "/VelocityEncR"), ("left", "/VelocityEncL"))
        pubs = {s: peer.declare_publisher(rmw_key(t, "std_msgs/msg/Float32")) for s, t in topics}
        wait_for(lambda: all(p.matching_status.matching for p in pubs.values()), what="matching")
        seq, gid, t0 = iter(range(1, 100)), os.urandom(16), time.time_ns()
        put_wheel_pair(pubs, seq, gid, t0, *STRAIGHT)  # the reference
        odom.wait_all(1)
        put_wheel_pair(pubs, seq, gid, t0 + 20_000_000, 1e4, 1e4)
        key = "rejected /VelocityEncR+/VelocityEncL"
        counters = wait_counters(
            peer, "puzzlebot", "localisation", lambda c: any(k.startswith(key) for k in c)
        )
        assert not any("puzzlebot/wheels" in k for k in counters if "rejected" in k), counters
        log = group.log(next(p for name, p in group.procs if name == "localisation"))
        assert "rejected input on /VelocityEncR+/VelocityEncL" in log and "1e+04 rad/s" in log
        assert len(odom.items) == 1


def test_a_services_ros2_node_builds_the_cdr_typestore_before_its_first_message(router):
    """Built by the first ROS 2 message instead (0.18 CPU-s), it held that message 0.15-0.3 s:
    test_imu's bridged gyro came that late first, the stream learnt a clock offset that far
    behind its own, and a genuine sample after a sender's stall was refused as ahead (two full
    `make test` runs). A fresh process, so nothing else built it before."""
    script = (
        "import sys\n"
        "from odos.config import load_config\n"
        "from odos.ros2 import cdr\n"
        "from odos.runtime import Node\n"
        "s = load_config(flags={'zenoh.connect': sys.argv[1], 'ros2.format': 'bridge'},"
        " env={}).settings\n"
        "node = Node('encoder_bridge', s)\n"
        "before = cdr._TYPESTORE is not None\n"
        "node.ros2()\n"
        "print(before, cdr._TYPESTORE is not None)\n"
        "node.close()\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script, router],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
        env=cli_env(),
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "True"], out.stdout
