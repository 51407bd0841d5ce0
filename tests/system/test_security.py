"""A secured deployment (issue 12): TLS with mutual authentication and a default-deny ACL.
Every denial is shown to have no effect, seen from another session (denied puts are dropped
silently), never by reading the config back."""

from __future__ import annotations

import json
import math
import time

import msgspec
import pytest
import zenoh
from conftest import (
    SERVICES,
    SIM_RATE_HZ,
    Recorder,
    free_port,
    node_info,
    odos_cli,
    service_group,
    wait_for,
)

from odos.config import ZenohParameters
from odos.runtime import zenoh_config
from odos.security import make_certs
from schemas import Codec, Header, Odometry, Time, Twist, Vector3

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]


def session_as(certs, identity: str, endpoint: str, **tls) -> zenoh.Session:
    """A session with one identity's config file as odos opens it (its relative paths are
    relative to the file), plus ``tls`` overrides."""
    conf = zenoh_config(
        ZenohParameters(config=str(certs / f"{identity}.json5"), connect=[endpoint]),
        mode="client",
        listen=[],
    )
    for key, value in tls.items():
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    return zenoh.open(conf)


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    certs = tmp_path_factory.mktemp("certs")
    make_certs(certs)
    with service_group(tmp_path_factory.mktemp("logs")) as group:
        endpoint = f"tls/127.0.0.1:{free_port()}"
        group.start_router(endpoint, "--secure", str(certs))
        for name in SERVICES:  # the gyro fused too: its key is under the ACL like the others
            group.start_service(
                name, "-e", endpoint, "--secure", str(certs), "-p", "localisation.imu_fusion=gyro"
            )
        with session_as(certs, "monitor", endpoint) as monitor:
            group.wait_alive(monitor, "puzzlebot", SERVICES)
            yield certs, endpoint, monitor, group


def test_every_service_works_and_monitor_reads_everything(secured):
    certs, endpoint, monitor, _ = secured
    for key in (
        "puzzlebot/odom",
        "puzzlebot/tf",
        "puzzlebot/joint_states",
        "puzzlebot/ground_truth",
        "puzzlebot/wheels",
        "puzzlebot/imu",
    ):
        assert Recorder(monitor, key).wait_all(20), key
    info = [
        msgspec.msgpack.decode(r.ok.payload.to_bytes())
        for r in monitor.get("odos/info/puzzlebot/localisation/*", timeout=3)
        if r.ok is not None
    ]
    assert info[0]["counters"].get("gyro fusion began", 0) >= 1, info[0]["counters"]
    # joint_states measures the wheel positions secured too (an outside tester's: the ACL let
    # it read odom only, so secured it integrated the twist without a word)
    joints = wait_for(
        lambda: node_info(monitor, "puzzlebot", "joint_states")["counters"].get(
            "received puzzlebot/wheels", 0
        ),
        20,
        "joint_states given the wheels",
    )
    assert joints > 0
    statics = [r.ok for r in monitor.get("puzzlebot/tf_static", timeout=3) if r.ok is not None]
    assert statics
    nodes = odos_cli("nodes", "-e", endpoint, "--secure", str(certs), "--as", "monitor")
    assert nodes.returncode == 0, nodes.stderr
    assert all(s in nodes.stdout for s in SERVICES)


def test_monitor_cannot_publish_odom_call_set_pose_or_fake_a_token(secured):
    certs, endpoint, monitor, _ = secured
    with session_as(certs, "operator", endpoint) as witness:
        odom = Recorder(witness, "puzzlebot/odom")
        odom.wait_all(20)
        fake = Codec(Odometry).encode(
            Odometry(
                header=Header(stamp=Time(sec=1), frame_id="odom"), child_frame_id="base_footprint"
            )
        )
        pub = monitor.declare_publisher("puzzlebot/odom")
        for _ in range(50):
            pub.put(fake, encoding="application/msgpack;nav_msgs/msg/Odometry")
            monitor.put("puzzlebot/odom", fake)
        # set_pose by monitor: no answer, and the pose does not move to (5, 5)
        replies = list(monitor.get("puzzlebot/localisation/set_pose?x=5;y=5;yaw=0", timeout=2))
        assert all(r.ok is None for r in replies)
        token = monitor.liveliness().declare_token("odos/alive/puzzlebot/localisation/4242")
        n = len(odom.items)
        odom.wait_all(n + 50)
        assert not any(o["header"]["stamp"]["sec"] == 1 for o in odom.items)  # no fake arrived
        x = [o["pose"]["pose"]["position"]["x"] for o in odom.items[n:]]
        assert max(x) < 2.0  # the square is 1 m: the robot was never moved to x = 5
        pids = [
            str(r.ok.key_expr)
            for r in witness.liveliness().get("odos/alive/puzzlebot/localisation/*", timeout=2)
            if r.ok is not None
        ]
        assert not any(p.endswith("/4242") for p in pids) and len(pids) == 1
        probe = odos_cli("probe", "localisation", "-e", endpoint, "--secure", str(certs))
        assert probe.returncode == 0, probe.stdout + probe.stderr
        token.undeclare()
        pub.undeclare()


def test_a_service_identity_cannot_publish_anothers_output(secured):
    certs, endpoint, _, _ = secured
    with (
        session_as(certs, "encoder_bridge", endpoint) as rogue,
        session_as(certs, "operator", endpoint) as witness,
    ):
        tf = Recorder(witness, "puzzlebot/tf")
        tf.wait_all(5)
        for _ in range(30):
            rogue.put(
                "puzzlebot/tf",
                msgspec.msgpack.encode(
                    {"transforms": [{"header": {"frame_id": "odom"}, "child_frame_id": "intruder"}]}
                ),
            )
        n = len(tf.items)
        tf.wait_all(n + 30)
        assert not any(t["child_frame_id"] == "intruder" for m in tf.items for t in m["transforms"])


def test_monitor_cannot_feed_localisation_a_gyro(secured):
    """A fake gyro from monitor never reaches localisation: had one sample arrived, its frame
    would be refused and counted under that frame's name; no such count appears, and another
    session sees none of them."""
    certs, endpoint, monitor, _ = secured
    fake = msgspec.msgpack.encode(
        {
            "header": {"stamp": {"sec": int(time.time()) + 1}, "frame_id": "intruder_imu"},
            "angular_velocity": {"z": 3.0},
        }
    )
    with session_as(certs, "operator", endpoint) as witness:
        imu = Recorder(witness, "puzzlebot/imu")
        imu.wait_all(20)
        pub = monitor.declare_publisher("puzzlebot/imu")
        for _ in range(50):
            pub.put(fake, encoding="application/msgpack;sensor_msgs/msg/Imu")
        n = len(imu.items)
        imu.wait_all(n + 50)  # the real gyro went on meanwhile
        assert not any(m["header"]["frame_id"] == "intruder_imu" for m in imu.items)
        info = [
            msgspec.msgpack.decode(r.ok.payload.to_bytes())
            for r in witness.get("odos/info/puzzlebot/localisation/*", timeout=3)
            if r.ok is not None
        ]
        counters = info[0]["counters"]
        assert counters.get("gyro fusion began", 0) >= 1
        assert not [k for k in counters if "intruder_imu" in k], counters
        pub.undeclare()


def test_operator_drives_cmd_vel_and_sets_the_pose(secured):
    certs, endpoint, _, _ = secured
    with session_as(certs, "operator", endpoint) as op:
        reply = [r for r in op.get("puzzlebot/localisation/set_pose?x=3;y=-1;yaw=0.5", timeout=3)]
        assert reply and reply[0].ok is not None
        odom = Recorder(op, "puzzlebot/odom")
        first = odom.wait_all(1)[0]["pose"]["pose"]["position"]
        assert math.hypot(first["x"] - 3, first["y"] + 1) < 0.1
        cmd = Codec(Twist).encode(Twist(linear=Vector3(x=0.0), angular=Vector3(z=1.0)))
        pub = op.declare_publisher("puzzlebot/cmd_vel")
        n = len(odom.items)
        for _ in range(30):
            pub.put(cmd, encoding="application/msgpack;geometry_msgs/msg/Twist")
            time.sleep(0.02)
        twists = [o["twist"]["twist"] for o in odom.wait_all(n + 20)[n:]]
        obeyed = [t for t in twists if t["angular"]["z"] == pytest.approx(1.0, abs=0.05)]
        assert obeyed, twists[-3:]  # it turned as the operator said ...
        # ... in place: no forward speed beyond one tick's worth in 10 ms (0.0096 m/s), none on
        # average
        v = [t["linear"]["x"] for t in obeyed]
        assert max(map(abs, v)) < 0.02 and abs(sum(v) / len(v)) < 3e-3, v
        pub.undeclare()


@pytest.mark.parametrize("how", ["plain tcp", "tls without identity", "another CA"])
def test_strangers_are_refused(secured, tmp_path, how):
    certs, endpoint, _, _ = secured
    port = endpoint.rsplit(":", 1)[1]
    if how == "plain tcp":
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf)
        return
    if how == "tls without identity":
        conf = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": {"root_ca_certificate": str(certs / "ca.pem")}}},
        }
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        return
    other = tmp_path / "other"
    make_certs(other)  # a monitor certificate from another CA
    with pytest.raises(zenoh.ZError):
        session_as(other, "monitor", endpoint, root_ca_certificate=str(certs / "ca.pem"))


def test_another_folders_identity_is_told_the_handshake_failed_not_to_start_a_router(
    secured, tmp_path
):
    """A monitor.json5 of another `odos certs` folder (consistent in itself: no file check can
    see it) said "cannot reach the Zenoh router ... start one with `odos router`" while the
    router ran (an outside tester's): it now says that the router answered and the TLS
    handshake failed."""
    _, endpoint, _, _ = secured
    other = tmp_path / "other"
    make_certs(other)
    nodes = odos_cli("nodes", "--secure", str(other), "-e", endpoint)
    assert nodes.returncode == 2, nodes.stderr
    assert nodes.stderr.strip() == (
        f"odos nodes: error: cannot join the Zenoh router at {endpoint}: a router listens at "
        f"{endpoint} but the TLS handshake failed: its certificate and this identity's are not "
        f"of one CA (another `odos certs` folder?)"
    )


def test_odos_up_secure_runs_everything_over_tls(tmp_path):
    certs = tmp_path / "certs"
    made = odos_cli("certs", str(certs))
    assert made.returncode == 0, made.stderr
    port = free_port()
    proc = odos_cli(
        "up",
        "--secure",
        str(certs),
        "-l",
        f"tls/127.0.0.1:{port}",
        "--duration",
        "3",
        "--log-dir",
        str(tmp_path / "logs"),
        timeout=90,
    )
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stdout.splitlines() if line.startswith("x ")]
    assert (
        lines and float(lines[-1].split()[-2]) > SIM_RATE_HZ / 2
    )  # odom at the sim's rate, read as monitor


def test_a_robots_key_has_no_effect_on_another_robot(tmp_path):
    """`odos certs --robots robot1,robot2`: robot2's encoder_bridge key feeding robot1's wheels,
    and robot2's operator key driving or moving robot1, change nothing on robot1 (seen from
    another session: its pose stays on its ground truth, no fake sample arrives, no command
    is received), while robot1's own operator moves it and robot2's key feeds robot2."""
    certs = tmp_path / "certs"
    made = odos_cli("certs", str(certs), "--robots", "robot1,robot2")
    assert made.returncode == 0, made.stderr
    with service_group(tmp_path / "logs") as group:
        endpoint = f"tls/127.0.0.1:{free_port()}"
        group.start_router(endpoint, "--secure", str(certs))
        for name in ("encoder_bridge", "localisation"):  # robot1's own identities, by --ns
            group.start_service(name, "-e", endpoint, "--secure", str(certs), "--ns", "robot1")
        with (
            session_as(certs, "monitor", endpoint) as monitor,
            session_as(certs / "robot2", "encoder_bridge", endpoint) as rogue,
            session_as(certs / "robot2", "operator", endpoint) as rogue_op,
            session_as(certs / "robot1", "operator", endpoint) as op,
        ):
            group.wait_alive(monitor, "robot1", ("encoder_bridge", "localisation"))
            wheels, odom = Recorder(monitor, "robot1/wheels"), Recorder(monitor, "robot1/odom")
            truth = Recorder(monitor, "robot1/ground_truth")
            real = wheels.wait_all(5)[-1]
            fake = dict(real, right_ticks=real["right_ticks"] + 50_000, left_ticks=0)
            fake["header"] = dict(real["header"], frame_id="intruder")
            received = "received robot1/cmd_vel"
            before = node_info(monitor, "robot1", "encoder_bridge")["counters"].get(received, 0)
            pub = rogue.declare_publisher("robot1/wheels")
            cmd = rogue_op.declare_publisher("robot1/cmd_vel")
            twist = Codec(Twist).encode(Twist(angular=Vector3(z=3.0)))
            for _ in range(50):
                pub.put(msgspec.msgpack.encode(fake), encoding="application/msgpack")
                rogue.put("robot1/wheels", msgspec.msgpack.encode(fake))
                cmd.put(twist, encoding="application/msgpack;geometry_msgs/msg/Twist")
            moved = list(rogue_op.get("robot1/localisation/set_pose?x=5;y=5;yaw=0", timeout=2))
            assert all(r.ok is None for r in moved)
            n = len(odom.items)
            odom.wait_all(n + 100)
            assert not any(w["header"]["frame_id"] == "intruder" for w in wheels.items)
            info = node_info(monitor, "robot1", "encoder_bridge")["counters"]
            assert info.get(received, 0) == before  # no command from robot2's operator
            last, true = odom.items[-1]["pose"]["pose"]["position"], truth.items[-1]["pose"]
            assert (
                math.hypot(last["x"] - true["position"]["x"], last["y"] - true["position"]["y"])
                < 0.05
            )
            assert not any(o["twist"]["twist"]["angular"]["z"] > 2.9 for o in odom.items[n:])
            # the same actions with the right keys do take effect
            ok = list(op.get("robot1/localisation/set_pose?x=5;y=5;yaw=0", timeout=3))
            assert ok and ok[0].ok is not None
            n = len(odom.items)
            odom.wait_all(n + 20)  # samples in flight before the reply came may precede it
            assert any(
                math.hypot(
                    o["pose"]["pose"]["position"]["x"] - 5, o["pose"]["pose"]["position"]["y"] - 5
                )
                < 0.3
                for o in odom.items[n:]
            )
            own = Recorder(monitor, "robot2/wheels")
            wait_routed_as(rogue, "robot2/wheels")
            rogue.put("robot2/wheels", msgspec.msgpack.encode(fake))
            assert own.wait_all(1)[0]["header"]["frame_id"] == "intruder"
            pub.undeclare()
            cmd.undeclare()


def wait_routed_as(session, key, timeout=10.0):
    pub = session.declare_publisher(key)
    deadline = time.monotonic() + timeout
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline, f"no subscriber of {key} reached this session"
        time.sleep(0.02)
    pub.undeclare()


def test_ros2_inside_the_acl_end_to_end(tmp_path, monkeypatch):
    """--secure with ROS 2 (rmw_zenoh): zenoh-ros2-sdk's own ROS 2 publishers, as the `ros2`
    identity, drive the wheel topics; odom on the ROS key integrates exactly their samples.
    monitor reads the ROS odom but its own wheel samples (a spin) have no effect."""
    pytest.importorskip("zenoh_ros2_sdk")
    import zenoh_ros2_sdk.session as sdk_session
    from test_ros2_interop import STORE, rmw_key
    from zenoh_ros2_sdk import ROS2Publisher

    certs = tmp_path / "certs"
    make_certs(certs)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    tls = "transport/link/tls"
    monkeypatch.setenv(
        "ZENOH_CONFIG_OVERRIDE",
        ";".join(
            [
                'mode="client"',
                f'connect/endpoints=["{endpoint}"]',
                "listen/endpoints=[]",
                "scouting/multicast/enabled=false",
                f'{tls}/root_ca_certificate="{certs / "ca.pem"}"',
                f"{tls}/enable_mtls=true",
                f'{tls}/connect_certificate="{certs / "ros2.pem"}"',
                f'{tls}/connect_private_key="{certs / "ros2.key"}"',
            ]
        ),
    )
    with service_group(tmp_path / "logs") as group:
        group.start_router(endpoint, "--secure", str(certs))
        for name in ("encoder_bridge", "localisation"):
            group.start_service(
                name, "-e", endpoint, "--secure", str(certs), "-p", "ros2.format=rmw_zenoh"
            )
        try:
            with (
                session_as(certs, "monitor", endpoint) as monitor,
                session_as(certs, "ros2", endpoint) as ros_side,
                session_as(certs, "monitor", endpoint) as intruder,
            ):
                group.wait_alive(monitor, "puzzlebot", ("encoder_bridge", "localisation"))
                odom_key = rmw_key("/puzzlebot/odom", "nav_msgs/msg/Odometry")
                odom, seen_by_monitor = (
                    Recorder(ros_side, odom_key, decode=False),
                    Recorder(monitor, odom_key, decode=False),
                )
                wheels_native = Recorder(monitor, "puzzlebot/wheels")
                native = Recorder(monitor, "puzzlebot/odom")
                rights = Recorder(
                    monitor, rmw_key("/VelocityEncR", "std_msgs/msg/Float32"), decode=False
                )
                lefts = Recorder(
                    monitor, rmw_key("/VelocityEncL", "std_msgs/msg/Float32"), decode=False
                )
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
                wait_for(lambda: all(p.pub.matching_status.matching for p in pubs), what="match")
                fake_r = intruder.declare_publisher(
                    rmw_key("/VelocityEncR", "std_msgs/msg/Float32")
                )
                fake_l = intruder.declare_publisher(
                    rmw_key("/VelocityEncL", "std_msgs/msg/Float32")
                )
                spin = [
                    STORE.serialize_cdr(
                        STORE.types["std_msgs/msg/Float32"](data=v), "std_msgs/msg/Float32"
                    )
                    for v in (9.0, -9.0)
                ]
                n = 60
                for _ in range(n):
                    pubs[0].publish(data=4.0)
                    pubs[1].publish(data=4.0)
                    for fake, cdr in zip(
                        (fake_r, fake_l), spin, strict=True
                    ):  # a spin, from monitor
                        fake.put(bytes(cdr), attachment=bytes(33))
                    time.sleep(0.01)
                rights.wait_all(n)
                lefts.wait_all(n)
                assert len(rights.items) == len(lefts.items) == n  # the peer's samples only

                def ros_odom():
                    return [
                        STORE.deserialize_cdr(p, "nav_msgs/msg/Odometry") for p, _ in odom.items
                    ]

                def stamp(h):
                    return (h["sec"], h["nanosec"]) if isinstance(h, dict) else (h.sec, h.nanosec)

                # until localisation has integrated the last wheel pair (its native odom is
                # reliable; the ROS mirror, as rmw_zenoh's, may drop under load)
                wait_for(
                    lambda: (
                        wheels_native.items
                        and native.items
                        and stamp(native.items[-1]["header"]["stamp"])
                        == stamp(wheels_native.items[-1]["header"]["stamp"])
                    ),
                    what="the odom of the last wheel pair",
                )
                odom.wait_all(10)
                counters = node_info(monitor, "puzzlebot", "encoder_bridge")["counters"]
                assert counters["received /VelocityEncR"] == counters["received /VelocityEncL"] == n
                assert seen_by_monitor.items  # monitor reads the ROS odom
                msgs = ros_odom()
                first, last = msgs[0], msgs[-1]
                dt = (
                    last.header.stamp.sec
                    - first.header.stamp.sec
                    + (last.header.stamp.nanosec - first.header.stamp.nanosec) / 1e9
                )
                # the peer's straight run, integrated: at most R * 4 rad/s * the time it covered
                # (less by the intervals of pairs a loaded machine left unpaired, counted), and
                # straight: one of monitor's spin samples would have turned it
                v = 0.05 * 4.0
                assert dt > 0.3 and 0.5 * v * dt < last.pose.pose.position.x <= v * dt + 1e-6
                assert last.pose.pose.position.y == 0 and last.pose.pose.orientation.z == 0
        finally:
            if sdk_session.ZenohSession._instance is not None:
                sdk_session.ZenohSession._instance.close()
