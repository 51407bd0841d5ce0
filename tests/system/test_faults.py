"""Faults survived under `odos up` (issue 12): kill -9 of any service or of the router, and the
service is back, publishing, with the pose continuous (a restarted localisation continues from
its state; a restarted encoder_bridge is a new source, never motion)."""

from __future__ import annotations

import contextlib
import math
import signal
import subprocess
import time

import psutil
import pytest
from conftest import Recorder, client, free_port, odos_popen, process_gone, up_child, wait_for

from schemas import SERVICE_NAMES

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(150)]


def child(log_dir, service: str) -> psutil.Process:
    return up_child(log_dir, service)


def first_after(rec: Recorder, key: str, t: float, timeout: float = 15.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        later = [s for s in rec.get(key) if s[0] > t]
        if later:
            return later[0]
        time.sleep(0.02)
    raise TimeoutError(f"nothing on {key} after the kill")


def pose(sample) -> tuple[float, float, float]:
    p = sample[1]["pose"]
    p = p.get("pose", p)
    q = p["orientation"]
    return p["position"]["x"], p["position"]["y"], 2 * math.atan2(q["z"], q["w"])


def error_to_truth(rec: Recorder, odom_sample) -> float:
    """Distance between an odom pose and the simulator's true pose at the same stamp."""
    stamp = odom_sample[1]["header"]["stamp"]
    for s in rec.get("puzzlebot/ground_truth"):
        if s[1]["header"]["stamp"] == stamp:
            (x, y, _), (gx, gy, _) = pose(odom_sample), pose(s)
            return math.hypot(x - gx, y - gy)
    raise LookupError("no ground truth at that stamp")


def _up(log_dir):
    port = free_port()
    proc = odos_popen(
        "up",
        "-l",
        f"tcp/127.0.0.1:{port}",
        "--log-dir",
        str(log_dir),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = ""
    deadline = time.monotonic() + 40
    while not line.startswith("x ") and time.monotonic() < deadline and proc.poll() is None:
        line = proc.stdout.readline()
    assert line.startswith("x "), proc.stderr.read() if proc.poll() is not None else line
    return proc, f"tcp/127.0.0.1:{port}", log_dir


def _down(proc) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.fixture
def up(tmp_path):
    started = _up(tmp_path / "logs")
    yield started
    _down(started[0])


@pytest.fixture(scope="module")
def shared_up(tmp_path_factory):
    """One odos up for the kill-one-service tests: each kills another service (its respawn
    count is its own), and odos up must keep running through all of them."""
    started = _up(tmp_path_factory.mktemp("shared") / "logs")
    yield started
    _down(started[0])


@pytest.mark.parametrize("service", ["localisation", "tf_tree", "joint_states"])
def test_a_killed_service_is_restarted_and_publishes_again(shared_up, service):
    """How soon it is back is a figure of `python -m bench.faults` (tests never assert on wall
    time); here: a new process publishes again, and localisation continues from its state."""
    proc, endpoint, log_dir = shared_up
    key = {
        "localisation": "puzzlebot/odom",
        "tf_tree": "puzzlebot/tf",
        "joint_states": "puzzlebot/joint_states",
    }[service]
    with client(endpoint) as session:
        rec = Recorder(session, "puzzlebot/**")
        rec.wait("puzzlebot/ground_truth", 100)
        before = rec.get("puzzlebot/odom")[-1]
        victim = child(log_dir, service)
        t_kill = time.monotonic()
        victim.send_signal(signal.SIGKILL)
        victim.wait(5)
        first_after(rec, key, t_kill + 0.05)  # published by the new process
        assert child(log_dir, service).pid != victim.pid
        if service == "localisation":
            # it continued from its state, bridging the outage from the ticks: the pose is as
            # close to the truth as before the kill, not back at the origin
            odom_back = first_after(rec, "puzzlebot/odom", t_kill + 0.05)
            # an outage longer than max_gap is bridged by one arc (the path's shape over it is
            # unknown: a corner of the square in it is up to 0.73 of its length off) and the pose
            # says so, its position variance L^2/4 an axis; a short one is bridged exactly
            cov = odom_back[1]["pose"]["covariance"]
            bridged = 2 * math.sqrt(max(cov[0], cov[7]))  # 2 sigma: L, the length rolled
            assert error_to_truth(rec, odom_back) < 0.05 + bridged, (bridged, cov[0], cov[7])
            assert error_to_truth(rec, before) < 0.05
        rec.close()
    assert proc.poll() is None  # odos up keeps running


def test_a_killed_encoder_bridge_is_a_new_source_not_motion(up):
    proc, endpoint, log_dir = up
    with client(endpoint) as session:
        rec = Recorder(session, "puzzlebot/odom")
        rec.wait("puzzlebot/odom", 100)
        victim = child(log_dir, "encoder_bridge")
        t_kill = time.monotonic()
        victim.send_signal(signal.SIGKILL)
        victim.wait(5)
        last = rec.get("puzzlebot/odom")[-1]
        back = first_after(rec, "puzzlebot/odom", t_kill + 0.3)
        assert child(log_dir, "encoder_bridge").pid != victim.pid
        (x0, y0, _), (x1, y1, _) = pose(last), pose(back)
        # the robot stood still while its bridge was down: no jump (its counters restarted)
        assert math.hypot(x1 - x0, y1 - y0) < 0.05
        rec.close()
    assert proc.poll() is None


def test_a_killed_router_is_restarted_and_odom_flows_again(up):
    proc, endpoint, log_dir = up
    router = child(log_dir, "router")
    with client(endpoint) as session:
        rec = Recorder(session, "puzzlebot/odom")
        rec.wait("puzzlebot/odom", 50)
        t_kill = time.monotonic()
        router.send_signal(signal.SIGKILL)
        router.wait(5)
        first_after(rec, "puzzlebot/odom", t_kill + 0.05, timeout=20)
        assert child(log_dir, "router").pid != router.pid
        rec.close()
    assert proc.poll() is None


def test_a_killed_fork_server_takes_its_services_down_and_up_starts_each_again(up):
    """odos up forks its services from one interpreter that imported odos once
    (odos.runtime.forkserver); ps shows each with its own command line. Killed, the server's
    children get SIGTERM (they save their state and leave) and odos up starts each again, as
    any process killed from outside: odom flows again, from new processes, without a jump."""
    proc, endpoint, log_dir = up
    services = {name: child(log_dir, name) for name in ("router", *SERVICE_NAMES)}
    parents = {p.ppid() for p in services.values()}
    assert len(parents) == 1 and proc.pid not in parents, parents  # forked, by one server
    server = psutil.Process(parents.pop())
    assert server.ppid() == proc.pid
    assert "odos.runtime.forkserver" in " ".join(server.cmdline())
    with client(endpoint) as session:
        rec = Recorder(session, "puzzlebot/**")
        rec.wait("puzzlebot/odom", 50)
        t_kill = time.monotonic()
        server.kill()
        server.wait(5)
        for p in services.values():
            p.wait(15)  # each went with its parent
        # the last odom before the kill (a restarted localisation may have published already)
        last = [s for s in rec.get("puzzlebot/odom") if s[0] <= t_kill][-1]
        back = first_after(rec, "puzzlebot/odom", t_kill + 0.3, timeout=40)
        for name, old in services.items():
            assert child(log_dir, name).pid != old.pid, name
        # the pose kept: the new localisation continues from the old one's last, and adds
        # only what the new simulator drove from its own origin (its truth restarts there;
        # the first odom this client sees comes after its router is back: 0.5 s driven)
        stamp = back[1]["header"]["stamp"]

        def truth_at_stamp():
            same = [
                s for s in rec.get("puzzlebot/ground_truth") if s[1]["header"]["stamp"] == stamp
            ]
            return same[0] if same else None

        truth = wait_for(truth_at_stamp, 10, "the ground truth at the odom's stamp")
        (x0, y0, _), (x1, y1, _), (gx, gy, _) = pose(last), pose(back), pose(truth)
        assert math.hypot(x1 - x0 - gx, y1 - y0 - gy) < 0.05
        rec.close()
    assert proc.poll() is None


def test_a_stopped_fork_server_neither_hides_a_dead_service_nor_restarts_the_others(up):
    """A stopped fork server reaps nothing and answers nothing: odos up never learnt that a
    killed service had died (odom stopped for good); then, told, it took the server for hung,
    killed it and restarted every service with it (an outside tester's: 8.7 s without odom, the
    router and the bridge new). Now the dead one's end is read from its zombie and the restart
    resumes the server: localisation comes back forked, every other service is the same."""
    proc, endpoint, log_dir = up
    others = {name: child(log_dir, name) for name in ("router", *SERVICE_NAMES)}
    victim = others.pop("localisation")
    server = psutil.Process(victim.ppid())
    assert server.ppid() == proc.pid
    try:
        with client(endpoint) as session:
            rec = Recorder(session, "puzzlebot/odom")
            rec.wait("puzzlebot/odom", 50)
            server.suspend()
            t_kill = time.monotonic()
            victim.send_signal(signal.SIGKILL)
            first_after(rec, "puzzlebot/odom", t_kill + 0.3, timeout=60)
            again = child(log_dir, "localisation")
            assert again.pid != victim.pid and again.ppid() == server.pid  # forked
            assert {n: child(log_dir, n).pid for n in others} == {
                n: p.pid for n, p in others.items()
            }
            assert server.status() != psutil.STATUS_STOPPED
            rec.close()
    finally:
        with contextlib.suppress(psutil.NoSuchProcess):
            server.resume()
    assert proc.poll() is None


def test_odos_up_killed_beside_a_stopped_fork_server_leaves_nothing_behind(up):
    """A stopped fork server never sees odos up's socket close, and its children's parent death
    signal is the server's: a kill -9 of odos up left the server, the router (holding its
    port) and every service running. The server's own parent death signal is SIGKILL now."""
    proc, endpoint, log_dir = up
    services = [child(log_dir, name) for name in ("router", *SERVICE_NAMES)]
    server = psutil.Process(services[0].ppid())
    server.suspend()
    proc.kill()
    proc.wait(10)

    deadline = time.monotonic() + 20
    while not all(process_gone(p) for p in (server, *services)) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = [p.pid for p in (server, *services) if not process_gone(p)]
    for p in (server, *services):
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()  # never leave them to the next test
    assert left == []
