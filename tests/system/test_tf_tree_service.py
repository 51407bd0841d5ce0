"""tf_tree as robot_state_publisher, its lookup queryable, and the tf / nodes CLI (issue 4)."""

import time

import msgspec
import pytest
from conftest import SIM_RATE_HZ, odos_cli, wait_for

IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)


def odos(endpoint, *args):
    return odos_cli(*args, "-e", endpoint)


@pytest.mark.zenoh
@pytest.mark.timeout(90)
def test_lookup_queryable_answers_transforms_and_named_errors(pipeline):
    _, session, _ = pipeline

    def ask(params):
        replies = list(session.get(f"puzzlebot/tf/lookup?{params}", timeout=5))
        assert len(replies) == 1
        return replies[0]

    # the services are alive before tf_tree has its first joint state: wait for the data
    deadline = time.monotonic() + 15.0
    while (
        ok := ask("target=map&source=wheel_left_link")
    ).ok is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert ok.ok is not None, ok.err.payload.to_string()
    assert str(ok.ok.encoding) == "application/msgpack;geometry_msgs/msg/TransformStamped"
    ts = msgspec.msgpack.decode(ok.ok.payload.to_bytes())
    assert ts["header"]["frame_id"] == "map" and ts["child_frame_id"] == "wheel_left_link"
    assert ts["transform"]["translation"]["z"] == pytest.approx(0.0475)
    static = msgspec.msgpack.decode(
        ask("target=base_link;source=caster_link;time=5").ok.payload.to_bytes()
    )
    assert static["transform"]["translation"]["x"] == pytest.approx(-0.095)
    err = ask("target=map&source=nowhere").err.payload.to_string()
    assert err.startswith("LookupException:") and "nowhere" in err
    err = ask("target=map&source=base_footprint&time=1").err.payload.to_string()
    assert err.startswith("ExtrapolationException:") and "past" in err
    err = ask("target=map&source=base_footprint&time=9999999999").err.payload.to_string()
    assert err.startswith("ExtrapolationException:") and "future" in err
    err = ask("target=map").err.payload.to_string()
    assert "needs source" in err


@pytest.mark.zenoh
@pytest.mark.timeout(120)
def test_tf_and_nodes_commands(pipeline, tmp_path):
    endpoint, _, _ = pipeline
    echo = odos(endpoint, "tf", "echo", "map", "base_link", "--count", "2", "--rate", "5")
    assert echo.returncode == 0, echo.stderr
    assert echo.stdout.count("- Translation:") == 2
    assert "- Rotation: in RPY (degree)" in echo.stdout
    z = float(echo.stdout.split("- Translation: [")[1].split("]")[0].split(",")[2])
    assert z == pytest.approx(0.05, abs=1e-3)
    png, dot = tmp_path / "frames.png", tmp_path / "frames.dot"
    tr = odos(endpoint, "tf", "tree", "--listen-time", "1", "--png", str(png), "--dot", str(dot))
    assert tr.returncode == 0, tr.stderr
    rows = {line.split()[0]: line.split() for line in tr.stdout.splitlines()[1:]}
    assert rows["base_footprint"][1] == "odom" and rows["base_footprint"][2] == "dynamic"
    assert SIM_RATE_HZ / 2 < float(rows["base_footprint"][3]) < SIM_RATE_HZ * 1.5
    assert rows["camera_link_optical"][1:3] == ["camera_link", "static"]
    assert png.stat().st_size > 5000 and '"odom" -> "base_footprint"' in dot.read_text()
    chk = odos(endpoint, "tf", "check", "--listen-time", "1")
    assert chk.returncode == 0 and "REP-105 check: ok" in chk.stdout
    bad = odos(endpoint, "tf", "echo", "map", "nowhere", "--count", "1", "--timeout", "2")
    assert bad.returncode == 2 and "LookupException" in bad.stderr
    assert bad.stderr.startswith("Waiting for transform map -> nowhere: LookupException")
    lookup = odos(endpoint, "tf", "lookup", "odom", "base_footprint")
    assert lookup.returncode == 0 and lookup.stdout.endswith("]\n")  # the line ends
    nodes = odos(endpoint, "nodes")
    assert nodes.returncode == 0
    header, *lines = nodes.stdout.splitlines()
    columns = ["NAMESPACE", "SERVICE", "INSTANCE", "HOST", "PID", "VERSION", "UPTIME", "COUNTERS"]
    assert header.split() == columns
    for line in lines:  # each column starts under its heading (PID and UPTIME are right-aligned)
        assert line[: len("puzzlebot")] == "puzzlebot"
        assert line[header.index("SERVICE") - 1] == " " and line[header.index("SERVICE")] != " "
        assert line[header.index("HOST")] != " " and line[header.index("VERSION")] != " "
        assert line[header.index("INSTANCE") : header.index("HOST")].strip().isalnum()
        assert line[header.index("PID") + 2] != " " and line[header.index("PID") + 3] == " "
    services = {line.split()[1] for line in lines}
    assert services == {"router", "encoder_bridge", "localisation", "tf_tree", "joint_states"}
    probe = odos(endpoint, "probe", "tf_tree")
    assert probe.returncode == 0 and "alive" in probe.stdout
    assert odos(endpoint, "probe", "nonexistent", "--timeout", "0.5").returncode == 1


@pytest.mark.zenoh
@pytest.mark.timeout(90)
def test_one_replayed_odom_or_a_bad_quaternion_never_wipes_or_floods(pipeline):
    """Issue 19, point 6: one old odom replayed is refused by the time policy (tf2 clears on a
    jump of its own clock, not on a message): lookups into the recent past still answer. 50
    odoms with a quaternion that is not unit are refused under one reason, counted, logged once
    (no traceback per message)."""
    import zenoh
    from conftest import node_info

    from schemas import Codec, Header, Odometry, Pose, PoseWithCovariance, Quaternion, Time

    _, session, group = pipeline
    codec = Codec(Odometry)

    def lookup(t: float = 0.0):
        (reply,) = list(
            session.get(
                f"puzzlebot/tf/lookup?target=odom;source=base_footprint;time={t}", timeout=5
            )
        )
        return reply

    deadline = time.monotonic() + 15.0
    while (ok := lookup()).ok is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert ok.ok is not None, ok.err.payload.to_string()

    def newest() -> float:
        stamp = msgspec.msgpack.decode(lookup().ok.payload.to_bytes())["header"]["stamp"]
        return stamp["sec"] + stamp["nanosec"] / 1e9

    first = newest()
    # half a second back, in the cache (run alone, the module's pipeline has just started)
    past = wait_for(lambda: (n := newest()) > first + 0.6 and n, what="0.6 s of odom") - 0.5

    def odom(stamp: Time, q: Quaternion) -> bytes:
        return codec.encode(
            Odometry(
                header=Header(stamp=stamp, frame_id="odom"),
                child_frame_id="base_footprint",
                pose=PoseWithCovariance(pose=Pose(orientation=q)),
            )
        )

    enc = zenoh.Encoding(codec.encoding)
    session.put("puzzlebot/odom", odom(Time(sec=1), Quaternion(w=1.0)), encoding=enc)
    for k in range(50):
        session.put("puzzlebot/odom", odom(Time.now(), Quaternion(w=2.0 + k * 0.01)), encoding=enc)

    def counters():
        return node_info(session, "puzzlebot", "tf_tree")["counters"]

    deadline = time.monotonic() + 15.0
    while (
        counters().get("rejected puzzlebot/odom: quaternion not normalised", 0) < 50
        and time.monotonic() < deadline
    ):
        time.sleep(0.1)
    c = counters()
    assert c.get("rejected puzzlebot/odom: quaternion not normalised") == 50, c
    assert sum(v for k, v in c.items() if k.startswith("rejected puzzlebot/odom: odom")) >= 1, c
    back = lookup(past)  # the recent past is still there: nothing was cleared
    assert back.ok is not None, back.err.payload.to_string()
    log = group.log(next(p for n, p in group.procs if n == "tf_tree"))
    assert "Traceback" not in log
    assert log.count("quaternion not normalised") == 1


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_nodes_shows_the_uptime_of_a_service_whose_wall_clock_is_years_off(tmp_path):
    """A robot without NTP: its wall clock three years ahead. `odos nodes` showed its uptime as
    the unit's clock less the service's start on its own (-94607983 s, an outside tester's);
    the service now says how long it has run on its monotonic clock."""
    from conftest import ROOT, client, service_group, start_router, wait_alive

    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(
        "import time\n_real = time.time\ntime.time = lambda: _real() + 3 * 365 * 86400\n"
    )
    with service_group(tmp_path / "logs") as group:
        endpoint = start_router(group)
        group.start_service("localisation", "-e", endpoint, env={"PYTHONPATH": f"{shim}:{ROOT}"})
        with client(endpoint) as session:
            wait_alive(group, session, "puzzlebot", ["localisation"])
        out = odos(endpoint, "nodes")
    assert out.returncode == 0, out.stderr
    header, *lines = out.stdout.splitlines()
    (row,) = [line for line in lines if " localisation " in line]
    uptime = row[header.index("VERSION") : header.index("COUNTERS")].split()[1]
    assert uptime.endswith("s") and 0 <= float(uptime[:-1]) < 60, row


@pytest.mark.timeout(60)
def test_a_listener_started_before_tf_tree_gets_its_statics(router, tmp_path):
    """tf_tree puts its statics once at its start, and a publisher puts nothing while its
    session knows no subscriber: a listener already running (RViz through the bridge, `odos tf
    echo`) when tf_tree started or restarted never had a map frame ("map" passed to
    lookupTransform does not exist, for 30 s, in CI). A latched output is put again whenever a
    subscriber comes to match, as a transient-local publisher serves late joiners."""
    from conftest import Recorder, client, service_group, wait_alive

    with client(router) as session:
        seen = Recorder(session, "puzzlebot/tf_static")  # subscribes only: no query
        for start in range(2):  # started, then restarted
            with service_group(tmp_path / str(start)) as group:  # stopped at the block's end
                group.start_service("tf_tree", "-e", router)
                wait_alive(group, session, "puzzlebot", ["tf_tree"])
                got = seen.wait("puzzlebot/tf_static", start + 1)
            frames = {t["header"]["frame_id"] for t in got[-1][1]["transforms"]}
            assert "map" in frames, frames
        seen.close()
