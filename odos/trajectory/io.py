"""Readers and writers of trajectory and wheel logs. No middleware here.

Inputs (time in seconds):
- CSV with a header: ``t,wr,wl`` (wheel speeds, rad/s), ``t,ticks_r,ticks_l`` (cumulative ticks),
  ``t,phi_r,phi_l`` (cumulative wheel angles, rad) or ``t,v,w`` (body twist, m/s and rad/s);
- MRCLAM ``RobotN_Odometry.dat`` (t, v, w) and ``RobotN_Groundtruth.dat`` (t, x, y, heading);
- TUM trajectories ``t x y z qx qy qz qw``;
- gyro logs ``t,gz`` (yaw rate, rad/s, the mean over the interval before each stamp), or a
  fourth column ``gz`` of a wheel CSV (its own stamps are the wheels').
"""

from __future__ import annotations

import io
import math
import mmap
import re
import stat
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib import format as npformat

from ..errors import OdosError
from ..files import replacing
from ..geometry import QUATERNION_NORM2_TOLERANCE, wrap_angle, yaw_from_quaternion
from .trajectory import Trajectory

CSV_COLUMNS = {
    ("t", "wr", "wl"): "speeds",
    ("t", "ticks_r", "ticks_l"): "ticks",
    ("t", "phi_r", "phi_l"): "angles",
    ("t", "v", "w"): "twist",
}


class LogFormatError(OdosError, ValueError):
    """A file that is not in the format it was taken for; the message names the file."""


@dataclass
class WheelLog:
    kind: str  # speeds, ticks, angles or twist (see odos.odometry.INPUT_KINDS)
    t: np.ndarray
    right: np.ndarray  # wr, ticks_r, phi_r or v
    left: np.ndarray  # wl, ticks_l, phi_l or w
    #: the log holds commands, not measurements (MRCLAM): each holds until the next sample
    holds_commands: bool = False
    #: a gyro recorded with the wheels (a ``gz`` column), if any
    imu: ImuLog | None = None


@dataclass
class ImuLog:
    """Yaw rates: stamps (s) and gz (rad/s)."""

    t: np.ndarray
    gz: np.ndarray


def read_imu_log(path: str | Path) -> ImuLog:
    """``t,gz`` CSV, or the ``gz`` column of a wheel CSV."""
    path = Path(path)
    text = _read_text(path)
    header, _, body = text.partition("\n")
    cols = [c.strip() for c in header.split(",")]
    if cols[:1] != ["t"] or "gz" not in cols:
        raise LogFormatError(
            f"{path}:1: header {header.strip()[:80]!r} has no t and gz columns "
            f"(t,gz or a wheel log with a gz column)"
        )
    data = read_table(path, body, cols, first_line=2)
    if not len(data):
        raise LogFormatError(f"{path}: no gyro samples in it")
    return ImuLog(data[:, 0], data[:, cols.index("gz")])


def read_table(
    path: Path,
    body: str,
    names,
    first_line: int = 1,
    delimiter: str | None = ",",
    integer: tuple[int, ...] = (),
) -> np.ndarray:
    """The rows of ``body`` (the file from line ``first_line`` on) as floats, one column per
    name; blank lines and ``#`` comments are skipped. ``delimiter`` None: whitespace (commas
    allowed too). Columns in ``integer`` must hold whole numbers (tick counters).

    Every row is checked as a row: a ragged row, a cell that is not a number or a fraction in a
    counter column raises LogFormatError naming the file, the line and the column; nothing is
    ever shifted into another column. Clean files take numpy's C reader (strict per cell); only
    a file it refuses is scanned in Python, to name the first bad line."""
    columns = len(names)
    if delimiter is None and "," in body:
        body = body.replace(",", " ")
    source, skip = io.StringIO(body), 0
    if delimiter == "," and first_line > 1:  # numpy's reader takes the file itself 20 % faster
        source, skip = path, first_line - 1
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty body: reported as no rows, not a warning
            data = np.loadtxt(
                source,
                delimiter=delimiter,
                comments="#",
                ndmin=2,
                dtype=float,
                skiprows=skip,
                encoding="utf-8",
            )
    except ValueError:
        data = None
    if data is not None and data.size == 0:
        return np.empty((0, columns))
    if data is None or not _clean(data, columns, integer):
        return _by_chunks(path, body, names, first_line, delimiter, integer)
    return data


def _clean(data: np.ndarray, columns: int, integer: tuple[int, ...]) -> bool:
    return data.shape[1] == columns and all(
        np.array_equal(data[:, c], np.floor(data[:, c])) for c in integer
    )


#: characters of a refused file numpy's reader takes at a time while the bad row is looked for
_CHUNK_CHARS = 1 << 20


def _by_chunks(path, body, names, first_line, delimiter, integer) -> np.ndarray:
    """A file numpy's reader refused, read again a megabyte at a time: clean chunks by numpy,
    the first refused one row by row (_rows names its bad line). A bad last line of a 10
    million line log is found in seconds, not after building every row in Python."""
    columns, tables, start, line = len(names), [], 0, first_line
    while start < len(body):
        end = body.find("\n", start + _CHUNK_CHARS)
        end = len(body) if end < 0 else end + 1
        chunk = body[start:end]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # a chunk of comments only: no rows
                data = np.loadtxt(
                    io.StringIO(chunk), delimiter=delimiter, comments="#", ndmin=2, dtype=float
                )
        except ValueError:
            data = None
        if data is None or (data.size and not _clean(data, columns, integer)):
            data = _rows(path, chunk, names, line, delimiter, integer)
        if data.size:
            tables.append(data)
        start, line = end, line + chunk.count("\n")
    return np.concatenate(tables) if tables else np.empty((0, columns))


#: a number as a log writes it (Python's float() also takes "1_000" and other spellings no log
#: writer produces; those are refused)
_NUMBER = re.compile(
    r"[+-]?(?:\d+\.?\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?|nan|inf(?:inity)?)", re.IGNORECASE
)


def _rows(path, body, names, first_line, delimiter, integer) -> np.ndarray:
    """Row by row: the table, or LogFormatError for the first row that is not ``len(names)``
    numbers (the file, the line, the column)."""
    columns = len(names)
    rows = []
    for number, line in enumerate(body.split("\n"), start=first_line):
        content = line.split("#", 1)[0].strip()
        if not content:
            continue
        cells = [c.strip() for c in content.split(delimiter)]
        if len(cells) != columns:
            missing = len(cells) < columns
            raise LogFormatError(
                f"{path}:{number}: {len(cells)} cells, expected {columns} ({','.join(names)}): "
                f"column {min(len(cells), columns) + 1} {'missing' if missing else 'extra'}"
            )
        row = []
        for col, (name, cell) in enumerate(zip(names, cells, strict=True), start=1):
            if not _NUMBER.fullmatch(cell):
                raise LogFormatError(
                    f"{path}:{number}: column {col} ({name}): {cell[:40]!r} is not a number"
                )
            value = float(cell)
            if col - 1 in integer and not (math.isfinite(value) and value == math.floor(value)):
                raise LogFormatError(
                    f"{path}:{number}: column {col} ({name}): {cell[:40]!r} is not a whole "
                    f"number of ticks"
                )
            row.append(value)
        rows.append(row)
    return np.array(rows, dtype=float).reshape(-1, columns)


def _read_text(path: Path) -> str:
    """The file as text, or LogFormatError: a directory or device, a binary file (a NUL byte)
    or bytes that are not UTF-8 are named with the line and column where they are."""
    try:
        mode = path.stat().st_mode
        if stat.S_ISDIR(mode) or stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
            raise LogFormatError(f"{path}: not a log file (a directory or a device)")
        raw = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read ({exc.strerror})") from None
    nul = raw.find(b"\0")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        nul = exc.start if nul < 0 else min(nul, exc.start)
    if nul >= 0:
        line = raw.count(b"\n", 0, nul) + 1
        column = nul - (raw.rfind(b"\n", 0, nul) + 1) + 1
        raise LogFormatError(
            f"{path}:{line}: column {column}: byte 0x{raw[nul]:02x} is not text "
            f"(a binary file, not a log)"
        )
    text = text.removeprefix("\ufeff")  # a byte-order mark (a spreadsheet's UTF-8 export)
    return text.replace("\r\n", "\n") if "\r" in text else text


def _is_mrclam(text: str) -> bool:
    """MRCLAM files open with the dataset's name in their comment header."""
    return "UTIAS Multi-Robot" in text[:400]


def _is_mrclam_odometry(text: str) -> bool:
    """An MRCLAM Odometry.dat (t, v, w): a wheel log of that dataset."""
    return "forward velocity" in text[:400]


def _wheel_csv_columns(header: str) -> tuple[tuple[str, ...], str | None, bool]:
    """A CSV header's columns, the wheel log kind they name (CSV_COLUMNS; None: no wheel log)
    and whether a fourth column gz carries the gyro."""
    cols = tuple(c.strip() for c in header.split(","))
    with_gyro = len(cols) == 4 and cols[3] == "gz"
    return cols, CSV_COLUMNS.get(cols[:3] if with_gyro else cols), with_gyro


def _is_wheel_log(text: str, header: str) -> bool:
    """Whether ``text`` (its first line ``header``) is a wheel log: a CSV with a wheel header
    or an MRCLAM Odometry.dat."""
    if _is_mrclam(text):
        return _is_mrclam_odometry(text)
    return _wheel_csv_columns(header)[1] is not None


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a .npz (numpy's own binary columns: no parsing). Members stored
    uncompressed, as np.savez and odos write them, are mapped in place (copy on write): no copy
    is made, the pages are read when the replay reaches them; compressed members
    (np.savez_compressed) are read by numpy."""
    try:
        arrays = _map_npz(path)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise LogFormatError(f"{path}: not a readable .npz ({exc})") from None
    lengths = {k: a.shape for k, a in arrays.items()}
    for name, a in arrays.items():
        if a.ndim != 1 or a.dtype.kind not in "iuf":
            raise LogFormatError(f"{path}: array {name!r} is not one column of numbers")
    if len({a.shape for a in arrays.values()}) > 1:
        raise LogFormatError(f"{path}: the arrays differ in length ({lengths})")
    return arrays


_NPY_READERS = {(1, 0): npformat.read_array_header_1_0, (2, 0): npformat.read_array_header_2_0}


def _map_npz(path: Path) -> dict[str, np.ndarray]:
    arrays = {}
    with open(path, "rb") as fh, zipfile.ZipFile(fh) as zf:
        whole = None
        for info in zf.infolist():
            name = info.filename.removesuffix(".npy")
            fh.seek(info.header_offset)
            local = fh.read(30)  # the member's local header: its name and extra field follow
            if info.compress_type != zipfile.ZIP_STORED or local[:4] != b"PK\x03\x04":
                with zf.open(info) as member:
                    arrays[name] = npformat.read_array(member, allow_pickle=False)
                continue
            start = info.header_offset + 30 + int.from_bytes(local[26:28], "little")
            start += int.from_bytes(local[28:30], "little")
            fh.seek(start)
            version = npformat.read_magic(fh)
            if version not in _NPY_READERS:
                raise ValueError(f"array {name!r}: .npy format {version} not supported")
            shape, fortran, dtype = _NPY_READERS[version](fh)
            if dtype.hasobject:
                raise ValueError(f"array {name!r} holds Python objects")
            offset, count = fh.tell(), math.prod(shape)
            if offset + count * dtype.itemsize > start + info.file_size:
                raise ValueError(f"array {name!r} is shorter than its header says")
            if whole is None:
                whole = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_COPY)
            flat = np.frombuffer(whole, dtype=dtype, count=count, offset=offset)
            arrays[name] = flat.reshape(shape, order="F" if fortran else "C")
    return arrays


def read_wheel_log_npz(path: Path) -> WheelLog:
    """A wheel log as .npz: arrays named like a CSV's columns (t, wr, wl | t, ticks_r, ticks_l |
    t, phi_r, phi_l | t, v, w; optionally gz)."""
    arrays = _read_npz(path)
    found = next(
        ((cols, kind) for cols, kind in CSV_COLUMNS.items() if all(c in arrays for c in cols)),
        None,
    )
    if found is None:
        known = " or ".join(",".join(c) for c in CSV_COLUMNS)
        raise LogFormatError(f"{path}: arrays {sorted(arrays)} are none of {known}")
    cols, kind = found
    t, right, left = (arrays[c] for c in cols)
    if kind == "ticks":
        for c in cols[1:]:
            if arrays[c].dtype.kind not in "iu":
                raise LogFormatError(f"{path}: array {c!r}: ticks must be integers")
        right, left = np.asarray(right, np.int64), np.asarray(left, np.int64)
    else:  # float64 columns are used as they are mapped (no copy)
        right, left = np.asarray(right, float), np.asarray(left, float)
    t = np.asarray(t, float)
    imu = ImuLog(t, np.asarray(arrays["gz"], float)) if "gz" in arrays else None
    return WheelLog(kind, t, right, left, imu=imu)


def read_wheel_log(path: str | Path) -> WheelLog:
    """A wheel log (CSV, .npz or an MRCLAM Odometry.dat) with at least one sample."""
    path = Path(path)
    log = _read_wheel_log(path)
    if not len(log.t):
        raise LogFormatError(f"{path}: no samples in it")
    return log


def _read_wheel_log(path: Path) -> WheelLog:
    if path.suffix == ".npz":
        return read_wheel_log_npz(path)
    text = _read_text(path)
    if _is_mrclam(text):
        if not _is_mrclam_odometry(text):
            raise LogFormatError(f"{path}: an MRCLAM file, but not an Odometry.dat (t, v, w)")
        data = read_table(path, text, ("t", "v", "w"), delimiter=None)
        return WheelLog("twist", data[:, 0], data[:, 1], data[:, 2], holds_commands=True)
    header, _, body = text.partition("\n")
    cols, kind, with_gyro = _wheel_csv_columns(header)
    if kind is None:
        known = " or ".join(",".join(c) for c in CSV_COLUMNS)
        raise LogFormatError(
            f"{path}:1: header {header.strip()[:80]!r} is none of {known} "
            f"(each optionally with a fourth column gz)"
        )
    data = read_table(path, body, cols, first_line=2, integer=(1, 2) if kind == "ticks" else ())
    imu = ImuLog(data[:, 0], data[:, 3]) if with_gyro else None
    if kind == "ticks":
        return WheelLog(
            kind, data[:, 0], data[:, 1].astype(np.int64), data[:, 2].astype(np.int64), imu=imu
        )
    return WheelLog(kind, data[:, 0], data[:, 1], data[:, 2], imu=imu)


TUM_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")


def read_pose_log(path: str | Path) -> Trajectory:
    """A TUM file, an MRCLAM Groundtruth.dat or an odos replay CSV or .npz: at least one pose,
    every stamp and pose finite (LogFormatError naming the pose and the field otherwise)."""
    path = Path(path)
    return _usable_poses(_read_poses(path), path)


def _usable_poses(traj: Trajectory, path: Path) -> Trajectory:
    if len(traj.t) == 0:
        raise LogFormatError(f"{path}: no poses in it")
    for field in ("t", "x", "y", "theta"):
        values = np.asarray(getattr(traj, field), dtype=float)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            i = int(bad[0])
            raise LogFormatError(
                f"{path}: pose {i + 1} has {field} = {float(values[i])!r} ({bad.size} poses "
                f"like it): a pose log must be finite"
            )
    back = np.flatnonzero(np.diff(np.asarray(traj.t, dtype=float)) < 0)
    if back.size:  # the metrics pair poses by time: out of order, they pair the wrong ones
        i = int(back[0]) + 1
        raise LogFormatError(
            f"{path}: pose {i + 1} at t = {traj.t[i]:.6f} s is before pose {i} "
            f"(t = {traj.t[i - 1]:.6f} s; {back.size} steps back like it): a pose log must "
            f"be in time order"
        )
    return traj


def _read_poses(path: Path) -> Trajectory:
    if path.suffix == ".npz":
        a = _read_npz(path)
        if not all(c in a for c in ("t", "x", "y", "theta")):
            raise LogFormatError(f"{path}: arrays {sorted(a)} lack t, x, y and theta")
        traj = Trajectory(a["t"], a["x"], a["y"], a["theta"], name=path.name)
        if all(c in a for c in NPZ_COLUMNS[:12]):
            traj.v, traj.w = a["v"], a["w"]
            c = [a[k] for k in NPZ_COLUMNS[6:12]]
            traj.cov = np.stack(
                [
                    np.stack([c[0], c[1], c[2]], 1),
                    np.stack([c[1], c[3], c[4]], 1),
                    np.stack([c[2], c[4], c[5]], 1),
                ],
                axis=1,
            )
        return traj
    text = _read_text(path)
    header = text.partition("\n")[0]
    if _is_wheel_log(text, header):
        raise LogFormatError(
            f"{path}: a wheel log ({header.strip()[:60]!r}), not a pose log: make its poses "
            f"first, `odos replay {path} --out est.tum`, then use est.tum"
        )
    if _is_mrclam(text):
        data = read_table(path, text, ("t", "x", "y", "heading"), delimiter=None)
        return Trajectory(data[:, 0], data[:, 1], data[:, 2], data[:, 3], name=path.name)
    if text.startswith("t,x,y,theta"):
        header, _, body = text.partition("\n")
        names = [c.strip() for c in header.split(",")]
        data = read_table(path, body, names, first_line=2)
        traj = Trajectory(data[:, 0], data[:, 1], data[:, 2], data[:, 3], name=path.name)
        if names == CSV_HEADER.split(","):  # odos replay's CSV: twist and covariance too
            traj.v, traj.w = data[:, 4], data[:, 5]
            c = data[:, 6:12]
            traj.cov = np.stack([c[:, [0, 1, 2]], c[:, [1, 3, 4]], c[:, [2, 4, 5]]], axis=1)
        return traj
    data = read_table(path, text, TUM_COLUMNS, delimiter=None)
    norm2 = np.einsum("ij,ij->i", data[:, 4:8], data[:, 4:8])
    with np.errstate(invalid="ignore"):  # a NaN is named by _usable_poses
        bad = np.flatnonzero(np.abs(norm2 - 1.0) >= QUATERNION_NORM2_TOLERANCE)
    if bad.size:  # (0, 0, 0, 0) or (0, 0, 0, 5): no rotation, whatever atan2 makes of it
        i = int(bad[0])
        raise LogFormatError(
            f"{path}: pose {i + 1} has a quaternion of norm {math.sqrt(norm2[i]):.6g} "
            f"(qx qy qz qw = {' '.join(f'{q:g}' for q in data[i, 4:8])}; {bad.size} poses "
            f"like it): a rotation's is 1"
        )
    yaw = yaw_from_quaternion(data[:, 4], data[:, 5], data[:, 6], data[:, 7])
    return Trajectory(data[:, 0], data[:, 1], data[:, 2], yaw, name=path.name)


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """TUM: t x y z qx qy qz qw (planar: z = qx = qy = 0)."""
    half = np.asarray(traj.theta) / 2
    table = np.column_stack(
        [
            traj.t,
            traj.x,
            traj.y,
            np.zeros_like(half),
            np.zeros_like(half),
            np.zeros_like(half),
            np.sin(half),
            np.cos(half),
        ]
    )
    # a stopped write leaves the old file as it was
    with replacing(path, through_links=True) as out:
        np.savetxt(out, table, fmt=["%.9f"] + ["%.9g"] * 7, delimiter=" ")


CSV_HEADER = "t,x,y,theta,v,w,cov_xx,cov_xy,cov_xtheta,cov_yy,cov_ytheta,cov_thetatheta"


def write_csv(path: str | Path, traj: Trajectory) -> None:
    """Pose, twist and the (x, y, theta) covariance's six entries, one row per pose."""
    cov = np.asarray(traj.cov)
    table = np.column_stack(
        [
            traj.t,
            traj.x,
            traj.y,
            traj.theta,
            traj.v,
            traj.w,
            cov[:, 0, 0],
            cov[:, 0, 1],
            cov[:, 0, 2],
            cov[:, 1, 1],
            cov[:, 1, 2],
            cov[:, 2, 2],
        ]
    )
    with replacing(path, through_links=True) as out:
        np.savetxt(
            out, table, fmt=["%.9f"] + ["%.12g"] * 11, delimiter=",", header=CSV_HEADER, comments=""
        )


NPZ_COLUMNS = CSV_HEADER.split(",") + ["status"]


def write_npz(path: str | Path, traj: Trajectory) -> None:
    """The CSV's columns (and the integrator's status per row) as numpy arrays, uncompressed:
    10 million poses in about a second where text formatting takes a minute. Each column is
    streamed into its member in slices through one buffer (np.savez copies every column whole
    into a new bytes object first, and a strided covariance entry twice)."""
    cov = np.asarray(traj.cov)
    columns = [traj.t, traj.x, traj.y, traj.theta, traj.v, traj.w]
    columns += [cov[:, 0, 0], cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 1], cov[:, 1, 2], cov[:, 2, 2]]
    columns.append(traj.status)
    buffer = np.empty(_WRITE_SLICE)
    # a name without .npz is kept as given (np.savez would add the suffix)
    with (
        replacing(path, through_links=True) as out,
        zipfile.ZipFile(out, "w", zipfile.ZIP_STORED, allowZip64=True) as zf,
    ):
        for name, column in zip(NPZ_COLUMNS, columns, strict=True):
            column = np.asarray(column)
            with zf.open(f"{name}.npy", "w", force_zip64=True) as member:
                npformat.write_array_header_1_0(member, npformat.header_data_from_array_1_0(column))
                for lo in range(0, len(column), _WRITE_SLICE):
                    part = column[lo : lo + _WRITE_SLICE]
                    if not part.flags.c_contiguous:  # a covariance entry: gathered first
                        gathered = buffer[: len(part)]
                        np.copyto(gathered, part)
                        part = gathered
                    member.write(part.data.cast("B"))


_WRITE_SLICE = 1 << 17  # elements per write: 1 MB, in the caches


def interpolate_pose(log: Trajectory, t: np.ndarray) -> Trajectory:
    """The pose at times t: linear in x, y and in the unwrapped heading."""
    order = np.argsort(log.t, kind="stable")
    ts, keep = np.unique(log.t[order], return_index=True)
    idx = order[keep]
    theta = np.unwrap(log.theta[idx])
    out_theta = np.interp(t, ts, theta)
    return Trajectory(
        np.asarray(t),
        np.interp(t, ts, log.x[idx]),
        np.interp(t, ts, log.y[idx]),
        wrap_angle(out_theta),
    )
