"""Localisation without middleware: settings -> WheelOdometry, encoder samples in, Odometry out."""

from __future__ import annotations

from odos.config import Settings
from odos.odometry import UNTRACKED, GyroPairing, Update, WheelOdometry
from odos.tf import quaternion_msg_from_yaw
from schemas import (
    Header,
    Imu,
    Odometry,
    Point,
    Pose,
    PoseWithCovariance,
    Time,
    Twist,
    TwistWithCovariance,
    Vector3,
    WheelEncoders,
)

#: Variance written for z, roll and pitch (pose) and vy, vz, wx, wy (twist). The robot is planar
#: and non-holonomic, so these are known to be zero; a tiny positive value keeps the 6x6 matrix
#: positive definite for consumers that invert it (robot_localization, for one).
PLANAR_VARIANCE = 1e-9
_POSE_INDEX = (0, 1, 5)  # x, y, yaw in the 6x6 order (x, y, z, rot_x, rot_y, rot_z)


_PLANAR_6X6 = [PLANAR_VARIANCE if i % 7 == 0 else 0.0 for i in range(36)]


def pose_covariance_6x6(cov6) -> list[float]:
    """The (x, y, yaw) block, given as its six distinct entries (xx, xy, xyaw, yy, yyaw,
    yawyaw), into a row-major 6x6 with every cross term (indices 0, 1, 5, 6, 7, 11, 30, 31, 35)."""
    xx, xy, xt, yy, yt, tt = cov6
    out = list(_PLANAR_6X6)
    out[0], out[1], out[5] = xx, xy, xt
    out[6], out[7], out[11] = xy, yy, yt
    out[30], out[31], out[35] = xt, yt, tt
    return out


def twist_covariance_6x6(cov3) -> list[float]:
    """(vv, vw, ww) into indices (vx, wz) of a row-major 6x6."""
    vv, vw, ww = cov3
    out = list(_PLANAR_6X6)
    out[0], out[5], out[30], out[35] = vv, vw, vw, ww
    return out


class Localisation:
    """Chooses the reading to integrate, feeds WheelOdometry, builds the Odometry message."""

    def __init__(self, settings: Settings):
        self.odometry = WheelOdometry(settings.localisation, settings.kinematics)
        self.input = settings.localisation.input
        self.odom_frame = settings.frame(settings.frames.odom_frame_id)
        self.base_frame = settings.frame(settings.frames.base_frame_id)
        self.imu_frame = settings.frame(settings.frames.imu_frame_id)
        gyro = self.odometry.gyro
        self.newest_wheel: float | None = None  # s, the newest wheel stamp offered
        #: imu_fusion = gyro: wheel samples wait (by stamps) for the gyro to cover them
        self.pairing = (
            GyroPairing(gyro, settings.localisation.imu_max_delay) if gyro is not None else None
        )

    def offer_wheels(self, msg: WheelEncoders, received: float, source: str | None = None) -> list:
        """The wheel samples ready to integrate now, as (msg, received, source): this one, or
        (fusing a gyro) those the gyro covers or has kept waiting imu_max_delay. ``source``: the
        sending instance's id (None: the sample named none)."""
        if self.pairing is None:
            return [(msg, received, source)]
        t = msg.header.stamp.to_sec()
        if self.newest_wheel is None or t > self.newest_wheel:
            self.newest_wheel = t
        return self.pairing.offer_wheels(t, (msg, received, source))

    def offer_imu(self, msg: Imu, received: float | None = None) -> tuple[str, list]:
        """(why refused or '', the wheel samples it releases)."""
        if msg.header.frame_id != self.imu_frame:
            return (
                f"header.frame_id {msg.header.frame_id[:60]!r} is not the IMU frame "
                f"{self.imu_frame!r} (frames.imu_frame_id)"
            ), []
        reason = self.odometry.add_gyro(
            msg.header.stamp.to_sec(), msg.angular_velocity.z, self.newest_wheel, received
        )
        return reason, ([] if reason else self.pairing.offer_gyro())  # (fusion off: a reason)

    def update(self, msg: WheelEncoders, received: float | None = None, source=UNTRACKED) -> Update:
        """One encoder sample; ``received`` (s since the epoch) lets the core check its stamp
        against the stream's clock; ``source``: the sending instance's id (None: it names none),
        which takes the reference over only once its samples confirm it."""
        t = msg.header.stamp.to_sec()
        kind = self.input
        if kind == "auto":
            kind = (
                "ticks"
                if msg.right_ticks is not None and msg.left_ticks is not None
                else "angles"
                if msg.right_angle is not None and msg.left_angle is not None
                else "speeds"
            )
        if kind == "ticks":
            return self.odometry.update_ticks(
                t,
                _need(msg.right_ticks, "right_ticks"),
                _need(msg.left_ticks, "left_ticks"),
                received,
                source,
            )
        if kind == "angles":
            return self.odometry.update_angles(
                t,
                _need(msg.right_angle, "right_angle"),
                _need(msg.left_angle, "left_angle"),
                received,
                source,
            )
        return self.odometry.update_speeds(
            t,
            _need(msg.right_speed, "right_speed"),
            _need(msg.left_speed, "left_speed"),
            received,
            source,
        )

    def stamp_of(self, msg: WheelEncoders) -> Time:
        """The odom's stamp: the sample's, on the reference's clock (localisation.time_offset)."""
        offset_ns = round(self.odometry.cfg.time_offset * 1e9)
        return (
            Time.from_nanoseconds(msg.header.stamp.to_nanoseconds() + offset_ns)
            if offset_ns
            else msg.header.stamp
        )

    def message(self, stamp: Time) -> Odometry:
        o = self.odometry
        return Odometry(
            header=Header(stamp=stamp, frame_id=self.odom_frame),
            child_frame_id=self.base_frame,
            pose=PoseWithCovariance(
                pose=Pose(
                    position=Point(x=o.x, y=o.y), orientation=quaternion_msg_from_yaw(o.theta)
                ),
                covariance=pose_covariance_6x6(o.cov6),
            ),
            twist=TwistWithCovariance(
                twist=Twist(linear=Vector3(x=o.v), angular=Vector3(z=o.w)),
                covariance=twist_covariance_6x6(o.twist_cov3),
            ),
        )


class MissingReading(ValueError):
    pass


def _need(value, name: str):
    if value is None:
        raise MissingReading(f"field {name!r} is missing (localisation.input needs it)")
    return value
