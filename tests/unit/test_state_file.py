"""The odometry state file (odos.odometry.state), without Zenoh: a bad file is refused whole in
one line and nothing of it is applied; the .tmp is never followed through a symlink; the writer
thread's next good write after a failure is the newest state; a restored reference is used only
by the instance it belongs to."""

from __future__ import annotations

import math
import os
import threading

import msgspec
import pytest
from conftest import examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from odos.odometry import Status, WheelOdometry
from odos.odometry.state import (
    MAX_BYTES,
    StateFileError,
    StateWriter,
    decode_state,
    encode_state,
    read_state_file,
    write_state_file,
)

BRIDGE_A = "a1" * 8
BRIDGE_B = "b2" * 8


def driven() -> WheelOdometry:
    odo = WheelOdometry()
    for k in range(50):
        odo.update_ticks(k * 0.01, 3 * k, 2 * k, source=BRIDGE_A)
    assert odo.x > 0
    return odo


def fresh_pose(odo: WheelOdometry) -> tuple:
    return (odo.x, odo.y, odo.theta, odo.cov6, odo.stamp, odo._ref_ticks, odo.source)


def test_a_snapshot_round_trips_through_the_file(tmp_path):
    odo = driven()
    path = str(tmp_path / "state")
    write_state_file(path, encode_state(odo.snapshot(), written=123.0))
    saved = read_state_file(path)
    assert saved.written == 123.0 and saved.odometry.source == BRIDGE_A
    again = WheelOdometry()
    again.restore(saved.odometry)
    assert again.pose == odo.pose and again._ref_ticks == odo._ref_ticks
    assert [p.name for p in tmp_path.iterdir()] == ["state"]  # no temporary file left


def valid_state() -> dict:
    return msgspec.json.decode(encode_state(driven().snapshot()))


BAD = {
    "null": b"null",
    "a list": b"[1, 2]",
    "a number": b"3",
    "not JSON": b"{x: 1",
    "NaN": b'{"version": 2, "written": 1, "odometry": {"x": NaN}}',
    "huge": None,  # filled below
    "another version": None,
    "no version": None,
    "a null field": None,
    "a string covariance": None,
    "a negative variance": None,
    "an unknown field": None,
    "a wrong source": None,
    "a covariance that is none (not PSD)": None,
}


def bad_files() -> dict[str, bytes]:
    good = valid_state()
    odo = good["odometry"]
    out = {k: v for k, v in BAD.items() if v is not None}
    out["huge"] = msgspec.json.encode({**good, "odometry": {**odo, "x": 1e300}})
    out["another version"] = msgspec.json.encode({**good, "version": 1})
    out["no version"] = msgspec.json.encode(odo)
    out["a null field"] = msgspec.json.encode({**good, "odometry": {**odo, "theta": None}})
    out["a string covariance"] = msgspec.json.encode(
        {**good, "odometry": {**odo, "cov6": "0,0,0,0,0,0"}}
    )
    out["a negative variance"] = msgspec.json.encode(
        {**good, "odometry": {**odo, "cov6": [-1.0, 0, 0, 0, 0, 0]}}
    )
    out["an unknown field"] = msgspec.json.encode({**good, "odometry": {**odo, "z": 1.0}})
    out["a wrong source"] = msgspec.json.encode({**good, "odometry": {**odo, "source": "4242/x"}})
    # an outside tester's: restored, propagated and published before
    out["a covariance that is none (not PSD)"] = msgspec.json.encode(
        {**good, "odometry": {**odo, "cov6": [0, 1e11, 0, 0, 0, 0]}}
    )
    return out


@pytest.mark.parametrize("name", list(BAD))
def test_a_bad_file_is_refused_in_one_line_and_nothing_is_applied(tmp_path, name):
    path = tmp_path / "state"
    path.write_bytes(bad_files()[name])
    odo = WheelOdometry()
    before = fresh_pose(odo)
    with pytest.raises(StateFileError) as exc:
        odo.restore(read_state_file(str(path)).odometry)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)
    assert fresh_pose(odo) == before  # the configured initial pose, no reference
    assert odo.update_ticks(0.0, 10, 10).status is Status.REFERENCE


def test_a_bad_snapshot_given_directly_leaves_the_state_untouched():
    odo = driven()
    before = fresh_pose(odo)
    state = odo.snapshot()
    for bad in ({**state, "x": float("nan")}, {**state, "cov6": [0.0] * 5}, {**state, "x": "1"}):
        with pytest.raises(ValueError):
            odo.restore(bad)
        assert fresh_pose(odo) == before


def test_a_file_over_the_size_limit_is_not_read(tmp_path):
    path = tmp_path / "state"
    path.write_bytes(b" " * (MAX_BYTES + 1))
    with pytest.raises(StateFileError, match="bytes"):
        read_state_file(str(path))


def test_a_device_is_refused_without_reading_it():
    with pytest.raises(StateFileError, match="not a regular file"):
        read_state_file("/dev/zero")


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "state"
    os.mkfifo(fifo)
    done = threading.Event()
    result = []

    def read():
        try:
            read_state_file(str(fifo))
        except StateFileError as exc:
            result.append(str(exc))
        done.set()

    threading.Thread(target=read, daemon=True).start()
    assert done.wait(10), "reading a FIFO hangs"
    assert result and "not a regular file" in result[0]


def test_a_planted_tmp_symlink_is_never_followed(tmp_path):
    """The temporary file has a random name made exclusively (O_EXCL, O_NOFOLLOW): a link
    planted where a fixed name would be is never written through."""
    victim = tmp_path / "victim"
    victim.write_text("precious")
    path = tmp_path / "state"
    os.symlink(victim, str(path) + ".tmp")
    write_state_file(str(path), encode_state(driven().snapshot()))
    assert victim.read_text() == "precious"
    assert read_state_file(str(path)).odometry.source == BRIDGE_A
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state", "state.tmp", "victim"]


def test_after_a_failed_write_the_next_good_write_is_the_newest_state(tmp_path):
    folder = tmp_path / "disk"
    folder.mkdir()
    path = folder / "state"
    errors = []
    writer = StateWriter(str(path), period_s=0.05, on_error=errors.append)
    try:
        odo = driven()
        writer.offer(odo.snapshot(), urgent=True)
        assert writer.flush()
        os.rename(folder, tmp_path / "gone")  # writes now fail (ENOENT): a disk that is full
        for k in range(50, 80):
            odo.update_ticks(k * 0.01, 3 * k, 2 * k)
            writer.offer(odo.snapshot())
        assert not writer.flush() and errors
        for k in range(80, 90):  # more motion while the disk is still full
            odo.update_ticks(k * 0.01, 3 * k, 2 * k)
            writer.offer(odo.snapshot())
        os.rename(tmp_path / "gone", folder)
        assert writer.flush()
        saved = read_state_file(str(path))
        assert (saved.odometry.x, saved.odometry._ref_ticks) == (odo.x, odo._ref_ticks)
    finally:
        writer.close()


def test_a_restored_reference_is_used_only_by_its_own_instance():
    odo = driven()
    state = msgspec.json.decode(msgspec.json.encode(odo.snapshot()))
    same = WheelOdometry()
    same.restore(state)
    u = same.update_ticks(0.6, 3 * 60, 2 * 60, source=BRIDGE_A)  # still counting: bridged
    assert u.status is Status.INTEGRATED and not u.source_changed and same.x > odo.x

    for source in (BRIDGE_B, None):  # a new bridge, or a source that names no instance
        other = WheelOdometry()
        other.restore(state)
        u = other.update_ticks(0.6, 0, 0, source=source)  # its counters start again from 0
        assert u.status is Status.REFERENCE and u.source_changed
        assert other.pose == odo.pose  # no motion from it
        u = other.update_ticks(0.61, 3, 2, source=source)
        assert u.status is Status.INTEGRATED and 0 < other.x - odo.x < 0.01


def test_an_anonymous_sample_never_takes_a_live_stream_over():
    odo = driven()
    u = odo.update_ticks(0.5, 150, 100, source=None)  # judged by the usual rules
    assert u.status is Status.INTEGRATED and not u.source_changed and odo.source == BRIDGE_A
    u = odo.update_ticks(0.51, 153, 102, source=BRIDGE_A)
    assert u.status is Status.INTEGRATED and odo._ref_ticks == (153, 102)


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=5),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=examples(200), suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(
    field=st.sampled_from(list(valid_state()["odometry"]) + ["version", "written", "odometry"]),
    value=json_values,
    raw=st.binary(max_size=64),
)
def test_any_malformed_file_is_refused_in_one_line_or_restores_a_valid_state(field, value, raw):
    good = valid_state()
    if field in good:
        doc = {**good, field: value}
    else:
        doc = {**good, "odometry": {**good["odometry"], field: value}}
    for data in (msgspec.json.encode(doc), raw):
        odo = WheelOdometry()
        before = fresh_pose(odo)
        try:
            odo.restore(decode_state(data).odometry)
        except StateFileError as exc:
            assert "\n" not in str(exc)
            assert fresh_pose(odo) == before
            continue
        # accepted: then every value is one the odometry can work with
        assert all(math.isfinite(v) for v in (odo.x, odo.y, odo.theta, *odo.cov6))
        assert odo.update_ticks(100.0, 5, 5).status is not None
