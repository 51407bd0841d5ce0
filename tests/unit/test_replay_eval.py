"""Offline replay and evaluation (issue 3, points 7, 8 and 10)."""

import math

import numpy as np
import pytest
from conftest import MRCLAM, odos_cli

from odos.odometry import LocalisationParameters, replay
from odos.trajectory import (
    LogFormatError,
    Trajectory,
    evaluate,
    read_pose_log,
    read_wheel_log,
    rpe_pairs,
)

R, B, TPR = 0.05, 0.19, 1632


def odos(*args, check=True):
    proc = odos_cli(*args, timeout=120)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def wheel_logs(tmp_path):
    """One motion (constant wheel speeds per segment) written in all four CSV forms."""
    t = np.arange(0, 20.0, 0.01)
    wr = np.where(t < 10, 4.0, 6.0)
    wl = np.where(t < 10, 4.0, 2.0)
    dt = np.diff(t, prepend=t[0])
    phi_r, phi_l = np.cumsum(wr * dt), np.cumsum(wl * dt)
    v, w = R * (wr + wl) / 2, R * (wr - wl) / B
    files = {}
    for name, header, a, b, fmt in [
        ("speeds", "t,wr,wl", wr, wl, "%.17g"),
        ("angles", "t,phi_r,phi_l", phi_r, phi_l, "%.17g"),
        ("twist", "t,v,w", v, w, "%.17g"),
        (
            "ticks",
            "t,ticks_r,ticks_l",
            np.floor(phi_r / (2 * math.pi) * TPR),
            np.floor(phi_l / (2 * math.pi) * TPR),
            "%d",
        ),
    ]:
        path = tmp_path / f"{name}.csv"
        np.savetxt(
            path,
            np.column_stack([t, a, b]),
            fmt=["%.6f", fmt, fmt],
            delimiter=",",
            header=header,
            comments="",
        )
        files[name] = path
    return files


def test_every_input_form_gives_the_same_path(tmp_path):
    files = wheel_logs(tmp_path)
    ends = {}
    for kind, path in files.items():
        log = read_wheel_log(path)
        assert log.kind == kind
        traj = replay(log, engine="per-sample")
        ends[kind] = np.array([traj.x[-1], traj.y[-1], traj.theta[-1]])
    for kind in ("angles", "twist"):
        assert np.allclose(ends[kind], ends["speeds"], atol=1e-9), kind
    # ticks are quantised: within a tick per wheel of the exact path
    assert np.allclose(ends["ticks"][:2], ends["speeds"][:2], atol=5e-3)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("out", ["est.tum", "est.csv"])
def test_replay_cli_writes_tum_and_csv_and_engines_agree(tmp_path, out):
    files = wheel_logs(tmp_path)
    a, b = tmp_path / ("a_" + out), tmp_path / ("b_" + out)
    first = odos("replay", str(files["speeds"]), "--out", str(a), "--engine", "batch")
    second = odos(
        "replay",
        str(files["speeds"]),
        "--out",
        str(b),
        "--engine",
        "per-sample",
        "--integration-method",
        "exact",
        "--initial-x",
        "0",
    )
    assert "2000 samples (speeds, batch engine) -> 2000 poses" in first.stdout
    assert "2000 samples (speeds, per-sample engine) -> 2000 poses" in second.stdout
    pa, pb = read_pose_log(a), read_pose_log(b)
    assert np.abs(pa.x - pb.x).max() < 1e-9 and np.abs(pa.y - pb.y).max() < 1e-9
    if out.endswith(".csv"):
        header = a.read_text().splitlines()[0]
        assert header == (
            "t,x,y,theta,v,w,cov_xx,cov_xy,cov_xtheta,cov_yy,cov_ytheta,cov_thetatheta"
        )
        cov_xx = np.loadtxt(a, delimiter=",", skiprows=1)[:, 6]
        assert cov_xx[-1] > cov_xx[100] > 0
    else:
        row = a.read_text().splitlines()[-1].split()
        assert len(row) == 8 and float(row[6]) ** 2 + float(row[7]) ** 2 == pytest.approx(1)


def test_replay_flags_and_initial_pose(tmp_path):
    files = wheel_logs(tmp_path)
    out = tmp_path / "o.tum"
    odos(
        "replay",
        str(files["speeds"]),
        "--out",
        str(out),
        "--initial-x",
        "1.5",
        "--initial-yaw",
        str(math.pi / 2),
        "--wheel-radius",
        "0.1",
    )
    p = read_pose_log(out)
    assert p.x[0] == pytest.approx(1.5) and p.y[0] == 0
    # doubled radius: twice the distance; heading +y at the start, so x stays 1.5 for 10 s
    k = int(np.searchsorted(p.t, 9.99))
    assert p.y[k] == pytest.approx(2 * 0.2 * 9.99, rel=1e-6) and p.x[k] == pytest.approx(1.5)


def test_replay_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,a,b\n1,2,3\n")
    proc = odos("replay", str(bad), "--out", str(tmp_path / "o.tum"), check=False)
    assert proc.returncode == 2
    assert "header 'time,a,b' is none of t,wr,wl" in proc.stderr
    proc = odos("replay", str(bad), "--out", str(tmp_path / "o.txt"), check=False)
    assert proc.returncode == 2 and "must end in .tum, .csv or .npz" in proc.stderr
    with pytest.raises(LogFormatError, match="cannot read"):
        read_wheel_log(tmp_path / "missing.csv")


def line(t, speed=1.0, scale=1.0, offset=(0.0, 0.0)):
    return Trajectory(
        t, offset[0] + scale * speed * (t - t[0]), np.full_like(t, offset[1]), np.zeros_like(t)
    )


def test_metrics_on_known_errors():
    t = np.arange(0.0, 100.0, 0.1)
    gt = line(t)
    m, _, _ = evaluate(line(t, scale=1.1), gt, horizon_s=60.0)
    assert m.distance_m == pytest.approx(99.9)
    assert m.rpe_per_m == pytest.approx(0.1, rel=1e-6)  # 10 % scale error: 0.1 m per metre
    assert m.final_error_m == pytest.approx(9.99, rel=1e-6)
    assert m.final_error_percent == pytest.approx(10.0, rel=1e-6)
    assert m.error_after_horizon_m == pytest.approx(6.0, rel=1e-3)
    assert m.windowed_error_after_horizon_m == pytest.approx(6.0, rel=1e-3)
    err = 0.1 * (t - t[0])
    assert m.ape_rmse_m == pytest.approx(math.sqrt(np.mean(err**2)), rel=1e-9)
    # a constant offset disappears with the common start, not without it
    m, _, _ = evaluate(line(t, offset=(3.0, 4.0)), gt)
    assert m.ape_rmse_m == pytest.approx(0.0, abs=1e-12)
    m, _, _ = evaluate(line(t, offset=(3.0, 4.0)), gt, align=False)
    assert m.ape_rmse_m == pytest.approx(5.0)


def test_rpe_pairs_follow_the_path_length():
    steps = np.diff([0.0, 0.4, 0.9, 1.0, 1.5, 2.2, 2.9, 3.05])
    assert rpe_pairs(steps, 1.0) == [(0, 3), (3, 5)]  # 3.05 - 2.2 < 1 m: no third pair
    assert rpe_pairs(steps, 0.5) == [(0, 2), (2, 4), (4, 5), (5, 6)]


needs_mrclam = pytest.mark.skipif(
    not MRCLAM.exists(), reason=f"MRCLAM dataset not found at {MRCLAM}"
)


@needs_mrclam
@pytest.mark.timeout(120)
def test_mrclam_robot1_replays_and_evaluates(tmp_path):
    est = tmp_path / "r1.csv"
    out = odos(
        "replay",
        str(MRCLAM / "Robot1_Odometry.dat"),
        "--out",
        str(est),
        "--initial-from",
        str(MRCLAM / "Robot1_Groundtruth.dat"),
        "--speed-applies-to",
        "next_interval",
        "--max-gap",
        "2",
    )
    assert "58598 samples (twist, batch engine)" in out.stdout
    ev = odos(
        "eval",
        str(est),
        str(MRCLAM / "Robot1_Groundtruth.dat"),
        "--json",
        "--plot",
        str(tmp_path / "r1.png"),
    )
    import json

    m = json.loads(ev.stdout[: ev.stdout.rindex("}") + 1])
    assert 45 < m["distance_m"] < 60
    assert m["ape_rmse_m"] < 5.0 and m["rpe_per_m"] < 0.2
    assert m["error_after_horizon_m"] < 1.0
    assert (tmp_path / "r1.png").stat().st_size > 10_000
    t = np.loadtxt(est, delimiter=",", skiprows=1)[:, 0]
    assert np.all(np.diff(t) > 0)  # never integrated across a negative dt


@needs_mrclam
@pytest.mark.timeout(120)
def test_mrclam_logs_are_read_as_commands_by_default(tmp_path):
    """MRCLAM's odometry is velocity commands: with no flags, each is held until the next sample
    and its pauses are bridged (issue 11: 5.55 m APE with the encoder reading, 4.09 m so)."""
    import json

    est, flagged = tmp_path / "default.tum", tmp_path / "flagged.tum"
    out = odos(
        "replay",
        str(MRCLAM / "Robot1_Odometry.dat"),
        "--out",
        str(est),
        "--initial-from",
        str(MRCLAM / "Robot1_Groundtruth.dat"),
    )
    assert "a log of commands: localisation.speed_applies_to=next_interval" in out.stdout
    odos(
        "replay",
        str(MRCLAM / "Robot1_Odometry.dat"),
        "--out",
        str(flagged),
        "--initial-from",
        str(MRCLAM / "Robot1_Groundtruth.dat"),
        "--speed-applies-to",
        "previous_interval",
        "--max-gap",
        "0.5",
    )  # the user's flags win
    ape = {}
    for name, path in (("default", est), ("flagged", flagged)):
        ev = odos("eval", str(path), str(MRCLAM / "Robot1_Groundtruth.dat"), "--json")
        ape[name] = json.loads(ev.stdout[: ev.stdout.rindex("}") + 1])["ape_rmse_m"]
    assert ape["default"] == pytest.approx(4.09, abs=0.02)
    assert ape["flagged"] == pytest.approx(5.55, abs=0.05)  # read as encoder means: worse


@needs_mrclam
def test_mrclam_bad_stamps_are_rejected_not_integrated():
    for n in range(1, 6):
        log = read_wheel_log(MRCLAM / f"Robot{n}_Odometry.dat")
        traj = replay(
            log,
            LocalisationParameters(speed_applies_to="next_interval", max_gap=2.0),
            engine="batch",
        )
        bad = int(np.count_nonzero(np.diff(log.t) <= 0))
        assert traj.counters["rejected"] >= bad
        assert np.all(np.diff(traj.t) > 0)


def test_a_replay_whose_log_changes_clock_keeps_every_pose_and_says_where(tmp_path, capsys):
    """Six samples stamped 3 s behind (a run of resync_samples that agree: a restarted source
    to the time policy) put poses stamped 2.4 s after 4.9 s, and the summary said "0 resets"
    with exit 0 (an outside tester's). Dropping them (a first fix) dropped a real restart's
    whole run (a reviewer's: 196 of 200 poses). Every pose is kept; the summary counts the
    resync and one line says where the output leaves time order, and why."""
    from odos.cli.main import main

    def row(t, k):
        return f"{t:.2f},{k * 10},{k * 10}"

    cases = {
        "glitch": [row(k * 0.1 - (3.0 if 50 <= k < 56 else 0.0), k) for k in range(100)],
        "restart": [row(100 + k * 0.1, k) for k in range(100)]
        + [row(k * 0.1, k) for k in range(200)],
    }
    for name, rows in cases.items():
        log = tmp_path / f"{name}.csv"
        log.write_text("t,ticks_r,ticks_l\n" + "\n".join(rows) + "\n")
        for engine in ("batch", "per-sample"):
            out = tmp_path / f"{name}-{engine}.tum"
            assert main(["replay", str(log), "--out", str(out), "--engine", engine]) == 0
            said = capsys.readouterr().out
            assert "1 resyncs" in said and "not in time order from pose" in said, said
            assert "split the log there" in said
            poses = np.loadtxt(out)
            assert len(poses) == (96 if name == "glitch" else 296), (name, len(poses))
