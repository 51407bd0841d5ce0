"""Lost time is honest (issue 19, point 4): a gap bridged from cumulative positions keeps its
distance and its covariance grows by the path it may have taken, so the published sigma covers
the error of a bridged 30 s pause; a resync never throws away known motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odos.odometry import (
    DiffDriveKinematics,
    KinematicsParameters,
    LocalisationParameters,
    Status,
    WheelOdometry,
    integrate_batch,
)

CHI2_95_2DOF = 5.991  # chi-square 95 % quantile, 2 degrees of freedom (x, y)
KIN = KinematicsParameters()


def drive(rng, seconds: float, step: float = 0.01):
    """A path of random constant-(v, w) segments: true (x, y, theta) at the end and the wheel
    angles turned (rad), integrated exactly (arcs)."""
    kin = DiffDriveKinematics(KIN)
    x = y = th = 0.0
    phi_r = phi_l = 0.0
    t = 0.0
    while t < seconds - 1e-9:
        seg = min(rng.uniform(1.0, 6.0), seconds - t)
        v, w = rng.uniform(0.0, 0.3), rng.uniform(-1.2, 1.2)
        for _ in range(round(seg / step)):
            ds, dth = v * step, w * step
            if abs(dth) > 1e-12:
                x += ds / dth * (math.sin(th + dth) - math.sin(th))
                y -= ds / dth * (math.cos(th + dth) - math.cos(th))
            else:
                x += ds * math.cos(th)
                y += ds * math.sin(th)
            th += dth
            dr, dl = kin.wheel_increment(ds, dth)
            phi_r += dr
            phi_l += dl
        t += seg
    return (x, y, th), (phi_r, phi_l)


def test_a_bridged_30_s_pause_is_covered_by_its_covariance():
    """200 runs, each a random path driven during a 30 s pause of a wheel-angle stream: the NEES
    of the bridged (x, y) stays within the chi-square 95 % bound in at least 95 % of them, and
    its mean is at most 2 (the mean of a consistent or conservative estimate)."""
    rng = np.random.default_rng(19)
    cfg = LocalisationParameters(kr=1e-4, kl=1e-4)
    nees = []
    for _ in range(200):
        (x, y, _), (phi_r, phi_l) = drive(rng, 30.0)
        odo = WheelOdometry(cfg, KIN)
        odo.update_angles(100.0, 0.0, 0.0)
        u = odo.update_angles(130.0, phi_r, phi_l)
        assert u.gap and u.status is Status.INTEGRATED
        e = np.array([odo.x - x, odo.y - y])
        nees.append(float(e @ np.linalg.solve(odo.cov[:2, :2], e)))
        # the batch engine bridges the same gap with the same covariance
        traj = integrate_batch([100.0, 130.0], [0.0, phi_r], [0.0, phi_l], "angles", cfg, KIN)
        np.testing.assert_allclose(traj.cov[-1], odo.cov, rtol=1e-9, atol=1e-15)
    nees = np.array(nees)
    assert np.mean(nees > CHI2_95_2DOF) <= 0.05, np.sort(nees)[-15:]
    assert nees.mean() <= 2.0, nees.mean()


def test_a_standing_robot_gains_no_variance_across_a_gap():
    odo = WheelOdometry(LocalisationParameters(), KIN)
    odo.update_ticks(0.0, 100, 200)
    odo.update_ticks(30.0, 100, 200)
    assert odo.cov6 == (0.0,) * 6


def test_bunched_stamps_after_a_network_stall_lose_no_distance():
    """20 Hz ticks at 0.2 m/s; a 10 s stall, after which the bridge sends the 200 samples it
    held with stamps of the moment it sends them (0.2 ms apart). They trip the speed check and
    the stream resynchronises every resync_samples: the distance they carry is kept (the old
    main dropped the motion of each run: 1.6 m of the 2 m driven in the stall)."""
    cfg = LocalisationParameters()
    odo = WheelOdometry(cfg, KIN)
    per_m = KIN.ticks_per_revolution / (2 * math.pi * KIN.wheel_radius)
    speed, period = 0.2, 0.05
    resyncs = bunched = 0
    for k in range(800):  # 40 s
        t_true = k * period
        stamp = t_true
        if 10.0 < t_true <= 20.1:  # held by the stall, then sent in a burst
            stamp = 20.1 + bunched * 0.0002
            bunched += 1
        ticks = round(speed * t_true * per_m)
        u = odo.update_ticks(stamp, ticks, ticks)
        resyncs += u.resync
    truth = speed * 799 * period
    assert abs(odo.x - truth) < 2 / per_m, (odo.x, truth)  # within a tick or two
    assert abs(odo.distance - truth) < 2 / per_m
    assert odo.counters["motion kept at resync"] == resyncs >= 10


def test_a_counter_that_restarts_from_zero_is_no_motion_but_the_run_after_it_is():
    """A resync after a counter reset integrates the motion from the run's first sample (the
    jump from the old reference to 0 is implausible, so it is no motion)."""
    cfg = LocalisationParameters()
    odo = WheelOdometry(cfg, KIN)
    for k in range(20):
        odo.update_ticks(k * 0.01, 50_000 + 10 * k, 50_000 + 10 * k)
    x_before = odo.x
    for k in range(20, 40):  # restarted from 0, still driving 10 ticks per sample
        odo.update_ticks(k * 0.01, 10 * (k - 20), 10 * (k - 20))
    per_tick = 2 * math.pi * KIN.wheel_radius / KIN.ticks_per_revolution
    # the run of resync_samples: its first sample is the reference, the rest is motion
    expected = x_before + (40 - 20 - 1) * 10 * per_tick
    assert abs(odo.x - expected) < 1e-12, (odo.x, expected)


def stepped_outage(step: float, source="bridge-a", drop=(4.0, 5.0), seconds=9.0):
    """50 Hz ticks of one encoder instance at 0.2 m/s, sent live (received = the true time);
    nothing arrives during ``drop`` (a Wi-Fi drop), after which the robot's clock is ``step``
    s off (NTP stepped it). Returns the odometry and the true distance."""
    cfg = LocalisationParameters(kr=1e-4, kl=1e-4)
    odo = WheelOdometry(cfg, KIN)
    per_m = KIN.ticks_per_revolution / (2 * math.pi * KIN.wheel_radius)
    period, speed = 0.02, 0.2
    t_true = 0.0
    for k in range(round(seconds / period) + 1):
        t_true = k * period
        if drop[0] <= t_true < drop[1]:
            continue
        stamp = 1000.0 + t_true + (step if t_true >= drop[1] else 0.0)
        ticks = round(speed * t_true * per_m)
        odo.update_ticks(stamp, ticks, ticks, received=1000.0 + t_true, source=source)
    return odo, speed * t_true


def test_a_clock_step_during_an_outage_keeps_the_motion_its_instance_counted():
    """The same encoder instance counted on through a 1 s drop, after which its clock is 1.5 s
    off: its ticks are the distance, whatever the stamps say, and the covariance grows over the
    outage as without the step (before: the 0.2 m driven in the drop was lost, the variance
    that of a robot that never left)."""
    control, truth = stepped_outage(0.0)
    assert abs(control.x - truth) < 1e-3
    for step in (-1.5, +1.5, 3600.0):
        odo, truth = stepped_outage(step)
        assert odo.counters["resynchronised"] >= 1, step
        assert abs(odo.x - truth) < 1e-3, (step, odo.x, truth)
        assert odo.cov[0, 0] >= 0.5 * control.cov[0, 0], (step, odo.cov[0, 0], control.cov[0, 0])
    # samples that name no instance are not known to have counted on: the rule stays theirs
    odo, truth = stepped_outage(-1.5, source=None)
    assert truth - odo.x > 0.15


def test_speeds_mixed_into_a_stream_of_ticks_are_refused_never_counted_twice():
    """Speed-only samples (true ones, naming no instance) between the ticks of one instance:
    each was integrated, then its interval again by the next tick sample from the old
    reference (+0.1 m in 5 s, an outside tester's). A stream has one reading, its
    reference's; one that goes on in speeds alone is taken once the ticks are gone."""
    cfg = LocalisationParameters()
    odo = WheelOdometry(cfg, KIN)
    per_m = KIN.ticks_per_revolution / (2 * math.pi * KIN.wheel_radius)
    speed = 0.2  # m/s: 4 rad/s on each wheel
    wheel_rate = speed / KIN.wheel_radius
    for k in range(250):  # 5 s of 50 Hz ticks, a speed sample between every fifth pair
        t = 100.0 + 0.02 * k
        ticks = round(speed * 0.02 * k * per_m)
        odo.update_ticks(t, ticks, ticks, received=t, source="bridge-a")
        if k % 5 == 2:
            u = odo.update_speeds(t + 0.01, wheel_rate, wheel_rate, received=t + 0.01, source=None)
            assert u.status is Status.REJECTED and "speeds alone" in u.reason, u
    truth = speed * 0.02 * 249
    assert abs(odo.x - truth) < 2 / per_m, (odo.x, truth)
    assert odo.counters["rejected"] == 50
    # the ticks stop; speeds alone go on: taken once the ticks are past max_gap
    t0 = 100.0 + 0.02 * 249 + cfg.max_gap + 0.05
    for k in range(50):
        odo.update_speeds(t0 + 0.02 * k, wheel_rate, wheel_rate, received=t0 + 0.02 * k)
    assert odo.x > truth + 0.9 * speed * 0.02 * 49


def ticks_along(n: int, period: float, v, w):
    """(k, stamp, ticks right, ticks left) of n samples from 100 s, every ``period`` s, driving
    v(k) m/s and w(k) rad/s."""
    kin = DiffDriveKinematics(KIN)
    rad_per_tick = 2 * math.pi / KIN.ticks_per_revolution
    right = left = 0.0
    for k in range(n):
        dr, dl = kin.wheel_increment(v(k) * period, w(k) * period)
        right, left = right + dr / rad_per_tick, left + dl / rad_per_tick
        yield k, 100.0 + period * k, round(right), round(left)


def turn_in_stall(k: int) -> float:
    return 1.0 if 200 <= k < 350 else 0.0


def worked_off(n: int, received_of) -> tuple[WheelOdometry, WheelOdometry]:
    """(held, control): n samples at 50 Hz driving straight, a quarter turn among them, each
    received at ``received_of(k, t)`` (None: on time), and the same all on time."""

    def run(received_of):
        odo = WheelOdometry(LocalisationParameters(), KIN)
        for k, t, right, left in ticks_along(n, 0.02, lambda k: 0.2, turn_in_stall):
            late = received_of(k, t)
            odo.update_ticks(t, right, left, received=t if late is None else late, source="a")
        return odo

    return run(received_of), run(lambda k, t: None)


def assert_taken_delayed_and_true(held: WheelOdometry, control: WheelOdometry) -> None:
    assert held.counters["rejected"] == 0 and held.counters["resynchronised"] == 0
    assert held.clock.counters["delayed"] >= 100
    assert (held.x, held.y, held.theta) == pytest.approx((control.x, control.y, control.theta))


def test_a_stalled_localisation_takes_its_queue_sample_by_sample():
    """SIGSTOP of localisation for 3 s: its queue then delivers the samples it held, in order,
    3 s late. They were refused as off the stream's clock (101 of them, an outside tester's)
    and the stall bridged as one arc (0.006 -> 0.034 m at a corner); they are the stream's next
    samples, delayed: each is integrated, so a turn keeps its shape."""
    # 10 s: the turn's samples held, then delivered at 7.0 s, 0.2 ms apart
    assert_taken_delayed_and_true(
        *worked_off(500, lambda k, t: 107.0 + (k - 200) * 0.0002 if 200 <= k < 350 else None)
    )


@pytest.mark.parametrize("spacing", [0.0002, 0.012, 0.014])
def test_a_starved_localisation_works_off_its_queue_slower_than_twice_the_rate(spacing):
    """The stall above, under CPU load (a run of the suite on six workers: 34 of 90 of a 2 s
    stall's samples refused): the process works its queue off at less than twice the stream's
    rate, ``spacing`` s apart at 50 Hz (up to three quarters of a step), until it has caught
    up. Each is still the stream's next sample, delayed; a turn in the stall keeps its shape."""
    # 20 s; stopped from 103 s to 106 s, then the queue at ``spacing`` apart until caught up
    assert_taken_delayed_and_true(
        *worked_off(
            1000, lambda k, t: max(t + 0.002, 106.0 + (k - 150) * spacing) if k >= 150 else None
        )
    )


def test_a_queue_worked_off_near_the_streams_rate_resynchronises_once_not_every_other_sample():
    """A reviewer's, against the rule above as first written (a quarter step sooner than the
    stamp's step): a queue 0.8 of a step apart had every other sample refused and the next
    taken, for 8 s, never resynchronised (248 refused). The margin is in proportion to the
    stamp's step now: such a queue resynchronises once, as before the rule."""
    cfg = LocalisationParameters()
    odo = WheelOdometry(cfg, KIN)
    for k, t, right, left in ticks_along(1000, 0.02, lambda k: 0.2, turn_in_stall):
        received = max(t + 0.002, 106.0 + (k - 150) * 0.016) if k >= 150 else t + 0.002
        odo.update_ticks(t, right, left, received=received, source="a")
    assert odo.counters["rejected"] <= 10 and odo.counters["resynchronised"] == 1, odo.counters


def test_refused_speeds_never_touch_the_tick_reference_and_a_rebooted_counter_is_no_motion():
    """A reviewer's, against the two rules above: speeds of another instance (all refused by
    the instance rule) or stamped off the clock froze the odom of the genuine tick stream
    (x 0.0 after 1 m driven: each wiped its tick reference); and a device rebooted behind the
    same bridge (its counter and its clock restarted from 0 after a 5 s drop) was counted as
    0.48 m driven backwards."""
    cfg = LocalisationParameters()
    per_m = KIN.ticks_per_revolution / (2 * math.pi * KIN.wheel_radius)
    rate = 0.2 / KIN.wheel_radius
    for every, stamp_of in ((1, lambda t: t + 0.01), (10, lambda t: t - 104.87)):
        odo = WheelOdometry(cfg, KIN)
        for k in range(250):
            t = 100.0 + 0.02 * k
            ticks = round(0.2 * 0.02 * k * per_m)
            odo.update_ticks(t, ticks, ticks, received=t, source="a")
            if k % every == 0:
                other = "b" if every == 1 else "a"
                odo.update_speeds(stamp_of(t), rate, rate, received=t + 0.01, source=other)
        assert abs(odo.x - 0.2 * 0.02 * 249) < 2 / per_m, (every, odo.x)
    odo = WheelOdometry(cfg, KIN)
    for k in range(150):  # 3 s: 0.6 m
        t = 100.0 + 0.02 * k
        ticks = round(0.2 * 0.02 * k * per_m)
        odo.update_ticks(t, ticks, ticks, received=t, source="a")
    before = odo.x
    for k in range(100):  # after a 5 s drop: the counter and its clock from 0 again
        t = 0.02 * k
        ticks = round(0.2 * t * per_m)
        odo.update_ticks(t, ticks, ticks, received=108.0 + t, source="a")
    assert before <= odo.x <= before + 0.2 * 0.02 * 99 + 2 / per_m, (before, odo.x)


def test_a_stream_late_at_its_own_rate_resynchronises_and_a_later_drop_keeps_its_motion():
    """A reviewer's, against the rule above: a receipt clock stepped 5 s ahead for good (the
    host's clock stepped, or a link that stays slow) left the stream "delayed" for good, its
    offset frozen, and the first drop after it was a resync that dropped the drop's motion
    (0.58 m and 58 degrees after 2 s, the covariance as if nothing was lost). Lateness at the
    stream's own rate is no queue: the stream resynchronises once, and the drop is a gap."""
    cfg = LocalisationParameters()

    def run(receipt_step: float):
        odo = WheelOdometry(cfg, KIN)
        # 40 s at 100 Hz on a circle; a 2 s drop at 130 s
        for _, t, right, left in ticks_along(4000, 0.01, lambda k: 0.3, lambda k: 0.5):
            if 130.0 <= t < 132.0:
                continue
            received = t + 0.002 + (receipt_step if t >= 110.0 else 0.0)
            odo.update_ticks(t, right, left, received=received)
        return odo

    late, control = run(5.0), run(0.0)
    assert late.counters["resynchronised"] == 1 and late.counters["gaps"] == 1
    assert (late.x, late.y, late.theta) == pytest.approx(
        (control.x, control.y, control.theta), abs=1e-4
    )
    assert late.cov[0, 0] == pytest.approx(control.cov[0, 0], rel=0.05)
