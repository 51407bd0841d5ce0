"""Issue 25 through real processes: a real gear ratio (ticks_per_revolution 2796.8) in the live
service, the batch engine, the per-sample replay and encoder_bridge's log replay, proven equal;
and the guided live calibration (odos calibrate live) against the simulator with injected
errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import Recorder, client, odos_popen, service_group, start_router

from odos.odometry import KinematicsParameters, replay
from odos.tf import yaw_from_quaternion
from odos.trajectory import WheelLog
from schemas import Time

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(180)]

TPR = "kinematics.ticks_per_revolution=2796.8"  # 43.7:1 on a 64-count encoder


def _sec(header) -> float:
    return Time(**header["stamp"]).to_sec()


def _poses(odom) -> dict[float, tuple[float, float, float]]:
    out = {}
    for _, d, _ in odom:
        p = d["pose"]["pose"]
        out[round(_sec(d["header"]), 9)] = (
            p["position"]["x"],
            p["position"]["y"],
            float(yaw_from_quaternion(**p["orientation"])),
        )
    return out


def _assert_same(live: dict, offline, least: int) -> None:
    by_stamp = {
        round(float(s), 9): (x, y, th)
        for s, x, y, th in zip(offline.t, offline.x, offline.y, offline.theta, strict=True)
    }
    compared = 0
    for stamp, (x, y, yaw) in live.items():
        ox, oy, oth = by_stamp[stamp]
        assert (x, y) == pytest.approx((ox, oy), abs=1e-9)
        assert math.remainder(yaw - oth, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        compared += 1
    assert compared >= least


def test_a_real_gear_ratio_gives_the_same_poses_live_in_batch_and_in_replay(tmp_path):
    """The simulated robot with 2796.8 ticks per revolution, live; its wheels replayed offline by
    the per-sample and the batch engines give the poses the live service published; the same
    ticks replayed by encoder_bridge (source replay) give them again, live."""
    kin = KinematicsParameters(ticks_per_revolution=2796.8)
    group = service_group(tmp_path / "sim")
    endpoint = start_router(group)
    with group, client(endpoint) as peer:
        seen = Recorder(peer, "puzzlebot/**")
        for name in ("encoder_bridge", "localisation"):
            group.start_service(name, "-e", endpoint, "-p", TPR)
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        seen.wait("puzzlebot/odom", 300, timeout=30)
        wheels, odom = seen.get("puzzlebot/wheels"), seen.get("puzzlebot/odom")
        seen.close()
    t = np.array([_sec(d["header"]) for _, d, _ in wheels])
    log = WheelLog(
        "ticks",
        t,
        np.array([d["right_ticks"] for _, d, _ in wheels], dtype=np.int64),
        np.array([d["left_ticks"] for _, d, _ in wheels], dtype=np.int64),
    )
    live = _poses(odom)
    # the square's first side at 0.2 m/s: the live robot really moved on these ticks
    assert max(x for x, _, _ in live.values()) > 0.3
    for engine in ("per-sample", "batch"):
        _assert_same(live, replay(log, kinematics=kin, engine=engine), 280)
    csv = tmp_path / "ticks.csv"
    np.savetxt(
        csv,
        np.column_stack([log.t - log.t[0], log.right, log.left]),
        fmt=["%.6f", "%d", "%d"],
        delimiter=",",
        header="t,ticks_r,ticks_l",
        comments="",
    )
    group = service_group(tmp_path / "replay")
    endpoint = start_router(group)
    with group, client(endpoint) as peer:
        rec = Recorder(peer, "puzzlebot/odom")
        for name in ("localisation", "encoder_bridge"):
            group.start_service(
                name,
                "-e",
                endpoint,
                "-p",
                TPR,
                "-p",
                "encoder_bridge.source=replay",
                "-p",
                f"encoder_bridge.replay_file={csv}",
            )
        got = rec.wait("puzzlebot/odom", len(log.t) - 1, timeout=30)
    last = got[-1][1]["pose"]["pose"]
    offline = replay(log, kinematics=kin)
    k = len(got) - 1  # the k-th live pose is the offline one's (the stamps are restamped)
    assert last["position"]["x"] == pytest.approx(offline.x[k], abs=1e-9)
    assert last["position"]["y"] == pytest.approx(offline.y[k], abs=1e-9)


def test_calibrate_live_drives_the_simulator_and_recovers_its_injected_errors(tmp_path):
    """Issue 25.6 end to end: the simulator (its errors set through the configuration: right
    +0.8 %, left -0.5 %, track +3 %, its wheel clock 0.1 s behind the truth), a real router and
    the services; ``odos calibrate live`` drives UMBmark's squares over cmd_vel, records the
    wheels and puzzlebot/ground_truth, fits, writes, and says what changed."""
    from conftest import odos_cli

    from odos.config import load_config

    sim = [
        "encoder_bridge.path=none",
        "encoder_bridge.noise_kr=0",
        "encoder_bridge.noise_kl=0",
        "encoder_bridge.imu_rate_hz=0",
        "encoder_bridge.right_radius_error=0.008",
        "encoder_bridge.left_radius_error=-0.005",
        "encoder_bridge.separation_error=0.03",
        "encoder_bridge.wheel_clock_offset=0.1",
        "encoder_bridge.rate_hz=100",  # the fit's figures are the 100 Hz default's
    ]
    group = service_group(tmp_path / "logs")
    endpoint = start_router(group)
    with group, client(endpoint) as peer:
        for name in ("encoder_bridge", "localisation"):
            group.start_service(name, "-e", endpoint, *(a for kv in sim for a in ("-p", kv)))
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        out = tmp_path / "calib.toml"
        done = odos_cli(
            "calibrate",
            "live",
            "--path",
            "umbmark",
            "--side",
            "0.5",
            "--speed",  # the simulator's top speeds: the same fit in half the time
            "0.5",
            "--turn-rate",
            "2",
            "--truth",
            "puzzlebot/ground_truth",
            "--truth-timeout",  # the 0.5 s default is for a robot; a loaded test machine
            "2",  # once held the truth back 0.51 s (the silent-truth test keeps the default)
            "-e",
            endpoint,
            "--out",
            str(out),
            timeout=150,
        )
    assert done.returncode == 0, done.stderr + done.stdout
    cfg = load_config(str(out), env={}).settings
    k = cfg.kinematics
    report = done.stdout  # the table and the estimates, should one of these fail
    assert k.right_wheel_radius_multiplier == pytest.approx(1.008, rel=5e-4), report
    assert k.left_wheel_radius_multiplier == pytest.approx(0.995, rel=5e-4), report
    assert k.wheel_separation_multiplier == pytest.approx(1.03, rel=5e-4), report
    assert cfg.localisation.time_offset == pytest.approx(0.1, abs=0.005), report
    assert "what changed:" in done.stdout
    assert "kinematics.right_wheel_radius_multiplier" in done.stdout


def test_calibrate_live_stops_the_robot_when_it_leaves_the_safety_box(tmp_path):
    """A 0.3 m box around the start and a 0.5 m square: the command stops the robot (cmd_vel
    zero: the truth stands still afterwards), says where it was, and writes nothing."""
    from conftest import odos_cli

    group = service_group(tmp_path / "logs")
    endpoint = start_router(group)
    with group, client(endpoint) as peer:
        truth = Recorder(peer, "puzzlebot/ground_truth")
        for name in ("encoder_bridge", "localisation"):
            group.start_service(name, "-e", endpoint, "-p", "encoder_bridge.path=none")
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        out = tmp_path / "calib.toml"
        done = odos_cli(
            "calibrate",
            "live",
            "--path",
            "umbmark",
            "--side",
            "0.5",
            "--box",
            "0.3",
            "--truth",
            "puzzlebot/ground_truth",
            "--truth-timeout",
            "2",
            "-e",
            endpoint,
            "--out",
            str(out),
            timeout=60,
        )
        n = len(truth.get("puzzlebot/ground_truth"))
        last = truth.wait("puzzlebot/ground_truth", n + 100)[-1][1]["pose"]["position"]
        later = truth.wait("puzzlebot/ground_truth", n + 150)[-1][1]["pose"]["position"]
    assert done.returncode == 2
    assert "stopped: the robot left the 0.3 m safety box" in done.stderr
    assert not out.exists()
    assert (later["x"], later["y"]) == (last["x"], last["y"])  # it stands
    assert 0.15 <= last["x"] < 0.25  # stopped within a step or two of the box's edge


def test_calibrate_live_stops_when_the_truth_goes_silent(tmp_path):
    """The simulator hung (SIGSTOP) while the robot drives: its ground truth stops; the command
    stops within --truth-timeout, says so, and writes nothing."""
    import signal
    import subprocess

    group = service_group(tmp_path / "logs")
    endpoint = start_router(group)
    with group, client(endpoint) as peer:
        cmd = Recorder(peer, "puzzlebot/cmd_vel")
        bridge = group.start_service(
            "encoder_bridge", "-e", endpoint, "-p", "encoder_bridge.path=none"
        )
        group.start_service("localisation", "-e", endpoint)
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        out = tmp_path / "calib.toml"
        live = odos_popen(
            "calibrate",
            "live",
            "--path",
            "circles",
            "--truth",
            "puzzlebot/ground_truth",
            "-e",
            endpoint,
            "--out",
            str(out),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            cmd.wait("puzzlebot/cmd_vel", 40, timeout=30)  # it drives
            bridge.send_signal(signal.SIGSTOP)
            _, err = live.communicate(timeout=30)
        finally:
            bridge.send_signal(signal.SIGCONT)
            if live.poll() is None:
                live.kill()
                live.communicate()
    assert live.returncode == 2, err
    assert "stopped: the reference puzzlebot/ground_truth has been silent for" in err
    assert not out.exists()
    last = cmd.get("puzzlebot/cmd_vel")[-1][1]
    assert last["linear"]["x"] == 0.0 and last["angular"]["z"] == 0.0  # the last command: stop


def test_without_motion_capture_umbmark_drives_each_square_and_asks_for_the_tape(tmp_path):
    """No --truth: the procedure is printed, odos drives the ccw and then the cw square over
    cmd_vel when asked, takes the typed end errors and writes what odos calibrate umbmark writes
    for them."""
    from conftest import odos_cli

    from odos.config import load_config

    group = service_group(tmp_path / "logs")
    endpoint = start_router(group)
    with group, client(endpoint) as peer:
        cmd = Recorder(peer, "puzzlebot/cmd_vel")
        for name in ("encoder_bridge", "localisation"):
            group.start_service(name, "-e", endpoint, "-p", "encoder_bridge.path=none")
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        out = tmp_path / "tape.toml"
        done = odos_cli(
            "calibrate",
            "live",
            "--path",
            "umbmark",
            "--side",
            "0.5",
            "--speed",
            "0.5",
            "--turn-rate",
            "2",
            "-e",
            endpoint,
            "--out",
            str(out),
            input="\n0.031,-0.012,1.8\n\n-0.027,0.019,-1.1\n",
            timeout=90,
        )
        turns = [d["angular"]["z"] for _, d, _ in cmd.get("puzzlebot/cmd_vel")]
    assert done.returncode == 0, done.stderr
    assert "Mark the start on the floor" in done.stdout
    assert max(turns) == 2.0 and min(turns) == -2.0  # both squares driven, ccw then cw
    assert turns.index(2.0) < turns.index(-2.0)
    ref = odos_cli(
        "calibrate",
        "umbmark",
        "--side",
        "0.5",
        "--cw=-0.027,0.019,-1.1",
        "--ccw=0.031,-0.012,1.8",
        "--out",
        str(tmp_path / "ref.toml"),
    )
    assert ref.returncode == 0, ref.stderr
    got = load_config(str(out), env={}).settings.kinematics
    want = load_config(str(tmp_path / "ref.toml"), env={}).settings.kinematics
    assert got == want and got.wheel_separation_multiplier != 1.0
