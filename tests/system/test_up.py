"""`odos up`: the main job, as a user runs it."""

import os
import signal
import subprocess
import sys
import time

import msgspec
import psutil
import pytest
from conftest import (
    ROOT,
    SERVICES,
    SIM_RATE_HZ,
    Recorder,
    client,
    free_port,
    node_info,
    odos_cli,
    odos_popen,
    start_router,
    wait_for,
)

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(90)]


def odos_children(log_dir) -> list:
    """Processes that are ours: what this odos up started, found by the configuration file in
    its log folder that every child is given (any depth)."""
    marker = str(log_dir)
    found = []
    for p in psutil.process_iter(["cmdline"]):
        cmd = p.info["cmdline"] or []
        if any(part.startswith("services.") for part in cmd) and marker in " ".join(cmd):
            found.append(p)
    return found


def run_up(tmp_path, *args, timeout=60):
    port = free_port()
    log_dir = tmp_path / "logs"
    proc = odos_cli(
        "up", "-l", f"tcp/127.0.0.1:{port}", "--log-dir", str(log_dir), *args, timeout=timeout
    )
    return proc, log_dir


def start_up(tmp_path, *args) -> tuple[subprocess.Popen, str, object]:
    """odos up in the background, returned once it prints the first pose line."""
    port = free_port()
    log_dir = tmp_path / "logs"
    proc = odos_popen(
        "up",
        "-l",
        f"tcp/127.0.0.1:{port}",
        "--log-dir",
        str(log_dir),
        *args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = ""
    deadline = time.monotonic() + 40
    while not line.startswith("x ") and time.monotonic() < deadline and proc.poll() is None:
        line = proc.stdout.readline()
    assert line.startswith("x "), (line, proc.poll())
    return proc, f"tcp/127.0.0.1:{port}", log_dir


def stop_up(proc: subprocess.Popen) -> tuple[str, str]:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_up_shows_the_live_pose_and_stops_cleanly(tmp_path):
    proc, log_dir = run_up(tmp_path, "--duration", "3")
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stdout.splitlines() if line.startswith("x ")]
    assert lines, proc.stdout
    x_values = [float(line.split()[1]) for line in lines]
    assert x_values[-1] > x_values[0]  # the robot drives its square: x grows on the first side
    assert (
        "Hz" in lines[-1] and float(lines[-1].split()[-2]) > SIM_RATE_HZ / 2
    )  # odom keeps arriving
    assert "stopped (clean)" in proc.stdout
    assert odos_children(log_dir) == []


@pytest.mark.parametrize("start", ["forked", "--cold-starts"])
def test_up_beside_a_checkout_named_odos_runs_its_own_code(tmp_path, start):
    """`odos up` in the folder that holds the clone (a folder named odos, as `git clone` makes
    it): its children imported that folder as the odos package and the router died with an
    ImportError traceback (the soak's finding). Now they import the code odos up runs, forked
    from its fork server (what it imported) or each a Python start of its own."""
    (tmp_path / "odos").mkdir()
    (tmp_path / "services").mkdir()
    port = free_port()
    log_dir = tmp_path / "logs"
    args = ("up", "-l", f"tcp/127.0.0.1:{port}", "--log-dir", str(log_dir), "--duration", "3")
    proc = odos_cli(*args, *([start] if start != "forked" else []), cwd=tmp_path, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert [line for line in proc.stdout.splitlines() if line.startswith("x ")], proc.stdout
    assert "stopped (clean)" in proc.stdout


def test_up_exits_non_zero_when_a_service_dies(tmp_path):
    proc, log_dir = run_up(
        tmp_path, "--duration", "20", "-p", "joint_states.right_wheel_joint=no_such_joint"
    )
    assert proc.returncode == 1
    assert "joint_states exited with code 2" in proc.stderr
    assert "no_such_joint" in proc.stderr
    assert odos_children(log_dir) == []


def test_up_stops_on_sigint_and_leaves_nothing_behind(tmp_path):
    proc, _, log_dir = start_up(tmp_path)
    try:
        children = odos_children(log_dir)
        assert len(children) == 6  # four services, the router and its spare
        servers = {p.ppid() for p in children}  # all forked from up's one fork server
        assert len(servers) == 1 and proc.pid not in servers
        server = psutil.Process(servers.pop())
    finally:
        out, err = stop_up(proc)
    assert proc.returncode == 0, err
    assert "stopped (clean)" in out
    assert odos_children(log_dir) == []
    assert not server.is_running()  # the fork server too


def test_every_child_gets_the_urdf_frame_prefix_and_zenoh_config_given_to_up(tmp_path):
    """Flags odos up used to drop: --robot-description, --tf-frame-prefix, -c. Each child's
    own info queryable reports what it runs with, and the URDF and prefix show in its output."""
    urdf = tmp_path / "bot.urdf"
    bundled = (ROOT / "odos/tf/puzzlebot.urdf").read_text()
    urdf.write_text(bundled.replace("base_laser", "lidar_mount"))
    zenoh_config = tmp_path / "zenoh.json5"
    zenoh_config.write_text('{ "scouting": { "multicast": { "enabled": false } } }\n')
    proc, endpoint, _ = start_up(
        tmp_path,
        "--robot-description",
        str(urdf),
        "--tf-frame-prefix",
        "bot7/",
        "-c",
        str(zenoh_config),
    )
    try:
        session = client(endpoint)
        try:
            for service in SERVICES:
                params = node_info(session, "puzzlebot", service)["parameters"]
                assert params["robot_description"] == str(urdf), service
                if service == "joint_states":  # names joints, no frame: it reads no frame id
                    assert "frames" not in params
                else:
                    assert params["frames"]["tf_frame_prefix"] == "bot7/", service
                assert params["zenoh"]["config"] == str(zenoh_config), service
            statics = [
                r.ok for r in session.get("puzzlebot/tf_static", timeout=5) if r.ok is not None
            ]
            frames = {
                t["child_frame_id"]
                for t in msgspec.msgpack.decode(statics[0].payload.to_bytes())["transforms"]
            }
            assert "bot7/lidar_mount" in frames and "bot7/base_laser" not in frames
            rec = Recorder(session, "puzzlebot/odom")
            odom = rec.wait("puzzlebot/odom", 1)[0][1]
            rec.close()
            assert (odom["header"]["frame_id"], odom["child_frame_id"]) == (
                "bot7/odom",
                "bot7/base_footprint",
            )
        finally:
            session.close()
    finally:
        stop_up(proc)


def test_up_refuses_a_port_another_router_holds(tmp_path, processes):
    endpoint = start_router(processes)
    proc = odos_cli(
        "up", "-l", endpoint, "--log-dir", str(tmp_path / "logs"), "--duration", "2", timeout=30
    )
    assert proc.returncode == 2
    assert f"{endpoint} is in use: another router? use -l tcp/127.0.0.1:PORT" in proc.stderr
    assert odos_children(tmp_path / "logs") == []
    assert not (tmp_path / "logs").exists()  # refused before anything started


def test_invalid_configuration_stops_before_anything_starts(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[kinematics]\nwheel_radius = -0.05\n")
    proc = subprocess.run(
        [sys.executable, "-m", "services.localisation", "--params-file", str(bad)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert "kinematics.wheel_radius: expected `float` >= 0.001, got -0.05" in proc.stderr


def test_up_with_ros2_says_what_it_waits_for_until_the_first_wheel_pair(tmp_path):
    """Without a robot, odos up --ros2 is not silent: it names the wheel topics, the format and
    the keys, and how to simulate instead; the first wheel pair ends the wait."""
    from rosbags.typesys import Stores, get_typestore

    from odos.ros2 import Attachment, rmw_zenoh_key

    port = free_port()
    proc = odos_popen(
        "up",
        "-l",
        f"tcp/127.0.0.1:{port}",
        "--log-dir",
        str(tmp_path / "logs"),
        "--ros2",
        "rmw_zenoh",
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = ""
        while proc.poll() is None and "waiting for the robot's wheel speeds" not in line:
            line = proc.stdout.readline()
        assert "ROS 2 /VelocityEncR and /VelocityEncL (std_msgs/msg/Float32" in line, line
        assert "rmw_zenoh format; keys 0/VelocityEncR/std_msgs::msg::dds_::Float32_/RIHS01_" in line
        assert "simulate instead: odos up --ros2 rmw_zenoh -p encoder_bridge.source=sim" in line
        store = get_typestore(Stores.ROS2_HUMBLE)
        cdr = bytes(
            store.serialize_cdr(
                store.types["std_msgs/msg/Float32"](data=1.0), "std_msgs/msg/Float32"
            )
        )
        with client(f"tcp/127.0.0.1:{port}") as robot:
            pubs = {
                side: robot.declare_publisher(
                    rmw_zenoh_key(0, f"/VelocityEnc{side}", "std_msgs/msg/Float32")
                )
                for side in "RL"
            }
            seq = 0
            while proc.poll() is None and "the first wheel pair arrived" not in line:
                seq += 1
                stamp = time.time_ns()
                for pub in pubs.values():
                    pub.put(cdr, attachment=Attachment(seq, stamp, bytes(16)).encode())
                line = proc.stdout.readline() if seq % 10 == 0 else line
                time.sleep(0.01)
            assert "the first wheel pair arrived" in line
    finally:
        stop_up(proc)


def test_up_compose_splits_a_fleet_into_containers_and_shows_the_pose(tmp_path):
    """--compose with a fleet named by a range: containers of robots_per_process robots each,
    the pose of the robot the simulator drives shown live; each container keeps its own health
    file (named by its first robot), so one that hangs is not hidden by the other."""
    proc, _, log_dir = start_up(
        tmp_path,
        "--compose",
        "--ns",
        "robot1",
        "-p",
        "localisation.namespaces=robot{1..30}",
        "-p",
        "localisation.robots_per_process=25",
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        health = sorted(p.name for p in log_dir.glob("health.*.container"))
        if len(health) == 2:
            break
        time.sleep(0.1)
    line = ""
    while time.monotonic() < deadline and not (  # odom keeps arriving
        line.startswith("x ") and float(line.split()[-2]) > SIM_RATE_HZ / 2
    ):
        line = proc.stdout.readline() or line
    out, err = stop_up(proc)
    assert health == ["health.robot1.container", "health.robot26.container"]
    assert proc.returncode == 0, err
    assert line.startswith("x ") and float(line.split()[-2]) > SIM_RATE_HZ / 2, (line, out)
    containers = sorted(log_dir.glob("container-*.log"))
    assert len(containers) == 2  # 25 + 5 robots
    assert not list(log_dir.glob("localisation-*.log"))
    text = "".join(p.read_text() for p in containers)
    assert "localisation up (ns robot1," in text and "localisation up (ns robot26," in text
    assert odos_children(log_dir) == []


def test_a_fleet_process_that_dies_is_restarted_and_the_stack_goes_on(tmp_path):
    """A fleet in two localisation processes (robot1..2, robot3..4), each given --ns robot1
    by odos up: the second, killed, was restarted and refused "another localisation already
    serves ns robot1" (checked on --ns, not on its robots), and odos up gave the whole stack
    up (an outside tester's). It is restarted and serves its robots again."""
    proc, _, log_dir = start_up(
        tmp_path, "--ns", "robot1",
        "-p", "localisation.namespaces=robot{1..4}", "-p", "localisation.robots_per_process=2",
    )  # fmt: skip
    health = log_dir / "health.robot3.localisation"  # "<service> <pid> <instance> <time>"
    try:
        first = wait_for(lambda: health.exists() and health.read_text().split(), 30, "robot3's")
        os.kill(int(first[1]), signal.SIGKILL)

        def restarted():  # a new instance rewrites the file the killed one left
            words = health.read_text().split() if health.exists() else []
            return len(words) == 4 and words[2] != first[2]

        wait_for(restarted, timeout=60, what="robot3's process restarted")
        assert proc.poll() is None  # the stack goes on
    finally:
        out, err = stop_up(proc)
    assert "localisation robot3..robot4 exited with code -9; restarted" in err, err
    assert "tf_tree and joint_states run for --ns robot1 only; --compose runs them" in err
    assert "giving up" not in err and proc.returncode == 0, (out, err)


def test_a_child_killed_just_before_the_stop_did_not_end_while_stopping(tmp_path):
    """An outside tester's (3 of 3): the router killed (kill -9) and odos up stopped at once
    said "router ended with code -9 while stopping" and "stopped (with errors)", exit 1. It
    ended before the stop, killed from outside (which odos up restarts without counting): one
    line says so, and the stop is clean."""
    proc, _, log_dir = start_up(tmp_path)
    router = (log_dir / "health.puzzlebot.router").read_text().split()  # service pid id time
    os.kill(int(router[1]), signal.SIGKILL)
    out, err = stop_up(proc)
    assert "while stopping" not in err, err
    assert proc.returncode == 0 and "stopped (clean)" in out, (out, err)
    assert all("was killed (code -9)" in line for line in err.splitlines() if "-9" in line), err


def test_up_with_a_fleet_that_leaves_out_its_ns_says_so_at_once():
    """It waited 30 s for a localisation of --ns (puzzlebot), which no process serves, and
    said "no liveliness from localisation within 30 s"."""
    up = odos_cli(
        "up", "-l", f"tcp/127.0.0.1:{free_port()}", "-p", "localisation.namespaces=robot{1..30}",
        "--duration", "1",
    )  # fmt: skip
    assert up.returncode == 2
    assert up.stderr.strip() == (
        "odos up: error: --ns puzzlebot is not one of localisation.namespaces (robot1, robot2, "
        "robot3 ... robot30): the simulator, tf_tree and joint_states run for --ns; give --ns "
        "robot1"
    )


def test_a_second_up_on_the_same_log_dir_is_refused_and_the_first_untouched(tmp_path):
    """Two odos up on one --log-dir (another port) overwrote each other's odos.toml, logs,
    health and state files: the first stack's restarted children joined the second's router,
    its watchdog read the other's health files (an outside tester's). The folder is locked
    while a stack runs; the second is one line, exit 2, the first's files unchanged; after the
    first stops, the folder is free again."""
    proc, _, log_dir = start_up(tmp_path)
    try:
        config = (log_dir / "odos.toml").read_text()
        second = odos_cli(
            "up", "-l", f"tcp/127.0.0.1:{free_port()}", "--log-dir", str(log_dir),
            "--duration", "2", timeout=30,
        )  # fmt: skip
        assert second.returncode == 2, second.stderr
        err = second.stderr.strip()
        assert f"--log-dir {log_dir} is in use by odos up (router tcp/127.0.0.1:" in err, err
        assert len(err.splitlines()) == 1, err
        assert (log_dir / "odos.toml").read_text() == config
    finally:
        stop_up(proc)
    again, _ = run_up(tmp_path, "--duration", "1")  # the same folder (tmp_path / "logs")
    assert again.returncode == 0, again.stderr
