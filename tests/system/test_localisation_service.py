"""The localisation service over Zenoh, fed by the test: exact values, set_pose, bad stamps."""

import math
import time

import msgspec
import pytest
import zenoh
from conftest import (
    Recorder,
    client,
    node_info,
    odos_cli,
    replay_stack,
    service_group,
    wait_alive,
    wait_counters,
    wait_for,
    wait_routed,
)

from odos.odometry.state import read_state_file
from schemas import Codec, Header, SetPose, Time, WheelEncoders, info_key, liveliness_key

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(60)]
M_PER_TICK = 2 * math.pi / 1632 * 0.05


@pytest.fixture
def fed(router, processes):
    processes.start_service("localisation", "-e", router, "--kr", "0.002")
    session = client(router)
    wait_alive(processes, session, "puzzlebot", ["localisation"])
    pub = session.declare_publisher("puzzlebot/wheels")
    rec = Recorder(session, "puzzlebot/odom")
    codec = Codec(WheelEncoders)
    sent = [0]

    def send(t, right, left):
        pub.put(
            codec.encode(
                WheelEncoders(
                    header=Header(stamp=Time.from_sec(t)), right_ticks=right, left_ticks=left
                )
            )
        )
        sent[0] += 1

    yield session, send, rec
    rec.close()
    session.close()


def test_ticks_from_a_restarted_robot_integrate_without_a_jump(fed):
    session, send, rec = fed
    send(100.0, 50_000, 50_000)  # non-zero counts at start: the reference
    for k in range(1, 11):
        send(100.0 + 0.01 * k, 50_000 + 10 * k, 50_000 + 10 * k)
    got = rec.wait("puzzlebot/odom", 11)
    first = got[0][1]["pose"]["pose"]["position"]
    last = got[-1][1]
    assert first["x"] == 0.0 and first["y"] == 0.0
    assert last["pose"]["pose"]["position"]["x"] == pytest.approx(100 * M_PER_TICK, abs=1e-12)
    assert last["twist"]["twist"]["linear"]["x"] == pytest.approx(10 * M_PER_TICK / 0.01)
    assert last["header"]["stamp"] == {"sec": 100, "nanosec": 100_000_000}
    cov = last["pose"]["covariance"]
    assert cov[0] > 0 and cov[35] > 0 and cov[14] == pytest.approx(1e-9)


def test_one_sample_stamped_ahead_within_clock_tolerance_never_stops_the_stream(fed):
    """A robot's stream at 100 Hz stamped when sent, one sample 0.9 s ahead (within
    clock_tolerance): that one is refused, counted, and every genuine sample after it is
    integrated. Before, it became the reference and the 29 after it were refused as out of
    order (the stream stopped for 0.9 s)."""
    session, send, rec = fed
    n, stray = 60, 30
    for k in range(n):
        send(time.time() + (0.9 if k == stray else 0.0), 10 * k, 10 * k)
        time.sleep(0.01)  # the robot's own rate
    got = rec.wait("puzzlebot/odom", n - 1)
    counters = wait_counters(
        session, "puzzlebot", "localisation", lambda c: c.get("received puzzlebot/wheels") == n
    )
    ahead = {k: v for k, v in counters.items() if "ahead of it" in k}
    assert list(ahead.values()) == [1], counters
    assert len(rec.get("puzzlebot/odom")) == n - 1
    x = got[-1][1]["pose"]["pose"]["position"]["x"]
    assert x == pytest.approx(10 * (n - 1) * M_PER_TICK, abs=1e-12)  # every tick of the run


def test_set_pose_over_zenoh_has_no_spike(fed):
    session, send, rec = fed
    send(1.0, 0, 0)
    send(1.01, 20, 20)
    rec.wait("puzzlebot/odom", 2)
    replies = list(
        session.get(
            "puzzlebot/localisation/set_pose",
            payload=Codec(SetPose).encode(SetPose(x=2.0, y=3.0, yaw=math.pi / 2)),
            timeout=5,
        )
    )
    assert replies and replies[0].ok is not None
    reply = msgspec.msgpack.decode(replies[0].ok.payload.to_bytes())
    assert reply["pose"]["pose"]["position"] == {"x": 2.0, "y": 3.0, "z": 0.0}
    send(1.02, 30, 30)  # 10 ticks after the reset point, heading +y
    got = rec.wait("puzzlebot/odom", 3)
    p = got[-1][1]["pose"]["pose"]["position"]
    assert p["x"] == pytest.approx(2.0, abs=1e-12)
    assert p["y"] == pytest.approx(3.0 + 10 * M_PER_TICK, abs=1e-12)
    # the selector form works too, and a bad request is refused with the reason
    ok = list(session.get("puzzlebot/localisation/set_pose?x=0&y=0&yaw=0", timeout=5))
    assert ok[0].ok is not None
    bad = list(session.get("puzzlebot/localisation/set_pose?x=nan", timeout=5))
    assert bad[0].err is not None and "x" in bad[0].err.payload.to_string()
    # a pose the state file could not hold (millimetres for metres) is refused, the pose kept
    far = list(session.get("puzzlebot/localisation/set_pose?x=12000000;y=5;yaw=0", timeout=5))
    assert far[0].err is not None and "beyond" in far[0].err.payload.to_string()
    send(1.03, 30, 30)
    p = rec.wait("puzzlebot/odom", 4)[-1][1]["pose"]["pose"]["position"]
    assert p["x"] == 0.0 and p["y"] == 0.0


def test_bad_stamps_are_rejected_and_counted_over_zenoh(fed):
    session, send, rec = fed
    send(5.0, 0, 0)
    send(5.01, 10, 10)
    send(5.01, 99, 99)  # duplicate
    send(5.005, 99, 99)  # out of order
    send(5.02, 20, 20)
    got = rec.wait("puzzlebot/odom", 3)
    assert len(got) == 3
    assert got[-1][1]["pose"]["pose"]["position"]["x"] == pytest.approx(20 * M_PER_TICK)
    assert node_info(session, "puzzlebot", "localisation")["counters"]["rejected"] == 2


def test_one_process_localises_several_robots_separately(router, processes):
    processes.start_service(
        "localisation", "-e", router, "-p", "localisation.namespaces=robotA,robotB"
    )
    session = client(router)
    try:
        wait_alive(processes, session, "robotA", ["localisation"])
        wait_alive(processes, session, "robotB", ["localisation"])
        codec = Codec(WheelEncoders)
        pubs = {ns: session.declare_publisher(f"{ns}/wheels") for ns in ("robotA", "robotB")}
        rec = Recorder(session, "*/odom")
        for k in range(11):  # robotA drives straight, robotB turns on the spot
            t = Time.from_sec(50.0 + 0.01 * k)
            pubs["robotA"].put(
                codec.encode(
                    WheelEncoders(header=Header(stamp=t), right_ticks=10 * k, left_ticks=10 * k)
                )
            )
            pubs["robotB"].put(
                codec.encode(
                    WheelEncoders(header=Header(stamp=t), right_ticks=10 * k, left_ticks=-10 * k)
                )
            )
        a = rec.wait("robotA/odom", 11)[-1][1]
        b = rec.wait("robotB/odom", 11)[-1][1]
        # robotA's wheels stop for 0.8 s (a gap, bridged as one arc; the silence is real, as a
        # stamp that far ahead of the stream's clock is refused): its row says 1 gap and
        # robotB's none (the process's counters were on every row: robotB showed robotA's)
        time.sleep(0.8)
        pubs["robotA"].put(
            codec.encode(
                WheelEncoders(
                    header=Header(stamp=Time.from_sec(50.9)), right_ticks=110, left_ticks=110
                )
            )
        )
        rec.wait("robotA/odom", 12)
        assert node_info(session, "robotA", "localisation")["counters"]["gaps"] == 1
        assert "gaps" not in node_info(session, "robotB", "localisation")["counters"]
        rec.close()
        # each robot's info key answers for that robot: `odos nodes` lists it on both, and a
        # second process for robotB (and robotC) is refused. Before, the answer named the
        # process's own ns (puzzlebot) and was dropped, so a second one started for robotB.
        info_b = node_info(session, "robotB", "localisation")
        assert info_b["ns"] == "robotB" and info_b["parameters"]["ns"] == "robotB"
        assert info_b["counters"]["received robotB/wheels"] == 11
        assert not [k for k in info_b["counters"] if "robotA/" in k], info_b["counters"]
        nodes = odos_cli("nodes", "-e", router)
        assert nodes.returncode == 0, nodes.stderr
        listed = [line.split() for line in nodes.stdout.splitlines()]
        assert {row[0] for row in listed if "localisation" in row} >= {"robotA", "robotB"}
        # a fleet's second process, given --ns robotA (odos up gives every process its --ns),
        # serves robotD and robotE: it starts. The check was made on --ns, so odos up's
        # restart of its second fleet process was refused and the whole stack given up
        other = processes.start_service(
            "localisation", "-e", router, "--ns", "robotA",
            "-p", "localisation.namespaces=robotD,robotE",
        )  # fmt: skip
        wait_alive(processes, session, "robotE", ["localisation"])
        assert other.poll() is None
        second = processes.start_service(
            "localisation", "-e", router, "-p", "localisation.namespaces=robotC,robotB"
        )
        assert second.wait(60) == 2
        out = processes.log(second)
        refusal = [line for line in out.splitlines() if "refusing" in line]
        assert len(refusal) == 1 and "already serves ns robotB" in refusal[0], out
    finally:
        session.close()
    assert a["header"]["frame_id"] == "robotA/odom"
    assert a["child_frame_id"] == "robotA/base_footprint"
    assert a["pose"]["pose"]["position"]["x"] == pytest.approx(100 * M_PER_TICK, abs=1e-12)
    assert b["header"]["frame_id"] == "robotB/odom"
    assert b["pose"]["pose"]["position"]["x"] == pytest.approx(0.0, abs=1e-12)
    assert 2 * math.atan2(
        b["pose"]["pose"]["orientation"]["z"], b["pose"]["pose"]["orientation"]["w"]
    ) == pytest.approx(2 * 100 * M_PER_TICK / 0.19, abs=1e-9)


def test_a_hung_instance_holding_a_fleets_tokens_is_asked_once_not_once_per_robot(
    router, processes
):
    """A localisation that hangs (or whose host dropped off the Wi-Fi) keeps its 30 robots'
    liveliness tokens until its lease ends, and never answers its info query. A new fleet
    process checked each robot in turn: 30 info queries of 1 s each before it started (and a
    SIGTERM unheeded meanwhile); with 200 robots, 200 s. It asks that instance once."""
    session = client(router)
    hung = "0123456789abcdef0123456789abcdef"
    held = []  # the queries it never answers (a dropped Query would answer "nothing")
    try:
        tokens = [
            session.liveliness().declare_token(liveliness_key(f"fleet{k}", "localisation", hung))
            for k in range(30)
        ]
        session.declare_queryable(info_key("**", "localisation", hung), held.append)
        processes.start_service(
            "localisation", "-e", router, "-p", "localisation.namespaces=fleet{0..29}"
        )

        def started():  # its own token next to the hung one's
            key = liveliness_key("fleet29", "localisation", "*")
            return [r for r in session.liveliness().get(key) if hung not in str(r.ok.key_expr)]

        wait_for(started, timeout=90, what="the new localisation's token")
        assert len(held) == 1, [str(q.key_expr) for q in held]
        for token in tokens:
            token.undeclare()
    finally:
        held.clear()
        session.close()


def test_a_state_file_of_another_robot_is_refused_and_never_restored(router, processes, tmp_path):
    """Two robots' localisations given one state file (or odos up --ns robot1 in a puzzlebot
    run's log dir): the second one continued from the first's pose without a word. The file
    names its robot; another robot's is refused in one line, counted, and the initial pose
    kept."""
    state = tmp_path / "shared.state"
    session = client(router)
    codec = Codec(WheelEncoders)
    pub = {ns: session.declare_publisher(f"{ns}/wheels") for ns in ("r1", "r2")}
    rec = Recorder(session, "*/odom")

    def drive(ns, ticks):
        now = time.time()
        for k, tick in enumerate(ticks):
            stamp = Time.from_sec(now - 0.01 * (len(ticks) - k))
            pub[ns].put(
                codec.encode(
                    WheelEncoders(header=Header(stamp=stamp), right_ticks=tick, left_ticks=tick)
                )
            )

    args = ("-e", router, "-p", f"localisation.state_file={state}")
    with service_group(tmp_path / "r1") as first:  # stopped cleanly at the block's end
        first.start_service("localisation", "--ns", "r1", *args)
        wait_alive(first, session, "r1", ["localisation"])
        drive("r1", [20 * k for k in range(21)])  # 7.7 rad/s for 0.2 s: 7.7 cm
        rec.wait("r1/odom", 21)
    # a clean stop writes the last integrated state, not the last one offered (0.1 s apart)
    kept = read_state_file(str(state))
    last = rec.get("r1/odom")[-1][1]["pose"]["pose"]["position"]["x"]
    assert kept.ns == "r1" and kept.odometry.x == pytest.approx(last, abs=1e-12) and last > 0.05
    processes.start_service("localisation", "--ns", "r2", *args)
    wait_alive(processes, session, "r2", ["localisation"])
    drive("r2", [0, 10])
    got = rec.wait("r2/odom", 2)
    assert got[0][1]["pose"]["pose"]["position"]["x"] == 0.0  # not r1's 7.7 cm
    counters = node_info(session, "r2", "localisation")["counters"]
    assert counters.get("state file refused") == 1 and "state restored" not in counters, counters
    rec.close()
    session.close()


def test_a_looped_replay_of_ticks_runs_on_as_a_robot_driving_it_again(tmp_path):
    """encoder_bridge's replay_loop restarted a ticks log at its first count: to localisation a
    counter reset at every pass (4 samples refused, a resync, a warning), and for a slow log
    motion backwards. Each pass now follows the last one sample later, the counters running on
    from where it ended: every sample is integrated, x only grows."""
    csv = tmp_path / "run.csv"
    csv.write_text("t,ticks_r,ticks_l\n" + "".join(f"{k * 0.01:.2f},{k},{k}\n" for k in range(50)))
    looped = ("-p", "encoder_bridge.replay_loop=true")
    with replay_stack(tmp_path / "logs", csv, *looped) as (peer, odom):
        got = odom.wait("puzzlebot/odom", 130, timeout=30)  # two passes and more
        counters = node_info(peer, "puzzlebot", "localisation")["counters"]
    x = [msg["pose"]["pose"]["position"]["x"] for _, msg, _ in got]
    # pass p, sample j: 49 p + j ticks (each pass starts where the last ended, still for a step)
    expected = [(49 * (k // 50) + k % 50) * M_PER_TICK for k in range(len(x))]
    assert x == pytest.approx(expected, abs=1e-12), counters
    assert not [k for k in counters if k.startswith("rejected")], counters
    assert "resynchronised" not in counters, counters


def test_a_looped_replay_of_a_16_bit_counter_wraps_as_the_counter_would(tmp_path):
    """A 16-bit counter's log (60000 -> 65000, one wrap-free pass): its later passes ran the
    counter on past 65535 and localisation refused them as outside the counter (a reviewer's).
    They wrap, and every sample is integrated."""
    rows = "".join(f"{k * 0.01:.2f},{60000 + 100 * k},{60000 + 100 * k}\n" for k in range(50))
    csv = tmp_path / "run.csv"
    csv.write_text("t,ticks_r,ticks_l\n" + rows)
    flags = ("-p", "encoder_bridge.replay_loop=true", "-p", "kinematics.encoder_counter_bits=16")
    with replay_stack(tmp_path / "logs", csv, *flags, loc_args=flags[2:]) as (peer, odom):
        got = odom.wait("puzzlebot/odom", 130, timeout=30)
        counters = node_info(peer, "puzzlebot", "localisation")["counters"]
    x = [msg["pose"]["pose"]["position"]["x"] for _, msg, _ in got]
    expected = [100 * (49 * (k // 50) + k % 50) * M_PER_TICK for k in range(len(x))]
    assert x == pytest.approx(expected, abs=1e-9), counters
    assert not [k for k in counters if k.startswith("rejected")], counters


def test_a_clock_stepped_during_a_drop_keeps_the_drops_motion_over_zenoh(router, processes):
    """A robot's bridge (one instance, its id in every sample) drives 0.2 m/s at 50 Hz, stamped
    on its clock as it sends; nothing arrives for 1 s (a Wi-Fi drop), after which NTP has
    stepped that clock 1.5 s back. The ticks are the distance: the final odom is the truth
    (before: the 0.2 m driven in the drop was lost, an outside tester's)."""
    processes.start_service("localisation", "-e", router)
    with client(router) as session:
        wait_alive(processes, session, "puzzlebot", ["localisation"])
        pub = session.declare_publisher("puzzlebot/wheels")
        rec = Recorder(session, "puzzlebot/odom")
        codec, instance = Codec(WheelEncoders), b"5a" * 16
        per_tick = 2 * math.pi / 1632
        speed = 0.2 / 0.05  # rad/s of each wheel at 0.2 m/s
        start = time.time()
        sent = 0
        for k in range(300):  # 6 s at 50 Hz: the drop from 3 to 4 s, stepped -1.5 s after it
            elapsed = 0.02 * k
            while time.time() < start + elapsed:
                time.sleep(0.002)  # paced as a robot sends
            if 3.0 <= elapsed < 4.0:
                continue
            stamp = start + elapsed - (1.5 if elapsed >= 4.0 else 0.0)
            ticks = round(speed * elapsed / per_tick)
            msg = WheelEncoders(
                header=Header(stamp=Time.from_sec(stamp)), right_ticks=ticks, left_ticks=ticks
            )
            pub.put(codec.encode(msg), attachment=instance)
            sent += 1
        truth = ticks * per_tick * 0.05
        wait_for(
            lambda: (
                rec.get("puzzlebot/odom")
                and rec.get("puzzlebot/odom")[-1][1]["header"]["stamp"]
                == msgspec.to_builtins(msg.header.stamp)
            ),
            what="the odom of the last sample",
        )
        x = rec.get("puzzlebot/odom")[-1][1]["pose"]["pose"]["position"]["x"]
        assert x == pytest.approx(truth, abs=0.01), (x, truth)
        rec.close()


def test_a_state_file_written_in_the_future_is_restored_with_a_warning(router, processes, tmp_path):
    """A state file written a year ahead of this computer's clock (one of the two clocks is
    off) was restored with "written -31535977.1 s ago" at INFO only (an outside tester's): it
    is restored, counted and said as a warning naming the clock."""
    from odos.odometry import KinematicsParameters, LocalisationParameters, WheelOdometry
    from odos.odometry.state import encode_state

    odo = WheelOdometry(LocalisationParameters(), KinematicsParameters())
    odo.set_pose(1.5, -0.5, 0.25)
    state = tmp_path / "ahead.state"
    state.write_bytes(
        encode_state(odo.snapshot(), written=time.time() + 365 * 86400, ns="puzzlebot")
    )
    proc = processes.start_service(
        "localisation", "-e", router, "-p", f"localisation.state_file={state}"
    )
    with client(router) as session:
        wait_alive(processes, session, "puzzlebot", ["localisation"])
        counters = node_info(session, "puzzlebot", "localisation")["counters"]
    assert counters.get("state restored") == 1, counters
    assert counters.get("state written in the future") == 1, counters
    line = wait_for(lambda: [x for x in processes.log(proc).splitlines() if "in the future" in x])[
        0
    ]
    assert "WARNING" in line and f"{state} was written 3153" in line, line


def test_after_a_fleets_set_pose_reply_no_odom_of_the_old_pose_arrives(router, processes):
    """An outside reviewer's: a fleet process puts a round's odoms after handling the round;
    a set_pose (a query, another thread) ran between two samples of a round and replied while
    odoms of the old pose were still held: 15-17 of 60 replies were followed by up to 10 of
    them. The round now holds the node's lock until its last put. Each set_pose here follows a
    burst at once (it comes while the round works the burst off); the odoms and the reply are
    read in the order this session received them (a FIFO channel drained when the reply
    comes; a callback thread of its own lags behind the reply by a burst)."""
    robots = 8
    processes.start_service(
        "localisation", "-e", router, "-p", f"localisation.namespaces=robot{{0..{robots - 1}}}"
    )
    session = client(router)
    try:
        wait_alive(processes, session, f"robot{robots - 1}", ["localisation"])
        codec = Codec(WheelEncoders)
        pubs = [session.declare_publisher(f"robot{i}/wheels") for i in range(robots)]
        sub = session.declare_subscriber("robot0/odom", zenoh.handlers.FifoChannel(100_000))
        wait_routed(router, "robot0/odom")
        xs: list[float] = []  # robot0's odom x, in the order received
        ticks, last = [0], [0.0]

        def pull() -> int:
            while (sample := sub.try_recv()) is not None:
                odom = msgspec.msgpack.decode(sample.payload.to_bytes())
                xs.append(odom["pose"]["pose"]["position"]["x"])
            return len(xs)

        def burst() -> None:  # 10 samples a robot, 1 ms apart, up to now: a round of 80
            first = max(time.time() - 0.01, last[0] + 0.001)  # never behind the last
            for j in range(10):
                ticks[0] += 1
                last[0] = first + j * 0.001
                stamp = Time.from_sec(last[0])
                msg = codec.encode(
                    WheelEncoders(header=Header(stamp=stamp), right_ticks=ticks[0], left_ticks=0)
                )
                for pub in pubs:
                    pub.put(msg)

        for _ in range(5):
            burst()
            wait_for(lambda: pull() >= ticks[0] - 1, what="robot0's odom")
        stale = []
        for i in range(40):
            x = 1000.0 * (i + 1)
            burst()
            replies = session.get(
                "robot0/localisation/set_pose",
                payload=Codec(SetPose).encode(SetPose(x=x, y=0.0, yaw=0.0)),
                timeout=15,
            )
            reply = replies.recv()  # the reply itself, not the end of the query
            mark = pull()  # what came before the reply
            assert reply.ok is not None
            burst()  # so that an odom of the new pose comes
            wait_for(lambda x=x, mark=mark: pull() and max(xs[mark:], default=0) >= x - 1)
            # odoms of the old pose that came after the reply
            stale.append(next(n for n, got in enumerate(xs[mark:]) if got >= x - 1))
        assert stale == [0] * 40
    finally:
        session.close()
