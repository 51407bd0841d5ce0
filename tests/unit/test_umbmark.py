"""UMBmark (issue 11): the bidirectional square in the simulator, driven by odometry, with
E_d = 1.01 and E_b = 1.03, recovered from the end poses."""

import math

import msgspec
import pytest

from odos.calibration import UmbmarkRun, umbmark
from odos.odometry import KinematicsParameters
from odos.simulation import PuzzlebotSim, SimulationParameters

E_D, E_B = 1.01, 1.03
ERRORS = {
    "right_radius_error": 2 * E_D / (E_D + 1) - 1,
    "left_radius_error": 2 / (E_D + 1) - 1,
    "separation_error": E_B - 1,
}


def square(
    direction: str, kin: KinematicsParameters, side: float = 2.0, v: float = 0.2, w: float = 0.5
) -> UmbmarkRun:
    """An L x L square by odometry: the simulated board drives the nominal model's wheel angles
    exactly (one exact step per leg), so the commanded motion is what odometry believes."""
    sim = PuzzlebotSim(kin, SimulationParameters(noise_kr=0.0, noise_kl=0.0, **ERRORS))
    for _ in range(4):
        sim.step(side / v, v, 0.0)
        sim.step((math.pi / 2) / w, 0.0, -w if direction == "cw" else w)
    return UmbmarkRun(direction, sim.x, sim.y, math.remainder(sim.theta, 2 * math.pi))


def test_end_headings_give_e_d_and_e_b_at_once():
    kin = KinematicsParameters()
    r = umbmark([square("cw", kin), square("ccw", kin)], 2.0, kin.wheel_separation)
    assert (r.e_d, r.e_b) == (pytest.approx(E_D, rel=2e-3), pytest.approx(E_B, rel=2e-3))
    assert r.right_wheel_radius_multiplier / r.left_wheel_radius_multiplier == pytest.approx(
        E_D, rel=2e-3
    )


def test_positions_only_converge_in_one_re_run():
    """The one-shot formulas are first order; a re-run with the corrected parameters,
    compounding the factors, removes that (calibration.md)."""
    kin, e_d, e_b = KinematicsParameters(), 1.0, 1.0
    for _ in range(2):
        runs = [UmbmarkRun(r.direction, r.x, r.y) for r in (square("cw", kin), square("ccw", kin))]
        r = umbmark(runs, 2.0, 0.19 * e_b)
        e_d, e_b = e_d * r.e_d, e_b * r.e_b
        kin = msgspec.structs.replace(
            kin,
            right_wheel_radius_multiplier=2 / (1 / e_d + 1),
            left_wheel_radius_multiplier=2 / (e_d + 1),
            wheel_separation_multiplier=e_b,
        )
    assert (e_d, e_b) == (pytest.approx(E_D, rel=2e-3), pytest.approx(E_B, rel=2e-3))


def test_runs_in_one_direction_only_are_refused():
    from odos.calibration import CalibrationError

    with pytest.raises(CalibrationError, match="both directions"):
        umbmark([UmbmarkRun("cw", 0.1, 0.0)], 2.0, 0.19)


def umbmark_cli(out, *extra: str):
    """odos calibrate umbmark on the exact squares of E_D and E_B (side 2 m), writing ``out``."""
    from conftest import odos_cli

    kin = KinematicsParameters()
    cw, ccw = square("cw", kin), square("ccw", kin)
    return odos_cli(
        "calibrate",
        "umbmark",
        "--side",
        "2",
        f"--cw={cw.x},{cw.y},{math.degrees(cw.theta)}",
        f"--ccw={ccw.x},{ccw.y},{math.degrees(ccw.theta)}",
        *extra,
        "--out",
        str(out),
        timeout=60,
    )


def test_the_command_takes_tape_measure_readings_and_writes_a_params_file(tmp_path):
    from odos.config import load_config

    out = tmp_path / "umb.toml"
    proc = umbmark_cli(out)
    assert proc.returncode == 0, proc.stderr
    assert "E_d 1.0100" in proc.stdout and "E_b 1.0300" in proc.stdout
    k = load_config(str(out), env={}).settings.kinematics
    assert k.wheel_separation_multiplier == pytest.approx(E_B, rel=2e-3)


def test_the_simulators_umbmark_path_drives_both_squares_back_to_the_start_by_odometry():
    """encoder_bridge.path = umbmark at the bridge's 100 Hz: with no systematic error the robot
    is back at the start after each square; with E_d and E_b the counter-clockwise end error is
    the one of the exact square above (what odos calibrate umbmark is given)."""
    from odos.simulation import umbmark_path

    side, v, w = 2.0, 0.2, 0.5
    loop = 4 * (side / v + (math.pi / 2) / w)
    marks = (int(round((loop + 2.5) * 100)), int((2 * loop + 6) * 100) - 1)
    for errors in ({}, ERRORS):
        sim = PuzzlebotSim(
            KinematicsParameters(), SimulationParameters(noise_kr=0.0, noise_kl=0.0, **errors)
        )
        ends = []
        for k in range(marks[1] + 1):
            if k in marks:
                ends.append((sim.x, sim.y))
            sim.step(0.01, *umbmark_path(k / 100, side, v, w))
        if not errors:
            # back at the start but for the 10 ms steps: a corner ends within one step
            assert all(math.hypot(x, y) < 0.015 for x, y in ends)
        else:
            exact = square("ccw", KinematicsParameters(), side=side)
            assert math.hypot(ends[0][0] - exact.x, ends[0][1] - exact.y) < 0.015
            assert math.hypot(*ends[0]) > 0.1  # and the systematic errors do show


@pytest.mark.parametrize(
    "side,cw,ccw,said",
    [
        (0.0, (0.03, -0.01, None), (-0.02, 0.01, None), "--side 0.0: the square's side"),
        (1e-300, (0.03, -0.01, None), (-0.02, 0.01, None), "beyond what a wheel"),
        (-2.0, (0.03, -0.01, None), (-0.02, 0.01, None), "--side -2.0: the square's side"),
        (2.0, (math.nan, 0.05, None), (-0.08, 0.06, None), "--cw: its x nan is not a number"),
        (2.0, (0.1, 0.05, 1e9), (-0.08, 0.06, 1e9), "the runs give E_d"),
        (2.0, (0.1, 0.05, 0.05), (-0.08, 0.06, None), "give the end heading"),
        (2.0, (0.1, 0.05, math.inf), (-0.08, 0.06, 0.0), "--cw: its theta inf"),
    ],
)
def test_impossible_umbmark_inputs_are_one_line_never_a_file(side, cw, ccw, said):
    """An outside tester's: --side 0 was a ZeroDivisionError traceback, a NaN end error wrote
    NaN multipliers (which replay then refused), a heading of 1e9 deg a multiplier of 207,258,
    and a heading on one run only was silently dropped."""
    from odos.calibration import CalibrationError

    runs = [UmbmarkRun("cw", *cw), UmbmarkRun("ccw", *ccw)]
    with pytest.raises(CalibrationError) as exc:
        umbmark(runs, side, 0.19)
    assert said in str(exc.value)


def test_a_fit_outside_what_a_calibration_corrects_is_refused_and_nothing_written(tmp_path):
    """The squares' factors are compounded with the ones they were driven with: squares driven
    with a right multiplier of 1.9 that give a scale of 1.5 (each within what umbmark allows)
    wrote 2.85, and the file then stopped every service that read it. The services hold a
    multiplier to [0.5, 2]; umbmark now refuses such a fit in one line naming the key and its
    value, and writes nothing."""
    out = tmp_path / "umb.toml"
    proc = umbmark_cli(
        out, "--straight=1.5,1", "-p", "kinematics.right_wheel_radius_multiplier=1.9"
    )
    assert proc.returncode != 0
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "kinematics.right_wheel_radius_multiplier = 2.8" in err, err
    assert f"{out} not written" in err
    assert not out.exists()


def test_a_scale_of_exactly_two_or_one_half_is_written_as_the_services_accept_it(tmp_path):
    """An outside tester's: umbmark refused a scale of exactly 2 or 0.5 ("beyond 0.5-2")
    while the services accept a multiplier of 2.0 and 0.5: one range, inclusive, for both."""
    from conftest import odos_cli

    from odos.config import load_config

    for straight, factor in (("2,1", 2.0), ("1,2", 0.5)):
        out = tmp_path / f"umb-{factor:g}.toml"
        proc = odos_cli(
            "calibrate",
            "umbmark",
            "--side",
            "2",
            "--cw=0,0",  # squares that closed: the scale alone
            "--ccw=0,0",
            f"--straight={straight}",
            "--out",
            str(out),
            timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
        k = load_config(str(out), env={}).settings.kinematics
        assert k.right_wheel_radius_multiplier == pytest.approx(factor, rel=1e-9)
        assert k.wheel_separation_multiplier == pytest.approx(factor, rel=1e-9)
