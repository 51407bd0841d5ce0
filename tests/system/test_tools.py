"""The tools a ROS user expects (issue 6): topic, record/play, plot, view, --help."""

import asyncio
import contextlib
import json
import struct
import subprocess
import time
from pathlib import Path

import msgspec
import pytest
import zenoh
from conftest import (
    SIM_RATE_HZ,
    Recorder,
    client,
    free_port,
    odos_cli,
    odos_popen,
    service_group,
    start_router,
    wait_for,
    wait_routed,
)

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]


def odos(endpoint, *args, timeout=60):
    return odos_cli(*args, "-e", endpoint, timeout=timeout)


def test_topic_list_echo_and_hz(pipeline):
    endpoint, _, _ = pipeline
    ls = odos(endpoint, "topic", "list", "--listen-time", "1.5")
    assert ls.returncode == 0, ls.stderr
    rows = {line.split()[0]: line.split()[1:] for line in ls.stdout.splitlines()[1:]}
    assert rows["/puzzlebot/odom"][0] == "nav_msgs/msg/Odometry"
    assert rows["/puzzlebot/wheels"][0] == "odos_msgs/msg/WheelEncoders"
    assert rows["/puzzlebot/joint_states"][0] == "sensor_msgs/msg/JointState"
    assert SIM_RATE_HZ / 2 < float(rows["/puzzlebot/odom"][1]) < SIM_RATE_HZ * 1.5
    assert not any(k.startswith("/odos/") for k in rows)
    echo = odos(endpoint, "topic", "echo", "puzzlebot/odom", "--once")
    assert echo.returncode == 0
    assert "  frame_id: 'odom'" in echo.stdout and "child_frame_id: 'base_footprint'" in echo.stdout
    assert echo.stdout.count("---") == 1 and "covariance:\n  - " in echo.stdout
    field = odos(
        endpoint, "topic", "echo", "puzzlebot/joint_states", "--count", "3", "--field", "name"
    )
    assert field.stdout.count("- 'wheel_right_joint'") == 3
    silent = odos(endpoint, "topic", "echo", "puzzlebot/nothing", "--timeout", "1")
    assert (
        silent.returncode == 2 and "no message on puzzlebot/nothing within 1.0 s" in silent.stderr
    )
    hz = odos(endpoint, "topic", "hz", "puzzlebot/odom", "--count", "2")
    lines = [line for line in hz.stdout.splitlines() if line.startswith("average rate:")]
    assert len(lines) == 2 and SIM_RATE_HZ / 2 < float(lines[-1].split()[-1]) < SIM_RATE_HZ * 1.5
    assert "std dev:" in hz.stdout and "window:" in hz.stdout


def test_period_statistics():
    from odos.cli.topic_cmd import period_stats

    rate, lo, hi, std = period_stats([0.0, 0.1, 0.3, 0.4])
    assert rate == pytest.approx(7.5) and (lo, hi) == pytest.approx((0.1, 0.2))
    assert std == pytest.approx(0.04714045, rel=1e-6)


@pytest.fixture(scope="module")
def bag(pipeline, tmp_path_factory):
    """A 2 s recording, and what a test subscriber saw meanwhile."""
    endpoint, session, _ = pipeline
    out = tmp_path_factory.mktemp("bag") / "run1"
    rec = Recorder(session, "puzzlebot/**")
    proc = odos(endpoint, "record", str(out), "--duration", "2")
    rec.close()
    assert proc.returncode == 0, proc.stderr
    return out, proc.stdout, rec


def test_record_writes_a_rosbag2_mcap_that_an_independent_decoder_reads(bag):
    out, stdout, rec = bag
    assert "recorded" in stdout and "/puzzlebot/odom:" in stdout
    assert (out / "metadata.yaml").exists()
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    seen = {}
    for raw in rec.get("puzzlebot/odom"):
        s = raw[1]["header"]["stamp"]
        seen[(s["sec"], s["nanosec"])] = raw[1]
    types, compared = {}, 0
    with open(next(out.glob("*.mcap")), "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages())
    for schema, channel, _, msg in decoded:
        types[channel.topic] = schema.name
        if channel.topic == "/puzzlebot/odom":
            ours = seen.get((msg.header.stamp.sec, msg.header.stamp.nanosec))
            if ours is not None:
                assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_footprint"
                assert msg.pose.pose.position.x == ours["pose"]["pose"]["position"]["x"]
                assert list(msg.pose.covariance) == ours["pose"]["covariance"]
                assert msg.twist.twist.linear.x == ours["twist"]["twist"]["linear"]["x"]
                compared += 1
    assert compared > 100
    assert types["/puzzlebot/odom"] == "nav_msgs/msg/Odometry"
    assert types["/puzzlebot/tf"] == "tf2_msgs/msg/TFMessage"
    assert types["/puzzlebot/tf_static"] == "tf2_msgs/msg/TFMessage"
    assert types["/puzzlebot/joint_states"] == "sensor_msgs/msg/JointState"
    assert types["/puzzlebot/wheels"] == "odos_msgs/msg/WheelEncoders"


def test_bags_offer_tf_static_as_transient_local_and_play_latches_it(bag, tmp_path):
    """rosbag2 metadata read by an independent MCAP reader: ros2 bag play re-offers tf_static
    transient local (RViz gets it latched); odos play answers late queries for it."""
    import yaml
    from mcap.reader import make_reader

    out, _, _ = bag
    with open(next(out.glob("*.mcap")), "rb") as fh:
        channels = {c.topic: c for c in make_reader(fh).get_summary().channels.values()}
    qos = {
        topic: yaml.safe_load(c.metadata["offered_qos_profiles"])[0]
        for topic, c in channels.items()
    }
    # rosbag2 metadata version 9 (Jazzy) spells the policies out
    assert qos["/puzzlebot/tf_static"]["durability"] == "transient_local"
    assert qos["/puzzlebot/tf_static"]["depth"] == 1
    assert (qos["/puzzlebot/odom"]["durability"], qos["/puzzlebot/odom"]["reliability"]) == (
        "volatile",
        "reliable",
    )
    procs = service_group(tmp_path)
    try:
        endpoint = start_router(procs)
        play = procs.start("play", ["-m", "odos.cli", "play", str(out), "--loop", "-e", endpoint])
        with client(endpoint) as session:
            deadline = time.monotonic() + 20
            answers = []
            while not answers and time.monotonic() < deadline and play.poll() is None:
                answers = [
                    r.ok
                    for r in session.get("puzzlebot/tf_static", timeout=1.0)
                    if r.ok is not None
                ]
            assert answers, procs.log(play)
            statics = msgspec.msgpack.decode(answers[0].payload.to_bytes())
            assert {t["child_frame_id"] for t in statics["transforms"]} >= {"odom", "base_link"}
    finally:
        procs.stop()


def test_bag_info_shows_topics_counts_types_and_qos(bag):
    out, _, _ = bag
    info = odos_cli("bag", "info", str(out))
    assert info.returncode == 0, info.stderr
    assert "Storage id:        mcap" in info.stdout
    line = next(x for x in info.stdout.splitlines() if "Topic: /puzzlebot/tf_static " in x)
    assert "Type: tf2_msgs/msg/TFMessage" in line and "reliable transient_local depth 1" in line
    odom = next(x for x in info.stdout.splitlines() if "Topic: /puzzlebot/odom " in x)
    assert int(odom.split("Count: ")[1].split(" ")[0]) > 100


def test_play_publishes_the_recording_back(bag, tmp_path):
    out, _, _ = bag
    from odos.bag import read_bag

    recorded = [d for k, t, _, d in read_bag(out) if k == "puzzlebot/odom"]
    procs = service_group(tmp_path)
    try:
        endpoint = start_router(procs)
        session = client(endpoint)
        rec = Recorder(session, "puzzlebot/odom")
        wait_routed(endpoint, "puzzlebot/odom")
        proc = odos(endpoint, "play", str(out), "--rate", "4")
        assert proc.returncode == 0, proc.stderr
        got = rec.wait("puzzlebot/odom", len(recorded), timeout=10)
        rec.close()
        session.close()
    finally:
        procs.stop()
    assert [g[1] for g in got] == recorded
    assert got[0][2] == "application/msgpack;nav_msgs/msg/Odometry"


def test_plot_offline_and_live(bag, pipeline, tmp_path):
    out, _, _ = bag
    endpoint, _, _ = pipeline
    proc = odos(endpoint, "plot", str(out), "--out", str(tmp_path / "offline"))
    assert proc.returncode == 0, proc.stderr
    for kind in ("xy", "pose", "twist"):
        assert (tmp_path / f"offline_{kind}.png").stat().st_size > 10_000
    proc = odos(endpoint, "plot", "--duration", "1.5", "--out", str(tmp_path / "live"))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "live_xy.png").stat().st_size > 10_000
    # the wheel speeds too, as on odos view's page (the same default series)
    assert (tmp_path / "live_wheels.png").stat().st_size > 10_000
    bad = odos(endpoint, "plot", str(tmp_path / "missing.tum"))
    assert bad.returncode == 2 and "cannot read" in bad.stderr
    mcap = odos(endpoint, "plot", str(next(out.glob("*.mcap"))), "--out", str(tmp_path / "m"))
    assert mcap.returncode == 0 and "Traceback" not in mcap.stderr, mcap.stderr  # the .mcap path


@pytest.mark.parametrize("protocol", ["foxglove.sdk.v1", "foxglove.websocket.v1"])
def test_view_serves_foxglove_channels_and_messages(pipeline, protocol):
    """Both names of the protocol (the SDK's, and the original one older Foxglove and
    Lichtblick clients offer); odom, joint states, ground truth and the URDF in CDR; the path
    sent incrementally, one new segment at a time."""
    endpoint, _, _ = pipeline
    websockets = pytest.importorskip("websockets")
    port = free_port()
    view = odos_popen(
        "view",
        "--port",
        str(port),
        "--http",
        f"127.0.0.1:{free_port()}",
        "--duration",
        "30",
        "-e",
        endpoint,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert "Foxglove WebSocket server" in view.stdout.readline()

        async def session():
            async with websockets.connect(
                f"ws://127.0.0.1:{port}", compression=None, subprotocols=[protocol], max_size=None
            ) as ws:
                assert ws.subprotocol == protocol
                channels = {}
                while len(channels) < 7:
                    m = json.loads(await asyncio.wait_for(ws.recv(), 5))
                    channels.update({c["topic"]: c for c in m.get("channels", [])})
                ids = {
                    9: "/puzzlebot/odom",
                    10: "/robot_description",
                    11: "/puzzlebot/path",
                    12: "/puzzlebot/joint_states",
                }
                await ws.send(
                    json.dumps(
                        {
                            "op": "subscribe",
                            "subscriptions": [
                                {"id": k, "channelId": channels[t]["id"]} for k, t in ids.items()
                            ],
                        }
                    )
                )
                frames: dict[int, list] = {k: [] for k in ids}
                while min(len(v) for v in frames.values()) < 2:
                    m = await asyncio.wait_for(ws.recv(), 5)
                    if isinstance(m, bytes):
                        _, sub, _ = struct.unpack_from("<BIQ", m)
                        frames[sub].append(m[13:])
                return channels, frames

        channels, frames = asyncio.run(session())
    finally:
        view.terminate()
        view.communicate(timeout=10)  # waits, and closes its pipes
    assert {c: v["schemaName"] for c, v in channels.items()} == {
        "/tf": "foxglove.FrameTransforms",
        "/puzzlebot/odom": "nav_msgs/msg/Odometry",
        "/puzzlebot/pose": "foxglove.PoseInFrame",
        "/puzzlebot/path": "foxglove.SceneUpdate",
        "/puzzlebot/joint_states": "sensor_msgs/msg/JointState",
        "/puzzlebot/ground_truth": "geometry_msgs/msg/PoseStamped",
        "/robot_description": "std_msgs/msg/String",
    }
    from odos.bag import typestore

    store = typestore()
    msg = store.deserialize_cdr(frames[9][0], "nav_msgs/msg/Odometry")
    assert msg.header.frame_id == "odom" and len(msg.pose.covariance) == 36
    urdf = store.deserialize_cdr(frames[10][0], "std_msgs/msg/String").data
    assert "<robot" in urdf and "wheel_left_joint" in urdf
    js = store.deserialize_cdr(frames[12][0], "sensor_msgs/msg/JointState")
    assert list(js.name) == ["wheel_right_joint", "wheel_left_joint"]
    # each path update is a small new segment (10 poses and the joint), not the whole path
    assert max(len(f) for f in frames[11]) < 2000


def test_help_runs_as_a_user_runs_it():
    """One command's --help as a process (every command's text: tests/unit/test_cli_inputs.py)."""
    proc = odos_cli("replay", "--help", timeout=30)
    assert proc.returncode == 0 and "example" in proc.stdout, proc.stderr


def test_bad_arguments_give_one_line_that_says_what_to_do():
    proc = odos_cli("topic", "hz", timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "required: KEY" in proc.stderr and "--help" in proc.stderr


def test_live_plot_window_on_a_virtual_display(pipeline, tmp_path):
    import shutil

    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb): the live window is not drawn")
    endpoint, _, _ = pipeline
    display = f":{free_port() % 500 + 100}"
    xvfb = subprocess.Popen(
        ["Xvfb", display, "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:  # the server is up once its socket exists
        wait_for(lambda: Path(f"/tmp/.X11-unix/X{display[1:]}").exists(), 15, f"Xvfb {display}")
        proc = odos_cli(
            "plot",
            "--window",
            "--duration",
            "3",
            "--out",
            str(tmp_path / "win"),
            "-e",
            endpoint,
            env={"DISPLAY": display, "MPLBACKEND": "TkAgg"},
        )
    finally:
        xvfb.terminate()
        xvfb.wait(10)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "win_xy.png").stat().st_size > 10_000
    no_display = odos_cli("plot", "--window", "-e", endpoint, timeout=30, unset=("DISPLAY",))
    assert no_display.returncode == 2 and "needs a display" in no_display.stderr


def test_topic_pub_drives_the_simulator_and_checks_its_input(pipeline):
    endpoint, session, _ = pipeline
    rec = Recorder(session, "puzzlebot/ground_truth")
    commands = Recorder(session, "puzzlebot/cmd_vel")
    proc = odos(
        endpoint,
        "topic",
        "pub",
        "puzzlebot/cmd_vel",
        "geometry_msgs/msg/Twist",
        '{"linear": {"x": 0.0}, "angular": {"z": 1.0}}',
        "--rate",
        "20",
        "--count",
        "30",
    )
    rec.close()
    commands.close()
    assert proc.returncode == 0 and "published 30 geometry_msgs/msg/Twist" in proc.stdout
    sent = [t for t, _, _ in commands.get("puzzlebot/cmd_vel")]
    # the poses while the commands came (after that, cmd_vel_timeout hands back to the path)
    poses = [r["pose"] for t, r, _ in rec.get("puzzlebot/ground_truth") if sent[5] < t < sent[-1]]
    import math

    # turning on the spot at 1 rad/s: the position stands still while the heading turns
    last = poses[-round(SIM_RATE_HZ * 0.2) :]  # the last 0.2 s of samples
    xs = [p["position"]["x"] for p in last]
    yaws = [2 * math.atan2(p["orientation"]["z"], p["orientation"]["w"]) for p in last]
    assert max(xs) - min(xs) < 1e-3
    turned = math.remainder(yaws[-1] - yaws[0], 2 * math.pi)
    assert 0.1 < turned < 0.3  # 0.2 s at 1 rad/s
    bad = odos(
        endpoint,
        "topic",
        "pub",
        "puzzlebot/cmd_vel",
        "geometry_msgs/msg/Twist",
        '{"linear": {"x": "fast"}}',
        "--once",
    )
    assert bad.returncode == 2 and "linear.x" in bad.stderr
    unknown = odos(endpoint, "topic", "pub", "k", "std_msgs/msg/Nope", "{}", "--once")
    assert unknown.returncode == 2 and "is not an odos message" in unknown.stderr


def test_a_recording_killed_outright_is_reindexed_to_every_message_on_disk(pipeline, tmp_path):
    """`odos record` killed -9 (the power cut, the OOM killer after hours) left an .mcap with
    no end and no metadata.yaml: `odos bag info` and every reader refused the whole run. `odos
    bag reindex` (as ros2 bag reindex) writes every message of the chunks that reached the disk
    into a readable bag again; they are the first ones sent, in order, unchanged."""
    from odos.bag import read_bag
    from schemas import Codec, Header, Time, WheelEncoders

    endpoint, session, _ = pipeline
    key = "test/killed/wheels"
    out = tmp_path / "run"
    codec = Codec(WheelEncoders)
    pub = session.declare_publisher(
        key, encoding=codec.encoding, congestion_control=zenoh.CongestionControl.BLOCK
    )
    proc = odos_popen("record", str(out), key, "-e", endpoint, stdout=subprocess.DEVNULL)
    try:
        wait_routed(endpoint, key)
        mcap = out / "run.mcap"
        sent = 0

        def on_disk():  # a few of rosbags' 1 MiB chunks written, while the recorder runs
            nonlocal sent
            for _ in range(500):
                stamp = Time.from_sec(1_700_000_000 + sent * 0.01)
                pub.put(
                    codec.encode(
                        WheelEncoders(Header(stamp=stamp), right_ticks=sent, left_ticks=sent)
                    )
                )
                sent += 1
            return mcap.exists() and mcap.stat().st_size > 3 * 2**20

        wait_for(on_disk, 60, "three chunks of the recording on disk")
        proc.kill()
        assert proc.wait(30) == -9
    finally:
        pub.undeclare()
    info = odos_cli("bag", "info", str(out))
    assert info.returncode == 2 and "no metadata.yaml" in info.stderr  # what a user met
    assert f"`odos bag reindex {out}` gets it back" in info.stderr  # and what to do
    done = odos_cli("bag", "reindex", str(out))
    assert done.returncode == 0, done.stderr
    got = [data["right_ticks"] for _, _, _, data in read_bag(out)]
    assert len(got) > 3 * 2**20 // 200  # at least what three chunks hold at ~100 B a message
    assert got == sorted(set(got)) and got[-1] < sent  # in order, none twice, none made up
    assert got[0] < 500  # from the start of the recording, not a late part of it
    # the very messages of the damaged file's complete chunks, read by another reader (mcap's
    # own record reader there, rosbags' here), byte for byte
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    from rosbags.highlevel import AnyReader

    recorded = []
    # its end is cut inside a chunk: the reader stops there
    with open(out / "run.mcap.damaged", "rb") as damaged, contextlib.suppress(Exception):
        for record in StreamReader(damaged).records:
            if isinstance(record, Message):
                recorded.append((record.log_time, bytes(record.data)))
    with AnyReader([out]) as reader:
        again = [(t, bytes(raw)) for _, t, raw in reader.messages()]
    assert again == recorded
    assert f"{len(got)} messages" in done.stdout
    assert (out / "run.mcap.damaged").stat().st_size > 3 * 2**20  # the original is kept
    again = odos_cli("bag", "reindex", str(out))
    assert again.returncode == 2 and "nothing to reindex" in again.stderr
    assert odos_cli("bag", "info", str(out)).returncode == 0


def test_a_short_recording_killed_outright_keeps_all_but_its_last_second(pipeline, tmp_path):
    """rosbags ends a chunk at 1 MiB only and keeps the file's buffer: a recording killed
    before its first MiB was a 0-byte file, nothing to reindex (odom and tf at 50 Hz: 20 s in
    memory). odos record pushes a chunk to the disk every second: a kill loses the last one."""
    from odos.bag import read_bag

    endpoint, session, _ = pipeline
    out = tmp_path / "short"
    rec = Recorder(session, "puzzlebot/odom")  # first: every odom the recorder gets, it has
    proc = odos_popen(
        "record", str(out), "puzzlebot/odom", "-e", endpoint, stdout=subprocess.DEVNULL
    )
    try:
        mcap = out / "short.mcap"
        # within 10 s: 350 kB of odom at 50 Hz, a third of the chunk rosbags alone would end
        wait_for(lambda: mcap.exists() and mcap.stat().st_size > 10_000, 10, "a chunk on disk")
        wait_for(lambda: len(rec.get("puzzlebot/odom")) >= 2 * SIM_RATE_HZ, 30, "2 s of odom")
    finally:
        proc.kill()
        proc.wait(30)
        rec.close()
    done = odos_cli("bag", "reindex", str(out))
    assert done.returncode == 0, done.stderr
    got = [data["header"]["stamp"] for _, _, _, data in read_bag(out)]
    seen = [d["header"]["stamp"] for _, d, _ in rec.get("puzzlebot/odom")]
    assert len(got) >= SIM_RATE_HZ // 2  # most of what came before the last second
    assert got == seen[seen.index(got[0]) : seen.index(got[0]) + len(got)]  # the odom sent
