"""``odos plot``: rqt_plot's job. Live from {ns}/odom (and the simulator's ground truth), or
offline from replay outputs (.csv, .tum) and recordings (bag folders)."""

from __future__ import annotations

import argparse
import os
import threading
import time
from pathlib import Path

import msgspec

from schemas import Keys

from ..bag import read_bag
from ..plotting import plot_series, pyplot, use_agg
from ..trajectory import Trajectory, read_pose_log
from ..trajectory.messages import from_odometry, from_pose_stamped
from .common import CliError, add_zenoh, client_session, load


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "plot",
        help="plot the path, pose and twist (live, or from files), in place of rqt_plot",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos plot --duration 20 --out plots/live   (live, PNG files)\n"
        "  odos plot --window                         (live window, needs a display)\n"
        "  odos plot est.csv run1 --out plots/offline (replay output and a bag)",
    )
    p.add_argument("inputs", nargs="*", help="replay .csv/.tum files or bag folders; none: live")
    p.add_argument("--out", default="odos_plot", help="PNG prefix (default odos_plot)")
    p.add_argument(
        "--duration",
        type=float,
        default=10.0,
        metavar="S",
        help="live: how long to collect before writing the PNGs",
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


def run(args: argparse.Namespace) -> int:
    if args.inputs:
        use_agg()
        for path in plot_series(load_inputs(args.inputs), args.out):
            print(f"wrote {path}")
        return 0
    if args.window and not os.environ.get("DISPLAY"):
        raise CliError("--window needs a display (DISPLAY is not set); drop --window for PNGs")
    if not args.window:
        use_agg()
    loaded = load(args)
    keys = Keys(loaded.settings.ns)
    session = client_session(loaded)
    rows: dict[str, list] = {"odom": [], "truth": []}
    lock = threading.Lock()

    def keep(name):
        def on(sample):
            with lock:
                rows[name].append(msgspec.msgpack.decode(sample.payload.to_bytes()))

        return on

    subs = [
        session.declare_subscriber(keys.odom, keep("odom")),
        session.declare_subscriber(keys.ground_truth, keep("truth")),
    ]
    try:
        if args.window:
            _live_window(rows, lock, args)
        else:
            time.sleep(args.duration)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
    series = _current(rows, lock)
    if not series:
        raise CliError(f"no odometry on {keys.odom}; is `odos up` running and -e right?")
    for path in plot_series(series, args.out):
        print(f"wrote {path}")
    return 0


def _current(rows, lock) -> list[Trajectory]:
    with lock:
        odom, truth = list(rows["odom"]), list(rows["truth"])
    series = [from_odometry(odom, "odom")] if odom else []
    if truth:
        series.append(from_pose_stamped(truth, "ground truth"))
    return series


def _live_window(rows, lock, args) -> None:
    plt = pyplot()
    plt.ion()
    figures = {
        "xy": plt.figure("odos: path"),
        "pose": plt.figure("odos: pose"),
        "twist": plt.figure("odos: twist"),
    }
    start = time.monotonic()
    while plt.get_fignums() and (not args.duration or time.monotonic() - start < args.duration):
        series = _current(rows, lock)
        if series:
            plot_series(series, args.out, figures=figures)
        plt.pause(0.5)
