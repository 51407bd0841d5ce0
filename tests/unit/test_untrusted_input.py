"""Input that decodes fine but cannot be true (issue 12): the odometry core refuses it without
losing the pose, and recognises a restarted source by its own signs."""

import math

import msgspec
import pytest

from odos.odometry import KinematicsParameters, LocalisationParameters, Status, WheelOdometry
from schemas import Codec, JointState, Odometry
from schemas.codec import MAX_PAYLOAD_BYTES, DecodeError

TICK = 2 * math.pi / 1632 * 0.05  # m per tick per wheel


def driven(
    o: WheelOdometry,
    n: int,
    t0: float = 100.0,
    received_offset: float | None = 0.0,
    ticks0: int = 0,
    step: int = 10,
):
    """n samples at 100 Hz, both wheels ``step`` ticks a sample; received = stamp - offset."""
    for k in range(n):
        t = t0 + k * 0.01
        o.update_ticks(
            t,
            ticks0 + k * step,
            ticks0 + k * step,
            received=None if received_offset is None else t - received_offset,
        )
    return t0 + (n - 1) * 0.01, ticks0 + (n - 1) * step


@pytest.mark.parametrize("stray", [0.0, -(2.0**31), 100.0, -100.0])
def test_one_stray_stamp_is_refused_not_a_reset(stray):
    o = WheelOdometry()
    t, ticks = driven(o, 50)
    x = o.x
    u = o.update_ticks(
        t + stray if stray not in (0.0, -(2.0**31)) else stray,
        ticks + 10,
        ticks + 10,
        received=t + 0.01,
    )
    assert u.status is Status.REJECTED and "off the stream's clock" in u.reason
    assert o.x == x and o.counters["resets"] == 0
    o.update_ticks(t + 0.02, ticks + 20, ticks + 20, received=t + 0.02)  # the stream goes on
    assert o.x == pytest.approx(x + 20 * TICK)  # the refused sample's motion is not lost


def test_a_stale_sample_replayed_in_a_flood_never_resets():
    o = WheelOdometry()
    t, ticks = driven(o, 50)
    pose = o.pose
    for k in range(10_000):  # the same old sample again and again
        o.update_ticks(100.0, 0, 0, received=t + 0.01 + k * 1e-6)
    assert o.pose == pose and o.counters["resets"] == 0 and o.counters["resynchronised"] == 0


def test_a_source_with_a_new_clock_is_taken_after_resync_samples_without_a_jump():
    o = WheelOdometry(LocalisationParameters(resync_samples=5))
    t, ticks = driven(o, 50)
    x = o.x
    # the source restarts: its clock starts near 0 and its counters at 0
    for k in range(5):
        u = o.update_ticks(5.0 + k * 0.01, k * 10, k * 10, received=t + 1 + k * 0.01)
    # no jump: the new source's first sample is its reference, and the motion of the run after
    # it (40 ticks) is kept (issue 19: a resync never throws away known motion)
    assert u.resync and o.counters["resynchronised"] == 1
    assert o.x == pytest.approx(x + 40 * TICK, abs=1e-12)
    o.update_ticks(5.05, 50, 50, received=t + 1.05)
    assert o.x == pytest.approx(x + 50 * TICK)  # integrating again, from where it was


def test_a_counter_reset_is_never_motion():
    o = WheelOdometry()
    t, ticks = driven(o, 50, ticks0=500_000)
    x = o.x
    u = o.update_ticks(t + 0.01, 0, 0, received=t + 0.01)  # 500k ticks back in 10 ms
    assert u.status is Status.REJECTED and "implausible right wheel speed" in u.reason
    for k in range(1, 5):  # five refused samples in a row that agree: the new reference
        o.update_ticks(t + 0.01 + k * 0.01, k * 10, k * 10, received=t + 0.01 + k * 0.01)
    assert o.counters["resynchronised"] == 1
    # nothing of the reset was integrated; the run's own motion after its first sample was
    assert o.x == pytest.approx(x + 40 * TICK, abs=1e-12)
    o.update_ticks(t + 0.06, 50, 50, received=t + 0.06)
    assert o.x == pytest.approx(x + 50 * TICK)


def test_source_restarted_makes_the_next_sample_the_reference_and_keeps_the_pose():
    o = WheelOdometry()
    t, ticks = driven(o, 50)
    pose = o.pose
    o.source_restarted()
    assert o.update_ticks(t + 0.01, 0, 0, received=t + 0.01).status is Status.REFERENCE
    assert o.pose == pose and o.counters["source restarts"] == 1


def test_impossible_speeds_and_ticks_outside_the_counter_are_refused():
    o = WheelOdometry()
    o.update_speeds(0.0, 1.0, 1.0)
    u = o.update_speeds(0.001, 1e6, 1e6)  # 1e6 rad/s for 1 ms: once a permanent 50 m jump
    assert u.status is Status.REJECTED and "max_wheel_speed 50" in u.reason
    assert o.x == 0.0
    t = WheelOdometry(kinematics=KinematicsParameters(encoder_counter_bits=32))
    t.update_ticks(0.0, 0, 0)
    u = t.update_ticks(0.01, 2**64 - 1, 2**64 - 1)  # once wrapped into a 0.99 m spike
    assert u.status is Status.REJECTED and "outside the 32-bit counter" in u.reason
    assert t.x == 0.0


def test_oversized_and_deeply_nested_payloads_are_refused_with_a_reason():
    with pytest.raises(DecodeError, match="over the 65536-byte limit"):
        Codec(JointState).decode(b"\x90" * (MAX_PAYLOAD_BYTES + 1))
    nested = b"\x81\xa6header" + b"\x91" * 5000 + b"\xc0"
    with pytest.raises(DecodeError):
        Codec(Odometry).decode(nested)
    with pytest.raises(DecodeError, match=r"\.\.\. \(\d+ chars\)"):  # a long value is cut
        Codec(Odometry).decode(msgspec.msgpack.encode({"child_frame_id": "z" * 300}))
    many = {"name": [f"j{i}" for i in range(300)], "position": [0.0] * 300}
    with pytest.raises(DecodeError, match="name"):
        Codec(JointState).decode(msgspec.msgpack.encode(many))


@pytest.mark.parametrize("live", [True, False])
def test_speed_samples_of_an_old_clock_interleaved_with_genuine_ones_never_resync(live):
    """One time policy for every input (odos.odometry.stamps.StreamClock): a run of refused
    samples that may be a new stream must be consecutive, for speeds as for positions. A
    replayed stream 5 s in the past, interleaved with the genuine one, never becomes the
    reference (before, accepted speed samples did not end the run: after five it resynced)."""
    o = WheelOdometry()
    genuine, replayed = 100.0, 95.0
    for k in range(200):
        for t in (genuine + k * 0.02, replayed + k * 0.02):
            o.update_speeds(t, 5.0, 5.0, received=(genuine + k * 0.02) if live else None)
    assert o.counters["resynchronised"] == 0
    assert o.stamp == pytest.approx(genuine + 199 * 0.02)
    # the genuine stream is integrated throughout: 199 intervals of 0.02 s at 5 rad/s * 0.05 m
    assert o.distance == pytest.approx(199 * 0.02 * 5.0 * 0.05, rel=1e-9)
    assert o.counters["gaps"] == 0


@pytest.mark.parametrize("ahead", [0.9, 0.3, 0.08, 0.04])
def test_one_stamp_ahead_within_clock_tolerance_never_becomes_the_reference(ahead):
    """Live, a stamp 0.9 s ahead of a 100 Hz stream (within clock_tolerance, 1 s) was taken,
    and the 89 genuine samples after it were refused as out of order. Beyond AHEAD_MARGIN_S past
    one step (0.06 s) it is refused and no genuine sample is; within it, at most 0.05 s of them."""
    o = WheelOdometry()
    t, ticks = driven(o, 50)
    o.update_ticks(t + 0.01 + ahead, ticks + 10, ticks + 10, received=t + 0.01)
    refused = []
    for k in range(2, 52):
        u = o.update_ticks(t + 0.01 * k, ticks + 10 * k, ticks + 10 * k, received=t + 0.01 * k)
        if u.status is Status.REJECTED:
            refused.append(k)
    assert len(refused) == (0 if ahead > 0.05 else 4), refused
    assert o.stamp == pytest.approx(t + 0.51) and o.counters["resets"] == 0
    assert o.x == pytest.approx((ticks + 510) * TICK)  # every tick since the start


def test_old_samples_sent_again_after_a_drop_never_take_the_stream_over():
    """After a 0.3 s drop the robot sends its last 20 samples again (already delivered), then
    the held ones: the old ones are refused as out of order and the pose is exact (an
    outside tester's: when step backs joined the run of a new clock, they resynchronised the
    stream onto the old samples and counted 19 intervals twice, +36.6 mm)."""
    o = WheelOdometry()
    t, ticks = driven(o, 200, t0=100.0, received_offset=-0.005)
    for k in range(180, 200):  # the re-sent samples, at the robot's own rate
        o.update_ticks(100.0 + 0.01 * k, 10 * k, 10 * k, received=t + 0.3 + (k - 180) * 0.01)
    for k in range(200, 260):
        o.update_ticks(100.0 + 0.01 * k, 10 * k, 10 * k, received=100.0 + 0.01 * k + 0.005)
    assert o.x == pytest.approx(2590 * TICK) and o.counters["resynchronised"] == 0


@pytest.mark.parametrize("rate_hz", [10.0, 20.0, 100.0])
def test_a_latency_episode_leaves_no_genuine_sample_ahead_of_the_stream(rate_hz):
    """0.25 s of delivery latency for 14 s, then none again, the queued samples delivered in
    order: the samples after the episode are genuine, never "ahead" (an outside tester's: at
    10-30 Hz the learnt offset had walked down with the latency and 4 samples were refused, a
    resync)."""
    o, dt = WheelOdometry(), 1.0 / rate_hz
    refused, received = 0, 0.0
    for k in range(int(30 * rate_hz)):
        t = 100.0 + k * dt
        latency = 0.25 if 5.0 <= k * dt < 19.0 else 0.002
        received = max(t + latency, received)  # in order (one link): the backlog drains
        u = o.update_ticks(t, 10 * k, 10 * k, received=received)
        refused += u.status is Status.REJECTED
    assert refused == 0 and o.counters["resynchronised"] == 0
    assert o.x == pytest.approx(10 * (int(30 * rate_hz) - 1) * TICK)


@pytest.mark.parametrize("step", [0.3, -0.3])
def test_a_robot_clock_stepped_by_ntp_keeps_every_tick(step):
    """The robot's clock steps 0.3 s ahead (or back) for good: a resync after resync_samples
    (ahead) or the samples until it catches up (back), and no distance lost (ahead, an outside
    tester's: the resync from a run off the receipt clock dropped one interval of motion)."""
    o = WheelOdometry()
    driven(o, 100)
    for k in range(100, 200):
        t = 100.0 + 0.01 * k
        o.update_ticks(t + step, 10 * k, 10 * k, received=t)
    assert o.x == pytest.approx(1990 * TICK)


def test_a_first_sample_that_came_late_costs_one_sample():
    """The first sample came 300 ms late (a loaded start): the samples after it are sooner,
    and none is refused (an outside tester's: when the check compared with the soonest offset
    seen, the first one's, every later sample was "ahead")."""
    o = WheelOdometry()
    o.update_ticks(100.0, 0, 0, received=100.3)
    refused = []
    for k in range(1, 200):
        u = o.update_ticks(100.0 + 0.01 * k, 10 * k, 10 * k, received=100.0 + 0.01 * k + 1e-3)
        if u.status is Status.REJECTED:
            refused.append(k)
    assert refused == [] and o.x == pytest.approx(1990 * TICK)


@pytest.mark.parametrize("speeds", [False, True])
@pytest.mark.parametrize("first", [0.0, 0.3, 0.9])
def test_a_first_sample_stamped_ahead_costs_at_most_resync_samples(first, speeds):
    """A stream whose first sample is stamped ahead (+0.3, +0.9 s, within clock_tolerance):
    the genuine samples behind it confirm each other as a new clock does (an outside tester's:
    +0.9 s cost 94 samples and 175 mm with ticks, 225 mm with speeds). Ticks keep every tick."""
    o = WheelOdometry()
    refused = 0
    for k in range(200):
        t = 100.0 + 0.01 * k
        stamp = t + (first if k == 0 else 0.0)
        if speeds:
            u = o.update_speeds(stamp, 10.0 + 1e-3 * k, 10.0, received=t)  # measured: never equal
        else:
            u = o.update_ticks(stamp, 10 * k, 10 * k, received=t)
        refused += u.status is Status.REJECTED
    assert refused <= (o.cfg.resync_samples - 1 if first else 0)
    if not speeds:
        assert o.x == pytest.approx(1990 * TICK)


def test_a_stray_second_sample_never_lets_later_strays_through():
    """A stray as the stream's second sample (+0.3 s, before the stream's step is known) is
    taken; the genuine samples behind it confirm each other as a new clock, and later strays
    are refused (an outside tester's: for ten minutes strays up to +0.35 s passed)."""
    o = WheelOdometry()
    refused = []
    for k in range(3000):
        t = 100.0 + 0.01 * k
        stray = k in (1, 2000)
        u = o.update_ticks(t + (0.3 if stray else 0.0), 10 * k, 10 * k, received=t)
        if u.status is Status.REJECTED:
            refused.append(k)
    assert refused[-1] == 2000 and len(refused) <= o.cfg.resync_samples, refused
    assert o.x == pytest.approx(29990 * TICK)


@pytest.mark.parametrize("speeds", [False, True])
@pytest.mark.parametrize("step", [-0.3, -0.9])
def test_a_robot_clock_stepped_back_is_a_new_clock_after_resync_samples(step, speeds):
    """The robot's clock steps back 0.3 or 0.9 s (within time_jump_reset): its new samples are
    behind the last, but new readings, not re-sent ones: they confirm each other as a new
    clock. Before, every sample until the stamps passed the old last was refused (94 for
    0.9 s), and the motion over them was lost (175 mm with ticks, 225 mm with speeds)."""
    o = WheelOdometry()
    refused = 0
    for k in range(300):
        t = 100.0 + 0.01 * k
        stamp = t + (step if k >= 100 else 0.0)
        if speeds:
            u = o.update_speeds(stamp, 10.0 + 1e-3 * k, 10.0, received=t)  # measured: never equal
        else:
            u = o.update_ticks(stamp, 10 * k, 10 * k, received=t)
        refused += u.status is Status.REJECTED
    assert refused == o.cfg.resync_samples - 1 and o.counters["resynchronised"] == 1
    if not speeds:
        assert o.x == pytest.approx(2990 * TICK)


def test_the_time_policy_of_every_stream_refuses_one_stamp_ahead_within_tolerance():
    """tf_tree's odom and joint states, joint_states' encoders, the ROS 2 wheel topics and the
    gyro share StreamClock.check: one stamp 0.9 s ahead is refused and every genuine one after
    it taken (before: 89 refused as out of order)."""
    from odos.odometry.stamps import StreamClock

    clock = StreamClock()
    kinds = [clock.check(100.0 + 0.01 * k, 100.0 + 0.01 * k).kind for k in range(50)]
    kinds.append(clock.check(100.0 + 0.5 + 0.9, 100.5).kind)
    kinds += [clock.check(100.0 + 0.01 * k, 100.0 + 0.01 * k).kind for k in range(51, 150)]
    assert kinds.count("refused") == 1 and kinds[50] == "refused", kinds
    assert clock.last == pytest.approx(101.49)


@pytest.mark.parametrize("first", [0, 1])
def test_strays_walking_ahead_within_the_margin_never_widen_it(first):
    """Five samples in ten each 0.04 s further ahead (within the margin, one at a time): the
    stream's learnt step grew from them to 0.056 s and the allowance to 0.106 s, so strays
    further and further ahead were taken (an outside tester's). Samples that needed the
    margin never teach the stream its step."""
    o = WheelOdometry()
    for k in range(3000):
        t = 100.0 + 0.01 * k
        walk = 0.04 * (k % 10 + first) if k % 10 < 5 else 0.0  # first: from the first sample
        o.update_ticks(t + walk, 10 * k, 10 * k, received=t)
    assert o.clock.stamp_step == pytest.approx(0.01, abs=1e-3)


@pytest.mark.parametrize("ahead", [0.1, 0.3, 0.5])
def test_a_stray_in_a_backlog_at_the_start_is_refused(ahead):
    """A stream that starts with a backlog of 30 samples delivered together, one of them
    stamped ahead: the backlog's own stamps teach the stream its step, so the stray is refused
    (an outside tester's: with the step unlearnt the allowance was max_gap, 0.55 s, and the
    stray became the reference: 9-42 genuine refused, speeds off by up to 110 mm)."""
    o = WheelOdometry()
    refused = []
    for k in range(200):
        t = 100.0 + 0.01 * k
        received = 100.3 if k < 30 else t  # the first 30 arrive together
        u = o.update_speeds(t + (ahead if k == 12 else 0.0), 10.0 + 1e-3 * k, 10.0, received)
        if u.status is Status.REJECTED:
            refused.append(k)
    assert refused == [12]


@pytest.mark.parametrize("rate_hz, late_s", [(100.0, 0.15), (1.0, 0.6)])
def test_the_first_sample_after_lost_ones_whose_predecessor_came_late_is_taken(rate_hz, late_s):
    """One sample comes late, the next ones are lost, then the stream goes on in time: the
    first on-time sample moved further than the receipt time since the late one, but its
    offset is the stream's, so it is genuine (a reviewer's: 4 refused and a resync at 100 Hz,
    every later sample refused for good at 1 Hz)."""
    cfg = LocalisationParameters(max_gap=5.0) if rate_hz < 2 else None
    o, dt = WheelOdometry(cfg), 1.0 / rate_hz
    refused = 0
    for k in range(80):
        if 51 <= k <= 55:
            continue  # lost
        t = 100.0 + k * dt
        u = o.update_ticks(t, 10 * k, 10 * k, received=t + 0.005 + (late_s if k == 50 else 0))
        refused += u.status is Status.REJECTED
    assert refused == 0 and o.counters["resynchronised"] == 0


def test_a_refusal_kind_has_no_values_and_never_a_piece_of_a_number_as_bytes():
    """Counters group refusals by kind; '1.184e+05' became 'NX+N' (its '184e' read as hex
    bytes: an outside tester's)."""
    from odos.runtime.node import reason_kind

    assert reason_kind("implausible right wheel speed 1.184e+05 rad/s (max 30)") == (
        "implausible right wheel speed N rad/s (max N)"
    )
    assert reason_kind("CDR header 517c5d90 is not little-endian") == (
        "CDR header X is not little-endian"
    )
    assert reason_kind("gap of 0.7 s") == "gap of N s"
