"""odos calibrate's wheel least squares (issue 11, first part): the simulator's systematic
errors are found back from a motion-capture-like reference, and data that cannot separate the
wheels is refused."""

import math
import re

import numpy as np
import pytest
from conftest import odos_cli

from odos.calibration import CalibrationError, calibrate_wheels
from odos.odometry import KinematicsParameters, replay
from odos.simulation import PuzzlebotSim, SimulationParameters
from odos.trajectory import Trajectory, WheelLog, evaluate

TRUE = {"right_radius_error": 0.008, "left_radius_error": -0.005, "separation_error": 0.03}


def drive(commands, seconds: float, seed: int = 7, errors=TRUE, noise=(0.0, 0.0)):
    """A simulated run at 100 Hz with ticks (1632 CPR) and a motion-capture reference with
    1 mm and 0.3 deg of noise; ``noise``: the wheels' (kr, kl), rad^2/rad."""
    sim = PuzzlebotSim(
        parameters=SimulationParameters(noise_kr=noise[0], noise_kl=noise[1], seed=seed, **errors)
    )
    rows, truth = [sim.reading()], [(sim.t, sim.x, sim.y, sim.theta)]
    for k in range(int(seconds * 100)):
        v, w = commands(k / 100)
        rows.append(sim.step(0.01, v, w))
        truth.append((sim.t, sim.x, sim.y, sim.theta))
    rng = np.random.default_rng(seed)
    t, x, y, th = (np.array(c) for c in zip(*truth, strict=False))
    gt = Trajectory(
        t,
        x + rng.normal(0, 1e-3, len(t)),
        y + rng.normal(0, 1e-3, len(t)),
        th + rng.normal(0, math.radians(0.3), len(t)),
    )
    log = WheelLog(
        "ticks",
        np.array([r.t for r in rows]),
        np.array([r.right_ticks for r in rows], dtype=np.int64),
        np.array([r.left_ticks for r in rows], dtype=np.int64),
    )
    return log, gt


def mixed(t: float) -> tuple[float, float]:
    """Straights, spins both ways and arcs both ways: what excites both wheels."""
    phase = int(t // 4) % 5
    return [(0.2, 0.0), (0.0, 1.0), (0.15, 0.6), (0.0, -1.0), (0.15, -0.6)][phase]


def test_the_simulators_systematic_errors_are_found_back():
    log, gt = drive(mixed, 300.0)
    cal = calibrate_wheels(log, gt, KinematicsParameters(), fit_until_s=60.0)
    assert cal.right_wheel_radius_multiplier.value == pytest.approx(1.008, rel=5e-4)
    assert cal.left_wheel_radius_multiplier.value == pytest.approx(0.995, rel=5e-4)
    assert cal.wheel_separation_multiplier.value == pytest.approx(1.03, rel=5e-4)
    for e in (
        cal.right_wheel_radius_multiplier,
        cal.left_wheel_radius_multiplier,
        cal.wheel_separation_multiplier,
    ):
        assert (
            0 < e.std < 2e-3
        )  # honest standard errors (conservative where the reference dominates)
    # on the part not used for fitting, the APE falls by at least 10x
    held_out = log.t >= log.t[0] + 60.0
    part = WheelLog("ticks", log.t[held_out], log.right[held_out], log.left[held_out])
    before, _, _ = evaluate(replay(part), gt)
    after, _, _ = evaluate(replay(part, kinematics=cal.kinematics(KinematicsParameters())), gt)
    assert after.ape_rmse_m * 10 <= before.ape_rmse_m, (before.ape_rmse_m, after.ape_rmse_m)


def test_a_log_that_only_drives_straight_is_refused_with_what_is_missing():
    log, gt = drive(lambda t: (0.2, 0.0), 60.0)
    with pytest.raises(CalibrationError, match="drive turns"):
        calibrate_wheels(log, gt, KinematicsParameters(), fit_until_s=50.0)


def test_the_command_writes_a_params_file_that_replay_and_the_services_read(tmp_path):

    from odos.config import load_config
    from odos.trajectory import write_tum

    log, gt = drive(mixed, 300.0)
    wheels = tmp_path / "wheels.csv"
    np.savetxt(
        wheels,
        np.column_stack([log.t, log.right, log.left]),
        fmt=["%.6f", "%d", "%d"],
        delimiter=",",
        header="t,ticks_r,ticks_l",
        comments="",
    )
    write_tum(tmp_path / "mocap.tum", gt)
    out = odos_cli(
        "calibrate",
        str(wheels),
        str(tmp_path / "mocap.tum"),
        "--fit-until",
        "20%",
        "--out",
        str(tmp_path / "calib.toml"),
        "--plot",
        str(tmp_path / "c.png"),
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "c.png").stat().st_size > 10_000
    assert "on the other 240 s: APE" in out.stdout
    k = load_config(str(tmp_path / "calib.toml"), env={}).settings.kinematics
    assert k.right_wheel_radius_multiplier == pytest.approx(1.008, rel=5e-4)
    assert k.wheel_separation_multiplier == pytest.approx(1.03, rel=5e-4)
    # noise-free wheels: what the residuals show (the 60 s fit's few-ms offset error, the
    # reference's noise) is far below a real wheel's, and the file holds what was printed
    local = load_config(str(tmp_path / "calib.toml"), env={}).settings.localisation
    for name in ("kr", "kl"):
        printed = re.search(rf"^{name} +(\S+) ", out.stdout, re.M).group(1)
        if printed == "below":  # nothing resolved: the configured value is kept, never 0
            assert getattr(local, name) == 1e-3
        else:
            assert getattr(local, name) == pytest.approx(float(printed), rel=1e-3)
            assert 0 < getattr(local, name) < 1e-4
    straight, gt2 = drive(lambda t: (0.2, 0.0), 60.0)
    np.savetxt(
        wheels,
        np.column_stack([straight.t, straight.right, straight.left]),
        fmt=["%.6f", "%d", "%d"],
        delimiter=",",
        header="t,ticks_r,ticks_l",
        comments="",
    )
    write_tum(tmp_path / "mocap.tum", gt2)
    refused = odos_cli(
        "calibrate",
        str(wheels),
        str(tmp_path / "mocap.tum"),
        "--fit-until",
        "50%",
        "--out",
        str(tmp_path / "straight.toml"),
        timeout=120,
    )
    # issue 25: what the data supports is fitted (one common scale), what it cannot is skipped
    # in one line each, with why: no turns, so neither the offset nor the wheels' difference
    assert refused.returncode == 0, refused.stderr
    assert re.search(r"^skipped separation: .*drive turns", refused.stdout, re.M)
    assert re.search(
        r"^skipped time_offset: the robot hardly turns in the fitted part", refused.stdout, re.M
    )
    k = load_config(str(tmp_path / "straight.toml"), env={}).settings.kinematics
    assert k.right_wheel_radius_multiplier == k.left_wheel_radius_multiplier
    # the straight's scale is the mean of the two true radii (1.008 and 0.995)
    assert k.right_wheel_radius_multiplier == pytest.approx(1.0015, abs=5e-4)


@pytest.mark.parametrize("lag", [0.15, -0.08])
def test_the_time_offset_between_wheels_and_reference_is_found(lag):
    from odos.calibration import estimate_time_offset

    log, gt = drive(mixed, 120.0)
    # the reference's clock: it stamps the same motion `lag` s later than the wheels do
    shifted = Trajectory(gt.t + lag, gt.x, gt.y, gt.theta)
    found = estimate_time_offset(log, shifted, KinematicsParameters())
    assert found == pytest.approx(lag, abs=0.005)


@pytest.mark.skipif(not __import__("conftest").MRCLAM.exists(), reason="MRCLAM dataset not found")
def test_mrclams_commands_lead_the_motion_by_the_known_lag():
    """calibration.md: 0.16-0.20 s for all five robots of MRCLAM Dataset 7."""
    from conftest import MRCLAM

    from odos.calibration import estimate_time_offset
    from odos.trajectory import read_pose_log, read_wheel_log

    for n in (1, 3):
        log = read_wheel_log(MRCLAM / f"Robot{n}_Odometry.dat")
        gt = read_pose_log(MRCLAM / f"Robot{n}_Groundtruth.dat")
        # calibration.md: 0.16-0.20 s (robot 1 gives 0.18, robot 3 0.21 with this smoothing)
        assert 0.15 <= estimate_time_offset(log, gt, KinematicsParameters(), until_s=300) <= 0.22


def test_scale_and_bias_of_a_twist_log_are_found_back():
    """A log of body twist whose v reads 4 % high and whose w has a 0.01 rad/s bias and a 3 %
    scale error: the calibration finds the terms that map it back onto the truth."""
    from odos.calibration import calibrate_twist
    from odos.odometry import LocalisationParameters

    errors = {"right_radius_error": 0.0, "left_radius_error": 0.0, "separation_error": 0.0}
    log, gt = drive(mixed, 300.0, errors=errors)
    t = log.t
    v_true, w_true = np.array([mixed(k / 100) for k in range(len(t))]).T
    twist = WheelLog("twist", t, v_true / 0.96, (w_true - 0.01) / 1.03, holds_commands=True)
    local = LocalisationParameters(speed_applies_to="next_interval")
    cal = calibrate_twist(twist, gt, local, fit_until_s=60.0)
    assert cal["linear_scale"].value == pytest.approx(0.96, rel=2e-3)
    assert cal["angular_scale"].value == pytest.approx(1.03, rel=2e-3)
    assert cal["angular_bias"].value == pytest.approx(0.01 * 1.0, abs=1e-3)
    assert abs(cal["linear_bias"].value) < 2e-3


@pytest.mark.parametrize("seed", [3, 11])
def test_the_wheel_noise_is_found_from_the_residuals_and_makes_the_covariance_true(seed):
    """Issue 11, point 5: kr and kl from the residuals of a run with known, unequal wheel noise
    (right twice the left), after the systematic errors are calibrated out; with them as the
    model the NEES averages 3 within 20 %, where the default (1e-3) would claim 5-10x too much."""
    from test_covariance_truth import nees_at

    from odos.calibration import estimate_wheel_noise

    log, gt = drive(mixed, 600.0, seed=seed, noise=(2e-4, 1e-4))
    nominal = KinematicsParameters()
    cal = calibrate_wheels(log, gt, nominal, fit_until_s=600.0)
    noise = estimate_wheel_noise(log, gt, cal.kinematics(nominal), fit_until_s=600.0)
    assert noise.kr.value == pytest.approx(2e-4, rel=0.3)
    assert noise.kl.value == pytest.approx(1e-4, rel=0.3)
    assert noise.kr.value > 1.4 * noise.kl.value  # the two wheels are told apart
    assert 0 < noise.kr.std < 0.5 * noise.kr.value
    assert nees_at(
        100, seed, model=(noise.kr.value, noise.kl.value), truth=(2e-4, 1e-4)
    ) == pytest.approx(3.0, rel=0.2)
    assert nees_at(100, seed, model=(1e-3, 1e-3), truth=(2e-4, 1e-4)) < 1.0


def test_the_command_writes_the_wheel_noise_it_measures(tmp_path):

    from odos.config import load_config
    from odos.trajectory import write_tum

    log, gt = drive(mixed, 600.0, seed=3, noise=(2e-4, 1e-4))
    np.savetxt(
        tmp_path / "w.csv",
        np.column_stack([log.t, log.right, log.left]),
        fmt=["%.6f", "%d", "%d"],
        delimiter=",",
        header="t,ticks_r,ticks_l",
        comments="",
    )
    write_tum(tmp_path / "gt.tum", gt)
    out = odos_cli(
        "calibrate",
        str(tmp_path / "w.csv"),
        str(tmp_path / "gt.tum"),
        "--fit-until",
        "50%",
        "--out",
        str(tmp_path / "calib.toml"),
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert re.search(r"^kr +\S+ +\+- \S+ rad\^2/rad \(wheel noise\)$", out.stdout, re.M)
    local = load_config(str(tmp_path / "calib.toml"), env={}).settings.localisation
    assert local.kr == pytest.approx(2e-4, rel=0.3)
    assert local.kl == pytest.approx(1e-4, rel=0.3)


def test_a_twist_log_turns_into_the_wheel_angles_its_noise_is_measured_on():
    """The body-twist path of the noise estimate: (v, w) held as commands, through the nominal
    kinematics and the fitted scale, give back the wheel rotations that produced them."""
    from odos.calibration import twist_as_wheel_angles
    from odos.odometry import DiffDriveKinematics, LocalisationParameters

    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.01, 0.03, 400))
    wr, wl = rng.uniform(-4, 4, 400), rng.uniform(-4, 4, 400)
    kin = KinematicsParameters()
    v, w = DiffDriveKinematics(kin).body_increment(wr, wl)  # rad/s in, body twist out
    log = WheelLog("twist", t, v / 0.9, w, holds_commands=True)  # v reads 1/0.9 too high
    local = LocalisationParameters(speed_applies_to="next_interval", linear_scale=0.9)
    angles = twist_as_wheel_angles(log, local, kin)
    np.testing.assert_allclose(np.diff(angles.right), wr[:-1] * np.diff(t), atol=1e-12)
    np.testing.assert_allclose(np.diff(angles.left), wl[:-1] * np.diff(t), atol=1e-12)


def test_a_calibration_worse_than_nominal_on_the_judged_parts_is_said():
    """An outside tester's consistent log was calibrated from 0.0000 to 0.0421 m APE on its
    judged part and written without a word; now the command warns (the rule, with the
    evaluation's own noise below which two APEs are the same)."""
    from types import SimpleNamespace

    from odos.cli.calibrate_cmd import _made_worse

    def row(before, after):
        return (
            None,
            "judged",
            None,
            SimpleNamespace(ape_rmse_m=before),
            SimpleNamespace(ape_rmse_m=after),
        )

    assert _made_worse([row(0.0000, 0.0421)]) == "APE 0.0000 m nominal -> 0.0421 m calibrated"
    assert _made_worse([row(0.0132, 0.0048)]) == ""  # better
    assert _made_worse([row(0.0500, 0.0540)]) == ""  # within the evaluation's noise
    assert _made_worse([row(0.01, 0.02), row(0.03, 0.01)]) == ""  # over every judged part
    assert _made_worse([]) == ""  # nothing judged (fitted on all of it): nothing to say


def exact_speed_log(folder, t, wr, wl) -> None:
    """``folder``/w.csv (t, wr, wl: wheel speeds, rad/s, each over the interval before it) and
    ``folder``/gt.tum, its exact path: arcs integrated here, not by odos."""
    from odos.trajectory import write_tum

    kin = KinematicsParameters()
    v, w = kin.wheel_radius * (wr + wl) / 2, kin.wheel_radius * (wr - wl) / kin.wheel_separation
    dt = np.diff(t)
    theta = np.concatenate([[0.0], np.cumsum(w[1:] * dt)])
    dth = np.diff(theta)
    chord = v[1:] * dt * np.sinc(dth / 2 / np.pi)  # an arc's chord (sinc(0) = 1: a straight)
    x = np.concatenate([[0.0], np.cumsum(chord * np.cos(theta[:-1] + dth / 2))])
    y = np.concatenate([[0.0], np.cumsum(chord * np.sin(theta[:-1] + dth / 2))])
    np.savetxt(
        folder / "w.csv", np.column_stack([t, wr, wl]), fmt="%.9f", delimiter=",",
        header="t,wr,wl", comments="",
    )  # fmt: skip
    write_tum(folder / "gt.tum", Trajectory(t, x, y, theta))


def test_a_noise_free_log_keeps_the_configured_wheel_noise(tmp_path, capsys):
    """A perfect reference of noise-free wheels wrote kr = 4.3e-32 (an outside tester's): the
    README says such a log keeps the configured value. An estimate not above its own
    uncertainty is "below what the reference resolves", never written."""
    from odos.cli.main import main
    from odos.config import load_config

    t = np.arange(0.0, 60.0, 0.01)
    exact_speed_log(tmp_path, t, np.full_like(t, 4.0), np.full_like(t, 4.0))  # a straight
    out = tmp_path / "calib.toml"
    code = main(
        ["calibrate", str(tmp_path / "w.csv"), str(tmp_path / "gt.tum"), "--fit-until", "100%",
         "--out", str(out)]
    )  # fmt: skip
    said = capsys.readouterr().out
    assert code == 0, said
    assert re.search(r"^kr +below what the reference resolves: 0\.001 kept$", said, re.M), said
    local = load_config(str(out), env={}).settings.localisation
    assert local.kr == 1e-3 and local.kl == 1e-3  # the defaults, not ~0


def test_a_fit_worse_than_nominal_on_its_own_part_is_refused_never_written(tmp_path, capsys):
    """Noise-free wheels turning smoothly both ways (4 +- 2 sin(0.5 t) rad/s) and their exact
    reference: the fit took a time offset of -0.22 s, made its own fitted part worse (APE 0 ->
    0.12 m) and the judged part too (0 -> 0.85 m), and wrote that file with exit 0 (an
    outside tester's). A fit worse than nominal on the part it fitted is a failed fit: one
    line, no file."""
    from odos.cli.main import main

    t = np.arange(0.0, 60.0, 0.01)
    exact_speed_log(tmp_path, t, 4.0 + 2.0 * np.sin(0.5 * t), 4.0 - 2.0 * np.sin(0.5 * t))
    out = tmp_path / "calib.toml"
    code = main(["calibrate", str(tmp_path / "w.csv"), str(tmp_path / "gt.tum"), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code in (1, 2) and not out.exists(), err
    assert err.startswith("odos calibrate: error: the calibrated kinematics are worse"), err
    assert err.endswith(f"{out} not written") and len(err.splitlines()) == 1
