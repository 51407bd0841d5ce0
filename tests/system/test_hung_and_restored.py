"""Hung is noticed, and a restored state continues only what it knows (issue 19, points 2 and
5), under `odos up`, against the simulator's ground truth:

- a service or the router stopped with SIGSTOP is seen by `odos up` (its own health file stops
  being rewritten), said in one line, killed and restarted; the pose stays on the truth;
- the router killed again and again is started again every time;
- localisation and encoder_bridge killed together (and `odos up` with them), then `odos up`
  again on the same --log-dir: the pose is kept, and the new bridge's first sample is the
  reference, so the pose does not jump.
"""

from __future__ import annotations

import math
import signal
import subprocess
import threading
import time

import psutil
import pytest
from conftest import Recorder, client, free_port, odos_popen, up_child, wait_for

from odos.odometry.state import read_state_file

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(400)]


class Up:
    """`odos up` in the background, its stderr lines collected as they come."""

    def __init__(self, log_dir, port: int | None = None):
        self.endpoint = f"tcp/127.0.0.1:{port or free_port()}"
        self.log_dir = log_dir
        self.proc = odos_popen(
            "up",
            "-l",
            self.endpoint,
            "--log-dir",
            str(log_dir),
            "--startup-timeout",
            "120",
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.errors: list[str] = []
        threading.Thread(target=self._read_errors, daemon=True).start()
        line = ""
        while not line.startswith("x ") and self.proc.poll() is None:
            line = self.proc.stdout.readline()
        assert line.startswith("x "), "\n".join(self.errors)
        threading.Thread(target=self._drain, daemon=True).start()

    def _read_errors(self) -> None:
        for line in self.proc.stderr:
            self.errors.append(line.rstrip())

    def _drain(self) -> None:
        for _ in self.proc.stdout:
            pass

    def said(self, text: str, timeout: float = 90.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.errors:
                if text in line:
                    return line
            time.sleep(0.05)
        raise TimeoutError(f"odos up never said {text!r}: {self.errors}")

    def child(self, service: str) -> psutil.Process:
        """The running process of ``service``, waited for: a restarted router is found once it
        listens, which can be a moment after odos up says "restarted" (its spare was told to go)."""

        def found():
            try:
                return up_child(self.log_dir, service)
            except LookupError:
                return None

        return wait_for(found, timeout=15, what=f"a running {service}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def pose(sample) -> tuple[float, float, float]:
    p = sample[1]["pose"]
    p = p.get("pose", p)
    q = p["orientation"]
    return p["position"]["x"], p["position"]["y"], 2 * math.atan2(q["z"], q["w"])


def stamp(sample) -> str:
    return str(sample[1]["header"]["stamp"])


def error_to_truth(rec: Recorder, n: int = 50) -> float:
    """The largest distance of the last ``n`` odom poses to the truth at the same stamps."""
    truth = {stamp(s): s for s in rec.get("puzzlebot/ground_truth")}
    pairs = [(s, truth[stamp(s)]) for s in rec.get("puzzlebot/odom")[-n:] if stamp(s) in truth]
    assert pairs, "no odom with a ground truth at its stamp"
    return max(math.dist(pose(o)[:2], pose(g)[:2]) for o, g in pairs)


#: encoder_bridge.linear_speed: the simulated robot drives its square at most this fast, m/s
SQUARE_SPEED = 0.2


def seconds(sample) -> float:
    st = sample[1]["header"]["stamp"]
    return st["sec"] + st["nanosec"] * 1e-9


def more(rec: Recorder, key: str, n: int, timeout: float = 90.0) -> None:
    rec.wait(key, len(rec.get(key)) + n, timeout=timeout)


@pytest.mark.parametrize("victim", ["localisation", "router"])
def test_a_stopped_process_is_noticed_killed_restarted_and_the_pose_stays_true(tmp_path, victim):
    up = Up(tmp_path / "logs")
    try:
        with client(up.endpoint) as session:
            rec = Recorder(session, "puzzlebot/**")
            more(rec, "puzzlebot/ground_truth", 100)
            stopped = up.child(victim)
            t_stop = rec.get("puzzlebot/odom")[-1][0]
            stopped.send_signal(signal.SIGSTOP)
            line = up.said(f"odos up: {victim} stopped answering")
            assert "restarting" in line
            stopped.wait(30)  # killed: not left stopped
            up.said(f"odos up: {victim} exited with code -9; restarted")
            assert up.child(victim).pid != stopped.pid
            back = rec.wait("puzzlebot/odom", len(rec.get("puzzlebot/odom")) + 1)[-1]
            last = [s for s in rec.get("puzzlebot/odom") if s[0] <= t_stop][-1]
            arc = SQUARE_SPEED * (seconds(back) - seconds(last))  # at most driven meanwhile
            more(rec, "puzzlebot/odom", 100)
            more(rec, "puzzlebot/ground_truth", 50)
            # the outage is bridged from the cumulative ticks as one arc: its distance is
            # exact, its shape assumed, so the pose is within 10 cm + that arc of the truth
            assert error_to_truth(rec) < 0.10 + arc, (error_to_truth(rec), arc)
            rec.close()
        assert up.proc.poll() is None
    finally:
        up.stop()


def test_a_short_stop_of_localisation_is_worked_off_sample_by_sample(tmp_path):
    """SIGSTOP for 2 s (under the watchdog's 4 s), then SIGCONT: the samples queued meanwhile
    arrive late and together. They were refused as off the stream's clock and the stall
    bridged as one arc (an outside tester's: 101 refused); each is now integrated, so the
    odom of the stall's stamps is published, and stays on the truth."""
    up = Up(tmp_path / "logs")
    try:
        with client(up.endpoint) as session:
            rec = Recorder(session, "puzzlebot/**")
            more(rec, "puzzlebot/ground_truth", 100)
            stopped = up.child("localisation")
            stopped.send_signal(signal.SIGSTOP)
            t0 = seconds(rec.get("puzzlebot/wheels")[-1])
            wait_for(
                lambda: seconds(rec.get("puzzlebot/wheels")[-1]) > t0 + 2.0,
                what="2 s of wheel samples",
            )
            stopped.send_signal(signal.SIGCONT)
            t1 = seconds(rec.get("puzzlebot/wheels")[-1])
            more(rec, "puzzlebot/odom", 100)
            more(rec, "puzzlebot/ground_truth", 50)
            held = [w for w in rec.get("puzzlebot/wheels") if t0 + 0.2 < seconds(w) < t1]
            odom = {stamp(o) for o in rec.get("puzzlebot/odom")}
            published = [w for w in held if stamp(w) in odom]
            assert len(published) >= 0.8 * len(held), (len(published), len(held))
            assert error_to_truth(rec, n=400) < 0.05, error_to_truth(rec, n=400)
            assert stopped.is_running()  # never restarted: it answered again in time
            rec.close()
        assert not any("stopped answering" in e for e in up.errors), up.errors
    finally:
        up.stop()


@pytest.mark.long  # seven kills one after another: make bench
def test_the_router_killed_again_and_again_is_started_again_every_time(tmp_path):
    up = Up(tmp_path / "logs")
    try:
        with client(up.endpoint) as session:
            rec = Recorder(session, "puzzlebot/odom")
            more(rec, "puzzlebot/odom", 50)
            for _ in range(7):  # more deaths in a minute than any service is allowed
                router = up.child("router")
                killed_at = time.time()
                router.send_signal(signal.SIGKILL)
                router.wait(10)
                more(rec, "puzzlebot/odom", 50)  # back, and odom flows through it again
                assert up.proc.poll() is None, "\n".join(up.errors)
                # the router that took over was already running before the kill: odos up's
                # warm spare, not a cold Python start after it (seconds under load)
                assert up.child("router").create_time() < killed_at
            rec.close()
        assert "giving up" not in "\n".join(up.errors)
        assert sum("router exited with code -9; restarted" in e for e in up.errors) == 7
        assert not any("stopped answering" in e for e in up.errors)  # a starting one is not hung
    finally:
        up.stop()


def test_killed_together_and_up_again_on_the_same_log_dir_the_pose_does_not_jump(tmp_path):
    log_dir = tmp_path / "logs"
    first = Up(log_dir)
    try:
        with client(first.endpoint) as session:
            rec = Recorder(session, "puzzlebot/odom")
            more(rec, "puzzlebot/odom", 250)  # 2.5 s on the square: well away from the origin
            rec.close()
        victims = [first.child("localisation"), first.child("encoder_bridge")]
        for v in victims:
            v.send_signal(signal.SIGKILL)
        first.proc.send_signal(signal.SIGKILL)  # and odos up itself: a power cut, nearly
        first.proc.wait(10)
        psutil.wait_procs(victims, timeout=30)
        # the rest go with their parent (PR_SET_PDEATHSIG)
        rest = [
            p
            for p in psutil.process_iter(["cmdline"])
            if str(log_dir) in " ".join(p.info["cmdline"] or [])
        ]
        psutil.wait_procs(rest, timeout=60)
        last = pose(rec.get("puzzlebot/odom")[-1])
    finally:
        first.stop()
    assert math.hypot(last[0], last[1]) > 0.2
    # the pose localisation kept is the one its state file holds (written every 0.2 s, so it may
    # be a little behind or ahead of the last odom this test saw before the kill)
    kept = read_state_file(str(log_dir / "localisation.state")).odometry
    assert math.hypot(kept.x - last[0], kept.y - last[1]) < 0.3
    second = Up(log_dir)
    try:
        with client(second.endpoint) as session:
            rec = Recorder(session, "puzzlebot/**")
            more(rec, "puzzlebot/ground_truth", 200)
            truth = {stamp(s): s for s in rec.get("puzzlebot/ground_truth")}
            x0, y0, th0 = kept.x, kept.y, kept.theta
            worst = 0.0
            for s in rec.get("puzzlebot/odom"):
                if stamp(s) not in truth:
                    continue
                # the kept pose, moved by what the new simulator (from its origin) truly drove
                gx, gy, _ = pose(truth[stamp(s)])
                ex = x0 + math.cos(th0) * gx - math.sin(th0) * gy
                ey = y0 + math.sin(th0) * gx + math.cos(th0) * gy
                worst = max(worst, math.hypot(pose(s)[0] - ex, pose(s)[1] - ey))
            rec.close()
        assert worst < 0.05, f"the pose jumped by {worst:.3f} m across the restart"
        log = "".join(p.read_text() for p in log_dir.glob("localisation-*.log"))
        assert "continuing from" in log and "is not the instance" in log
    finally:
        second.stop()


@pytest.mark.zenoh
@pytest.mark.timeout(60)
@pytest.mark.parametrize("first", ["localisation", "container"])
def test_a_service_started_before_its_router_waits_for_it_and_stops_on_sigterm(tmp_path, first):
    """A client service whose router is not up (yet, or again: a Wi-Fi drop, a router
    restarting under odos up --no-router) exited 1 at once ("Unable to connect"), so a
    supervisor counted deaths until it gave the stack up (an outside tester's). It waits, says
    so in one line, comes up when the router does, and stops on SIGTERM while it waits. The
    container (odos up --compose) too: it exited 1 after a router restart (another tester's)."""
    from conftest import service_group, wait_alive

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with service_group(tmp_path) as group:
        loc = group.start_service(first, "-e", endpoint)
        wait_for(lambda: "waiting for the router" in group.log(loc), what="the waiting line")
        assert loc.poll() is None
        group.start_router(endpoint)
        with client(endpoint) as session:
            wait_alive(group, session, "puzzlebot", ["localisation"])
        waiting = group.start_service(first, "-e", f"tcp/127.0.0.1:{free_port()}")
        wait_for(lambda: "waiting for the router" in group.log(waiting), what="the waiting line")
        waiting.send_signal(signal.SIGTERM)
        assert waiting.wait(10) == 0
        lines = [line for line in group.log(waiting).splitlines() if line.strip()]
        assert len(lines) == 1 and "Traceback" not in group.log(waiting), lines
