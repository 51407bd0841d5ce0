"""encoder_bridge: wheel motion onto ``{ns}/wheels``, from a simulated Puzzlebot or a log.

Source ``sim``: steps the kinematic Puzzlebot at rate_hz on an absolute schedule, following
``{ns}/cmd_vel`` (geometry_msgs/Twist) and, when no command is fresh, the built-in path; publishes
every sample and the true pose on ``{ns}/ground_truth``. Stamps are the simulator's own time
(start time + k / rate_hz), so dt is exact whatever the scheduler does.
Source ``replay``: a CSV log ``t,wr,wl`` (s, rad/s, rad/s) at its recorded pace.
"""

from __future__ import annotations

import csv
import threading
import time

from schemas import Header, Point, Pose, PoseStamped, Quaternion, Time, Twist, WheelEncoders

from ..localisation.core import kinematics_from
from ..runtime import Node, service_main
from ..tf import quaternion_from_yaw
from .sim import PATHS, PuzzlebotSim


def yaw_quaternion(yaw: float) -> Quaternion:
    x, y, z, w = quaternion_from_yaw(yaw)
    return Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


class CommandFollower:
    """The latest cmd_vel and when it came (monotonic s); stale ones expire."""

    def __init__(self, timeout: float):
        self.timeout = timeout
        self.command: tuple[float, float] | None = None
        self.received = 0.0

    def on_twist(self, msg: Twist) -> None:
        self.command = (msg.linear.x, msg.angular.z)
        self.received = time.monotonic()

    def current(self) -> tuple[float, float] | None:
        if self.command is None:
            return None
        if self.timeout and time.monotonic() - self.received > self.timeout:
            return None
        return self.command


def setup(node: Node):
    s = node.settings
    p = s.encoder_bridge
    wheels = node.publisher(node.keys.wheels, WheelEncoders)
    odom_frame = s.frame(s.localisation.odom_frame_id)
    if p.source == "replay":
        rows = read_speed_log(p.replay_file)
        return lambda stop: replay_loop(node, wheels, rows, p.replay_loop, stop)
    truth = node.publisher(node.keys.ground_truth, PoseStamped)
    follower = CommandFollower(p.cmd_vel_timeout)
    node.subscribe(node.keys.cmd_vel, Twist, follower.on_twist)
    t0 = time.time()
    sim = PuzzlebotSim(kinematics_from(s), s.kinematics.ticks_per_revolution,
                       s.kinematics.encoder_counter_bits, p.noise_kr, p.noise_kl, p.seed,
                       p.right_radius_error, p.left_radius_error, p.separation_error,
                       (p.initial_ticks_right, p.initial_ticks_left), t0=t0)
    path = PATHS[p.path]

    def publish(r) -> None:
        stamp = Time.from_sec(r.t)
        wheels.put(WheelEncoders(
            header=Header(stamp=stamp, frame_id=s.frame(s.localisation.base_frame_id)),
            right_angle=r.right_angle, left_angle=r.left_angle, right_speed=r.right_speed,
            left_speed=r.left_speed, right_ticks=r.right_ticks, left_ticks=r.left_ticks))
        truth.put(PoseStamped(header=Header(stamp=stamp, frame_id=odom_frame),
                              pose=Pose(position=Point(x=sim.x, y=sim.y),
                                        orientation=yaw_quaternion(sim.theta))))
        node.counters["published"] += 1

    def loop(stop: threading.Event) -> None:
        # the robot stands still until someone listens to its wheels, so the odom frame of a
        # localisation started a moment later still begins where the simulated robot began
        waited = time.monotonic()
        while not wheels.has_subscribers() and not stop.wait(0.05):
            if time.monotonic() - waited > 5.0:
                node.log.info("waiting for a subscriber on %s", wheels.key)
                waited = time.monotonic()
        sim.t = t_start = time.time()
        period = 1.0 / p.rate_hz
        start = time.monotonic()
        publish(sim.reading())  # at rest at t0: localisation's reference is the true start
        k = 0
        while not stop.is_set():
            k += 1
            delay = start + k * period - time.monotonic()
            if delay > 0 and stop.wait(delay):
                break
            with node.lock:
                cmd = follower.current()
            v, w = cmd if cmd is not None else path(sim.t - t_start, p.square_side,
                                                    p.linear_speed, p.angular_speed)
            publish(sim.step(period, v, w))

    return loop


def read_speed_log(path: str) -> list[tuple[float, float, float]]:
    """A CSV log with a header t,wr,wl (s, rad/s, rad/s)."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or not {"t", "wr", "wl"} <= set(reader.fieldnames):
                raise ValueError(f"encoder_bridge.replay_file: {path!r} needs a header t,wr,wl, "
                                 f"found {reader.fieldnames}")
            rows = []
            for n, row in enumerate(reader, start=2):
                try:
                    rows.append((float(row["t"]), float(row["wr"]), float(row["wl"])))
                except (TypeError, ValueError):
                    raise ValueError(f"encoder_bridge.replay_file: {path}:{n}: not numbers: "
                                     f"{row}") from None
    except FileNotFoundError:
        raise ValueError(f"encoder_bridge.replay_file: {path!r} does not exist") from None
    if not rows:
        raise ValueError(f"encoder_bridge.replay_file: {path!r} has no samples")
    return rows


def replay_loop(node: Node, wheels, rows, loop_forever: bool, stop: threading.Event) -> None:
    frame = node.settings.frame(node.settings.localisation.base_frame_id)
    while not stop.is_set():
        wall0, t0 = time.time(), rows[0][0]
        mono0 = time.monotonic()
        for t, wr, wl in rows:
            delay = mono0 + (t - t0) - time.monotonic()
            if delay > 0 and stop.wait(delay):
                return
            wheels.put(WheelEncoders(header=Header(stamp=Time.from_sec(wall0 + t - t0),
                                                   frame_id=frame),
                                     right_speed=wr, left_speed=wl))
            node.counters["published"] += 1
        if not loop_forever:
            node.log.info("replay finished: %d samples", len(rows))
            stop.wait()
            return


def main(argv=None) -> int:
    return service_main(
        "encoder_bridge", ["kinematics", "encoder_bridge"],
        "Publish wheel encoder samples from a simulated Puzzlebot or a recorded log.",
        "python -m services.encoder_bridge -e tcp/127.0.0.1:7447 --path square",
        setup, argv)
