"""Every log reader reads row by row (issue 19, point 7): a ragged row, a cell that is not a
number, a binary file or a file of another type is refused with one line naming the file, the
line and the column; never a shifted column, never another exception. Hypothesis writes the
files: clean ones must read back exactly, each with one fault must be refused at that line."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from odos.trajectory import LogFormatError, read_imu_log, read_pose_log, read_wheel_log

MRCLAM_ODOMETRY = (
    "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\n"
    "# Time [s]    forward velocity [m/s]    angular velocity [rad/s]\n"
)
MRCLAM_TRUTH = (
    "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\n"
    "# Time [s]    x [m]    y [m]    orientation [rad]\n"
)

#: name -> (reader, text before the rows, the lines that text takes, columns, separator,
#: integer columns)
FORMATS = {
    "wheel speeds": (read_wheel_log, "t,wr,wl\n", 1, 3, ",", ()),
    "ticks": (read_wheel_log, "t,ticks_r,ticks_l\n", 1, 3, ",", (1, 2)),
    "angles with gz": (read_wheel_log, "t,phi_r,phi_l,gz\n", 1, 4, ",", ()),
    "twist": (read_wheel_log, "t,v,w\n", 1, 3, ",", ()),
    "MRCLAM odometry": (read_wheel_log, MRCLAM_ODOMETRY, 2, 3, "\t", ()),
    "imu": (read_imu_log, "t,gz\n", 1, 2, ",", ()),
    "TUM": (read_pose_log, "# t x y z qx qy qz qw\n", 1, 8, " ", ()),
    "MRCLAM truth": (read_pose_log, MRCLAM_TRUTH, 2, 4, "   ", ()),
}

cell = st.floats(-1e6, 1e6, allow_nan=False).map(lambda v: f"{v:.6g}")
ticks = st.integers(-(2**31), 2**31 - 1).map(str)
not_a_number = st.sampled_from(["abc", "1.2.3", "", "0x1f", "--1", "1e", "NaNx", "one", "1,5"])


@st.composite
def table(draw, fmt: str):
    _, _, _, columns, _, integer = FORMATS[fmt]
    n = draw(st.integers(1, 30))
    rows = [[draw(ticks if c in integer else cell) for c in range(columns)] for _ in range(n)]
    if FORMATS[fmt][0] is read_pose_log:  # a pose log is in time order, its quaternions unit
        rows.sort(key=lambda r: float(r[0]))
        if fmt == "TUM":
            for r in rows:
                yaw = float(r[3]) % 6.283
                r[4:8] = ["0", "0", repr(float(np.sin(yaw / 2))), repr(float(np.cos(yaw / 2)))]
    return rows


def write(tmp_path, fmt: str, rows, name="log.txt") -> tuple:
    _, head, _, _, sep, _ = FORMATS[fmt]
    path = tmp_path / name
    path.write_text(head + "".join(sep.join(r) + "\n" for r in rows))
    return path


def values(fmt: str, log) -> np.ndarray:
    """What the reader made of the rows, in the file's column order."""
    if fmt == "imu":
        return np.column_stack([log.t, log.gz])
    if fmt in ("TUM",):
        return np.column_stack([log.t, log.x, log.y])
    if fmt == "MRCLAM truth":
        return np.column_stack([log.t, log.x, log.y, log.theta])
    cols = [log.t, log.right, log.left] + ([log.imu.gz] if log.imu is not None else [])
    return np.column_stack(cols).astype(float)


def refused_at(exc: LogFormatError, path, line: int, column: int | None = None) -> None:
    text = str(exc)
    assert "\n" not in text, text
    assert text.startswith(f"{path}:{line}:"), text
    if column is not None:
        assert re.search(rf"column {column}\b", text), text


@pytest.mark.parametrize("fmt", sorted(FORMATS))
@settings(
    max_examples=examples(25),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_clean_files_read_back_exactly(tmp_path, fmt, data):
    rows = data.draw(table(fmt))
    reader = FORMATS[fmt][0]
    log = reader(write(tmp_path, fmt, rows))
    expected = np.array([[float(c) for c in r] for r in rows])
    got = values(fmt, log)
    np.testing.assert_array_equal(got, expected[:, : got.shape[1]])


@pytest.mark.parametrize("fmt", sorted(FORMATS))
@settings(
    max_examples=examples(40),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_one_bad_row_is_refused_at_its_line_and_column(tmp_path, fmt, data):
    reader, _, head_lines, columns, _, _ = FORMATS[fmt]
    rows = data.draw(table(fmt))
    i = data.draw(st.integers(0, len(rows) - 1))
    col = data.draw(st.integers(0, columns - 1))
    fault = data.draw(st.sampled_from(["missing cell", "extra cell", "not a number"]))
    line = head_lines + i + 1
    if fault == "missing cell":
        del rows[i][col]
        expected_column = columns  # the first column that has no cell
    elif fault == "extra cell":
        rows[i].insert(col, "1")
        expected_column = columns + 1
    else:
        bad = data.draw(not_a_number)
        if "," in bad:  # a comma separates cells in every format
            bad = "1;5"
        if bad == "" and FORMATS[fmt][4] != ",":
            bad = "?"  # an empty cell between spaces is no cell: that is the ragged case
        rows[i][col] = bad
        expected_column = col + 1
    path = write(tmp_path, fmt, rows)
    with pytest.raises(LogFormatError) as exc:
        reader(path)
    refused_at(exc.value, path, line, expected_column)


@pytest.mark.parametrize("fmt", ["ticks"])
def test_a_fraction_of_a_tick_is_refused(tmp_path, fmt):
    path = write(tmp_path, fmt, [["0", "1", "2"], ["0.01", "3.5", "4"]])
    with pytest.raises(LogFormatError) as exc:
        read_wheel_log(path)
    refused_at(exc.value, path, 3, 2)


@settings(
    max_examples=examples(30),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    fmt=st.sampled_from(sorted(FORMATS)),
    junk=st.binary(min_size=1, max_size=64).filter(lambda b: b"\0" in b or not _utf8(b)),
    data=st.data(),
)
def test_a_binary_file_is_refused_with_its_line(tmp_path, fmt, junk, data):
    reader = FORMATS[fmt][0]
    rows = data.draw(table(fmt))
    path = write(tmp_path, fmt, rows, name=f"bin-{fmt}.log")
    clean = path.read_bytes()
    at = data.draw(st.integers(0, len(clean)))
    path.write_bytes(clean[:at] + junk + clean[at:])
    with pytest.raises(LogFormatError) as exc:
        reader(path)
    text = str(exc.value)
    assert "\n" not in text and re.match(rf"{re.escape(str(path))}:\d+: column \d+", text), text


def _utf8(b: bytes) -> bool:
    try:
        b.decode("utf-8")
        return True
    except UnicodeDecodeError:
        return False


@pytest.mark.parametrize("fmt", sorted(FORMATS))
@pytest.mark.parametrize("reader", [read_wheel_log, read_imu_log, read_pose_log])
def test_a_file_of_another_type_is_refused_or_read_right(tmp_path, fmt, reader):
    """Every reader against every format: it reads what it is for, refuses the rest in one line
    (never another exception)."""
    rows = [[str(c + r) for c in range(FORMATS[fmt][3])] for r in range(3)]
    path = write(tmp_path, fmt, rows)
    try:
        reader(path)
    except LogFormatError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(f"{path}"), exc
    else:
        own = FORMATS[fmt][0]
        assert own is reader or (fmt == "angles with gz" and reader is read_imu_log), (fmt, reader)


def test_a_directory_is_not_a_log(tmp_path):
    with pytest.raises(LogFormatError, match="not a log file"):
        read_wheel_log(tmp_path)


def test_a_long_log_with_one_bad_line_is_named_without_reading_it_row_by_row(tmp_path):
    """numpy's reader refuses the whole file for one bad line; the rows were then all built in
    Python to find it (a 10 million line CSV: 91 s and 3.4 GB). Now a megabyte at a time, only
    the refused chunk row by row: the same line named, a fraction of the memory."""
    import tracemalloc

    n = 160_000  # 2.3 MB: three chunks of a megabyte, the comment in the second
    path = tmp_path / "long.csv"
    lines = ["t,wr,wl"] + [f"{k * 0.01:.2f},4.2,3.8" for k in range(n)]
    lines[n // 2] = "# a comment half way"
    lines.append(f"{n * 0.01:.2f},4.2,oops")
    path.write_text("\n".join(lines) + "\n")
    tracemalloc.start()
    with pytest.raises(LogFormatError) as exc:
        read_wheel_log(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    refused_at(exc.value, path, n + 2, 3)
    size = path.stat().st_size
    assert peak < 8 * size, (peak, size)  # rows of Python floats: 17x the file


def test_a_log_read_a_chunk_at_a_time_reads_back_exactly(tmp_path, monkeypatch):
    import odos.trajectory.io as log_io

    monkeypatch.setattr(log_io, "_CHUNK_CHARS", 40)  # many chunks, one comment-only
    rows = [f"{k * 0.01:.2f},{k},{-k}" for k in range(300)]
    rows[100:100] = ["# only a comment", "", "# and another"]
    path = tmp_path / "ticks.csv"
    path.write_text("t,ticks_r,ticks_l\n" + "\n".join(rows) + "\n" + "3.00,7.5,1\n")
    with pytest.raises(LogFormatError) as exc:
        read_wheel_log(path)  # refused by numpy as a whole: the chunks, then the bad row
    refused_at(exc.value, path, 305, 2)
    path.write_text("t,ticks_r,ticks_l\n" + "\n".join(rows) + "\n" + "3.00,7.5e0x,1\n")
    with pytest.raises(LogFormatError) as exc:
        read_wheel_log(path)
    refused_at(exc.value, path, 305, 2)
    clean = [r for r in rows if r and not r.startswith("#")]
    path.write_text("t,ticks_r,ticks_l\n" + "\n".join(rows) + "\n" + "3.00,300,-300\n# end")
    log = read_wheel_log(path)
    assert log.t.tolist() == [float(r.split(",")[0]) for r in clean] + [3.0]
    assert log.right.tolist() == list(range(301))
