"""One bad stamp in a log is refused, never the reference later genuine samples must beat (the
time policy's look-ahead for logs, odos.odometry.stamps.stray_runs): an outside tester's line
30.49 in a stream at 29.99, 30.00, ... made 50 genuine samples refused and the pose 7.6 cm off;
300000 put a pose at 300000 s into the output; -5 bent the calibration to 0.16 m APE."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from odos.cli.main import main
from odos.odometry import LocalisationParameters, replay
from odos.odometry.stamps import stray_runs
from odos.trajectory import WheelLog, read_pose_log

T = np.round(np.arange(0.0, 60.0, 0.01), 2)


@settings(max_examples=examples(200))
@given(
    at=st.integers(1, len(T) - 2),
    stamp=st.one_of(
        st.floats(-1e6, 1e6, allow_nan=False), st.floats(1e6, 1e12), st.floats(-1e12, -1e6)
    ),
)
def test_one_sample_off_its_stream_is_found_and_nothing_else(at, stamp):
    t = T.copy()
    if T[at - 1] <= stamp <= T[at + 1]:  # on its stream: nothing stray
        t[at] = stamp
        assert stray_runs(t, 5) == [] or stamp in (T[at - 1], T[at + 1])
        return
    t[at] = stamp
    assert stray_runs(t, 5) == [(at, at + 1)]


@settings(max_examples=examples(100))
@given(
    cuts=st.lists(st.integers(1, len(T) - 1), min_size=1, max_size=5, unique=True),
    jumps=st.lists(st.floats(0.3, 1e5), min_size=5, max_size=5),
)
def test_a_gap_the_stream_goes_on_after_and_a_new_clock_are_never_stray(cuts, jumps):
    t = T.copy()
    for cut, jump in zip(sorted(cuts), jumps, strict=False):
        t[cut:] += jump  # a real gap: every later sample continues from it
    assert stray_runs(t, 5) == []
    restarted = np.r_[T[:3000], T[:3000] - 100.0]  # a restarted source: its own clock
    assert stray_runs(restarted, 5) == []
    ahead = T.copy()
    ahead[3000:3005] += 1.0  # five samples ahead: resync_samples agree, a new clock
    assert stray_runs(ahead, 5) == []


def _log(t):
    return WheelLog("speeds", t, 4 + np.sin(T / 5), 4 - np.sin(T / 5))


@pytest.mark.parametrize("engine", ["batch", "per-sample"])
@pytest.mark.parametrize("bad", [30.49, 300000.0, -5.0, 0.5])
def test_replay_refuses_the_one_bad_line_and_keeps_every_other_pose(engine, bad):
    good = replay(_log(T), engine=engine)
    t = T.copy()
    t[3000] = bad
    got = replay(_log(t), LocalisationParameters(), engine=engine)
    assert len(got) == len(good) - 1 and got.counters["stamp off its stream"] == 1
    assert got.counters["rejected"] == 1 and "sample 3001" in got.notes[0]
    keep = np.arange(len(good)) != 3000
    assert np.all(np.diff(got.t) > 0) and np.array_equal(got.t, good.t[keep])
    # the poses after it are the clean run's but for the one 20 ms interval over it (its speeds)
    assert np.max(np.hypot(got.x - good.x[keep], got.y - good.y[keep])) < 1e-4


def test_calibrate_is_not_bent_by_the_bad_line_replay_refuses(tmp_path, capsys):
    wr, wl = 4 + np.sin(T / 5), 4 - np.sin(T / 5)
    good_csv, bad_csv = tmp_path / "good.csv", tmp_path / "bad.csv"
    for path, t in ((good_csv, T), (bad_csv, np.where(np.arange(len(T)) == 3000, -5.0, T))):
        rows = (f"{a:.2f},{b:.6f},{c:.6f}\n" for a, b, c in zip(t, wr, wl, strict=True))
        path.write_text("t,wr,wl\n" + "".join(rows))
    truth = tmp_path / "truth.tum"
    assert main(["replay", str(good_csv), "--out", str(truth)]) == 0
    for csv, out in ((good_csv, "good.toml"), (bad_csv, "bad.toml")):
        assert main(["calibrate", str(csv), str(truth), "--out", str(tmp_path / out)]) == 0
    said = capsys.readouterr().out
    assert "bad.csv: 1 samples stamped off their stream refused" in said
    assert (tmp_path / "bad.toml").read_text().split("\n", 3)[3] == (
        (tmp_path / "good.toml").read_text().split("\n", 3)[3]
    )
    assert len(read_pose_log(truth)) == len(T)
