"""The tools as a ROS 2 user expects them (issue 14): honest rates, latched statics, the
services callable, a key's type refused when wrong, one-line errors."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from conftest import ROOT, cli_env, odos_cli, odos_popen, wait_routed

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(90)]


def test_hz_says_no_new_messages_when_the_publisher_stops(pipeline):
    endpoint, session, _ = pipeline
    hz = odos_popen(
        "topic",
        "hz",
        "test/beat",
        "--count",
        "5",
        "-e",
        endpoint,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_routed(endpoint, "test/beat", timeout=60)  # hz has subscribed (a loaded machine is slow)
    pub = session.declare_publisher("test/beat")
    stop = time.monotonic() + 2.5
    while time.monotonic() < stop:
        pub.put(b"x")
        time.sleep(0.02)
    out, err = hz.communicate(timeout=30)
    pub.undeclare()
    lines = [line for line in out.splitlines() if line and not line.startswith("\t")]
    assert any(line.startswith("average rate") for line in lines), out + err
    assert lines[-1] == "no new messages"  # a dead sensor does not look healthy


def test_tf_static_is_latched_for_echo_and_listed_with_what_only_has_subscribers(pipeline):
    endpoint, _, _ = pipeline
    echo = odos_cli(
        "topic", "echo", "puzzlebot/tf_static", "--once", "--timeout", "5", "-e", endpoint
    )
    assert echo.returncode == 0, echo.stderr
    assert "child_frame_id: 'base_link'" in echo.stdout
    listing = odos_cli("topic", "list", "--listen-time", "1", "-e", endpoint)
    assert listing.returncode == 0, listing.stderr
    rows = {line.split()[0]: line for line in listing.stdout.splitlines()[1:]}
    assert "subscribes" in rows["/puzzlebot/cmd_vel"]  # nobody publishes it, it is still there
    assert "serves" in rows["/puzzlebot/tf_static"] and "/puzzlebot/tf/lookup" in rows
    info = odos_cli("topic", "info", "puzzlebot/cmd_vel", "-e", endpoint)
    assert "Type: geometry_msgs/msg/Twist" in info.stdout
    assert "Subscription count: 1 (encoder_bridge)" in info.stdout


def test_pub_refuses_a_type_the_key_does_not_carry(pipeline):
    endpoint, _, _ = pipeline
    proc = odos_cli(
        "topic", "pub", "puzzlebot/cmd_vel", "nav_msgs/msg/Odometry", "{}", "--once", "-e", endpoint
    )
    assert proc.returncode == 2
    assert (
        "puzzlebot/cmd_vel carries geometry_msgs/msg/Twist, not nav_msgs/msg/Odometry"
        in proc.stderr
    )


def test_pub_takes_ros_yaml_the_short_type_and_ros_flags(pipeline):
    endpoint, session, _ = pipeline
    got = []
    sub = session.declare_subscriber("test/twist", lambda s: got.append(s.payload.to_bytes()))
    proc = odos_cli(
        "topic",
        "pub",
        "test/twist",
        "geometry_msgs/Twist",
        "{linear: {x: 0.1}, angular: {z: -0.2}}",
        "-r",
        "50",
        "-t",
        "3",
        "-e",
        endpoint,
    )
    assert proc.returncode == 0, proc.stderr
    assert "published 3 geometry_msgs/msg/Twist on test/twist" in proc.stdout
    once = odos_cli(
        "topic", "pub", "-1", "test/twist", "geometry_msgs/msg/Twist", "{}", "-e", endpoint
    )
    assert "published 1 " in once.stdout
    sub.undeclare()
    import msgspec

    first = msgspec.msgpack.decode(got[0])
    assert (first["linear"]["x"], first["angular"]["z"]) == (0.1, -0.2)


def test_echo_indexes_fields_and_names_keys_under_a_wildcard(pipeline):
    endpoint, _, _ = pipeline
    one = odos_cli(
        "topic", "echo", "puzzlebot/joint_states", "--once", "--field", "name[1]", "-e", endpoint
    )
    assert one.stdout.splitlines()[0] == "'wheel_left_joint'", one.stdout + one.stderr
    # six keys at the simulator's rate: 120 samples hold odom's even when localisation lags
    # the others
    many = odos_cli("topic", "echo", "puzzlebot/*", "--count", "120", "-e", endpoint)
    heads = {line for line in many.stdout.splitlines() if line.startswith("# /puzzlebot/")}
    assert "# /puzzlebot/odom (nav_msgs/msg/Odometry)" in heads and len(heads) >= 3


def test_set_pose_tf_lookup_and_param_commands(pipeline):
    endpoint, _, _ = pipeline
    got = odos_cli("param", "get", "localisation", "kinematics.wheel_radius", "-e", endpoint)
    assert got.returncode == 0 and got.stdout.strip() == "0.05", got.stderr
    listed = odos_cli("param", "list", "tf_tree", "-e", endpoint)
    assert "frames.map_frame_id = 'map'" in listed.stdout
    sections = {line.split(".")[0] for line in listed.stdout.splitlines() if "." in line.split()[0]}
    # what it reads: its sections, and of localisation only the one time policy's clock keys
    assert sections == {"zenoh", "frames", "tf_tree", "ros2", "localisation"}, listed.stdout
    local = {line.split()[0] for line in listed.stdout.splitlines() if line.startswith("local")}
    assert local == {
        "localisation.clock_tolerance",
        "localisation.resync_samples",
        "localisation.time_jump_reset",
        "localisation.max_gap",
    }, listed.stdout
    lookup = odos_cli("tf", "lookup", "base_footprint", "base_link", "-e", endpoint)
    assert lookup.returncode == 0, lookup.stderr
    assert "- Translation: [0.000, 0.000, 0.050]" in lookup.stdout
    missing = odos_cli("tf", "lookup", "odom", "nowhere", "-e", endpoint)
    assert missing.returncode == 2 and "LookupException" in missing.stderr
    moved = odos_cli("set-pose", "2.5", "-1.0", "0.0", "-e", endpoint)
    assert moved.returncode == 0, moved.stderr
    assert "x 2.500 m  y -1.000 m" in moved.stdout


def test_errors_are_one_line_without_rust_paths_or_broken_pipes(pipeline):
    endpoint, _, _ = pipeline
    ignored = odos_cli("nodes", "-e", endpoint, "-l", "tcp/127.0.0.1:9")  # said, would be ignored
    assert (
        ignored.returncode == 2 and "-l/--listen: a command-line tool is a client" in ignored.stderr
    )
    unreachable = odos_cli("nodes", "-e", "tcp/127.0.0.1:1")
    assert unreachable.returncode == 2 and ".rs:" not in unreachable.stderr
    assert len(unreachable.stderr.strip().splitlines()) == 1
    shell = subprocess.run(
        f"{sys.executable} -m odos.cli topic echo puzzlebot/odom -e {endpoint} | head -1",
        shell=True,
        cwd=ROOT,
        env=cli_env(),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert shell.stdout.startswith("header:") and "Traceback" not in shell.stderr
