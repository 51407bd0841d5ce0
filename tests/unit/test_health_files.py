"""One health file and one death count per child process, a fleet's processes included."""

import time

import msgspec
import pytest

from odos.config import load_config
from odos.runtime import ProcessGroupError, Respawner, ServiceGroup, process_health_path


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
