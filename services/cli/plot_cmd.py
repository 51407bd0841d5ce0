"""``odos plot``: rqt_plot's job. Live from {ns}/odom (and the simulator's ground truth), or
offline from replay outputs (.csv, .tum) and recordings (bag folders)."""

from __future__ import annotations

import argparse
import math
import os
import threading
import time
from pathlib import Path

import msgspec
import numpy as np

from schemas import Keys

from ..bag import BagError, read_bag
from ..logs import LogFormatError, read_pose_log
from ..plotting import Series, plot_series, use_agg
from .common import CliError, add_zenoh, client_session, load

_XYY = (0, 1, 5)


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "plot", help="plot the path, pose and twist (live, or from files), in place of rqt_plot",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos plot --duration 20 --out plots/live   (live, PNG files)\n"
               "  odos plot --window                         (live window, needs a display)\n"
               "  odos plot est.csv run1 --out plots/offline (replay output and a bag)")
    p.add_argument("inputs", nargs="*", help="replay .csv/.tum files or bag folders; none: live")
    p.add_argument("--out", default="odos_plot", help="PNG prefix (default odos_plot)")
    p.add_argument("--duration", type=float, default=10.0, metavar="S",
                   help="live: how long to collect before writing the PNGs")
    p.add_argument("--window", action="store_true", help="live: draw in a window (needs DISPLAY)")
    add_zenoh(p)
    p.set_defaults(func=run)


def series_from_odometry(name: str, rows: list[dict]) -> Series:
    """Odometry messages (plain dicts) -> a Series with twist and the (x, y, yaw) covariance."""
    t = np.array([r["header"]["stamp"]["sec"] + r["header"]["stamp"]["nanosec"] * 1e-9
                  for r in rows])
    pos = [r["pose"]["pose"]["position"] for r in rows]
    q = [r["pose"]["pose"]["orientation"] for r in rows]
    cov = np.array([np.array(r["pose"]["covariance"]).reshape(6, 6)[np.ix_(_XYY, _XYY)]
                    for r in rows])
    return Series(name, t, np.array([p["x"] for p in pos]), np.array([p["y"] for p in pos]),
                  np.array([2 * math.atan2(o["z"], o["w"]) for o in q]),
                  np.array([r["twist"]["twist"]["linear"]["x"] for r in rows]),
                  np.array([r["twist"]["twist"]["angular"]["z"] for r in rows]), cov)


def series_from_poses(name: str, rows: list[dict]) -> Series:
    """PoseStamped messages -> a Series (no twist, no covariance)."""
    t = np.array([r["header"]["stamp"]["sec"] + r["header"]["stamp"]["nanosec"] * 1e-9
                  for r in rows])
    return Series(name, t, np.array([r["pose"]["position"]["x"] for r in rows]),
                  np.array([r["pose"]["position"]["y"] for r in rows]),
                  np.array([2 * math.atan2(r["pose"]["orientation"]["z"],
                                           r["pose"]["orientation"]["w"]) for r in rows]))


def load_inputs(paths: list[str]) -> list[Series]:
    out = []
    for path in paths:
        p = Path(path)
        if p.is_dir():
            by_type: dict[tuple[str, str], list] = {}
            try:
                for key, typename, _, data in read_bag(p):
                    by_type.setdefault((key, typename), []).append(data)
            except (BagError, Exception) as exc:
                raise CliError(f"{path}: cannot read the bag ({exc})") from None
            for (key, typename), rows in sorted(by_type.items()):
                if typename == "nav_msgs/msg/Odometry":
                    out.append(series_from_odometry(f"{p.name}:/{key}", rows))
                elif typename == "geometry_msgs/msg/PoseStamped":
                    out.append(series_from_poses(f"{p.name}:/{key}", rows))
            continue
        try:
            log = read_pose_log(p)
        except LogFormatError as exc:
            raise CliError(str(exc)) from None
        v = w = cov = None
        if p.suffix == ".csv":
            table = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
            v, w = table[:, 4], table[:, 5]
            c = table[:, 6:12]
            cov = np.stack([c[:, [0, 1, 2]], c[:, [1, 3, 4]], c[:, [2, 4, 5]]], axis=1)
        out.append(Series(p.name, log.t, log.x, log.y, log.theta, v, w, cov))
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

    subs = [session.declare_subscriber(keys.odom, keep("odom")),
            session.declare_subscriber(keys.ground_truth, keep("truth"))]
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


def _current(rows, lock) -> list[Series]:
    with lock:
        odom, truth = list(rows["odom"]), list(rows["truth"])
    series = [series_from_odometry("odom", odom)] if odom else []
    if truth:
        series.append(series_from_poses("ground truth", truth))
    return series


def _live_window(rows, lock, args) -> None:
    import matplotlib.pyplot as plt
    plt.ion()
    figures = {"xy": plt.figure("odos: path"), "pose": plt.figure("odos: pose"),
               "twist": plt.figure("odos: twist")}
    start = time.monotonic()
    while plt.get_fignums() and (not args.duration or time.monotonic() - start < args.duration):
        series = _current(rows, lock)
        if series:
            plot_series(series, args.out, figures=figures)
        plt.pause(0.5)
