"""Threads (issue 19, point 8): each race, provoked (a short switch interval, a full queue, a
flood), against a real router: `odos up`'s rate display while odom arrives; `odos view` with
its own queue full; a Node's counters incremented from several Zenoh threads at once; child
processes started without a preexec_fn, yet still gone when their parent is killed."""

from __future__ import annotations

import io
import math
import signal
import subprocess
import sys
import threading
import time

import msgspec
import psutil
import pytest
import zenoh
from conftest import (
    ROOT,
    Recorder,
    client,
    free_port,
    node_info,
    odos_cli,
    odos_popen,
    service_group,
    wait_for,
    wait_routed,
)

from odos.config import Settings, ZenohParameters
from odos.runtime import Node, Respawner, ServiceGroup, open_session
from odos.runtime.node import HELD_PUTS, HeldPuts
from schemas import Codec, Header, Keys, Odometry, TFMessage, Time, TransformStamped, WheelEncoders

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(180)]


@pytest.fixture
def short_switch_interval():
    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # threads interleave between almost every bytecode
    yield
    sys.setswitchinterval(before)


def flood(endpoint: str, key: str, payload: bytes, stop: threading.Event, sent: list) -> None:
    with client(endpoint) as s:
        pub = s.declare_publisher(key)
        while not stop.is_set():
            pub.put(payload)
            sent[0] += 1


class Terminal(io.StringIO):
    def isatty(self) -> bool:  # the display then redraws every 0.2 s, computing the rate
        return True


def test_up_shows_the_rate_while_odom_arrives_on_a_zenoh_thread(
    router, short_switch_interval, monkeypatch, tmp_path
):
    from odos.cli.up import _show_pose

    payload = Codec(Odometry).encode(Odometry(header=Header(stamp=Time(sec=1))))
    stop, flooding, sent = threading.Event(), threading.Event(), [0]
    feeder = threading.Thread(
        target=flood, args=(router, "puzzlebot/odom", payload, flooding, sent), daemon=True
    )
    feeder.start()
    screen = Terminal()
    monkeypatch.setattr(sys, "stdout", screen)
    try:
        with client(router) as session, service_group(tmp_path) as group:
            timer = threading.Timer(6.0, stop.set)  # the display's --duration, by its own event
            timer.start()
            code = _show_pose(session, Keys(), Respawner(group), stop, 0.0)
            timer.cancel()
    finally:
        flooding.set()
        feeder.join(10)
    lines = [line for line in screen.getvalue().split("\r") if line.startswith("x ")]
    assert code == 0 and len(lines) >= 10 and sent[0] > 1000, (code, len(lines), sent[0])
    assert " Hz" in lines[-1]


def test_view_never_blocks_on_its_own_full_queue(router, tmp_path):
    """A flood fills the view's queue; its once-a-second resend of tf_static must not wait for
    room that only it could make (it did, for ever: --duration was never reached)."""
    static = Codec(TFMessage).encode(
        TFMessage(
            transforms=[TransformStamped(header=Header(frame_id="base_link"), child_frame_id="x")]
        )
    )
    odom = Codec(Odometry).encode(Odometry(header=Header(stamp=Time(sec=1), frame_id="odom")))
    stop, sent = threading.Event(), [0]
    with client(router) as session:
        statics = session.declare_queryable(
            "puzzlebot/tf_static", lambda q: q.reply(q.key_expr, static)
        )
        feeders = [
            threading.Thread(
                target=flood, args=(router, "puzzlebot/odom", odom, stop, sent), daemon=True
            )
            for _ in range(2)
        ]
        view = odos_popen(
            "view",
            "-e",
            router,
            "--port",
            str(free_port()),
            "--duration",
            "3",
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert "Foxglove WebSocket server" in view.stdout.readline()
            for f in feeders:
                f.start()
            try:
                code = view.wait(timeout=120)  # it stops at --duration, flood or not
            except subprocess.TimeoutExpired:
                view.kill()
                pytest.fail(f"odos view still running 120 s after --duration 3 ({sent[0]} sent)")
        finally:
            stop.set()
            for f in feeders:
                if f.is_alive():
                    f.join(10)
            statics.undeclare()
            if view.poll() is None:
                view.kill()
            view.communicate(timeout=10)
    assert code == 0 and sent[0] > 10_000, (code, sent[0])


def test_node_counters_are_exact_when_zenoh_calls_back_on_several_threads(
    short_switch_interval,
):
    """Peers on their own links flood a Node with good and bad samples while two more threads
    reject input through the same Node (as a second Zenoh callback thread does): every one is
    counted, none lost to a race between the threads."""
    listen = f"tcp/127.0.0.1:{free_port()}"
    settings = Settings(zenoh=ZenohParameters(listen=[listen], mode="peer"))
    node = Node("counting", settings)
    n, peers = 3000, 2
    try:
        node.subscribe("test/wheels", WheelEncoders, lambda msg: None)
        good = Codec(WheelEncoders).encode(WheelEncoders())
        sessions = [
            open_session(ZenohParameters(connect=[listen]), mode="client", listen=[])
            for _ in range(2 * peers)
        ]

        def put(session, payload: bytes) -> None:
            pub = session.declare_publisher(
                "test/wheels", congestion_control=zenoh.CongestionControl.BLOCK
            )
            for _ in range(n):
                pub.put(payload)

        def reject() -> None:
            for _ in range(n):
                node.reject("test/wheels", "garbage: not MessagePack")

        workers = [
            threading.Thread(target=put, args=(s, b"\xc1" if k % 2 else good))
            for k, s in enumerate(sessions)
        ] + [threading.Thread(target=reject) for _ in range(2)]
        for w in workers:
            w.start()
        for w in workers:
            w.join(120)
        expected_rejected = n * peers + 2 * n
        deadline = time.monotonic() + 30
        while (
            node.counters["received test/wheels"] + node.counters["rejected"]
            < n * peers + expected_rejected
            and time.monotonic() < deadline
        ):
            time.sleep(0.05)
        for s in sessions:
            s.close()
        assert node.counters["received test/wheels"] == n * peers
        assert node.counters["rejected"] == expected_rejected
        by_reason = sum(v for k, v in node.counters.items() if k.startswith("rejected test/"))
        assert by_reason == expected_rejected
    finally:
        node.close()


def test_children_start_without_preexec_fn_and_still_die_with_their_parent(tmp_path, monkeypatch):
    import odos.runtime.processes as processes

    seen = []
    real = subprocess.Popen

    def spy(*args, **kwargs):
        seen.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(processes.subprocess, "Popen", spy)
    # a group's cold start (the tests' service_group forks from a fork server instead)
    with ServiceGroup(tmp_path / "group", clean_env=True) as group:
        group.start_router(f"tcp/127.0.0.1:{free_port()}", timeout=120)
    assert seen and all(k.get("preexec_fn") is None for k in seen)
    assert all(k.get("start_new_session") or k.get("process_group") == 0 for k in seen)
    monkeypatch.undo()

    # odos up killed outright: its children are told by the kernel (PR_SET_PDEATHSIG, which
    # each child asks for itself after exec) and leave nothing behind
    log_dir = tmp_path / "logs"
    up = odos_popen(
        "up",
        "-l",
        f"tcp/127.0.0.1:{free_port()}",
        "--log-dir",
        str(log_dir),
        "--startup-timeout",
        "120",
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        line = ""
        while not line.startswith("x ") and up.poll() is None:
            line = up.stdout.readline()
        children = [
            p
            for p in psutil.process_iter(["cmdline"])
            if str(log_dir) in " ".join(p.info["cmdline"] or []) and p.pid != up.pid
        ]
        # four services, the router and its warm spare (which goes with odos up too)
        assert len(children) == 6, [p.info["cmdline"] for p in children]
        up.send_signal(signal.SIGKILL)
        up.wait(10)
        gone, alive = psutil.wait_procs(children, timeout=60)
        assert not alive, [p.pid for p in alive]
    finally:
        if up.poll() is None:
            up.kill()


def test_a_flood_of_garbage_is_refused_and_counted_as_each_message_alone_would_be(
    caplog, monkeypatch
):
    """The cheap refusal path (no reason built while the log limiter holds a line back) counts
    every bad message under the counter the full DecodeError names, and the lines it lets
    through still name the field and the value."""
    import odos.runtime.node as node_module
    from odos.runtime.node import reason_kind
    from schemas.codec import DecodeError

    listen = f"tcp/127.0.0.1:{free_port()}"
    node = Node("counting", Settings(zenoh=ZenohParameters(listen=[listen], mode="peer")))
    codec = Codec(WheelEncoders)
    bad = [
        b"\x81\xa6header\xc0",  # header: nil
        b"\x00" * 40,  # trailing bytes
        b"\x81\xabright_ticks\xa3abc",  # a string for an int
        b"\xc1",  # never used in MessagePack
    ]
    expected = {}
    for payload in bad:
        try:
            codec.decode(payload)
        except DecodeError as exc:  # what the full path counts it under
            key = f"rejected test/wheels: {reason_kind(str(exc))}"
            expected[key] = expected.get(key, 0) + 1
    good = codec.encode(WheelEncoders())
    sender = open_session(ZenohParameters(connect=[listen]), mode="client", listen=[])
    try:
        node.subscribe("test/wheels", WheelEncoders, lambda msg: None)
        pub = sender.declare_publisher(
            "test/wheels", congestion_control=zenoh.CongestionControl.BLOCK
        )

        def send(rounds: int) -> None:
            total = node.counters["rejected"] + node.counters["received test/wheels"]
            for _ in range(rounds):
                for payload in bad:
                    pub.put(payload)
                pub.put(good)
            total += rounds * (len(bad) + 1)
            deadline = time.monotonic() + 30
            while (
                node.counters["rejected"] + node.counters["received test/wheels"] < total
                and time.monotonic() < deadline
            ):
                time.sleep(0.02)

        with caplog.at_level("WARNING", logger="odos.counting"):
            send(500)
        assert node.counters["rejected"] == 500 * len(bad)
        assert node.counters["received test/wheels"] == 500
        by_reason = {k: v for k, v in node.counters.items() if k.startswith("rejected test/")}
        assert by_reason == {k: 500 * v for k, v in expected.items()}
        lines = [r.getMessage() for r in caplog.records if "rejected input" in r.getMessage()]
        assert len(lines) == 1  # one reason (the type's), held back after its first line
        assert "field 'header' = None" in lines[0]
        caplog.clear()
        monkeypatch.setattr(node_module, "LOG_INTERVAL_S", 0.0)  # every line let through
        with caplog.at_level("WARNING", logger="odos.counting"):
            send(1)
        lines = [r.getMessage() for r in caplog.records if "rejected input" in r.getMessage()]
        assert len(lines) == len(bad) and node.counters["rejected"] == 501 * len(bad)
        assert "field 'right_ticks' = 'abc'" in lines[2], lines
        assert "more like it" in lines[0], lines  # the count of those held back
    finally:
        sender.close()
        node.close()


def test_batched_subscriptions_deliver_every_sample_of_each_key_in_order():
    """A fleet process's batched subscriptions (Node.batch_period): every sample reaches the
    handler, one at a time under the node's lock, in each key's order, a burst of 1,000 too
    (a ring of the newest 32 lost most of it); garbage is refused and counted as with a
    callback per sample."""
    listen = f"tcp/127.0.0.1:{free_port()}"
    node = Node("batched", Settings(zenoh=ZenohParameters(listen=[listen], mode="peer")))
    node.batch_period = 0.002
    codec = Codec(WheelEncoders)
    got: dict[str, list[int]] = {"a": [], "b": []}
    inside = [0, 0]  # handlers running at once, the most seen

    def handler(name):
        def on(msg) -> None:
            inside[0] += 1
            inside[1] = max(inside[1], inside[0])
            got[name].append(msg.right_ticks)
            inside[0] -= 1

        return on

    sender = open_session(ZenohParameters(connect=[listen]), mode="client", listen=[])
    try:
        for name in got:
            node.subscribe(f"test/{name}/wheels", WheelEncoders, handler(name))
        assert [key for key, *_ in node._batch] == ["test/a/wheels", "test/b/wheels"]
        pubs = {
            name: sender.declare_publisher(
                f"test/{name}/wheels", congestion_control=zenoh.CongestionControl.BLOCK
            )
            for name in got
        }
        n = 1000
        for k in range(n):
            for pub in pubs.values():
                pub.put(codec.encode(WheelEncoders(right_ticks=k)))
            if k % 100 == 0:
                pubs["a"].put(b"\xc1")
        deadline = time.monotonic() + 60
        while (
            len(got["a"]) + len(got["b"]) < 2 * n or node.counters["rejected"] < 10
        ) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert got == {"a": list(range(n)), "b": list(range(n))}
        assert node.counters["rejected"] == 10 and inside[1] == 1
        assert node.counters["received test/a/wheels"] == n
    finally:
        sender.close()
        node.close()


def test_a_batched_rounds_outputs_are_all_put_in_order_held_at_most_a_few():
    """A fleet process puts a round's outputs after handling the round (HeldPuts): 1,000
    samples on two keys in bursts give 1,000 odoms on each robot's key, in order, none lost
    and none left held when the round ends; while the batch thread handles a round it holds at
    most HeldPuts.MAX outputs; a put from another thread is never held."""
    listen = f"tcp/127.0.0.1:{free_port()}"
    node = Node("batched", Settings(zenoh=ZenohParameters(listen=[listen], mode="peer")))
    node.batch_period = 0.002
    codec = Codec(WheelEncoders)
    most_held = [0]
    outs = {name: node.publisher(f"test/{name}/odom", Odometry) for name in ("a", "b")}

    def handler(name):
        def on(msg) -> None:
            held = HELD_PUTS.held
            most_held[0] = max(most_held[0], -1 if held is None else len(held))
            stamp = Time(sec=msg.right_ticks, nanosec=0)
            outs[name].put(Odometry(header=Header(stamp=stamp)))

        return on

    sender = open_session(ZenohParameters(connect=[listen]), mode="client", listen=[])
    seen = Recorder(sender, "test/*/odom")
    try:
        for name in outs:
            node.subscribe(f"test/{name}/wheels", WheelEncoders, handler(name))
        wait_for(lambda: all(out.has_subscribers() for out in outs.values()), what="matching")
        pubs = {
            name: sender.declare_publisher(
                f"test/{name}/wheels", congestion_control=zenoh.CongestionControl.BLOCK
            )
            for name in outs
        }
        # bursts of 20 a key: a round of up to 40 outputs, more than MAX, so some are sent
        # while the round goes on; each burst's outputs are waited for (they are DROP
        # outputs: a burst of 2,000 into a receiver slowed by the machine's load lost 30)
        n, burst = 1000, 20
        for first in range(0, n, burst):
            for k in range(first, first + burst):
                for pub in pubs.values():
                    pub.put(codec.encode(WheelEncoders(right_ticks=k)))
            seen.wait_all(2 * (first + burst), timeout=60)
        for name in outs:
            stamps = [
                data["header"]["stamp"]["sec"] for _, data, _ in seen.get(f"test/{name}/odom")
            ]
            assert stamps == list(range(n))
        assert 0 <= most_held[0] < HeldPuts.MAX  # held by the batch thread, at most MAX - 1
        # a put from a thread that is not the batch thread goes at once
        assert HELD_PUTS.held is None
        outs["a"].put(Odometry(header=Header(stamp=Time(sec=n, nanosec=0))))
        seen.wait_all(2 * n + 1)
        assert node.counters["handler errors"] == 0
    finally:
        seen.sub.undeclare()
        sender.close()
        node.close()


def test_held_puts_are_sent_in_order_and_a_failed_one_is_named_not_raised():
    """HeldPuts.send: every held output is put in order, a publisher that cannot put (one
    undeclared) is reported by its key and the ones after it are still put."""
    listen = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(ZenohParameters(listen=[listen]), mode="peer", connect=[])
    receiver = open_session(ZenohParameters(connect=[listen]), mode="client", listen=[])
    seen = Recorder(receiver, "test/held/*")
    try:
        good = session.declare_publisher("test/held/good")
        gone = session.declare_publisher("test/held/gone")
        wait_for(lambda: good.matching_status.matching, what="the receiver")
        gone.undeclare()
        held = [
            ("test/held/good", good, msgspec.msgpack.encode(1), None),
            ("test/held/gone", gone, msgspec.msgpack.encode(2), None),
            ("test/held/good", good, msgspec.msgpack.encode(3), b"x"),
        ]
        assert HeldPuts.send(held) == "test/held/gone"
        assert held == []
        assert seen.wait_all(2) == [1, 3]
    finally:
        seen.sub.undeclare()
        receiver.close()
        session.close()


#: A peer that subscribes to the robot's outputs and to a bulk key, then is stopped (SIGSTOP):
#: its link fills and stays full.
STALLED_PEER = """
import sys, time
from odos.config import ZenohParameters
from odos.runtime import open_session
s = open_session(ZenohParameters(connect=[sys.argv[1]]), mode="client", listen=[])
subs = [s.declare_subscriber(k, lambda sample: None) for k in ("puzzlebot/**", "test/bulk")]
print("subscribed", flush=True)
while True:
    time.sleep(1)
"""


def test_a_stopped_subscriber_on_a_full_link_never_stalls_odom_for_the_others(tmp_path):
    """Streaming outputs are published with CongestionControl.DROP (odos.runtime.node
    PUBLISHER_OPTIONS): a viewer that stops reading while its link is full (SIGSTOP; the link
    also carries 60 kB bulk samples, as a saturated Wi-Fi link to a camera viewer does) drops
    its own copies, and nothing else. The healthy subscriber keeps getting every odom, fresh
    (its stamp within 2 s of its arrival, on the simulator's wall clock) and on the truth, and
    localisation keeps answering its info query. Seen failing with BLOCK (PUBLISHER_OPTIONS
    flipped): the router's routing of localisation's link waits on the full one, odom stopped
    for ~10 s (until the router closed the stopped peer's link) and then arrived 10.0 s late."""
    with service_group(tmp_path) as group:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        group.start_router(endpoint)
        for name in ("encoder_bridge", "localisation"):
            group.start_service(name, "-e", endpoint)
        session = client(endpoint)
        try:
            group.wait_alive(session, "puzzlebot", ("encoder_bridge", "localisation"))
            rec = Recorder(session, "puzzlebot/**")
            peer = subprocess.Popen(
                [sys.executable, "-c", STALLED_PEER, endpoint],
                cwd=ROOT,
                stdout=subprocess.PIPE,
                text=True,
            )
            try:
                assert peer.stdout.readline().strip() == "subscribed"
                wait_routed(endpoint, "test/bulk")
                rec.wait("puzzlebot/odom", 50)
                peer.send_signal(signal.SIGSTOP)
                stop, sent = threading.Event(), [0]
                bulk = threading.Thread(
                    target=flood_dropping, args=(session, stop, sent), daemon=True
                )
                bulk.start()
                try:
                    # 600 x 60 kB = 36 MB towards a stopped reader: far beyond the router's
                    # queue and both sockets' buffers, so its link is full from here on
                    wait_for(lambda: sent[0] >= 600, 60, "36 MB of bulk samples sent")
                    start = len(rec.get("puzzlebot/odom"))
                    answered = node_info(session, "puzzlebot", "localisation")
                    fresh = rec.wait("puzzlebot/odom", start + 200, timeout=30)[start:]
                finally:
                    stop.set()
                    bulk.join(10)
            finally:
                peer.kill()
                peer.wait(10)
            assert answered["service"] == "localisation"
            wall = time.time() - time.monotonic()  # arrivals are monotonic, stamps wall clock
            stamps = [seconds(data) for _, data, _ in fresh]
            lateness = [
                arrival + wall - t for (arrival, _, _), t in zip(fresh, stamps, strict=True)
            ]
            assert max(lateness) < 2.0, max(lateness)
            gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
            assert min(gaps) > 0 and max(gaps) < 0.5, max(gaps)  # every odom, in order
            truth = {str(d["header"]["stamp"]): d for _, d, _ in rec.get("puzzlebot/ground_truth")}
            paired = [(d, truth.get(str(d["header"]["stamp"]))) for _, d, _ in fresh]
            paired = [(o, g) for o, g in paired if g is not None]
            assert paired, "no odom with a ground truth at its stamp"
            assert max(math.dist(xy(o), xy(g)) for o, g in paired) < 0.05
        finally:
            session.close()


def seconds(data: dict) -> float:
    st = data["header"]["stamp"]
    return st["sec"] + st["nanosec"] * 1e-9


def xy(data: dict) -> tuple[float, float]:
    p = data["pose"]
    p = p.get("pose", p)["position"]
    return p["x"], p["y"]


def flood_dropping(session, stop: threading.Event, sent: list) -> None:
    """60 kB samples on test/bulk, published with DROP (this flood must not block the test)."""
    pub = session.declare_publisher("test/bulk", congestion_control=zenoh.CongestionControl.DROP)
    payload = b"x" * 60_000
    while not stop.is_set():
        pub.put(payload)
        sent[0] += 1
        time.sleep(0.002)


def test_each_robot_of_a_fleet_process_keeps_its_refusal_kinds():
    """An outside tester's: a fleet process of 40 robots sent nine kinds of bad sample each
    counted the later robots' as "other reasons" (the bound was per process). It is per robot
    served: each robot's nine are named, and one robot's flood of texts fills its own room
    only (with a pool shared by all, it took the others' too: an outside reviewer's)."""
    import odos.runtime.node as node_module

    listen = f"tcp/127.0.0.1:{free_port()}"
    node = Node("kinds", Settings(zenoh=ZenohParameters(listen=[listen], mode="peer")))
    node.namespaces = [f"m{i}" for i in range(40)]
    try:
        for ns in node.namespaces:
            for kind in range(9):
                node.reject(f"{ns}/wheels", f"kind k{kind}: a value")
        assert not [k for k in node.counters if k.endswith("other reasons")]
        assert len([k for k in node.counters if k.startswith("rejected m39/wheels: ")]) == 9
        extra = node_module.MAX_REFUSAL_KINDS - 9 + 5
        for i in range(extra):  # a stranger's texts on one robot: bounded for that robot,
            node.reject("m0/wheels", f"kind s{i}: a value")  # the others keep their room
        assert node.counters["rejected m0/wheels: other reasons"] == 5
        node.reject("m39/wheels", "kind new: a value")
        assert node.counters["rejected m39/wheels: kind new"] == 1
        # each robot's row says its own refusals, not the process's (a tester's: robot1
        # showed robot2's 3,989 in odos nodes)
        assert node.counters["rejected"] == 40 * 9 + extra + 1
        assert node.info("m0").counters["rejected"] == 9 + extra
        assert node.info("m39").counters["rejected"] == 10
        assert node.info("m7").counters["rejected"] == 9
        node.namespaces = [*node.namespaces, "m40"]  # refused nothing: no rejected, as a
        assert "rejected" not in node.info("m40").counters  # process that refused nothing
    finally:
        node.close()


def test_refusal_kinds_are_bounded_and_a_flooding_reason_keeps_its_limit(caplog):
    """A stranger's texts cannot grow a node's counters, info reply or log without bound: past
    MAX_REFUSAL_KINDS kinds every new one is counted as 'other reasons', and forgetting quiet
    reasons (more than 1,024 held) never lets a still-flooding one log at every message."""
    import odos.runtime.node as node_module

    listen = f"tcp/127.0.0.1:{free_port()}"
    node = Node("kinds", Settings(zenoh=ZenohParameters(listen=[listen], mode="peer")))
    try:
        words = [
            "".join("ghijklmnopqrstuvwxyz"[(i // 20**k) % 20] for k in range(3)) for i in range(400)
        ]
        with caplog.at_level("WARNING", logger="odos.kinds"):
            for word in words:
                node.reject("robot/wheels", f"kind {word}: a value")
            for _ in range(100):  # the first kind again and again: held back by the limiter
                node.reject("robot/wheels", f"kind {words[0]}: a value")
        kinds = {k for k in node.counters if k.startswith("rejected robot/wheels: ")}
        assert len(kinds) == node_module.MAX_REFUSAL_KINDS + 1
        other = len(words) - node_module.MAX_REFUSAL_KINDS
        assert node.counters["rejected robot/wheels: other reasons"] == other
        assert node.counters["rejected"] == len(words) + 100
        lines = [r.getMessage() for r in caplog.records if "rejected input" in r.getMessage()]
        assert len(lines) == node_module.MAX_REFUSAL_KINDS + 1  # one each, one for the rest
        for i in range(1100):  # more than 1,024 limited reasons: the quiet ones are forgotten
            node.warn_limited(f"quiet {i}", "a warning")
        caplog.clear()
        with caplog.at_level("WARNING", logger="odos.kinds"):
            node.reject("robot/wheels", f"kind {words[0]}: a value")
        assert not caplog.records  # still within its interval: held back, not logged again
    finally:
        node.close()


def test_a_batched_copy_never_holds_up_the_other_subscriptions_of_its_process():
    """The attack's finding: encoder_bridge's batched copy of the robot's wheel topics held 32
    samples a key; at 1 kHz with a 50 ms period the channel filled, Zenoh's receive task waited
    for room and every other subscription of the process waited behind it (cmd_vel seconds
    late). A copy now holds Node.COPY_QUEUE samples: a burst of 200 waits in its channel (no
    drain for 5 s here) while a command put after it is handled at once (with 32 it waited)."""
    listen = f"tcp/127.0.0.1:{free_port()}"
    node = Node("copying", Settings(zenoh=ZenohParameters(listen=[listen], mode="peer")))
    sender = open_session(ZenohParameters(connect=[listen]), mode="client", listen=[])
    copied, commands = [], []
    try:
        node.batched_subscriber("test/copy", copied.append, 5.0, node.COPY_QUEUE)
        node.subscribe("test/cmd", WheelEncoders, lambda msg: commands.append(len(copied)))
        block = zenoh.CongestionControl.BLOCK
        copy = sender.declare_publisher("test/copy", congestion_control=block)
        cmd = sender.declare_publisher("test/cmd", congestion_control=block)
        wait_for(lambda: copy.matching_status.matching and cmd.matching_status.matching)
        for i in range(200):
            copy.put(i.to_bytes(4, "little"))
        cmd.put(Codec(WheelEncoders).encode(WheelEncoders()))
        wait_for(lambda: commands, timeout=15, what="the command")
        assert commands == [0]  # handled with all 200 still waiting for the first drain
        wait_for(lambda: len(copied) == 200, timeout=15, what="the copy")
        assert [int.from_bytes(s.payload.to_bytes(), "little") for s in copied] == list(range(200))
    finally:
        sender.close()
        node.close()


#: Put on PYTHONPATH, it starts a daemon thread in the process that puts on Zenoh without a
#: pause, so the thread is almost always inside a Zenoh call (the GIL released in Rust)
BUSY_THREAD_SITECUSTOMIZE = """
import json, os, threading

def _busy():
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([os.environ["ODOS_TEST_BUSY_ENDPOINT"]]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    publisher = session.declare_publisher("test/busy")
    while True:
        publisher.put(b"busy" * 16)

threading.Thread(target=_busy, name="busy", daemon=True).start()
"""


def test_a_process_ends_with_its_own_code_while_another_of_its_threads_is_inside_zenoh(
    router, tmp_path
):
    """CI: `odos up --secure` said "encoder_bridge ended with code -6 while stopping", and the
    service's log held "FATAL: exception not rethrown" after its "stopped" line. CPython ended a
    thread that took the GIL back inside a Zenoh call during the interpreter's teardown, and
    the unwinding through Rust aborted the process. Here a thread is put inside Zenoh calls on
    purpose (a sitecustomize) in each service and in an `odos` command: each ends with 0 (all
    of them aborted before, 5 of 5 runs), and its log says nothing of it."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BUSY_THREAD_SITECUSTOMIZE)
    env = {"PYTHONPATH": str(site), "ODOS_TEST_BUSY_ENDPOINT": router}
    session = client(router)
    received = []
    session.declare_subscriber("test/busy", lambda _sample: received.append(1))
    try:
        for name in ("router", "localisation", "encoder_bridge", "tf_tree", "joint_states"):
            ns = f"exit_{name}"
            # a second router joins the first (router.connect), as a robot's joins the unit's
            args = (
                ["-l", f"tcp/127.0.0.1:{free_port()}", "--router.connect", router]
                if name == "router"
                else ["-e", router]
            )
            # cold starts: a sitecustomize runs at a Python start, not in a fork of one
            with service_group(tmp_path / name, cold=True) as group:  # one that ends is no failure
                proc = group.start_service(name, "--ns", ns, *args, env=env)
                group.wait_alive(session, ns, [name])
                started = len(received)
                wait_for(lambda s=started: len(received) > s + 100, what=f"{name}'s busy thread")
                proc.send_signal(signal.SIGTERM)
                assert proc.wait(30) == 0, group.tail(proc)
                assert "FATAL" not in group.log(proc)
        started = len(received)
        nodes = odos_cli("nodes", "-e", router, env=env, cold=True)
        assert nodes.returncode == 0, nodes.stderr
        assert "FATAL" not in nodes.stderr
        assert len(received) > started  # its busy thread ran while the command did
    finally:
        session.close()


def test_a_stop_while_samples_flow_logs_no_handler_error(router, tmp_path):
    """An outside tester's: 3 of 28 `odos up` stops left localisation's log with "handler for
    puzzlebot/wheels failed ... zenoh.ZError: session closed" tracebacks and a "handler
    errors" count: a handler running on a Zenoh thread while close() undeclared its
    publishers. close() now waits for the running handler, and a later one sees the stop.
    Eight stops under a flood of wheel samples (2 of 10 had the traceback before)."""
    codec = Codec(WheelEncoders)
    stop, sent = threading.Event(), [0]

    def flood(publisher) -> None:
        while not stop.is_set():
            sent[0] += 1
            stamp = Time.from_sec(time.time())
            publisher.put(
                codec.encode(
                    WheelEncoders(header=Header(stamp=stamp), right_ticks=sent[0], left_ticks=0)
                )
            )
            time.sleep(0.0002)

    with client(router) as session, service_group(tmp_path) as group:
        session.declare_subscriber("puzzlebot/odom", lambda _sample: None)  # odom is put
        sender = threading.Thread(
            target=flood, args=(session.declare_publisher("puzzlebot/wheels"),)
        )
        sender.start()
        try:
            for _ in range(8):
                proc = group.start_service("localisation", "-e", router)
                wait_for(lambda p=proc: "localisation up" in group.log(p), 30, "its start")
                before = sent[0]
                wait_for(lambda b=before: sent[0] > b + 500, what="samples while it runs")
                proc.send_signal(signal.SIGTERM)
                assert proc.wait(30) == 0
                log = group.log(proc)
                assert "Traceback" not in log and "handler errors" not in log, log[-2000:]
        finally:
            stop.set()
            sender.join()
