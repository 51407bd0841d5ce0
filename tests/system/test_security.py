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
from conftest import SERVICES, Recorder, free_port, odos_cli, service_group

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
    assert lines and float(lines[-1].split()[-2]) > 50  # odom at 100 Hz, read as monitor
