"""The odometry core: diff_drive_controller's vectors and the cases it gets wrong (issue 3)."""

import math

import msgspec
import pytest

from odos.odometry import (
    DiffDriveKinematics,
    KinematicsParameters,
    LocalisationParameters,
    Status,
    WheelOdometry,
    tick_difference,
)

UNIT = KinematicsParameters(wheel_radius=1.0, wheel_separation=1.0)
PUZZLEBOT = KinematicsParameters()
TICKS = 2 * math.pi / 1632  # rad per tick
_KINEMATIC_KEYS = {f.name for f in msgspec.structs.fields(KinematicsParameters)}


def odo(kinematics: KinematicsParameters = UNIT, **kw) -> WheelOdometry:
    """WheelOdometry with keys of either section (kinematic ones go to the kinematics)."""
    kin = {k: kw.pop(k) for k in list(kw) if k in _KINEMATIC_KEYS}
    kw.setdefault("max_gap", 10.0)
    return WheelOdometry(LocalisationParameters(**kw), msgspec.structs.replace(kinematics, **kin))


@pytest.mark.parametrize(
    "wl,wr,x,y,heading,linear,angular",
    [
        (1, 1, 1.0, 0.0, 0.0, 1.0, 0.0),
        (-1, 1, 0.0, 0.0, 2.0, 0.0, 2.0),
        (1, 2, 1.2622064772, 0.6895465412, 1.0, 1.5, 1.0),
    ],
)
def test_diff_drive_controller_vectors(wl, wr, x, y, heading, linear, angular):
    o = odo()
    assert o.update_speeds(0.0, wr, wl).status is Status.REFERENCE
    assert o.update_speeds(1.0, wr, wl).status is Status.INTEGRATED
    assert o.x == pytest.approx(x, abs=1e-5) and o.y == pytest.approx(y, abs=1e-5)
    assert o.theta == pytest.approx(heading, abs=1e-12)
    assert o.v == pytest.approx(linear) and o.w == pytest.approx(angular)


def test_diff_drive_controller_open_loop_vector():
    o = odo()
    o.update_twist(0.0, 2.0, 0.5)
    o.update_twist(1.0, 2.0, 0.5)
    assert (o.x, o.y) == pytest.approx((1.9177021544, 0.4896697524), abs=1e-5)
    assert o.theta == pytest.approx(0.5)


def test_a_tiny_dt_is_rejected_and_leaves_the_pose_unchanged():
    o = odo()
    o.update_speeds(0.0, 1.0, 1.0)
    o.update_speeds(1.0, 1.0, 1.0)
    before = (o.pose, o.stamp)
    u = o.update_speeds(1.0 + 1e-7, 5.0, -5.0)
    assert u.status is Status.REJECTED and "min_dt" in u.reason
    assert (o.pose, o.stamp) == before
    assert o.counters["rejected"] == 1


def test_first_tick_reading_is_the_reference_so_a_restarted_robot_does_not_jump():
    o = odo(kinematics=PUZZLEBOT)
    assert o.update_ticks(10.0, 987_654, -123_456).status is Status.REFERENCE
    assert o.pose == (0.0, 0.0, 0.0)
    o.update_ticks(10.01, 987_654 + 16, -123_456 + 16)
    assert o.x == pytest.approx(16 * TICKS * 0.05) and o.y == pytest.approx(0.0)


@pytest.mark.parametrize("bits", [16, 32])
def test_tick_counters_wrap_around(bits):
    top = (1 << (bits - 1)) - 1  # largest positive two's complement value
    assert tick_difference(-(1 << (bits - 1)) + 4, top - 5, bits) == 10
    assert tick_difference(top - 5, -(1 << (bits - 1)) + 4, bits) == -10
    o = odo(kinematics=PUZZLEBOT, encoder_counter_bits=bits)
    o.update_ticks(0.0, top - 5, top - 5)
    o.update_ticks(0.01, -(1 << (bits - 1)) + 4, -(1 << (bits - 1)) + 4)  # wrapped: +10 ticks
    assert o.x == pytest.approx(10 * TICKS * 0.05, abs=1e-12)


def test_unsigned_style_counters_wrap_too():
    o = odo(kinematics=PUZZLEBOT, encoder_counter_bits=16)
    o.update_ticks(0.0, 65530, 65530)
    o.update_ticks(0.01, 4, 4)  # 65530 -> 65536 + 4: 10 ticks forward
    assert o.x == pytest.approx(10 * TICKS * 0.05, abs=1e-12)


def test_wrapped_wheel_angles_are_unwrapped_when_asked():
    o = odo(wheel_angle_wrap=True)
    o.update_angles(0.0, math.pi - 0.1, math.pi - 0.1)
    o.update_angles(0.1, -math.pi + 0.1, -math.pi + 0.1)  # crossed +pi: 0.2 rad forward
    assert o.x == pytest.approx(0.2, abs=1e-12)


def test_a_dropped_message_loses_no_distance_with_positions():
    full, dropped = odo(), odo()
    for k in range(11):
        full.update_angles(k * 0.1, k * 0.3, k * 0.25)
        if k not in (4, 5, 6):
            dropped.update_angles(k * 0.1, k * 0.3, k * 0.25)
    assert dropped.theta == pytest.approx(full.theta, abs=1e-12)
    # constant wheel speeds: exact integration makes the pose independent of the sampling
    assert (dropped.x, dropped.y) == pytest.approx((full.x, full.y), abs=1e-12)


def test_duplicate_and_out_of_order_stamps_are_rejected_and_counted():
    o = odo()
    o.update_angles(1.0, 0.0, 0.0)
    o.update_angles(1.1, 0.1, 0.1)
    pose = o.pose
    dup = o.update_angles(1.1, 0.5, 0.5)
    late = o.update_angles(1.05, 0.7, 0.7)
    assert dup.status is Status.REJECTED and dup.reason == "duplicate stamp"
    assert late.status is Status.REJECTED and "out-of-order" in late.reason
    assert o.pose == pose and o.counters["rejected"] == 2
    o.update_angles(1.2, 0.2, 0.2)  # the rejected readings did not move the reference
    assert o.x == pytest.approx(0.2)


def test_non_finite_input_is_rejected_without_touching_the_state():
    o = odo()
    o.update_speeds(0.0, 1.0, 1.0)
    for bad in [(math.nan, 1.0, 1.0), (0.1, math.inf, 1.0), (0.1, 1.0, -math.inf)]:
        assert o.update_speeds(*bad).status is Status.REJECTED
    assert o.pose == (0.0, 0.0, 0.0) and o.stamp == 0.0
    assert o.update_twist(0.1, math.nan, 0.0).status is Status.REJECTED


def test_one_backwards_jump_is_refused_and_a_run_of_them_resynchronises_keeping_the_pose():
    """The one time policy (issue 19, point 6): one stamp never resets the state; a run of
    resync_samples that agree with each other is a restarted source, the pose is kept."""
    o = odo(initial_x=1.0, initial_y=2.0, initial_yaw=0.5)
    o.update_angles(100.0, 0.0, 0.0)
    o.update_angles(101.0, 1.0, 1.0)
    pose = o.pose
    u = o.update_angles(3.0, 50.0, 60.0)  # one stamp far back
    assert u.status is Status.REJECTED and "time jumped back" in u.reason
    assert o.pose == pose and o.counters["resets"] == 0
    u = o.update_angles(101.1, 1.1, 1.1)  # the stream goes on: nothing was lost
    assert u.status is Status.INTEGRATED
    moved = o.pose
    n = o.cfg.resync_samples
    for k in range(n):  # a replay restarted from its beginning: n in a row
        u = o.update_angles(3.0 + k * 0.01, 50.0, 50.0)
    assert u.resync and o.counters["resets"] == 0
    assert o.pose == pytest.approx(moved)  # the run stood still: no motion, no jump


def test_a_gap_is_reported_bridged_with_positions_and_not_with_speeds():
    pos = odo(max_gap=0.5)
    pos.update_angles(0.0, 0.0, 0.0)
    u = pos.update_angles(2.0, 1.0, 1.0)
    assert u.gap and u.status is Status.INTEGRATED and pos.x == pytest.approx(1.0)
    spd = odo(max_gap=0.5)
    spd.update_speeds(0.0, 1.0, 1.0)
    u = spd.update_speeds(2.0, 1.0, 1.0)
    assert u.gap and u.status is Status.GAP_SKIPPED and spd.x == 0.0
    spd.update_speeds(2.1, 1.0, 1.0)  # integration restarts from the gap's end
    assert spd.x == pytest.approx(0.1)
    assert spd.counters["gaps"] == 1


def test_speed_interval_conventions():
    prev, nxt = odo(), odo(speed_applies_to="next_interval")
    for o in (prev, nxt):
        o.update_speeds(0.0, 1.0, 1.0)
        o.update_speeds(1.0, 3.0, 3.0)
    assert prev.x == pytest.approx(3.0)  # the mean over the interval before the stamp
    assert nxt.x == pytest.approx(1.0)  # the command given at t = 0, held until t = 1


def test_set_pose_moves_the_estimate_without_a_spike():
    o = odo(kinematics=PUZZLEBOT)
    o.update_ticks(0.0, 0, 0)
    o.update_ticks(0.01, 100, 100)
    o.set_pose(5.0, -1.0, math.pi / 2)
    o.update_ticks(0.02, 110, 110)  # 10 ticks since the last sample, now heading +y
    assert o.x == pytest.approx(5.0, abs=1e-12)
    assert o.y == pytest.approx(-1.0 + 10 * TICKS * 0.05, abs=1e-12)
    with pytest.raises(ValueError, match="yaw"):
        o.set_pose(0.0, 0.0, math.nan)


def test_heading_is_wrapped():
    o = odo()
    o.update_speeds(0.0, 1.0, -1.0)
    for k in range(1, 40):
        o.update_speeds(k * 0.1, 1.0, -1.0)
        assert -math.pi <= o.theta < math.pi


def test_calibration_multipliers_scale_as_diff_drive_controller():
    k = DiffDriveKinematics(
        KinematicsParameters(
            wheel_radius=0.05,
            wheel_separation=0.19,
            left_wheel_radius_multiplier=1.02,
            right_wheel_radius_multiplier=0.98,
            wheel_separation_multiplier=1.05,
        )
    )
    ds, dth = k.body_increment(10.0, 10.0)
    assert ds == pytest.approx(0.05 * 10 * (1.02 + 0.98) / 2)
    assert dth == pytest.approx(0.05 * 10 * (0.98 - 1.02) / (0.19 * 1.05))
    assert k.wheel_increment(*k.body_increment(3.0, -2.0)) == pytest.approx((3.0, -2.0))
    with pytest.raises(ValueError, match="wheel_radius"):
        DiffDriveKinematics(KinematicsParameters(wheel_radius=0.0))
