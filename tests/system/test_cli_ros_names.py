"""The tools, second round (issue 24): keys as ROS spells them, ROS 2 keys decoded (an
independent rmw_zenoh publisher, zenoh-ros2-sdk; a bridge's liveliness declaration), record
that leaves nothing behind, play with topics, remaps and an offset, hz per topic."""

from __future__ import annotations

import threading
import time

import pytest
from conftest import (
    SIM_RATE_HZ,
    Recorder,
    client,
    odos_cli,
    odos_popen,
    service_group,
    start_router,
    wait_routed,
)

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(240)]


def odos(endpoint, *args, timeout=90):
    return odos_cli(*args, "-e", endpoint, timeout=timeout)


@pytest.fixture(scope="module")
def ros_peers(tmp_path_factory):
    """A router, a ROS 2 node publishing /chatter through rmw_zenoh (zenoh-ros2-sdk: its own
    key, hash, attachment and token), and a bridge-style publisher of /bot/count (CDR on the
    bare key, typed by a zenoh-bridge-ros2dds liveliness token)."""
    import os

    pytest.importorskip("zenoh_ros2_sdk")
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with service_group(tmp_path_factory.mktemp("peers")) as group:
        endpoint = start_router(group)
        port = int(endpoint.rsplit(":", 1)[1])
        os.environ["ZENOH_CONFIG_OVERRIDE"] = (
            'mode="client";listen/endpoints=[];scouting/multicast/enabled=false'
        )
        from zenoh_ros2_sdk import ROS2Publisher

        chatter = ROS2Publisher(
            topic="/chatter",
            msg_type="std_msgs/msg/String",
            msg_definition="string data",
            router_ip="127.0.0.1",
            router_port=port,
        )
        session = client(endpoint)
        token = session.liveliness().declare_token(
            f"@ros2_lv/{session.info.zid()}/MP/bot§count/std_msgs§msg§Int32/:1:1:1,3"
        )
        bridge_pub = session.declare_publisher("bot/count")
        stop = threading.Event()

        def beat():
            n = 0
            while not stop.wait(0.05):
                n += 1
                chatter.publish(data=f"hello {n}")
                cls = store.types["std_msgs/msg/Int32"]
                bridge_pub.put(bytes(store.serialize_cdr(cls(data=n), "std_msgs/msg/Int32")))

        thread = threading.Thread(target=beat, daemon=True)
        thread.start()
        try:
            yield endpoint
        finally:
            stop.set()
            thread.join(5)
            token.undeclare()
            bridge_pub.undeclare()
            session.close()
            import zenoh_ros2_sdk.session as sdk_session

            if sdk_session.ZenohSession._instance is not None:
                sdk_session.ZenohSession._instance.close()
            os.environ.pop("ZENOH_CONFIG_OVERRIDE", None)


def test_topic_list_names_and_types_ros2_keys_in_an_aligned_table(ros_peers):
    ls = odos(ros_peers, "topic", "list", "--listen-time", "1.5")
    assert ls.returncode == 0, ls.stderr
    lines = ls.stdout.splitlines()
    rows = {line.split()[0]: line.split() for line in lines[1:]}
    assert rows["/chatter"][1:2] == ["std_msgs/msg/String"] and "rmw_zenoh" in rows["/chatter"]
    assert rows["/bot/count"][1:2] == ["std_msgs/msg/Int32"] and "bridge" in rows["/bot/count"]
    assert float(rows["/chatter"][2]) > 5
    # every TYPE cell starts in the same column, however long the name
    assert len({line.index(line.split()[1]) for line in lines}) == 1


def test_echo_hz_info_and_record_read_ros2_keys(ros_peers, tmp_path):
    echo = odos(ros_peers, "topic", "echo", "/chatter", "--once")
    assert echo.returncode == 0, echo.stderr
    assert echo.stdout.startswith("data: 'hello ")
    count = odos(ros_peers, "topic", "echo", "/bot/count", "--count", "2", "--csv")
    values = [int(v) for v in count.stdout.split()]
    assert len(values) == 2 and values[1] > values[0] > 0, count.stdout + count.stderr
    info = odos(ros_peers, "topic", "info", "/bot/count", "-v")
    assert "Type: std_msgs/msg/Int32" in info.stdout and "Format: bridge" in info.stdout
    assert "Durability: TRANSIENT_LOCAL" in info.stdout and "KEEP_LAST (3)" in info.stdout
    hz = odos(ros_peers, "topic", "hz", "/chatter", "/bot/count", "--count", "2")
    blocks = hz.stdout.split("/")
    assert "chatter\naverage rate:" in hz.stdout and "bot/count\naverage rate:" in hz.stdout
    assert len(blocks) >= 3, hz.stdout
    out = tmp_path / "ros2bag"
    rec = odos(ros_peers, "record", str(out), "/chatter", "/bot/count", "--duration", "1.5")
    assert rec.returncode == 0, rec.stderr
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(next(out.glob("*.mcap")), "rb") as fh:
        decoded = list(
            make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        )
    by_topic: dict[str, list] = {}
    for schema, channel, _, msg in decoded:
        by_topic.setdefault(channel.topic, []).append((schema.name, msg))
    assert by_topic["/chatter"][0][0] == "std_msgs/msg/String"
    assert by_topic["/chatter"][-1][1].data.startswith("hello ")
    assert by_topic["/bot/count"][0][0] == "std_msgs/msg/Int32"


def test_ros_spelled_keys_and_bad_keys(pipeline):
    endpoint, session, _ = pipeline
    echo = odos(endpoint, "topic", "echo", "/puzzlebot/odom", "--once", "--no-arr")
    assert echo.returncode == 0, echo.stderr
    assert "covariance: '<sequence of 36 values>'" in echo.stdout
    assert "frame_id: 'odom'" in echo.stdout
    csv = odos(
        endpoint,
        "topic",
        "echo",
        "/puzzlebot/odom",
        "--csv",
        "--field",
        "pose.pose.position",
        "--count",
        "2",
    )
    rows = [line.split(",") for line in csv.stdout.splitlines()]
    assert len(rows) == 2 and all(len(r) == 3 for r in rows), csv.stdout + csv.stderr
    assert float(rows[0][2]) == 0.0  # z of a planar robot
    for bad in ("puzzle bot/odom", "a//b", "odom?x"):
        proc = odos(endpoint, "topic", "echo", bad, "--once")
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
        assert (
            "type a ROS name such as /puzzlebot/odom" in proc.stderr and ".rs:" not in proc.stderr
        )
    quiet = odos(endpoint, "topic", "echo", "/puzzlebot/nobody", "--timeout", "1")
    assert "WARNING: topic [/puzzlebot/nobody] does not appear to be published yet" in quiet.stderr
    assert quiet.stderr.count("does not appear") == 1
    info = odos(endpoint, "topic", "info", "/puzzlebot/localisation/set_pose")
    assert "Type: odos_msgs/srv/SetPose (request)" in info.stdout
    assert "Reply type: nav_msgs/msg/Odometry" in info.stdout
    verbose = odos(endpoint, "topic", "info", "/puzzlebot/tf_static", "-v")
    assert "Durability: TRANSIENT_LOCAL" in verbose.stdout and "KEEP_LAST (1)" in verbose.stdout
    rec = Recorder(session, "test/slash")
    wait_routed(endpoint, "test/slash")
    pub = odos(endpoint, "topic", "pub", "-1", "/test/slash", "geometry_msgs/msg/Twist", "{}")
    assert pub.returncode == 0 and "published 1 geometry_msgs/msg/Twist on test/slash" in pub.stdout
    rec.wait("test/slash", 1)
    rec.close()


def test_hz_prints_one_block_per_topic(pipeline):
    endpoint, _, _ = pipeline
    hz = odos(endpoint, "topic", "hz", "/puzzlebot/odom", "puzzlebot/joint_*", "--count", "2")
    assert hz.returncode == 0, hz.stderr
    out = hz.stdout
    assert "/puzzlebot/odom\naverage rate:" in out and "/puzzlebot/joint_states\naverage" in out
    rates = [float(x.split()[-1]) for x in out.splitlines() if x.startswith("average rate:")]
    # the simulator's rate each (odom follows the wheels, joint_states too)
    assert len(rates) >= 3 and all(SIM_RATE_HZ / 2 < r < SIM_RATE_HZ * 1.5 for r in rates[-2:]), out


def test_pub_waits_for_matching_subscribers_and_defaults_to_1_hz(pipeline):
    import subprocess

    from odos.cli.main import build_parser

    endpoint, session, _ = pipeline
    args = build_parser().parse_args(["topic", "pub", "k", "geometry_msgs/msg/Twist"])
    assert args.rate == 1.0  # ros2 topic pub's default
    nobody = odos_popen(
        "topic",
        "pub",
        "-w",
        "1",
        "-t",
        "2",
        "/test/nobody",
        "geometry_msgs/msg/Twist",
        "{}",
        "--wait-timeout",
        "0",
        "-e",
        endpoint,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert nobody.stdout.readline().startswith("Waiting for at least 1 matching subscription")
        assert nobody.poll() is None  # still waiting: nobody subscribes to test/nobody
    finally:
        nobody.kill()
        nobody.communicate(timeout=10)
    rec = Recorder(session, "puzzlebot/cmd_vel")
    try:  # encoder_bridge subscribes: -w 1 is met, both messages go out at the default rate
        pub = odos(
            endpoint,
            "topic",
            "pub",
            "-w",
            "1",
            "-t",
            "2",
            "/puzzlebot/cmd_vel",
            "geometry_msgs/msg/Twist",
            "{linear: {x: 0.1}}",
        )
        assert pub.returncode == 0, pub.stderr
        assert "published 2 geometry_msgs/msg/Twist on puzzlebot/cmd_vel" in pub.stdout
        got = rec.wait("puzzlebot/cmd_vel", 2)
    finally:
        rec.close()
    assert [g[1]["linear"]["x"] for g in got] == [0.1, 0.1]


def test_record_creates_nothing_when_it_cannot_record(pipeline, tmp_path):
    endpoint, _, _ = pipeline
    out = tmp_path / "bag"
    down = odos_cli("record", str(out), "--duration", "1", "-e", "tcp/127.0.0.1:1")
    assert down.returncode == 2 and "cannot reach the Zenoh router" in down.stderr
    assert not out.exists()
    empty = odos(endpoint, "record", str(out), "/nobody/here", "--duration", "1")
    assert empty.returncode == 2 and "no bag written" in empty.stderr
    assert not out.exists()
    ok = odos(endpoint, "record", str(out), "/puzzlebot/odom", "--duration", "1")
    assert ok.returncode == 0, ok.stderr
    assert (out / "metadata.yaml").exists()
    again = odos(endpoint, "record", str(out), "--duration", "1")
    assert again.returncode == 2 and "already exists" in again.stderr


def test_play_selects_topics_remaps_and_starts_at_an_offset(pipeline, tmp_path):
    endpoint, session, _ = pipeline
    from odos.bag import BagWriter, read_bag

    bag = tmp_path / "made"
    writer = BagWriter(bag)
    t0 = 1_700_000_000_000_000_000
    for i in range(40):  # 4 s of odom and joint states at 10 Hz
        stamp = {"sec": 1_700_000_000 + i // 10, "nanosec": (i % 10) * 100_000_000}
        header = {"stamp": stamp, "frame_id": "odom"}
        writer.write(
            "puzzlebot/odom",
            "nav_msgs/msg/Odometry",
            t0 + i * 100_000_000,
            {"header": header, "child_frame_id": "base_footprint"},
        )
        writer.write(
            "puzzlebot/joint_states",
            "sensor_msgs/msg/JointState",
            t0 + i * 100_000_000,
            {"header": header, "name": ["a"], "position": [float(i)]},
        )
    writer.close()
    assert len(list(read_bag(bag))) == 80
    rec = Recorder(session, "replay/**")
    live = Recorder(session, "puzzlebot/joint_states")
    wait_routed(endpoint, "replay/odom")
    proc = odos(
        endpoint,
        "play",
        str(bag),
        "--topics",
        "/puzzlebot/odom",
        "--remap",
        "puzzlebot:=replay",
        "--start-offset",
        "2",
        "--rate",
        "4",
    )
    assert proc.returncode == 0, proc.stderr
    assert "played 20 messages" in proc.stdout
    got = rec.wait("replay/odom", 20)
    rec.close()
    live.close()
    assert [g[1]["header"]["stamp"]["sec"] for g in got] == [1_700_000_002] * 10 + [
        1_700_000_003
    ] * 10
    assert set(rec.samples) == {"replay/odom"}  # joint states not chosen, nothing else mixed
    # the live robot's keys got nothing from the bag (its joint states are the service's)
    assert all(s[1]["name"] != ["a"] for s in live.get("puzzlebot/joint_states"))
    bad = odos(endpoint, "play", str(bag), "--remap", "nothing")
    assert bad.returncode == 2 and "FROM:=TO" in bad.stderr
    none = odos(endpoint, "play", str(bag), "--topics", "/x", "--start-offset", "1")
    assert none.returncode == 2 and "no messages on x after 1.0 s (it lasts 3.9 s" in none.stderr


def test_tf_echo_takes_the_positional_rate_and_waits_for_a_frame_that_comes_later(pipeline):
    import subprocess

    from schemas import Codec, Header, TFMessage, Time, Transform, TransformStamped, Vector3

    endpoint, session, _ = pipeline
    echo = odos_popen(
        "tf",
        "echo",
        "base_link",
        "late_frame",
        "5",
        "--count",
        "2",
        "-e",
        endpoint,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        first = echo.stderr.readline()
        assert first.startswith("Waiting for transform base_link -> late_frame: LookupException")
        codec = Codec(TFMessage)
        pub = session.declare_publisher("puzzlebot/tf", encoding=codec.encoding)
        while echo.poll() is None:  # the frame appears now, and keeps coming until it is shown
            pub.put(
                codec.encode(
                    TFMessage(
                        transforms=[
                            TransformStamped(
                                header=Header(stamp=Time.now(), frame_id="base_link"),
                                child_frame_id="late_frame",
                                transform=Transform(translation=Vector3(x=1.0)),
                            )
                        ]
                    )
                )
            )
            time.sleep(0.05)  # a 20 Hz publisher, as tf_tree would send it
        pub.undeclare()
        out, err = echo.communicate(timeout=30)
    finally:
        if echo.poll() is None:
            echo.kill()
    assert echo.returncode == 0, err
    assert out.count("- Translation: [1.000, 0.000, 0.000]") == 2


def test_plot_any_numeric_field_live_and_ctrl_c_writes_what_was_gathered(pipeline, tmp_path):
    import signal
    import subprocess

    endpoint, session, _ = pipeline
    proc = odos(
        endpoint,
        "plot",
        "/puzzlebot/odom:twist.twist.linear.x",
        "puzzlebot/joint_states:velocity[0]",
        "/puzzlebot/odom:pose.pose.nope",
        "--duration",
        "1.5",
        "--out",
        str(tmp_path / "fields"),
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"wrote {tmp_path / 'fields_fields.png'}"
    assert (tmp_path / "fields_fields.png").stat().st_size > 10_000
    assert "odos plot: /puzzlebot/odom:pose.pose.nope: no field 'nope'" in proc.stderr
    bad = odos(endpoint, "plot", "/puzzlebot/odom:", "--duration", "1")
    assert bad.returncode == 2 and "expected KEY:FIELD" in bad.stderr
    # Ctrl-C of an endless plot writes what it gathered, exit 0
    live = odos_popen(
        "plot",
        "/test/plotted:v",
        "--duration",
        "0",
        "--out",
        str(tmp_path / "ctrl_c"),
        "-e",
        endpoint,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_routed(endpoint, "test/plotted", timeout=60)  # it listens (its Ctrl-C handler too)
        import msgspec

        pub = session.declare_publisher("test/plotted")
        i = 0
        while live.poll() is None:  # a stream that is still flowing when Ctrl-C comes
            i += 1
            pub.put(msgspec.msgpack.encode({"v": float(i)}))
            if i == 50:
                live.send_signal(signal.SIGINT)
            time.sleep(0.02)
        pub.undeclare()
        out, err = live.communicate(timeout=60)
    finally:
        if live.poll() is None:
            live.kill()
    assert live.returncode == 0, err
    assert out.strip() == f"wrote {tmp_path / 'ctrl_c_fields.png'}"
    assert (tmp_path / "ctrl_c_fields.png").stat().st_size > 10_000


def test_param_set_changes_a_live_parameter_refuses_the_others_and_dump_reads_back(
    pipeline, tmp_path
):
    from conftest import node_info

    from odos.config import load_config

    endpoint, session, _ = pipeline
    odom = Recorder(session, "puzzlebot/odom")
    try:
        done = odos(
            endpoint, "param", "set", "encoder_bridge", "encoder_bridge.linear_speed", "0.35"
        )
        assert done.returncode == 0, done.stderr
        assert done.stdout.strip() == "Set parameter successful: encoder_bridge.linear_speed = 0.35"
        # the simulated robot now drives its straight sides at 0.35 m/s: odom says so
        n = 0
        while True:
            got = odom.wait("puzzlebot/odom", n + 50, timeout=60)
            n = len(got)
            if any(abs(o["twist"]["twist"]["linear"]["x"] - 0.35) < 0.02 for _, o, _ in got):
                break
    finally:
        odos(endpoint, "param", "set", "encoder_bridge", "encoder_bridge.linear_speed", "0.2")
        odom.close()
    refused = odos(endpoint, "param", "set", "localisation", "localisation.kr", "0.1")
    assert refused.returncode == 2
    assert "localisation.kr: read once when localisation starts" in refused.stderr
    # the service refuses too (a client that skips odos's check changes nothing)
    reply = list(
        session.get(
            "puzzlebot/encoder_bridge/set_parameters?key=encoder_bridge.rate_hz;value=5",
            timeout=5,
        )
    )
    assert reply[0].err is not None and "read once" in reply[0].err.payload.to_string()
    assert (
        node_info(session, "puzzlebot", "encoder_bridge")["parameters"]["encoder_bridge"]["rate_hz"]
        != 5
    )
    bad = odos(endpoint, "param", "set", "encoder_bridge", "encoder_bridge.linear_speed", "-1")
    assert bad.returncode == 2 and "encoder_bridge.linear_speed" in bad.stderr
    out = tmp_path / "localisation.toml"
    dump = odos(endpoint, "param", "dump", "localisation", "--out", str(out))
    assert dump.returncode == 0, dump.stderr
    running = node_info(session, "puzzlebot", "localisation")["parameters"]
    read = load_config(str(out), env={}).settings
    assert read.localisation.kr == running["localisation"]["kr"]
    assert read.kinematics.wheel_radius == running["kinematics"]["wheel_radius"]
    assert "[zenoh]" not in out.read_text()  # where the router is belongs to the deployment


def test_completion_offers_live_keys_and_frames(pipeline, tmp_path):
    """bash completion (argcomplete) asks the router: keys for topic tools, frames for tf."""
    endpoint, _, _ = pipeline

    def offered(line: str) -> set[str]:
        out = tmp_path / "completions"
        env = {
            "_ARGCOMPLETE": "1",
            "_ARGCOMPLETE_STDOUT_FILENAME": str(out),
            "COMP_LINE": line,
            "COMP_POINT": str(len(line)),
            "PATH": "/usr/bin:/bin",
        }
        odos_cli(env=env)
        return set(out.read_text().replace("\x0b", " ").split())

    assert offered(f"odos topic echo -e {endpoint} /puzzlebot/od") == {"/puzzlebot/odom"}
    frames = offered(f"odos tf echo -e {endpoint} map ")
    assert {"base_footprint", "odom", "wheel_left_link"} <= frames
