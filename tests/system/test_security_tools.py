"""Every read-only tool sees in secure mode (as monitor) what it sees in plain mode (issue 20):
the same stack twice, one plain, one secured with `odos certs`, and each tool's output compared
value by value. operator also drives and sets the pose; monitor's attempts have no effect, seen
from another session, and `topic pub` says so."""

from __future__ import annotations

import asyncio
import json
import math
import re
import subprocess
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor

import pytest
from conftest import (
    SERVICES,
    SIM_RATE_HZ,
    Recorder,
    free_port,
    node_info,
    odos_cli,
    odos_popen,
    service_group,
    wait_counters,
)

from odos.security import make_certs

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(240)]


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    certs = tmp_path_factory.mktemp("certs")
    make_certs(certs)
    with service_group(tmp_path_factory.mktemp("logs")) as group:
        endpoint = f"tls/127.0.0.1:{free_port()}"
        group.start_router(endpoint, "--secure", str(certs))
        for name in SERVICES:
            group.start_service(name, "-e", endpoint, "--secure", str(certs))
        monitor = odos_session(certs, "monitor", endpoint)
        group.wait_alive(monitor, "puzzlebot", SERVICES)
        yield certs, endpoint, monitor
        monitor.close()


def odos_session(certs, identity, endpoint):
    from odos.config import ZenohParameters
    from odos.runtime import open_session

    return open_session(
        ZenohParameters(config=str(certs / f"{identity}.json5"), connect=[endpoint]),
        mode="client",
        listen=[],
    )


@pytest.fixture(scope="module")
def modes(pipeline, secured):
    """(plain args, secure-as-monitor args) for a CLI command."""
    certs, endpoint, _ = secured
    return ["-e", pipeline[0]], ["-e", endpoint, "--secure", str(certs), "--as", "monitor"]


def both(modes, *args, timeout=60):
    """The same command in plain and in secure mode, run side by side."""
    with ThreadPoolExecutor(2) as pool:
        runs = [pool.submit(odos_cli, *args, *m, timeout=timeout) for m in modes]
        plain, secure = (r.result() for r in runs)
    assert plain.returncode == 0, plain.stderr
    assert secure.returncode == 0, secure.stderr
    return plain.stdout, secure.stdout


def table(text: str) -> dict[str, list[str]]:
    return {line.split()[0]: line.split()[1:] for line in text.splitlines()[1:] if line.strip()}


def test_nodes_with_their_info(modes):
    plain, secure = both(modes, "nodes")
    for out in (plain, secure):
        assert "(no info reply)" not in out
    rows = []
    for out in (plain, secure):
        header, *lines = out.splitlines()
        names = header.split()
        rows.append(
            {
                dict(zip(names, line.split(), strict=False))["SERVICE"]: line.split()
                for line in lines
            }
        )
        version = names.index("VERSION")
    assert set(rows[0]) == set(rows[1]) == {*SERVICES, "router"}
    for service in SERVICES:  # the same version, and counters present in both
        assert rows[0][service][version] == rows[1][service][version], service
        assert len(rows[1][service]) > len(names) - 1, (service, rows[1][service])


def test_param_list_and_get(modes):
    plain, secure = both(modes, "param", "list", "localisation")
    # the same parameters and values, except how each one connects
    strip = lambda text: {  # noqa: E731
        line for line in text.splitlines() if not line.lstrip().startswith(("zenoh.", "connect"))
    }
    assert strip(plain) == strip(secure) and len(strip(plain)) > 20
    plain, secure = both(modes, "param", "get", "localisation", "kinematics.wheel_radius")
    assert plain == secure == "0.05\n"


def test_topic_list_with_wildcards(modes):
    plain, secure = both(modes, "topic", "list", "--listen-time", "1.5")
    p, s = table(plain), table(secure)
    assert set(p) == set(s)
    assert {
        "/puzzlebot/tf",
        "/puzzlebot/tf_static",
        "/puzzlebot/ground_truth",
        "/puzzlebot/imu",
    } <= set(s)
    for key in p:  # type and roles the same; a rate in both where plain has one
        assert (p[key][0], p[key][2:]) == (s[key][0], s[key][2:]), key
        if float(p[key][1]) > SIM_RATE_HZ / 2:  # a stream at the simulator's rate
            assert float(s[key][1]) > SIM_RATE_HZ / 2, (key, s[key])


def test_topic_echo_a_wildcard_misses_nothing(modes):
    plain, secure = both(modes, "topic", "echo", "puzzlebot/*", "--count", "300")
    seen = [{k.lstrip("/") for k in re.findall(r"^# (\S+) ", out, re.M)} for out in (plain, secure)]
    assert seen[0] == seen[1]
    assert {
        "puzzlebot/tf",
        "puzzlebot/tf_static",
        "puzzlebot/ground_truth",
        "puzzlebot/imu",
    } <= seen[1]


def test_topic_info_and_hz(modes):
    plain, secure = both(modes, "topic", "info", "puzzlebot/odom")
    assert plain == secure and "Publisher count: 1 (localisation)" in secure
    plain, secure = both(modes, "topic", "hz", "puzzlebot/tf", "--count", "2")
    rates = [float(re.findall(r"average rate: (\S+)", out)[-1]) for out in (plain, secure)]
    assert rates[0] > SIM_RATE_HZ / 2 and rates[1] == pytest.approx(rates[0], rel=0.2), rates


def test_record_gets_every_topic(modes, tmp_path):
    bags = []
    for i, m in enumerate(modes):
        out = tmp_path / f"bag{i}"
        proc = odos_cli("record", str(out), "--duration", "2", *m)
        assert proc.returncode == 0, proc.stderr
        info = odos_cli("bag", "info", str(out))
        assert info.returncode == 0, info.stderr
        bags.append({t for t in re.findall(r"Topic: (\S+)", info.stdout)})
    assert bags[0] == bags[1]
    assert {"/puzzlebot/tf_static", "/puzzlebot/tf", "/puzzlebot/ground_truth"} <= bags[1]


def test_tf_commands(modes):
    plain, secure = both(modes, "tf", "echo", "map", "base_link", "--count", "2", "--rate", "5")
    z = [
        float(out.split("- Translation: [")[1].split("]")[0].split(",")[2])
        for out in (plain, secure)
    ]
    assert z[0] == pytest.approx(0.05, abs=1e-3) and z[1] == pytest.approx(z[0], abs=1e-9)
    plain, secure = both(modes, "tf", "tree", "--listen-time", "1")
    p, s = table(plain), table(secure)
    assert {f: r[:2] for f, r in p.items()} == {f: r[:2] for f, r in s.items()} and len(s) > 5
    plain, secure = both(modes, "tf", "check", "--listen-time", "1")
    assert "REP-105 check: ok" in plain and "REP-105 check: ok" in secure
    plain, secure = both(modes, "tf", "lookup", "base_footprint", "camera_link")
    assert plain == secure


def test_view_serves_the_same_channels(modes):
    websockets = pytest.importorskip("websockets")
    seen, offers, answers = [], [], []
    for m in modes:
        port = free_port()
        http = f"127.0.0.1:{free_port()}"
        view = odos_popen(
            "view",
            "--port",
            str(port),
            "--http",
            http,
            "--duration",
            "30",
            *m,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert "Foxglove WebSocket server" in view.stdout.readline()

            async def channels(port=port):
                async with websockets.connect(
                    f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"]
                ) as ws:
                    found = {}
                    while len(found) < 7:
                        m = json.loads(await asyncio.wait_for(ws.recv(), 10))
                        found.update({c["topic"]: c["schemaName"] for c in m.get("channels", [])})
                    return found

            seen.append(asyncio.run(channels()))
            page = view.stdout.readline().split("page on", 1)[1].strip()
            with urllib.request.urlopen(page + "api/config", timeout=10) as r:
                offers.append(json.loads(r.read())["may_set_pose"])
            if offers[-1]:  # plain: set_pose would move the module's robot
                continue
            refused = urllib.request.Request(
                page + "api/set_pose",
                data=b'{"x": 7, "y": 7, "yaw": 0}',
                headers={"Content-Type": "application/json"},
            )
            try:
                urllib.request.urlopen(refused, timeout=10).close()
                answers.append(200)
            except urllib.error.HTTPError as exc:
                answers.append(exc.code)
        finally:
            view.terminate()
            view.communicate(timeout=10)
    assert seen[0] == seen[1] and "/puzzlebot/ground_truth" in seen[1]
    # the page offers set_pose on the plain router, not to the monitor identity, which it refuses
    assert offers == [True, False] and answers == [403]


def test_operator_sets_the_pose_and_drives_monitor_cannot(secured):
    certs, endpoint, monitor = secured
    secure = ["-e", endpoint, "--secure", str(certs)]
    odom = Recorder(monitor, "puzzlebot/odom")
    try:
        # monitor: set_pose has no effect, and topic pub says nobody took it and who may
        denied = odos_cli("set-pose", "7", "7", "0", *secure, "--as", "monitor")
        assert denied.returncode != 0
        before = node_info(monitor, "puzzlebot", "encoder_bridge")["counters"]
        pub = odos_cli(
            "topic", "pub", "puzzlebot/cmd_vel", "geometry_msgs/msg/Twist",
            "{angular: {z: 1.5}}", "-t", "5", "--wait-timeout", "2", *secure, "--as", "monitor",
        )  # fmt: skip
        assert pub.returncode == 2 and "--as operator" in pub.stderr, pub.stderr
        assert "published" not in pub.stdout
        after = node_info(monitor, "puzzlebot", "encoder_bridge")["counters"]
        assert after.get("received puzzlebot/cmd_vel", 0) == before.get(
            "received puzzlebot/cmd_vel", 0
        )
        n = len(odom.get("puzzlebot/odom"))
        recent = odom.wait("puzzlebot/odom", n + 20)[n:]
        assert all(
            math.hypot(
                o["pose"]["pose"]["position"]["x"] - 7, o["pose"]["pose"]["position"]["y"] - 7
            )
            > 1
            for _, o, _ in recent
        )
        # operator: both take effect
        ok = odos_cli("set-pose", "3", "-1", "0", *secure, "--as", "operator")
        assert ok.returncode == 0, ok.stderr
        n = len(odom.get("puzzlebot/odom"))
        first = odom.wait("puzzlebot/odom", n + 1)[n][1]["pose"]["pose"]["position"]
        assert math.hypot(first["x"] - 3, first["y"] + 1) < 0.3  # it drives on meanwhile
        received = node_info(monitor, "puzzlebot", "encoder_bridge")["counters"].get(
            "received puzzlebot/cmd_vel", 0
        )
        # 2 s of commands: a simulator thread starved past cmd_vel_timeout (0.5 s) by a loaded
        # machine still drives on one of them (20 in 0.4 s once left no turn in the odom)
        pub = odos_cli(
            "topic", "pub", "puzzlebot/cmd_vel", "geometry_msgs/msg/Twist",
            "{angular: {z: 1.5}}", "-t", "40", "-r", "20", *secure, "--as", "operator",
        )  # fmt: skip
        assert pub.returncode == 0, pub.stderr
        assert "published 40" in pub.stdout
        wait_counters(
            monitor, "puzzlebot", "encoder_bridge",
            lambda c: c.get("received puzzlebot/cmd_vel", 0) == received + 40,
        )  # fmt: skip
        n = len(odom.get("puzzlebot/odom"))
        turns = [
            o["twist"]["twist"]["angular"]["z"] for _, o, _ in odom.wait("puzzlebot/odom", n + 30)
        ]
        assert any(z == pytest.approx(1.5, abs=0.05) for z in turns), turns[-5:]
    finally:
        odom.close()


def test_topic_pub_without_a_subscriber_says_so(pipeline):
    proc = odos_cli(
        "topic", "pub", "nobody/listens", "geometry_msgs/msg/Twist", "{}", "--once",
        "--wait-timeout", "0.5", "-e", pipeline[0],
    )  # fmt: skip
    assert proc.returncode == 2
    assert "no subscriber matched nobody/listens within 0.5 s: nothing published" in proc.stderr
    assert "--as operator" not in proc.stderr
