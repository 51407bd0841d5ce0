"""Issue 25: calibration over several runs with held-out ones, what each parameter needs and why
it is skipped, honest standard errors (a coverage test), a real gear ratio in the simulator, and
body-twist logs against the plain windowed least squares."""

from __future__ import annotations

import math
import re

import msgspec
import numpy as np
import pytest
from conftest import MRCLAM, odos_cli

from odos.calibration import FitRun, calibrate_twist, calibrate_wheel_runs, estimate_time_offset
from odos.calibration.wheels import _lstsq, _windows
from odos.config import load_config
from odos.odometry import KinematicsParameters, LocalisationParameters, replay
from odos.simulation import SimulationParameters, simulate_batch
from odos.trajectory import Trajectory, WheelLog, evaluate, interpolate_pose, write_tum

TRUE = {"right_radius_error": 0.008, "left_radius_error": -0.005, "separation_error": 0.03}
TRUTH = np.array([1.008, 0.995, 1.03])


def mixed(t: float, *_) -> tuple[float, float]:
    """Straights, spins both ways and arcs both ways."""
    return [(0.2, 0.0), (0.0, 1.0), (0.15, 0.6), (0.0, -1.0), (0.15, -0.6)][int(t // 4) % 5]


def square(direction: int):
    def path(t: float, *_):
        phase = t % (5.0 + math.pi / 2 / 0.5)
        return (0.2, 0.0) if phase < 5.0 else (0.0, direction * 0.5)

    return path


def run(seconds, path, seed, k=1e-4, mocap=1.0, offset=0.0, **extra):
    """A simulated run (batch engine) with motion-capture noise of 1 mm and 0.3 deg."""
    p = SimulationParameters(
        seed=seed, noise_kr=k, noise_kl=k, wheel_clock_offset=offset, **TRUE, **extra
    )
    log, gt = simulate_batch(seconds, p, path)
    rng = np.random.default_rng([seed, 7])
    n = len(gt.t)
    return log, Trajectory(
        gt.t,
        gt.x + rng.normal(0, 1e-3 * mocap, n),
        gt.y + rng.normal(0, 1e-3 * mocap, n),
        gt.theta + rng.normal(0, math.radians(0.3) * mocap, n),
    )


def save(tmp_path, name, log, gt):
    np.savetxt(
        tmp_path / f"{name}.csv",
        np.column_stack([log.t, log.right, log.left]),
        fmt=["%.6f", "%d", "%d"],
        delimiter=",",
        header="t,ticks_r,ticks_l",
        comments="",
    )
    write_tum(tmp_path / f"{name}_gt.tum", gt)
    return str(tmp_path / f"{name}.csv"), str(tmp_path / f"{name}_gt.tum")


def test_the_truth_is_inside_one_sigma_68_and_two_sigma_95_percent_of_the_time():
    """Coverage over 100 simulated 60 s runs (wheel slip 1e-4 rad^2/rad, motion capture): each
    multiplier's truth inside its 1-sigma interval 68 % and its 2-sigma interval 95 % of the time.
    With 100 runs a proportion's standard deviation is 4.7 % at 68 % and 2.2 % at 95 %: the bands
    are three of them (a correct interval fails this one time in 300). The least squares' own
    errors (the old +-) covered the truth 1-sigma about one time in ten."""
    z = []
    for seed in range(100):
        log, gt = run(60.0, mixed, 5000 + seed)
        c = calibrate_wheel_runs([FitRun(log, gt)], KinematicsParameters())
        est = [
            c.right_wheel_radius_multiplier,
            c.left_wheel_radius_multiplier,
            c.wheel_separation_multiplier,
        ]
        z.append([(e.value - t) / e.std for e, t in zip(est, TRUTH, strict=True)])
    inside1 = np.mean(np.abs(z) < 1, axis=0)
    inside2 = np.mean(np.abs(z) < 2, axis=0)
    assert np.all((inside1 >= 0.54) & (inside1 <= 0.82)), inside1
    assert np.all(inside2 >= 0.88), inside2


def test_several_runs_fit_one_set_and_the_held_out_run_is_judged(tmp_path):
    """A square each way and free driving: the squares fitted together (each on its own start
    and clock offset), the free run held out; the table has a row per run and part, the file
    the multipliers and the shared offset."""
    a = save(tmp_path, "sq_ccw", *run(70.0, square(1), 1, offset=0.08))
    b = save(tmp_path, "sq_cw", *run(70.0, square(-1), 2, offset=0.08))
    c = save(tmp_path, "free", *run(60.0, mixed, 3, offset=0.08))
    out = odos_cli(
        "calibrate",
        *a,
        *b,
        *c,
        "--hold-out",
        "free",
        "--out",
        str(tmp_path / "calib.toml"),
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    table = {
        (m.group(1), m.group(2)): (float(m.group(3)), float(m.group(4)))
        for m in re.finditer(
            r"^(\S+) +(fitted|held out|judged) +\d+ +(\S+) -> (\S+)", out.stdout, re.M
        )
    }
    assert set(table) == {("sq_ccw", "fitted"), ("sq_cw", "fitted"), ("free", "held out")}
    before, after = table[("free", "held out")]
    assert after * 5 < before  # what was fitted on the squares carries over to free driving
    assert "shared by the fitted runs: sq_ccw +0.08" in out.stdout
    cfg = load_config(str(tmp_path / "calib.toml"), env={}).settings
    k = cfg.kinematics
    got = [k.right_wheel_radius_multiplier, k.left_wheel_radius_multiplier]
    assert got == pytest.approx(TRUTH[:2], abs=2e-3)
    assert k.wheel_separation_multiplier == pytest.approx(1.03, abs=3e-3)
    assert cfg.localisation.time_offset == pytest.approx(0.08, abs=0.01)
    # the same runs as a folder and as a list file
    (tmp_path / "runs.txt").write_text(
        "# log ground_truth\nsq_ccw.csv sq_ccw_gt.tum\nsq_cw.csv sq_cw_gt.tum\n"
        "free.csv free_gt.tum\n"
    )
    # a folder and a list file name the same pairs as the arguments did (the CLI reads them so)
    from odos.cli.calibrate_cmd import pairs_of

    given = pairs_of([*a, *b, *c])
    assert sorted(pairs_of([str(tmp_path / "runs.txt")])) == sorted(given)
    assert sorted(pairs_of([str(tmp_path)])) == sorted(given)


def test_a_short_log_fits_what_it_supports_and_says_the_real_limit(tmp_path):
    """The issue's case: 60 s with --fit-until 20 % (12 s) was refused with 'too little overlap';
    now the offset search narrows (+-0.5 s) and is found. With 4 s fitted, the line says the
    fitted part is too short and how long it must be, never 'overlap'."""
    log, gt = run(60.0, mixed, 4, offset=0.1)
    found = estimate_time_offset(log, gt, KinematicsParameters(), until_s=12.0)
    assert found == pytest.approx(0.1, abs=0.01)
    files = save(tmp_path, "short", log, gt)
    out = odos_cli("calibrate", *files, "--out", str(tmp_path / "c.toml"), timeout=120)
    assert out.returncode == 0, out.stderr
    assert "overlap" not in out.stdout + out.stderr
    short = odos_cli(
        "calibrate", *files, "--fit-until", "4", "--window", "1", "--out", str(tmp_path / "d.toml")
    )
    assert short.returncode == 0, short.stderr
    line = re.search(r"^skipped time_offset: (.*)$", short.stdout, re.M).group(1)
    assert re.match(
        r"the fitted part is 3\.\d s; finding the time offset needs at least 5\.5 s", line
    )
    assert "overlap" not in short.stdout


def test_turning_on_the_spot_fits_the_radii_over_the_separation_and_skips_the_scale():
    """Spins and slow tight arcs (0.2 m driven in 20 s): the heading sees each radius over the
    separation; the scale, which needs driving, is skipped and said so."""

    def path(t, *_):
        return [(0.0, 1.0), (0.02, 0.5), (0.0, -1.0), (0.02, -0.5)][int(t // 5) % 4]

    log, gt = run(20.0, path, 5)
    c = calibrate_wheel_runs([FitRun(log, gt)], KinematicsParameters())
    assert "scale" in c.skipped and "m of driving" in c.skipped["scale"]
    # r / b is what a turn sees: the radii over the (nominal) separation, 1.008 / 1.03 and
    # 0.995 / 1.03, within their (honest, 20 s) standard errors
    assert c.wheel_separation_multiplier.value == 1.0
    for e, true in (
        (c.right_wheel_radius_multiplier, 1.008),
        (c.left_wheel_radius_multiplier, 0.995),
    ):
        assert 0 < e.std < 0.01
        assert abs(e.value - true / 1.03) < 3 * e.std


def test_a_real_gear_ratio_in_the_simulator_is_calibrated():
    """43.7:1 on 64 counts: 2796.8 ticks per revolution in the simulator and in the fit."""
    kin = KinematicsParameters(ticks_per_revolution=2796.8)
    p = SimulationParameters(noise_kr=0.0, noise_kl=0.0, **TRUE)
    log, gt = simulate_batch(60.0, p, mixed, kinematics=kin)
    c = calibrate_wheel_runs([FitRun(log, gt)], kin)
    got = [
        c.right_wheel_radius_multiplier.value,
        c.left_wheel_radius_multiplier.value,
        c.wheel_separation_multiplier.value,
    ]
    assert got == pytest.approx(TRUTH, rel=2e-4)
    nominal = evaluate(replay(log, kinematics=kin), gt)[0].ape_rmse_m
    assert evaluate(replay(log, kinematics=c.kinematics(kin)), gt)[0].ape_rmse_m * 20 < nominal


def plain_twist_fit(log, truth, local, fit_s, window_s=4.0):
    """The baseline of issue 25: scale and bias of v and w by plain least squares over windowed
    integrals, the distance projected on the reference's own mid-step heading."""
    t = log.t + local.time_offset
    v, w = log.right[:-1].astype(float), log.left[:-1].astype(float)
    dt = np.diff(t)
    dt = np.where((dt > 0) & (dt <= local.max_gap), dt, 0.0)
    first = int(np.argmax((t >= truth.t.min()) & (t <= truth.t.max())))
    end = int(np.searchsorted(t, t[first] + fit_s))
    i, j = np.array(_windows(t[first:], end - first, window_s)).T + first
    gt = interpolate_pose(truth, t)
    yaw = np.unwrap(gt.theta)
    mid = yaw[:-1] + 0.5 * np.diff(yaw)

    def cum(x):
        return np.concatenate([[0.0], np.cumsum(x)])

    cw, ct = cum(w * dt), cum(dt)
    (sw, bw), _ = _lstsq(np.column_stack([cw[j] - cw[i], ct[j] - ct[i]]), yaw[j] - yaw[i])
    c, s = np.cos(mid), np.sin(mid)
    cvx, cvy, cbx, cby = cum(v * dt * c), cum(v * dt * s), cum(dt * c), cum(dt * s)
    a = np.column_stack(
        [
            np.concatenate([cvx[j] - cvx[i], cvy[j] - cvy[i]]),
            np.concatenate([cbx[j] - cbx[i], cby[j] - cby[i]]),
        ]
    )
    (sv, bv), _ = _lstsq(a, np.concatenate([gt.x[j] - gt.x[i], gt.y[j] - gt.y[i]]))
    return {"linear_scale": sv, "linear_bias": bv, "angular_scale": sw, "angular_bias": bw}


def twist_logs():
    """The simulator's commands with injected errors (v reads 4 % high, w 3 % and 0.01 rad/s
    off), and MRCLAM's five robots."""
    logs = []
    for seed in (1, 2):
        wheels, gt = run(300.0, mixed, seed, k=1e-5, **{})
        t = wheels.t
        v, w = np.array([mixed(x) for x in t]).T
        log = WheelLog("twist", t, v / 0.96, (w - 0.01) / 1.03, holds_commands=True)
        logs.append((f"sim{seed}", log, gt))
    if MRCLAM.exists():
        from odos.trajectory import read_pose_log, read_wheel_log

        for n in range(1, 6):
            log = read_wheel_log(MRCLAM / f"Robot{n}_Odometry.dat")
            logs.append((f"mrclam{n}", log, read_pose_log(MRCLAM / f"Robot{n}_Groundtruth.dat")))
    return logs


def twist_comparison(log, gt):
    """Held-out APE (m) of the nominal, of odos calibrate and of the plain least squares, each
    fitted on the first 20 % after the same clock offset."""
    local = LocalisationParameters(speed_applies_to="next_interval", max_gap=2.0)
    fit = 0.2 * float(np.ptp(log.t))
    offset = estimate_time_offset(log, gt, KinematicsParameters(), until_s=fit)
    local = msgspec.structs.replace(local, time_offset=offset)
    held = log.t >= log.t[0] + fit
    part = WheelLog(log.kind, log.t[held], log.right[held], log.left[held])

    def ape(terms):
        return evaluate(replay(part, msgspec.structs.replace(local, **terms)), gt)[0].ape_rmse_m

    ours = {k: e.value for k, e in calibrate_twist(log, gt, local, fit).items()}
    return ape({}), ape(ours), ape(plain_twist_fit(log, gt, local, fit))


@pytest.mark.parametrize("case", twist_logs(), ids=lambda c: c[0])
def test_a_twist_log_is_calibrated_at_least_as_well_as_by_plain_least_squares(case):
    _, log, gt = case
    nominal, ours, plain = twist_comparison(log, gt)
    assert ours <= plain * 1.001, (nominal, ours, plain)
    assert ours < nominal
