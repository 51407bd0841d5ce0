"""A sample naming another source instance (encoder_bridge's instance id) is checked like any
other and takes the reference over only once resync_samples consistent samples of that one
instance confirm it; the reference's own instance keeps being integrated meanwhile. No Zenoh."""

import math
import random
import uuid

from odos.odometry import Status, WheelOdometry

BRIDGE_A = "a1" * 8
BRIDGE_B = "b2" * 8
TICK = 2 * math.pi / 1632 * 0.05  # m per tick per wheel (the Puzzlebot's defaults)


def genuine(k: int) -> tuple[float, int, int]:
    """The genuine bridge at 100 Hz, driving straight: 10 ticks a sample on both wheels."""
    return 100.0 + k * 0.01, 10 * k, 10 * k


def test_samples_with_ever_new_instance_ids_never_disturb_the_genuine_stream():
    odo, alone = WheelOdometry(), WheelOdometry()  # alone: the genuine samples only
    rng = random.Random(7)
    for k in range(200):
        t, right, left = genuine(k)
        u = odo.update_ticks(t, right, left, received=t, source=BRIDGE_A)
        alone.update_ticks(t, right, left, received=t, source=BRIDGE_A)
        assert u.status is (Status.REFERENCE if k == 0 else Status.INTEGRATED), u
        for _ in range(2):  # a peer slips in well-formed samples, each naming a fresh instance
            fake_t = t + rng.uniform(0.001, 0.009)
            fake = odo.update_ticks(
                fake_t,
                rng.randrange(0, 1 << 20),
                rng.randrange(0, 1 << 20),
                received=fake_t,
                source=uuid.uuid4().hex,
            )
            assert fake.status is Status.REJECTED and not fake.source_changed
    assert odo.pose == alone.pose and odo.source == BRIDGE_A
    assert math.isclose(odo.x, 199 * 10 * TICK, rel_tol=1e-9) and odo.y == 0.0
    assert odo.counters["source restarts"] == 0 and odo.counters["integrated"] == 199


def test_a_restarted_bridge_takes_over_once_confirmed_keeping_the_pose_and_its_motion():
    odo = WheelOdometry()
    for k in range(50):
        odo.update_ticks(*genuine(k), received=genuine(k)[0], source=BRIDGE_A)
    x_a = odo.x
    # the bridge restarts: a new instance, counters from 0, the same clock
    updates = []
    for j in range(8):
        t = 100.6 + j * 0.01
        updates.append(odo.update_ticks(t, 10 * j, 10 * j, received=t, source=BRIDGE_B))
        if j < 4:  # not confirmed yet: refused, nothing changed
            assert (
                updates[-1].status is Status.REJECTED
                and "another encoder source" in updates[-1].reason
            )
            assert odo.x == x_a and odo.source == BRIDGE_A
    assert updates[4].source_changed and updates[4].status is Status.INTEGRATED
    assert all(u.status is Status.INTEGRATED for u in updates[5:])
    assert odo.source == BRIDGE_B and odo.counters["source restarts"] == 1
    # no jump from the new counters, and none of the new bridge's motion lost
    assert math.isclose(odo.x - x_a, 7 * 10 * TICK, rel_tol=1e-9)
    # the old instance is now the stranger: its samples are refused
    stale = odo.update_ticks(100.7, 500, 500, received=100.7, source=BRIDGE_A)
    assert stale.status is Status.REJECTED and odo.source == BRIDGE_B


def test_a_new_instance_sample_that_cannot_be_true_never_counts_towards_its_confirmation():
    odo = WheelOdometry()
    for k in range(10):
        odo.update_ticks(*genuine(k), source=BRIDGE_A)
    t = 100.2
    for j in range(10):  # B's samples with non-finite ones between: those are refused first
        odo.update_ticks(t + 0.02 * j, 10 * j, 10 * j, source=BRIDGE_B)
        u = odo.update_ticks(float("nan"), 0, 0, source=BRIDGE_B)
        assert u.status is Status.REJECTED and "not finite" in u.reason
    assert odo.source == BRIDGE_B  # B's finite, consistent samples confirmed it
    other = WheelOdometry()
    for k in range(10):
        other.update_ticks(*genuine(k), source=BRIDGE_A)
    for j in range(10):  # implausible jumps between B's samples: never confirmed
        u = other.update_ticks(t + 0.01 * j, 5000 * (j % 2), 0, source=BRIDGE_B)
        assert u.status is Status.REJECTED
    assert other.source == BRIDGE_A and other.counters["source restarts"] == 0
