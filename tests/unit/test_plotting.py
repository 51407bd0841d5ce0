"""Plots a ROS user can trust (issue 14): a continuous heading, the same colour for the same
kind of track live and from a bag."""

import numpy as np

from odos.plotting.figures import colour_of, unwrapped_degrees


def test_heading_through_180_degrees_is_not_a_360_degree_jump():
    theta = np.array([3.0, 3.1, -3.1, -3.0])  # turning left through +-pi
    deg = unwrapped_degrees(theta)
    assert np.all(np.diff(deg) > 0) and np.max(np.abs(np.diff(deg))) < 10


def test_a_track_has_its_colour_whatever_its_source_or_order():
    assert colour_of("odom", 5) == colour_of("run1:/puzzlebot/odom", 0) == "tab:blue"
    assert colour_of("ground truth", 0) == colour_of("run1:/puzzlebot/ground_truth", 3) == "black"
    assert colour_of("est.csv", 0) != colour_of("odom", 0)


def _without(module: str, *argv: str):
    """odos ARGV in a Python where ``module`` cannot be imported (an install without its
    extra)."""
    import subprocess
    import sys

    from conftest import ROOT

    code = (
        f"import sys; sys.modules[{module!r}] = None; from odos.cli import main; "
        f"sys.exit(main({list(argv)!r}))"
    )
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60
    )


def test_commands_of_a_missing_extra_say_which_extra_in_one_line(tmp_path):
    est = tmp_path / "est.tum"
    est.write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n")
    plot = _without("matplotlib", "plot", str(est), "--out", str(tmp_path / "p"))
    assert plot.returncode == 2
    assert (
        plot.stderr.strip() == "odos plot: error: plots need matplotlib: pip install 'odos[plot]'"
    )
    view = _without("foxglove", "view", "-e", "tcp/127.0.0.1:1")
    assert view.returncode == 2 and "pip install 'odos[view]'" in view.stderr
    assert "Traceback" not in plot.stderr + view.stderr
