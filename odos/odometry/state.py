"""The odometry state file: what a restarted localisation continues from, and its rules.

A state file is one JSON object, written whole and atomically a few times a second by its own
thread (never inside the wheel callback):

    {"version": 2, "written": <s since the epoch>, "odometry": {<WheelOdometry.snapshot()>}}

The snapshot names the source instance its encoder reference belongs to (``source``: the
encoder_bridge's instance id, None for a source that sent none), so after a restart the
reference is used only by that very instance still counting; any other source's first sample
is the reference (no motion from it), while the pose is kept.

Reading validates everything before anything is applied: a file that is not a regular file
(a FIFO, /dev/zero), is larger than MAX_BYTES, is not a JSON object, is of another version,
or holds a field of the wrong type, null where a value is needed, or a value out of range
(NaN and infinities included) is refused whole with one line (StateFileError), and the
odometry starts from its configured initial pose.

Writing creates ``<path>.tmp`` exclusively (O_EXCL | O_NOFOLLOW: a planted symlink is removed,
never followed), fsyncs it and renames it over the file. No Zenoh here.
"""

from __future__ import annotations

import os
import stat
import threading
import time
from collections.abc import Callable
from typing import Annotated, Literal

import msgspec
import numpy as np

from ..errors import OdosError
from ..files import replacing
from .parameters import MAX_POSITION_M

#: The format written; a file of any other version is refused.
STATE_VERSION = 2
#: A state file is a few hundred bytes; anything larger is not one (and is never read whole).
MAX_BYTES = 16 * 1024

_Coordinate = Annotated[float, msgspec.Meta(ge=-MAX_POSITION_M, le=MAX_POSITION_M)]  # m
_Angle = Annotated[float, msgspec.Meta(ge=-4.0, le=4.0)]  # rad, wrapped to [-pi, pi)
_Variance = Annotated[float, msgspec.Meta(ge=-1e12, le=1e12)]
_Stamp = Annotated[float, msgspec.Meta(ge=-1e11, le=1e11)]  # s
_WheelAngle = Annotated[float, msgspec.Meta(ge=-1e12, le=1e12)]  # rad, cumulative
_Speed = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]  # rad/s
_Ticks = int  # a counter of up to 64 bits, signed or not: checked in _check_ranges
_Instance = Annotated[str, msgspec.Meta(pattern=r"^[0-9a-f]{16,32}$")]  # schemas.is_instance


class StateFileError(OdosError, ValueError):
    """A state file that is not used; the message names the file and what is wrong, in one
    line (a field name from the file cannot break it)."""

    def __init__(self, message: str):
        super().__init__(message.replace("\r", "\\r").replace("\n", "\\n")[:300])


class OdometryState(msgspec.Struct, forbid_unknown_fields=True):
    """WheelOdometry.snapshot(), typed: every field checked before any is applied."""

    x: _Coordinate
    y: _Coordinate
    theta: _Angle
    cov6: Annotated[list[_Variance], msgspec.Meta(min_length=6, max_length=6)]
    stamp: _Stamp | None
    distance: Annotated[float, msgspec.Meta(ge=0.0, le=1e9)]
    _ref_ticks: tuple[_Ticks, _Ticks] | None
    _ref_angles: tuple[_WheelAngle, _WheelAngle] | None
    _pending_speeds: tuple[_Speed, _Speed] | None
    _offset: _Stamp | None
    #: the encoder source instance the reference belongs to (None: a source that named none)
    source: _Instance | None = None
    #: GyroHeadingFilter.snapshot(): bias, scale, quantisation and the 4x4 covariance
    gyro: Annotated[list[_Variance], msgspec.Meta(min_length=19, max_length=19)] | None = None


class StateFile(msgspec.Struct, forbid_unknown_fields=True):
    version: Literal[2]
    written: Annotated[float, msgspec.Meta(ge=0.0, le=1e11)]  # s since the epoch
    odometry: OdometryState
    #: the robot (namespace) whose state it is; None in a file written before it was kept
    ns: Annotated[str, msgspec.Meta(max_length=256)] | None = None


def validate_snapshot(state) -> OdometryState:
    """A snapshot (a dict, as JSON gives it back) checked whole; raises StateFileError."""
    try:
        checked = msgspec.convert(state, OdometryState)
    except msgspec.ValidationError as exc:
        raise StateFileError(f"state: {exc}") from None
    _check_ranges(checked)
    return checked


def _check_ranges(state: OdometryState, name: str = "state") -> None:
    xx, xy, xt, yy, yt, tt = state.cov6
    if min(xx, yy, tt) < 0.0:
        raise StateFileError(f"{name}: cov6 has a negative variance ({xx!r}, {yy!r}, {tt!r})")
    cov = np.array([[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]])
    # a covariance is positive semi-definite (up to rounding at its own scale): 1e11 off the
    # diagonal with zero variances is no covariance, and would be propagated and published
    if np.linalg.eigvalsh(cov)[0] < -1e-9 * max(1.0, float(np.abs(cov).max())):
        raise StateFileError(f"{name}: cov6 {state.cov6!r} is not a covariance (not PSD)")
    has_reference = (state._ref_ticks, state._ref_angles, state._pending_speeds) != (None,) * 3
    if has_reference and state.stamp is None:
        raise StateFileError(f"{name}: an encoder reference without its stamp (stamp is null)")
    for ticks in state._ref_ticks or ():
        if not -(2**63) <= ticks < 2**64:
            raise StateFileError(f"{name}: _ref_ticks {ticks} does not fit a 64-bit counter")


def encode_state(snapshot: dict, written: float | None = None, ns: str | None = None) -> bytes:
    """The file's bytes for a WheelOdometry snapshot of the robot ``ns``."""
    doc = {"version": STATE_VERSION, "written": time.time() if written is None else written}
    if ns is not None:
        doc["ns"] = ns
    doc["odometry"] = snapshot
    return msgspec.json.encode(doc)


def decode_state(data: bytes, name: str = "state file") -> StateFile:
    """The file's bytes checked whole (JSON object, version, every field's type and range)."""
    if len(data) > MAX_BYTES:
        raise StateFileError(f"{name}: larger than {MAX_BYTES} bytes: not a state file")
    try:
        raw = msgspec.json.decode(data)
    except msgspec.DecodeError as exc:
        raise StateFileError(f"{name}: not JSON ({exc})") from None
    if not isinstance(raw, dict):
        kind = {type(None): "null", list: "array", str: "string", bool: "boolean"}.get(
            type(raw), "number"
        )
        raise StateFileError(f"{name}: a JSON {kind}, not an object")
    if raw.get("version") != STATE_VERSION:
        raise StateFileError(
            f"{name}: version {str(raw.get('version'))[:20]!r}, this odos reads version "
            f"{STATE_VERSION}"
        )
    try:
        state = msgspec.convert(raw, StateFile)
    except msgspec.ValidationError as exc:
        raise StateFileError(f"{name}: {exc}") from None
    _check_ranges(state.odometry, name)
    return state


def read_state_file(path: str) -> StateFile | None:
    """The state at ``path``, checked whole; None when there is no file. Only a regular file of
    at most MAX_BYTES is read (a FIFO is opened without waiting for a writer, a device is not
    read at all); anything else raises StateFileError naming the file."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise StateFileError(f"{path}: cannot open ({exc.strerror})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise StateFileError(f"{path}: not a regular file")
        if info.st_size > MAX_BYTES:
            raise StateFileError(f"{path}: {info.st_size} bytes, a state file is under {MAX_BYTES}")
        data = os.read(fd, MAX_BYTES + 1)
    except OSError as exc:
        raise StateFileError(f"{path}: cannot read ({exc.strerror})") from None
    finally:
        os.close(fd)
    return decode_state(data, path)


def write_state_file(path: str, data: bytes) -> None:
    """Atomically replace ``path`` with ``data`` (odos.files.replacing: an exclusive .tmp,
    never through a symlink, fsynced, renamed). Raises OSError (disk full, ...), leaving no
    .tmp."""
    with replacing(path) as out:
        out.write(data)


class StateWriter:
    """Writes the newest snapshot offered, on its own thread, every ``period_s`` (and at once
    after ``offer(urgent=True)``, e.g. set_pose). ``offer`` only keeps a reference (no I/O), so
    the wheel callback never waits for a disk. A failed write (disk full) is reported through
    ``on_error`` and retried with whatever is newest then: the next good write is current."""

    def __init__(
        self,
        path: str,
        period_s: float = 0.2,
        on_error: Callable | None = None,
        ns: str | None = None,
    ):
        self.path, self.period_s, self.on_error, self.ns = path, period_s, on_error, ns
        self._latest: dict | None = None
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()  # the thread and close() never write at once
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="state-file", daemon=True)
        self._thread.start()

    def offer(self, snapshot: dict, urgent: bool = False) -> None:
        with self._lock:
            self._latest = snapshot
        if urgent:
            self._wake.set()

    def flush(self) -> bool:
        """Write the newest snapshot now (from the calling thread); whether it was written."""
        with self._write_lock:
            return self._flush()

    def _flush(self) -> bool:
        with self._lock:
            snapshot, self._latest = self._latest, None
        if snapshot is None:
            return True
        try:
            write_state_file(self.path, encode_state(snapshot, ns=self.ns))
        except OSError as exc:
            with self._lock:  # keep it unless something newer came meanwhile
                if self._latest is None:
                    self._latest = snapshot
            if self.on_error is not None:
                self.on_error(exc)
            return False
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.period_s)
            self._wake.clear()
            self.flush()

    def close(self) -> None:
        """Stop the thread and write what is newest."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5.0)
        self.flush()
