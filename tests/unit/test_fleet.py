"""A fleet is named by a range, not by 200 names, and split into processes for the user."""

from __future__ import annotations

import pytest

from odos.config import ConfigError, load_config


def fleet(**flags):
    return load_config(flags=flags, env={}).settings.localisation


def test_a_range_names_the_fleet_and_is_split_into_processes():
    loc = fleet(
        **{"localisation.namespaces": "robot{1..200}", "localisation.robots_per_process": "25"}
    )
    assert loc.robots[:2] == ["robot1", "robot2"] and loc.robots[-1] == "robot200"
    parts = loc.fleet_processes()
    assert len(parts) == 8 and all(len(p) == 25 for p in parts)
    assert sum(parts, []) == loc.robots
    mixed = fleet(**{"localisation.namespaces": "lab/bot{0..2},spare"})
    assert mixed.robots == ["lab/bot0", "lab/bot1", "lab/bot2", "spare"]
    assert fleet().fleet_processes() == []


@pytest.mark.parametrize(
    ("robots", "cores", "sizes"),
    [
        (10, 2, [10]),  # one process: fewer than 25 robots are not worth two
        (30, 2, [15, 15]),
        (100, 2, [25] * 4),  # processes of 25 (p99 12-26 ms; 2 of 50: 115-132 ms)
        (200, 2, [25] * 8),  # up to four a core
        (250, 2, [32] * 7 + [26]),  # then fuller
        (1000, 2, [100] * 10),  # none past the 100 where one Python process saturates
        (200, 8, [25] * 8),
        (201, 1, [51, 51, 51, 48]),
    ],
)
def test_the_number_of_processes_is_chosen_from_the_fleet_and_the_cores(robots, cores, sizes):
    loc = fleet(**{"localisation.namespaces": f"robot{{1..{robots}}}"})
    assert loc.robots_per_process == 0  # the default: chosen
    parts = loc.fleet_processes(cores=cores)
    assert [len(p) for p in parts] == sizes and sum(parts, []) == loc.robots


@pytest.mark.parametrize(
    ("value", "says"),
    [
        ("robot{3..1}", "counts down"),
        ("r{1..2}x{1..2}", "more than one range"),
        ("robot{1..2},robot1", "robot1 given twice"),
        ("robot{0..20000}", "more than 10000 robots"),
        ("rob ot", "localisation.namespaces"),
    ],
)
def test_a_bad_fleet_stops_the_program_naming_the_key(value, says):
    with pytest.raises(ConfigError, match="localisation.namespaces") as err:
        fleet(**{"localisation.namespaces": value})
    assert says in str(err.value)
