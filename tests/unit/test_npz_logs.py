"""Long logs as .npz: `odos replay` reads a wheel log and writes its poses in numpy's binary
columns, with the same numbers as the CSV path, and refuses a bad .npz naming the array."""

from __future__ import annotations

import signal
import subprocess

import numpy as np
import pytest
from conftest import odos_cli, odos_popen, wait_for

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


def test_a_stopped_replay_leaves_the_old_output_as_it_was(tmp_path):
    """An outside tester's: SIGTERM (or Ctrl-C) to `odos replay big --out prev.tum` left
    prev.tum cut to 314,489 of its 466,258 lines, ending on a whole line (valid to eval). The
    poses are written to prev.tum.<random>.tmp and renamed when complete: stopped once the write has
    begun, the old file is unchanged, no .tmp is left, and the exit is 143."""
    n = 3_000_000  # a TUM text of this takes seconds to write
    np.savez(tmp_path / "big.npz", **log_arrays(n))
    old = tmp_path / "prev.tum"
    old.write_text("1.0 0 0 0 0 0 0 1\n2.0 0.1 0 0 0 0 0 1\n")
    before = old.read_bytes()

    def temporary():
        return list(tmp_path.glob("prev.tum.*.tmp"))

    proc = odos_popen(
        "replay", str(tmp_path / "big.npz"), "--out", str(old),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_for(lambda: [t for t in temporary() if t.stat().st_size > 0], 120, "the write")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "Traceback" not in err, err
    assert old.read_bytes() == before
    assert not temporary()


def test_a_replaced_output_keeps_its_permissions(tmp_path):
    """An outside reviewer's: an output the user had made private (600) came back 644 (the
    temporary file was made 644 and renamed over it)."""
    np.savez(tmp_path / "wheels.npz", **log_arrays(100))
    out = tmp_path / "est.tum"
    out.write_text("")
    out.chmod(0o600)
    done = odos_cli("replay", str(tmp_path / "wheels.npz"), "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert (out.stat().st_mode & 0o777) == 0o600
    assert len(out.read_text().splitlines()) == 100
