"""One health file and one death count per child process, a fleet's processes included."""

import signal
import time
from pathlib import Path

import msgspec
import pytest
from conftest import wait_for

from odos.config import load_config
from odos.runtime import ProcessGroupError, Respawner, ServiceGroup, process_health_path

ROOT = Path(__file__).resolve().parents[2]


def fleet_settings(robots: str, health_file: str = "/tmp/odos.health"):
    return load_config(
        flags={"health_file": health_file, "localisation.namespaces": robots}, env={}
    ).settings


@pytest.mark.parametrize("process", ["localisation", "container"])
def test_two_fleet_processes_under_one_health_file_write_two_files(process):
    s = fleet_settings("robot{1..50}")
    first, second = s.localisation.fleet_processes()
    paths = [
        process_health_path(
            msgspec.structs.replace(
                s, localisation=msgspec.structs.replace(s.localisation, namespaces=robots)
            ),
            process,
        )
        for robots in (first, second)
    ]
    assert paths == [f"/tmp/odos.health.robot1.{process}", f"/tmp/odos.health.robot26.{process}"]


def test_a_single_robot_and_the_other_services_keep_their_ns():
    s = load_config(flags={"health_file": "/h", "ns": "puzzlebot"}, env={}).settings
    assert process_health_path(s, "localisation") == "/h.puzzlebot.localisation"
    fleet = fleet_settings("robot{3..9}", "/h")
    assert process_health_path(fleet, "tf_tree") == f"/h.{fleet.ns}.tf_tree"
    assert process_health_path(fleet, "localisation") == "/h.robot3.localisation"
    assert process_health_path(load_config(env={}).settings, "localisation") == ""


def test_deaths_are_counted_per_child_never_summed_over_a_fleet(tmp_path):
    """Two localisation processes of a fleet die 3 times each: 6 deaths of "localisation"
    in a minute, but 3 per child, under the 5 that give a child up."""
    with ServiceGroup(tmp_path) as group:
        for child in ("localisation robot1..robot25", "localisation robot26..robot50"):
            group.start("localisation", ["-c", "raise SystemExit(1)"], child=child)
        respawner = Respawner(group, max_restarts=5)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            respawner.check()
            counts = sorted(len(t) for t in respawner.deaths.values())
            if counts and counts[0] >= 3:
                break
            time.sleep(0.02)
        assert sorted(respawner.deaths) == [
            "localisation robot1..robot25",
            "localisation robot26..robot50",
        ]
        assert counts[0] >= 3 and sum(counts) > 5
        # one child alone dying past the limit is still given up on, by its own name
        with pytest.raises(
            ProcessGroupError, match=r"localisation robot(1|26)\.\.robot(25|50) exited .*6 deaths"
        ):
            while time.monotonic() < deadline + 30:
                respawner.check()
                time.sleep(0.02)


def test_a_killed_process_is_started_again_at_once_and_only_a_crash_loop_backs_off(tmp_path):
    """Respawner: a process killed from outside (kill -9, a hang the watchdog killed) is no
    crash loop: the first check after its death starts it again, however often it was killed
    (before, the 2nd, 3rd ... death waited 0.2, 0.4 ... s, and the router's kills piled up).
    One that exits by itself soon after its start backs off."""
    with ServiceGroup(tmp_path) as group:
        group.start("router", ["-c", "import time; time.sleep(600)"])
        group.start("crashing", ["-c", "raise SystemExit(1)"])
        respawner = Respawner(group, keep_trying=("router",))
        respawner.check()  # first seen
        for _ in range(4):
            (old,) = [p for n, p in group.procs if n == "router"]
            old.kill()
            old.wait(10)
            respawner.check()
            (new,) = [p for n, p in group.procs if n == "router"]
            assert new is not old and new.poll() is None
        crashing = [p for n, p in group.procs if n == "crashing"]
        for p in crashing:
            p.wait(10)
        respawner.check()  # its first death: due after 0.1 s
        crashing[0].wait(10)
        assert [p for n, p in group.procs if n == "crashing"] == crashing  # not yet started again
        assert respawner.due  # it waits for its backoff


def test_a_warm_spare_takes_over_and_a_new_spare_waits_beside_it(tmp_path):
    """ServiceGroup.keep_spare: the spare is started (and has imported what it needs) before
    the process dies; respawn promotes it (a line on its stdin) instead of a cold start, and
    starts the next spare. The spare runs the same command (STANDBY_ENV set)."""
    script = (
        "import sys; from odos.runtime.processes import standby_until_told as s;"
        "ok = s(); print('went' if ok else 'told to leave', flush=True);"
        "import time; time.sleep(600 if ok else 0)"
    )
    with ServiceGroup(tmp_path, cwd=ROOT) as group:
        first = group.start("router", ["-c", script])
        spare = group.keep_spare(first)
        first.kill()
        first.wait(10)
        new = group.respawn(first)
        assert new is spare and new.poll() is None
        assert group.spares[new.pid] is not spare and group.spares[new.pid].poll() is None
        log = group.logs[new.pid]
        deadline = time.monotonic() + 60
        while "went" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert log.read_text().strip() == "went"
        waiting = group.spares[new.pid]
    assert waiting.poll() is not None  # the group's stop ends the spare too


def test_a_killed_warm_spare_is_replaced_before_its_process_needs_it(tmp_path):
    """A spare killed while it waited (kill -9, the OOM killer) was never replaced, so the
    router's next death was a cold start (an outside tester's): each check now starts a new
    spare for one that died, and says so."""
    renewed = []
    with ServiceGroup(tmp_path, cwd=ROOT) as group:
        first = group.start("router", ["-c", "import time; time.sleep(600)"])
        spare = group.keep_spare(first)
        respawner = Respawner(group, on_spare_renewed=renewed.append)
        respawner.check()
        assert group.spares[first.pid] is spare and not renewed
        spare.kill()
        spare.wait(10)
        respawner.check()
        assert renewed == ["router"]
        new_spare = group.spares[first.pid]
        assert new_spare is not spare and new_spare.poll() is None
        assert first.poll() is None  # the process itself untouched


@pytest.mark.parametrize("stop", ["kill", "terminate"])
def test_stops_from_outside_never_count_towards_giving_up(tmp_path, stop):
    """Seven stops of one service within a minute from outside (SIGKILL: an operator, the OOM
    killer, the watchdog; SIGTERM, which a service's own handler turns into exit 0): started
    again each time, never given up on (an outside tester's and a reviewer's: the 6th made
    odos up stop the whole stack, router included; ROS 2 launch's respawn never gives up)."""
    service = (  # a service's own SIGTERM handler, then it says it is up
        "import os, signal, sys, time; signal.signal(15, lambda *_: sys.exit(0)); "
        f"open(f'{tmp_path}/up-{{os.getpid()}}', 'w').close(); time.sleep(600)"
    )
    with ServiceGroup(tmp_path) as group:
        group.start("localisation", ["-c", service])
        respawner = Respawner(group, max_restarts=5)
        respawner.check()
        for _ in range(7):
            (old,) = [p for n, p in group.procs if n == "localisation"]
            wait_for(lambda p=old: (tmp_path / f"up-{p.pid}").exists(), what="the service up")
            getattr(old, stop)()
            assert old.wait(10) == (0 if stop == "terminate" else -signal.SIGKILL)
            deadline = time.monotonic() + 5
            while [p for n, p in group.procs if n == "localisation"] == [old]:
                respawner.check()  # raises ProcessGroupError if it gave up
                assert time.monotonic() < deadline
                time.sleep(0.02)
        assert respawner.deaths["localisation"] == []


@pytest.mark.parametrize("clock_step_s", [30.0, -3600.0])
def test_the_watchdog_reads_health_files_by_their_changes_never_the_wall_clock(
    tmp_path, clock_step_s
):
    """A child rewrites its health file every 0.1 s, its mtimes as a clock stepped by NTP
    writes them (+30 s: the watchdog's clock is ahead of them; -3600 s: behind): it is never
    killed while it writes, and killed once it stops (SIGSTOP). Before, the watchdog compared
    the wall clock with the file's mtime: +30 s killed every child at once, -3600 s hid a
    stopped one for an hour (an outside tester's)."""
    health = tmp_path / "health.puzzlebot.localisation"
    writer = (
        "import os, time, pathlib\n"
        f"p = pathlib.Path({str(health)!r})\n"
        "while True:\n"
        "    p.write_text('ok')\n"
        f"    t = time.time() - {clock_step_s!r}\n"
        "    os.utime(p, (t, t))\n"
        "    time.sleep(0.1)\n"
    )
    hung = []
    with ServiceGroup(tmp_path) as group:
        proc = group.start("localisation", ["-c", writer])
        respawner = Respawner(
            group,
            health={"localisation": str(health)},
            hung_after_s=1.0,
            on_hung=lambda name, age: hung.append(name),
        )
        writes = 0
        last = None
        while writes < 30:  # three times hung_after_s of rewrites, each seen by the watchdog
            respawner.check()
            if health.exists() and (m := health.stat().st_mtime_ns) != last:
                last, writes = m, writes + 1
            time.sleep(0.02)
        assert hung == [] and proc.poll() is None
        proc.send_signal(signal.SIGSTOP)
        deadline = time.monotonic() + 15
        while not hung and time.monotonic() < deadline:
            respawner.check()
            time.sleep(0.05)
        assert hung == ["localisation"]
