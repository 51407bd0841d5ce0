"""`odos up`: the main job, as a user runs it."""

import signal
import subprocess
import sys
import time

import psutil
import pytest

from conftest import ROOT, free_port

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(90)]


def odos_children(port: int) -> list:
    """Processes that are ours: services started by this odos up (any depth)."""
    found = []
    for p in psutil.process_iter(["cmdline"]):
        cmd = p.info["cmdline"] or []
        if (any(part.startswith("services.") and part != "services.cli" for part in cmd)
                and f"127.0.0.1:{port}" in " ".join(cmd)):
            found.append(p)
    return found


def run_up(*args, timeout=60):
    port = free_port()
    proc = subprocess.run([sys.executable, "-m", "services.cli", "up", "-l",
                           f"tcp/127.0.0.1:{port}", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)
    return proc, port


def test_up_shows_the_live_pose_and_stops_cleanly():
    proc, port = run_up("--duration", "3")
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stdout.splitlines() if line.startswith("x ")]
    assert lines, proc.stdout
    x_values = [float(line.split()[1]) for line in lines]
    assert x_values[-1] > x_values[0]  # the robot drives its square: x grows on the first side
    assert "Hz" in lines[-1] and float(lines[-1].split()[-2]) > 50  # odom keeps arriving
    assert "stopped (clean)" in proc.stdout
    assert odos_children(port) == []


def test_up_exits_non_zero_when_a_service_dies():
    proc, port = run_up("--duration", "20", "-p", "joint_states.right_wheel_joint=no_such_joint")
    assert proc.returncode == 1
    assert "joint_states exited with code 2" in proc.stderr
    assert "no_such_joint" in proc.stderr
    assert odos_children(port) == []


def test_up_stops_on_sigint_and_leaves_nothing_behind():
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "-l",
                             f"tcp/127.0.0.1:{port}"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        deadline = time.monotonic() + 40
        while not line.startswith("x ") and time.monotonic() < deadline:
            line = proc.stdout.readline()
        assert line.startswith("x "), line
        assert len(odos_children(port)) == 5
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped (clean)" in out
    assert odos_children(port) == []


def test_invalid_configuration_stops_before_anything_starts(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[kinematics]\nwheel_radius = -0.05\n")
    proc = subprocess.run([sys.executable, "-m", "services.localisation", "--params-file",
                           str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert "kinematics.wheel_radius: expected `float` > 0.0, got -0.05" in proc.stderr
