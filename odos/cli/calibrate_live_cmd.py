"""``odos calibrate live``: drive the robot through a calibration path over cmd_vel, record its
wheels and a pose reference, fit, write the result and say what changed.

With ``--truth KEY`` (geometry_msgs/PoseStamped or nav_msgs/Odometry: the simulator's
``{ns}/ground_truth``, or a motion-capture stream over ROS 2, e.g. a VRPN or OptiTrack bridge's
topic as rmw_zenoh or zenoh-bridge-ros2dds publishes it) the run is fitted by ``odos calibrate``.
The robot stops at once if the reference goes silent for ``--truth-timeout`` or leaves the
safety box (``--box`` m around the start). Without a reference, ``--path umbmark`` walks the
user through UMBmark's tape-measure procedure and ``odos calibrate umbmark``."""

from __future__ import annotations

import argparse
import math
import threading
import time
import tomllib
from pathlib import Path

import numpy as np

from ..config import add_config_arguments, flags_from_args, load_config
from ..tf import yaw_from_quaternion
from ..trajectory import Trajectory, write_tum
from .common import CliError, client_session, load
from .topics import Graph, decode_sample, ros_domain, subscription_keys, user_key

RATE_HZ = 20.0  # cmd_vel rate: a command holds well within encoder_bridge's cmd_vel_timeout


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "calibrate-live",
        help="drive a calibration path over cmd_vel, record the wheels and the truth, fit "
        "(also: odos calibrate live)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos calibrate live --path umbmark --side 1 "
        "--truth puzzlebot/ground_truth --out calib.toml\n"
        "  odos calibrate live --path figure8 --radius 0.5 --truth mocap/puzzlebot/pose\n"
        "  odos calibrate live --path umbmark --side 2     (no motion capture: a tape)\n\n"
        + __doc__.split("\n\n", 1)[1],
    )
    p.add_argument("--path", required=True, choices=["umbmark", "circles", "figure8"])
    p.add_argument(
        "--truth", metavar="KEY", help="the pose reference's key (PoseStamped or Odometry)"
    )
    p.add_argument("--side", type=float, default=1.0, metavar="M", help="square side (umbmark), m")
    p.add_argument("--radius", type=float, default=0.5, metavar="M", help="circle radius, m")
    p.add_argument("--speed", type=float, default=0.2, metavar="M/S", help="linear speed")
    p.add_argument("--turn-rate", type=float, default=1.0, metavar="RAD/S", help="spin rate")
    p.add_argument("--box", type=float, default=4.0, metavar="M", help="safety box side, m")
    p.add_argument("--truth-timeout", type=float, default=0.5, metavar="S")
    p.add_argument("--runs", type=int, default=1, help="squares per direction (tape-measure mode)")
    p.add_argument("--out", default="calib.toml", help="TOML to write (default calib.toml)")
    add_config_arguments(p, ["kinematics", "localisation"])
    p.set_defaults(func=run)


def plan(args) -> list[tuple[float, float, float]]:
    """(v m/s, w rad/s, seconds) segments: standing still first and last (the clock offset and
    the noise see the start and the end)."""
    v, w = args.speed, args.turn_rate
    if min(v, w, args.side, args.radius) <= 0:
        raise CliError("--speed, --turn-rate, --side and --radius must be > 0")
    still = [(0.0, 0.0, 1.0)]
    if args.path == "umbmark":
        side = [(v, 0.0, args.side / v)]
        square = [s for _ in range(4) for s in (*side, (0.0, w, math.pi / 2 / w))]
        back = [(a, -b, c) for a, b, c in square]
        return still + square + still + back + still
    lap = 2 * math.pi * args.radius / v
    circle = [(v, v / args.radius, lap)]
    if args.path == "circles":
        return still + circle + still + [(v, -v / args.radius, lap)] + still
    return still + circle + [(v, -v / args.radius, lap)] + still  # figure8


def _pose_of(data) -> tuple[float, float, float, float] | None:
    """(stamp s, x, y, yaw) of a PoseStamped or an Odometry (plain data, ROS field names)."""
    try:
        pose = data["pose"]
        pose = pose.get("pose", pose)  # Odometry: pose.pose
        stamp = data["header"]["stamp"]
        sec = stamp.get("sec", 0) + stamp.get("nanosec", 0) * 1e-9
        q = pose["orientation"]
        yaw = float(yaw_from_quaternion(q["x"], q["y"], q["z"], q["w"]))
        return sec, float(pose["position"]["x"]), float(pose["position"]["y"]), yaw
    except (KeyError, TypeError):
        return None


class Recording:
    """What the subscribers saw (their callbacks only append, under the lock)."""

    def __init__(self, graph=None):
        self.lock = threading.Lock()
        self.graph = graph
        self.wheels: list[tuple] = []
        self.truth: list[tuple] = []
        self.truth_seen = 0.0  # monotonic s of the newest reference sample
        self.bad_truth = 0

    def on_wheels(self, sample) -> None:
        d = decode_sample(sample).data
        if not isinstance(d, dict):
            return
        st = d.get("header", {}).get("stamp", {})
        t = st.get("sec", 0) + st.get("nanosec", 0) * 1e-9
        row = (t, d.get("right_ticks"), d.get("left_ticks"))
        row += (d.get("right_angle"), d.get("left_angle"))
        with self.lock:
            self.wheels.append(row)

    def on_truth(self, sample) -> None:
        pose = _pose_of(decode_sample(sample, self.graph).data)
        with self.lock:
            if pose is None:
                self.bad_truth += 1
                return
            self.truth.append(pose)
            self.truth_seen = time.monotonic()


class Driver:
    """cmd_vel at RATE_HZ through a list of segments, with a check before every command."""

    def __init__(self, session, ns: str):
        import zenoh

        from schemas import Twist, encoding_for

        self.pub = session.declare_publisher(
            f"{ns}/cmd_vel", encoding=zenoh.Encoding(encoding_for(Twist))
        )

    def send(self, v: float, w: float) -> None:
        from schemas import Twist, Vector3
        from schemas.codec import encode

        self.pub.put(encode(Twist(linear=Vector3(x=v), angular=Vector3(z=w))))

    def drive(self, segments, check=None) -> None:
        edges = np.cumsum([s[2] for s in segments])
        start, k = time.monotonic(), 0
        try:
            while (now := time.monotonic() - start) < edges[-1]:
                v, w, _ = segments[int(np.searchsorted(edges, now, side="right"))]
                if check is not None:
                    check()
                self.send(v, w)
                k += 1
                delay = start + k / RATE_HZ - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        finally:  # whatever stopped it (a check, Ctrl-C), the robot stops
            for _ in range(3):
                self.send(0.0, 0.0)


def run(args: argparse.Namespace) -> int:
    loaded = load(args)
    segments = plan(args)
    if args.truth is None:
        if args.path != "umbmark":
            raise CliError(
                f"--path {args.path} needs --truth KEY (a pose reference); without motion "
                f"capture use --path umbmark and a tape measure"
            )
        return tape_measure(args, loaded)
    ns = loaded.settings.ns
    truth_key = user_key(args.truth, "--truth")
    session = client_session(loaded)
    try:
        rec = Recording(Graph(session, 1.0))  # a bridge's topic: its type from the graph
        subs = [session.declare_subscriber(f"{ns}/wheels", rec.on_wheels)]
        subs += [
            session.declare_subscriber(k, rec.on_truth)
            for k in subscription_keys(truth_key, ros_domain(loaded))
        ]
        driver = Driver(session, ns)
        deadline = time.monotonic() + 10.0
        while not (rec.truth and rec.wheels):
            if time.monotonic() > deadline:
                missing = f"reference on {truth_key}" if not rec.truth else f"wheels on {ns}/wheels"
                extra = (
                    f" ({rec.bad_truth} samples were neither PoseStamped nor Odometry)"
                    if rec.bad_truth
                    else ""
                )
                raise CliError(f"no {missing} in 10 s{extra}")
            time.sleep(0.05)
        x0, y0 = rec.truth[-1][1], rec.truth[-1][2]

        def safe() -> None:
            with rec.lock:
                silent = time.monotonic() - rec.truth_seen
                _, x, y, _ = rec.truth[-1]
            if silent > args.truth_timeout:
                raise CliError(
                    f"stopped: the reference {truth_key} has been silent for {silent:.2f} s "
                    f"(--truth-timeout {args.truth_timeout:g}); nothing written"
                )
            if max(abs(x - x0), abs(y - y0)) > args.box / 2:
                raise CliError(
                    f"stopped: the robot left the {args.box:g} m safety box around its start "
                    f"(at {x - x0:+.2f}, {y - y0:+.2f} m); nothing written"
                )

        total = sum(seg[2] for seg in segments)
        print(f"driving {args.path} ({total:.0f} s) over {ns}/cmd_vel; reference {truth_key}")
        driver.drive(segments, safe)
        time.sleep(0.5)  # the last samples in flight
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    return fit_recording(args, loaded, rec)


def fit_recording(args, loaded, rec: Recording) -> int:
    """The recorded run to files beside --out, then ``odos calibrate`` over all of it."""
    from .main import main

    wheels = sorted(rec.wheels)
    truth = sorted(rec.truth)
    stem = Path(args.out).with_suffix("")
    wheels_file, truth_file = f"{stem}_wheels.csv", f"{stem}_truth.tum"
    if all(r[1] is not None for r in wheels):
        header, cols = "t,ticks_r,ticks_l", [(r[0], r[1], r[2]) for r in wheels]
        fmt = ["%.9f", "%d", "%d"]
    else:
        header, cols = "t,phi_r,phi_l", [(r[0], r[3], r[4]) for r in wheels]
        fmt = ["%.9f", "%.12g", "%.12g"]
    np.savetxt(
        wheels_file, np.array(cols, dtype=float), fmt=fmt, delimiter=",", header=header, comments=""
    )
    t, x, y, th = (np.array(c) for c in zip(*truth, strict=True))
    write_tum(truth_file, Trajectory(t, x, y, np.unwrap(th)))
    print(
        f"recorded {len(wheels)} wheel and {len(truth)} reference samples: {wheels_file}, "
        f"{truth_file}"
    )
    code = main(
        [
            "calibrate",
            wheels_file,
            truth_file,
            "--fit-until",
            "100%",
            "--out",
            args.out,
            *_passthrough(args),
        ]
    )
    if code == 0:
        print_changes(loaded.settings, args.out)
    return code


def _passthrough(args) -> list[str]:
    out = ["--params-file", args.params_file] if getattr(args, "params_file", None) else []
    for key, value in flags_from_args(args).items():
        if key.startswith(("kinematics.", "localisation.")):
            out += ["-p", f"{key}={value}"]
    return out


def print_changes(before, out: str) -> None:
    """Each key calib.toml sets, from what the configuration had to what was found."""
    data = tomllib.loads(Path(out).read_text())
    print("what changed:")
    for section, values in data.items():
        old_section = getattr(before, section, None)
        for key, new in values.items():
            old = getattr(old_section, key, None)
            if old != new:
                print(f"  {section}.{key:<31} {old!r} -> {new!r}")
    load_config(out, env={})  # what was written loads (a bad file would say so here)


def tape_measure(args, loaded) -> int:
    """UMBmark without motion capture: odos drives each square by odometry (the board follows
    the nominal model, so the commands are what odometry believes), the user measures where the
    robot really stopped and types it; odos calibrate umbmark does the rest."""
    from .main import main
    from .umbmark_cmd import __doc__ as procedure

    print(procedure.split("\n\n", 1)[1])
    square = plan(args)
    half = len(square) // 2
    legs = {"ccw": square[: half + 1], "cw": square[half:]}
    session = client_session(loaded)
    runs: dict[str, list[str]] = {"ccw": [], "cw": []}
    try:
        driver = Driver(session, loaded.settings.ns)
        for direction in ("ccw", "cw"):
            for n in range(args.runs):
                input(
                    f"{direction} square {n + 1} of {args.runs} ({args.side:g} m): the robot on "
                    f"the start mark, heading +x; Enter to drive it"
                )
                driver.drive(legs[direction])
                text = input("true end minus the start (odometry's end): X,Y[,DEG] m (deg): ")
                runs[direction].append(text.strip())
    finally:
        session.close()
    argv = ["umbmark", "--side", f"{args.side:g}", "--out", args.out, *_passthrough(args)]
    argv += [f"--cw={t}" for t in runs["cw"]] + [f"--ccw={t}" for t in runs["ccw"]]
    code = main(argv)
    if code == 0:
        print_changes(loaded.settings, args.out)
    return code
