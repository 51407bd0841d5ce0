"""encoder_bridge: wheel motion onto ``{ns}/wheels``, from a simulated Puzzlebot or a log.

Source ``sim``: steps the kinematic Puzzlebot at rate_hz on an absolute schedule, following
``{ns}/cmd_vel`` (geometry_msgs/Twist) and, when no command is fresh, the built-in path; publishes
every sample and the true pose on ``{ns}/ground_truth``. Stamps are the simulator's own time
(start time + k / rate_hz), so dt is exact whatever the scheduler does.
Source ``replay``: a wheel log (``t,wr,wl``, ``t,ticks_r,ticks_l``, ``t,phi_r,phi_l``) at its
recorded pace, its ``gz`` column (or ``replay_imu_file``) on ``{ns}/imu``, from when localisation
listens. With the simulator, a gyro on ``{ns}/imu`` at ``imu_rate_hz``.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from odos.odometry import tick_difference, without_stray_stamps, wrap_counter
from odos.runtime import Node, service_main, subscribe_wheel_speeds
from odos.simulation import PATHS, PuzzlebotSim
from odos.tf import quaternion_msg_from_yaw
from odos.trajectory import ImuLog, LogFormatError, WheelLog, read_imu_log, read_wheel_log
from schemas import (
    Header,
    Imu,
    Point,
    Pose,
    PoseStamped,
    Time,
    Twist,
    Vector3,
    WheelEncoders,
    liveliness_key,
)


class CommandFollower:
    """The latest cmd_vel and when it came (monotonic s); stale ones expire. A command beyond
    the limits is clamped to them (as a motor controller saturates), and said so."""

    def __init__(self, timeout: float, max_linear: float, max_angular: float, node: Node):
        self.timeout = timeout
        self.limits = (max_linear, max_angular)
        self.node = node
        self.command: tuple[float, float] | None = None
        self.received = 0.0

    def on_twist(self, msg: Twist) -> None:
        v, w = msg.linear.x, msg.angular.z
        clamped = (
            max(-self.limits[0], min(self.limits[0], v)),
            max(-self.limits[1], min(self.limits[1], w)),
        )
        if clamped != (v, w):
            self.node.counters["cmd_vel clamped"] += 1
            self.node.warn_limited(
                "cmd_vel clamped",
                f"cmd_vel ({v:.4g} m/s, {w:.4g} rad/s) clamped to ({clamped[0]:g}, {clamped[1]:g})",
            )
        self.command = clamped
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
    odom_frame = s.frame(s.frames.odom_frame_id)
    source = s.encoder_source
    if source == "replay":
        log, stray, note = without_stray_stamps(read_replay_log(p.replay_file))
        if stray:  # a log looks ahead (the time policy's rule for logs): published, none of them
            node.counters["stamp off its stream"] += stray
            node.log.warning("encoder_bridge.replay_file %s: %s", p.replay_file, note)
        imu_log = read_replay_imu(p.replay_imu_file) if p.replay_imu_file else log.imu
        imu = node.publisher(node.keys.imu, Imu) if imu_log is not None else None
        return lambda stop: replay_loop(node, wheels, log, p.replay_loop, stop, imu, imu_log)
    if source == "ros2":
        bridge_ros2_wheels(node, wheels)
        return None
    truth = node.publisher(node.keys.ground_truth, PoseStamped)
    follower = CommandFollower(p.cmd_vel_timeout, p.max_linear_speed, p.max_angular_speed, node)
    node.subscribe(node.keys.cmd_vel, Twist, follower.on_twist)
    ros2 = node.ros2()
    if ros2 is not None:  # a ROS 2 teleop or Nav2 drives the simulated robot too
        ros2.subscribe(ros2.topics.cmd_vel, Twist, lambda msg, _stamp: follower.on_twist(msg))
    node.serve_live_parameters(node.keys.set_parameters)  # its path's speeds change live
    t0 = time.time()
    sim = PuzzlebotSim(s.kinematics, p, t0=t0)
    path = PATHS[p.path]

    def publish(r) -> None:
        stamp = Time.from_sec(r.t)  # the true time: the ground truth's clock
        wheels.put(
            WheelEncoders(
                header=Header(
                    stamp=Time.from_sec(r.t - p.wheel_clock_offset),
                    frame_id=s.frame(s.frames.base_frame_id),
                ),
                right_angle=r.right_angle,
                left_angle=r.left_angle,
                right_speed=r.right_speed,
                left_speed=r.left_speed,
                right_ticks=r.right_ticks,
                left_ticks=r.left_ticks,
            )
        )
        truth.put(
            PoseStamped(
                header=Header(stamp=stamp, frame_id=odom_frame),
                pose=Pose(
                    position=Point(x=sim.x, y=sim.y), orientation=quaternion_msg_from_yaw(sim.theta)
                ),
            )
        )
        node.count("published")

    imu = node.publisher(node.keys.imu, Imu) if p.imu_rate_hz else None
    imu_frame = s.frame(s.frames.imu_frame_id)
    imu_due: list = []  # (stamp s, gz rad/s) waiting out the simulated imu_latency
    # the simulated gyro's white noise, as a ROS consumer reads it from the message
    gyro_variance = (p.gyro_noise_density**2) * p.imu_rate_hz if p.imu_rate_hz else 0.0

    def publish_imu() -> None:
        imu_due.extend(sim.gyro_samples())
        now = time.time()
        while imu_due and imu_due[0][0] + p.imu_latency <= now:
            t, gz = imu_due.pop(0)
            imu.put(
                Imu(
                    # the gyro's own clock: gyro_clock_offset ahead of the wheels' stamps
                    header=Header(
                        stamp=Time.from_sec(t - p.wheel_clock_offset + p.gyro_clock_offset),
                        frame_id=imu_frame,
                    ),
                    angular_velocity=Vector3(z=gz),
                    angular_velocity_covariance=[
                        gyro_variance if i % 4 == 0 else 0.0 for i in range(9)
                    ],
                )
            )

    def loop(stop: threading.Event) -> None:
        wait_for_localisation(node, wheels, stop)
        t_start = time.time()
        sim.set_time(t_start)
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
            v, w = (
                cmd
                if cmd is not None
                else path(sim.t - t_start, p.square_side, p.linear_speed, p.angular_speed)
            )
            publish(sim.step(period, v, w))
            if imu is not None:
                publish_imu()

    return loop


#: WheelEncoders fields of each wheel-log kind (a twist log is no encoder reading)
_LOG_FIELDS = {
    "speeds": ("right_speed", "left_speed"),
    "ticks": ("right_ticks", "left_ticks"),
    "angles": ("right_angle", "left_angle"),
}


def read_replay_log(path: str) -> WheelLog:
    """A wheel log (``t,wr,wl``, ``t,ticks_r,ticks_l`` or ``t,phi_r,phi_l``), read by the same
    reader as ``odos replay``; errors name the key."""
    try:
        log = read_wheel_log(path)
    except LogFormatError as exc:
        raise ValueError(f"encoder_bridge.replay_file: {exc}") from None
    if log.kind not in _LOG_FIELDS:
        raise ValueError(
            f"encoder_bridge.replay_file: {path!r} holds body twist (t,v,w), not "
            f"wheel readings; replay it offline with `odos replay`"
        )
    if not len(log.t):
        raise ValueError(f"encoder_bridge.replay_file: {path!r} has no samples")
    return log


def wait_for_localisation(node: Node, wheels, stop: threading.Event) -> None:
    """The robot stands still (a log does not start) until localisation listens to its wheels
    (its liveliness token comes after its subscription), so the odom frame of a localisation
    started a moment later still begins where the robot began; another subscriber (joint_states,
    a recorder) is not enough."""

    def localisation_listens() -> bool:
        if not wheels.has_subscribers():
            return False
        return any(
            r.ok is not None
            for r in node.session.liveliness().get(
                liveliness_key(node.settings.ns, "localisation", "*"), timeout=0.5
            )
        )

    waited = time.monotonic()
    while not localisation_listens() and not stop.wait(0.05):
        if time.monotonic() - waited > 5.0:
            node.log.info("waiting for localisation to subscribe to %s", wheels.key)
            waited = time.monotonic()


def read_replay_imu(path: str) -> ImuLog:
    try:
        return read_imu_log(path)
    except LogFormatError as exc:
        raise ValueError(f"encoder_bridge.replay_imu_file: {exc}") from None


def replay_loop(
    node: Node,
    wheels,
    log: WheelLog,
    loop_forever: bool,
    stop: threading.Event,
    imu=None,
    imu_log: ImuLog | None = None,
) -> None:
    """The log (and its gyro) at its recorded pace, restamped from now on (the stamps keep
    their intervals, the two streams their offsets). Looped, each pass follows the last one
    sample interval later, and positions (ticks, angles) run on from where it ended, as a robot
    that drives the log again: a counter that went back to the log's first value would be a
    reset to localisation (refused, resynchronised) or, for a slow log, motion backwards."""
    s = node.settings
    frame = s.frame(s.frames.base_frame_id)
    imu_frame = s.frame(s.frames.imu_frame_id)
    right_field, left_field = _LOG_FIELDS[log.kind]
    cast = int if log.kind == "ticks" else float
    rows = [
        (t, 0, (right, left))
        for t, right, left in zip(
            log.t.tolist(), log.right.tolist(), log.left.tolist(), strict=False
        )
    ]
    if imu is not None:
        rows += [(t, 1, gz) for t, gz in zip(imu_log.t.tolist(), imu_log.gz.tolist(), strict=False)]
        rows.sort(key=lambda row: row[0])
    wheel_t = log.t.tolist()
    step = (wheel_t[-1] - wheel_t[0]) / (len(wheel_t) - 1) if len(wheel_t) > 1 else 0.01
    pass_s = rows[-1][0] - rows[0][0] + step  # s from one pass's start to the next's
    # how far a pass moves the positions: ticks the one wheel-position rule's way (a counter
    # that wraps at encoder_counter_bits), published wrapped as the robot's counter would be
    bits = s.kinematics.encoder_counter_bits if log.kind == "ticks" else 0
    pass_r, pass_l = (
        (int(np.sum(tick_difference(w[1:], w[:-1], bits))) if bits else w[-1] - w[0])
        if log.kind in ("ticks", "angles")
        else 0  # speeds and twist: nothing runs on
        for w in (log.right, log.left)
    )

    def run_on(value, add):
        """A reading moved on by ``add`` (later passes), wrapped as the counter would be."""
        return wrap_counter(value + add, bits) if add else value

    wait_for_localisation(node, wheels, stop)
    wall0, mono0, t0 = time.time(), time.monotonic(), rows[0][0]
    passes = 0
    while not stop.is_set():
        start = passes * pass_s
        add_r, add_l = passes * pass_r, passes * pass_l
        for t, kind, value in rows:
            delay = mono0 + start + (t - t0) - time.monotonic()
            if delay > 0 and stop.wait(delay):
                return
            stamp = Time.from_sec(wall0 + start + t - t0)
            if kind:
                imu.put(
                    Imu(
                        header=Header(stamp=stamp, frame_id=imu_frame),
                        angular_velocity=Vector3(z=value),
                    )
                )
                continue
            wheels.put(
                WheelEncoders(
                    header=Header(stamp=stamp, frame_id=frame),
                    **{
                        right_field: cast(run_on(value[0], add_r)),
                        left_field: cast(run_on(value[1], add_l)),
                    },
                )
            )
            node.count("published")
        passes += 1
        if not loop_forever:
            node.log.info("replay finished: %d samples", len(rows))
            stop.wait()
            return


def bridge_ros2_wheels(node: Node, wheels) -> None:
    """The real robot: its wheel speed topics (std_msgs/Float32, rad/s, one per wheel) paired by
    stamp into WheelEncoders on {ns}/wheels; odos's own {ns}/cmd_vel offered to the robot on
    the ROS cmd_vel topic."""
    s = node.settings
    ros2 = node.ros2()

    def publish(msg: WheelEncoders) -> None:
        wheels.put(msg)
        node.count("published")

    subscribe_wheel_speeds(node, s, publish, s.encoder_bridge.ros2_copy_period)
    topics = ros2.topics
    cmd_vel = ros2.publisher(topics.cmd_vel)
    node.subscribe(node.keys.cmd_vel, Twist, cmd_vel.put)
    # the robot's IMU, as it is (its own stamp and frame: localisation checks both)
    imu = node.publisher(node.keys.imu, Imu)
    ros2.subscribe(topics.imu, Imu, lambda msg, _stamp: imu.put(msg))
    node.log.info(
        "wheel speeds from ROS 2 %s and %s, IMU from %s (%s format)",
        topics.right_wheel.name,
        topics.left_wheel.name,
        topics.imu.name,
        s.ros2.format,
    )


def main(argv=None) -> int:
    return service_main(
        "encoder_bridge",
        [
            "kinematics",
            "frames",
            "encoder_bridge",
            "ros2",
            # the ROS 2 wheel pairer's clock check (odos.ros2.pairing)
            "localisation.clock_tolerance",
            "localisation.resync_samples",
            "localisation.time_jump_reset",
        ],
        "Publish wheel encoder samples from a simulated Puzzlebot or a recorded log.",
        "python -m services.encoder_bridge -e tcp/127.0.0.1:7447 --path square",
        setup,
        argv,
    )
