"""Several routers, as robots run: each robot has its own router, joined to the external unit's
(router.connect), and localisation runs on the unit. The same wheel samples give the same odom
as through one router, and a robot's router that dies and comes back heals with nothing on the
unit restarted."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from typing import TypeVar

import msgspec
import pytest
from conftest import (
    Recorder,
    client,
    free_port,
    node_info,
    service_group,
    start_router,
    wait_for,
)

from schemas import Codec, Header, Time, WheelEncoders

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(150)]

ROBOTS = ("robot1", "robot2")
CODEC = Codec(WheelEncoders)
T = TypeVar("T")


def wheels(k: int, robot: int, base: float) -> bytes:
    """Sample k of a robot at 100 Hz from ``base`` (s since the epoch: localisation checks
    stamps against its clock)."""
    return CODEC.encode(
        WheelEncoders(
            header=Header(stamp=Time.from_sec(base + 0.01 * k)),
            right_speed=2.0 + 0.5 * robot + (k % 5) * 0.1,
            left_speed=2.0,
        )
    )


def routed_publisher(session, key: str, timeout: float = 30.0):
    """A publisher of ``key`` once it matches a subscriber: a client's session drops puts for
    which it knows no subscriber yet, so the publishing session itself must see the route."""
    pub = session.declare_publisher(key)
    deadline = time.monotonic() + timeout
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline, f"no subscriber of {key} reached this session"
        time.sleep(0.01)
    return pub


def wait_route(pub, unit: str, robot: int) -> None:
    """Until localisation on the unit counts a refused probe on ``pub``'s key: the path from
    this session through every router to the subscriber is up. A matching publisher proves
    only that its own router knows a subscriber (robot2's 30 samples sent then through its
    router: none arrived, once at load 4). The probe does not decode: refused, counted, it
    changes no state."""
    key = f"{ROBOTS[robot]}/wheels"
    with client(unit) as probe:

        def refused() -> bool:
            pub.put(b"\xc1")  # a byte msgpack never uses
            counters = node_info(probe, ROBOTS[robot], "localisation")["counters"]
            return any(name.startswith(f"rejected {key}") for name in counters)

        wait_for(refused, 30, f"a refused probe on {key} counted by localisation", every=0.05)


def drive(endpoint: str, unit: str, robot: int, ks: range, delivered: Callable[[], T]) -> T:
    """Publish robot's wheel samples ``ks`` from a client of ``endpoint`` (its own router) once
    the path to localisation on ``unit`` is proven, sample ``ks[0]`` stamped now: the stamps
    are taken once the route exists, since however long that took, localisation checks them
    against its clock. Returns ``delivered()``, called before the client's session closes: a
    session closed at once can drop the puts still queued in it (robot2's 30 samples: none
    arrived, once, at load 5)."""
    key = f"{ROBOTS[robot]}/wheels"
    with client(endpoint) as s:
        pub = routed_publisher(s, key)
        wait_route(pub, unit, robot)
        base = time.time() - 0.01 * ks[0]
        for k in ks:
            pub.put(wheels(k, robot, base))
        return delivered()


def drive_until(
    endpoint: str, robot: int, k0: int, arrived: Callable[[], bool], after: float = 0.0
) -> None:
    """Publish robot's samples ``k0``, ``k0 + 1``, ... at 100 Hz, each stamped by the clock when
    it is sent, from a client of ``endpoint`` until ``arrived()``, as a robot whose router came
    back goes on publishing: what it sent while the routes between the routers healed is lost in
    the network (seen: 10 samples sent once right after the restart, none arrived, at load 5).
    Stamped when sent, not 10 ms apart from the first: under load a loop's 10 ms are more, and
    stamps counted from the first fell a second behind the clock over a long heal (refused as
    off the stream's clock: a failure seen once at the end of a full run). Never stamped before
    ``after`` (s since the epoch: the robot's last stamp; a burst's stamps run ahead of the
    clock, and a router back within them made the next ones out of order)."""
    key = f"{ROBOTS[robot]}/wheels"
    with client(endpoint) as s:
        pub = routed_publisher(s, key)
        deadline = time.monotonic() + 30.0
        k = k0
        while not arrived():
            assert time.monotonic() < deadline, f"{key}: no odom of its samples within 30 s"
            after = max(time.time(), after + 0.01)  # stamped now, after the last one
            pub.put(wheels(k, robot, after - 0.01 * k))
            k += 1
            time.sleep(0.01)  # the robot's 100 Hz


def wait_odom(rec: Recorder, unit: str, robot: int, n: int) -> list:
    """A robot's odom samples once ``n`` arrived; short of them, localisation's counters say why."""
    try:
        return rec.wait(f"{ROBOTS[robot]}/odom", n, 30)
    except TimeoutError as exc:  # refused or lost: localisation's counters tell
        with client(unit) as probe:
            info = node_info(probe, ROBOTS[robot], "localisation")
        raise AssertionError(f"{exc}; {ROBOTS[robot]}'s counters: {info['counters']}") from None


def without_stamps(got: list) -> list[bytes]:
    """The odom messages but their stamps (each run has its own base time)."""
    return [msgspec.msgpack.encode({**d, "header": d["header"]["frame_id"]}) for _, d, _ in got]


def start_unit(group):
    unit = start_router(group)
    group.start_service(
        "localisation", "-e", unit, "-p", "localisation.namespaces=" + ",".join(ROBOTS)
    )
    return unit


def robot_router(group, unit: str, port: int | None = None) -> str:
    endpoint = f"tcp/127.0.0.1:{port or free_port()}"
    group.start_router(endpoint, "-p", f"router.connect={unit}")
    return endpoint


def test_three_routers_give_the_odom_of_one_and_a_dead_robot_router_heals(tmp_path):
    n = 30
    with service_group(tmp_path / "one") as group:
        unit = start_unit(group)
        with client(unit) as s:
            group.wait_alive(s, "*", ["localisation"], count=2)
            rec = Recorder(s, "*/odom")
            one = [
                without_stamps(
                    drive(unit, unit, r, range(n), lambda r=r: wait_odom(rec, unit, r, n))
                )
                for r in (0, 1)
            ]
            rec.close()

    with service_group(tmp_path / "three") as group:
        unit = start_unit(group)
        robots = [robot_router(group, unit) for _ in ROBOTS]
        with client(unit) as s:
            group.wait_alive(s, "*", ["localisation"], count=2)
            rec = Recorder(s, "*/odom")
            three = [
                without_stamps(
                    drive(robots[r], unit, r, range(n), lambda r=r: wait_odom(rec, unit, r, n))
                )
                for r in (0, 1)
            ]
            assert three == one  # the same odom, byte for byte, in the same order

            # robot1's router dies (kill -9) and comes back on its port
            loc = next(p for name, p in group.procs if name == "localisation")
            dead = next(p for name, p in group.procs if name == "router" and robots[0] in p.args)
            dead.send_signal(signal.SIGKILL)
            dead.wait(10)
            robot_router(group, unit, port=int(robots[0].rsplit(":", 1)[1]))
            # the robot's clock went on meanwhile: a gap, then samples on the same clock
            stamp = rec.get("robot1/odom")[-1][1]["header"]["stamp"]
            last = stamp["sec"] + stamp["nanosec"] * 1e-9
            drive_until(robots[0], 0, n, lambda: len(rec.get("robot1/odom")) >= n + 10, after=last)

            counters: dict = {}

            def one_odom_per_sample_received():
                got = rec.get("robot1/odom")
                counters.update(node_info(s, "robot1", "localisation")["counters"])
                return got if len(got) == counters.get("received robot1/wheels") else None

            try:
                healed = wait_for(
                    one_odom_per_sample_received, 15, "robot1's odom: one per wheel sample received"
                )
            except TimeoutError as exc:  # a refusal or a lost odom: the counters say which
                got = len(rec.get("robot1/odom"))
                raise AssertionError(f"{exc}; {got} odom, robot1's counters: {counters}") from None
            assert loc.poll() is None  # nothing on the unit was restarted
            # the pose went on from where it was: the samples after the gap extend the same
            # track (x grows), and no sample was integrated twice
            xs = [d["pose"]["pose"]["position"]["x"] for _, d, _ in healed]
            assert len(healed) >= n + 10 and xs[-1] > xs[n - 1] > 0
            rec.close()


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_a_router_names_what_it_connects_to_never_the_services_default(tmp_path):
    """`odos router -l X` said "connect tcp/127.0.0.1:7447" (the services' zenoh.connect
    default, which a router never uses: an outside tester's); it names its own
    router.connect, or none."""
    from conftest import service_group, start_router, wait_for

    with service_group(tmp_path) as group:
        unit = start_router(group)
        robot_port = free_port()
        group.start_router(f"tcp/127.0.0.1:{robot_port}", "-p", f"router.connect={unit}")
        procs = [p for n, p in group.procs if n == "router"]
        lines = [
            wait_for(lambda p=p: [x for x in group.log(p).splitlines() if "router up" in x])[0]
            for p in procs
        ]
    assert lines[0].endswith("connect none)"), lines
    assert lines[1].endswith(f"connect {unit})"), lines


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_a_routers_own_e_joins_the_router_it_names_as_zenohds_does(tmp_path):
    """`odos router -l X -e UNIT` ran cut off from UNIT (its -e was ignored, silently: an
    outside tester's); it now joins it, as `zenohd -e` and router.connect do: a sample put
    through the robot's router reaches a subscriber of the unit's."""
    with service_group(tmp_path) as group:
        unit = start_router(group)
        robot = start_router(group, "-e", unit)
        procs = [p for n, p in group.procs if n == "router"]
        line = wait_for(lambda: [x for x in group.log(procs[1]).splitlines() if "router up" in x])
        assert line[0].endswith(f"connect {unit})"), line
        with client(unit) as at_unit, client(robot) as at_robot:
            seen = Recorder(at_unit, "robot1/probe", decode=False)
            pub = routed_publisher(at_robot, "robot1/probe")
            wait_for(lambda: (pub.put(b"x"), seen.get("robot1/probe"))[1], what="the sample")
            seen.close()
