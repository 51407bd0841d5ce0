"""Long logs as .npz: `odos replay` reads a wheel log and writes its poses in numpy's binary
columns, with the same numbers as the CSV path, and refuses a bad .npz naming the array."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import odos_cli

from odos.trajectory import LogFormatError, read_pose_log, read_wheel_log


def log_arrays(n=3000):
    t = 10.0 + 0.01 * np.arange(n)
    return {"t": t, "wr": 5.0 + np.sin(t), "wl": 5.0 + np.cos(t)}


def test_replay_npz_in_and_out_equals_the_csv_path(tmp_path):
    a = log_arrays()
    np.savez(tmp_path / "wheels.npz", **a)
    np.savetxt(
        tmp_path / "wheels.csv",
        np.column_stack([a["t"], a["wr"], a["wl"]]),
        fmt="%.17g",
        delimiter=",",
        header="t,wr,wl",
        comments="",
    )
    for src, out in (("wheels.npz", "est.npz"), ("wheels.csv", "est.csv")):
        r = odos_cli("replay", str(tmp_path / src), "--out", str(tmp_path / out))
        assert r.returncode == 0, r.stderr
    binary, text = read_pose_log(tmp_path / "est.npz"), read_pose_log(tmp_path / "est.csv")
    assert len(binary) == len(text) == 3000
    assert np.allclose(binary.x, text.x, atol=1e-9) and np.allclose(binary.y, text.y, atol=1e-9)
    assert np.allclose(binary.cov, text.cov, rtol=1e-9, atol=1e-15)
    assert binary.x[-1] > 1.0  # it moved


@pytest.mark.parametrize(
    ("arrays", "says"),
    [
        ({"t": np.arange(3.0), "wr": np.ones(3)}, "none of"),
        ({"t": np.arange(3.0), "wr": np.ones(3), "wl": np.ones(2)}, "differ in length"),
        ({"t": np.arange(3.0), "wr": np.ones((3, 2)), "wl": np.ones(3)}, "'wr'"),
        ({"t": np.arange(3.0), "ticks_r": np.ones(3), "ticks_l": np.ones(3)}, "integers"),
    ],
)
def test_a_bad_npz_is_refused_naming_the_array(tmp_path, arrays, says):
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(LogFormatError, match=says):
        read_wheel_log(tmp_path / "bad.npz")
