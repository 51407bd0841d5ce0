"""``odos plot``: rqt_plot's job. Live from {ns}/odom (and the simulator's ground truth), or
offline from replay outputs (.csv, .tum) and recordings (bag folders)."""

from __future__ import annotations

import argparse
import os
import queue
import sys
import threading
import time
from pathlib import Path

import msgspec
import numpy as np

from schemas import Keys

from ..bag import read_bag
from ..plotting import plot_fields, plot_series, pyplot, use_agg
from ..runtime.signals import stop_on_signals
from ..trajectory import Trajectory, read_pose_log
from ..trajectory.messages import from_odometry, from_pose_stamped
from ..trajectory.series import (
    SERIES_BY_NAME,
    FieldPathError,
    field_value,
    numeric,
    parse_key_field,
)
from .common import CliError, add_zenoh, client_session, load
from .topic_cmd import complete_keys
from .topics import Graph, OneFormatPerName, decode_sample, ros_domain, subscription_keys, user_key


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "plot",
        help="plot the path, pose and twist (live, or from files), in place of rqt_plot",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos plot /puzzlebot/odom:twist.twist.linear.x "
        "/puzzlebot/joint_states:velocity[0]\n"
        "                                             (any numeric field, live, as rqt_plot)\n"
        "  odos plot --duration 20 --out plots/live   (live, the default figures, PNG files)\n"
        "  odos plot --window                         (live window, needs a display)\n"
        "  odos plot est.csv run1 --out plots/offline (replay output and a bag)",
    )
    inputs = p.add_argument(
        "inputs",
        nargs="*",
        help="KEY:FIELD to plot live (rqt_plot's /topic/field), or replay .csv/.tum files and "
        "bag folders; none: live odometry and ground truth",
    )
    inputs.completer = complete_keys
    p.add_argument("--out", default="odos_plot", help="PNG prefix (default odos_plot)")
    p.add_argument(
        "--duration",
        type=float,
        default=10.0,
        metavar="S",
        help="live: how long to collect before writing the PNGs (0: until Ctrl-C, or until "
        "the window is closed); Ctrl-C writes what was gathered",
    )
    p.add_argument("--window", action="store_true", help="live: draw in a window (needs DISPLAY)")
    add_zenoh(p)
    p.set_defaults(func=run)


def load_inputs(paths: list[str]) -> list[Trajectory]:
    out = []
    for path in paths:
        p = Path(path)
        if p.suffix == ".mcap" and p.is_file():  # the bag's data file: read its folder
            p = p.parent
        if p.is_dir():
            by_type: dict[tuple[str, str], list] = {}
            for key, typename, _, data in read_bag(p):
                by_type.setdefault((key, typename), []).append(data)
            for (key, typename), rows in sorted(by_type.items()):
                if typename == "nav_msgs/msg/Odometry":
                    out.append(from_odometry(rows, f"{p.name}:/{key}"))
                elif typename == "geometry_msgs/msg/PoseStamped":
                    out.append(from_pose_stamped(rows, f"{p.name}:/{key}"))
            continue
        out.append(read_pose_log(p))
    if not out:
        raise CliError("nothing to plot in " + ", ".join(paths))
    return out


def is_field_spec(text: str) -> bool:
    """``KEY:FIELD`` rather than a file (a file that exists wins)."""
    return ":" in text and not Path(text).exists()


def run(args: argparse.Namespace) -> int:
    specs = [a for a in args.inputs if is_field_spec(a)]
    files = [a for a in args.inputs if a not in specs]
    if specs and files:
        raise CliError(f"give KEY:FIELD series (live) or files ({files[0]}), not both in one plot")
    if files:
        use_agg()
        for path in plot_series(load_inputs(files), args.out):
            print(f"wrote {path}")
        return 0
    if args.duration < 0:
        raise CliError(f"--duration {args.duration}: seconds >= 0")
    if args.window and not os.environ.get("DISPLAY"):
        raise CliError("--window needs a display (DISPLAY is not set); drop --window for PNGs")
    if not args.window:
        use_agg()
    if specs:
        return _plot_fields(args, specs)
    loaded = load(args)
    keys = Keys(loaded.settings.ns)
    session = client_session(loaded)
    rows: dict[str, list] = {"odom": [], "truth": [], "joints": []}
    lock = threading.Lock()

    def keep(name):
        def on(sample):
            with lock:
                rows[name].append(msgspec.msgpack.decode(sample.payload.to_bytes()))

        return on

    stop = stop_on_signals()  # Ctrl-C and SIGTERM end the collection; what was gathered is written
    subs = [
        session.declare_subscriber(keys.odom, keep("odom")),
        session.declare_subscriber(keys.ground_truth, keep("truth")),
        session.declare_subscriber(keys.joint_states, keep("joints")),
    ]
    try:
        if args.window:
            _live_window(rows, lock, args, stop)
        else:
            stop.wait(args.duration or None)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
    series = _current(rows, lock)
    if not series:
        raise CliError(f"no odometry on {keys.odom}; is `odos up` running and -e right?")
    for path in plot_series(series, args.out, wheels=_wheel_speeds(rows, lock)):
        print(f"wrote {path}")
    return 0


class FieldSeries:
    """The live values of KEY:FIELD specs, gathered off Zenoh's threads (callbacks only
    enqueue; decoding happens in :meth:`drain`)."""

    def __init__(self, session, specs: list[str], domain: int):
        self.specs = [(spec, *parse_key_field(spec)) for spec in specs]
        self.points: dict[str, tuple[list, list]] = {spec: ([], []) for spec in specs}
        self.problems: dict[str, str] = {}
        self.inbox: queue.Queue = queue.Queue()
        self.graph = Graph(session, 0.5)  # the types of ROS 2 bridge keys
        self.one_format = OneFormatPerName()
        self.t0 = time.monotonic()
        keys = sorted({user_key(key) for _, key, _ in self.specs})
        self.subs = [
            session.declare_subscriber(k, lambda s: self.inbox.put((time.monotonic(), s)))
            for key in keys
            for k in subscription_keys(key, domain)
        ]

    def drain(self) -> None:
        while True:
            try:
                t, sample = self.inbox.get_nowait()
            except queue.Empty:
                return
            d = decode_sample(sample, self.graph)
            if not self.one_format.accept(d.name, d.fmt):
                continue
            for spec, key, field in self.specs:
                if d.name.strip("/") != key:
                    continue
                try:
                    value = numeric(field_value(d.data, field))
                except FieldPathError as exc:
                    self.problems[spec] = f"{spec}: {exc} in {d.ros_type}"
                    continue
                if value is None:
                    self.problems.setdefault(spec, f"{spec}: not a number in {d.ros_type}")
                    continue
                ts, vs = self.points[spec]
                ts.append(t - self.t0)
                vs.append(value)

    def series(self) -> dict[str, tuple]:
        return {spec: (np.asarray(t), np.asarray(v)) for spec, (t, v) in self.points.items() if t}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _plot_fields(args, specs: list[str]) -> int:
    loaded = load(args)
    session = client_session(loaded)
    stop = stop_on_signals()  # Ctrl-C and SIGTERM end the collection; what was gathered is written
    fields = None
    try:
        fields = FieldSeries(session, specs, ros_domain(loaded))
        if args.window:
            plt = pyplot()
            plt.ion()
            figure = plt.figure("odos plot")
            start = time.monotonic()
            while not stop.is_set() and plt.get_fignums():
                if args.duration and time.monotonic() - start >= args.duration:
                    break
                fields.drain()
                plot_fields(fields.series(), args.out, figure=figure)
                plt.pause(0.3)
        else:
            start = time.monotonic()
            while not stop.wait(0.2):
                fields.drain()
                if args.duration and time.monotonic() - start >= args.duration:
                    break
        fields.drain()
    finally:
        if fields is not None:
            fields.close()
        session.close()
    series = fields.series()
    for spec in specs:
        if spec not in series:
            print(
                f"odos plot: {fields.problems.get(spec, f'{spec}: nothing arrived')}",
                file=sys.stderr,
            )
    if not series:
        raise CliError(
            "nothing to plot; is `odos up` running, -e right, and the field there? (odos "
            "topic echo KEY --once shows a message's fields)"
        )
    print(f"wrote {plot_fields(series, args.out)}")
    return 0


WHEEL_SERIES = ("wheel_right", "wheel_left")


def _wheel_speeds(rows, lock) -> dict[str, tuple]:
    """The joint_states wheel speeds of the default series (odos/trajectory/series.py), by their
    stamps; a message without them is skipped."""
    with lock:
        joints = list(rows["joints"])
    out: dict[str, tuple[list, list]] = {name: ([], []) for name in WHEEL_SERIES}
    for msg in joints:
        try:
            stamp = field_value(msg, "header.stamp")
            t = float(stamp["sec"]) + float(stamp["nanosec"]) * 1e-9
        except (FieldPathError, KeyError, TypeError, ValueError):
            continue
        for name in WHEEL_SERIES:
            try:
                value = numeric(field_value(msg, SERIES_BY_NAME[name].field))
            except FieldPathError:
                value = None
            if value is not None:
                out[name][0].append(t)
                out[name][1].append(value)
    return {name: (np.asarray(t), np.asarray(v)) for name, (t, v) in out.items() if t}


def _current(rows, lock) -> list[Trajectory]:
    with lock:
        odom, truth = list(rows["odom"]), list(rows["truth"])
    series = [from_odometry(odom, "odom")] if odom else []
    if truth:
        series.append(from_pose_stamped(truth, "ground truth"))
    return series


def _live_window(rows, lock, args, stop) -> None:
    plt = pyplot()
    plt.ion()
    figures = {
        "xy": plt.figure("odos: path"),
        "pose": plt.figure("odos: pose"),
        "twist": plt.figure("odos: twist"),
        "wheels": plt.figure("odos: wheels"),
    }
    start = time.monotonic()
    while (
        not stop.is_set()
        and plt.get_fignums()
        and (not args.duration or time.monotonic() - start < args.duration)
    ):
        series = _current(rows, lock)
        if series:
            plot_series(series, args.out, figures=figures, wheels=_wheel_speeds(rows, lock))
        plt.pause(0.5)
