"""Settings: every section of the configuration, composed into one TOML document.

The odometry sections are declared beside the integrator that reads them
(:mod:`odos.odometry.parameters`), the simulator's beside the simulator
(:mod:`odos.simulation.parameters`); the rest are declared here. Each key is declared once;
the config loader builds the TOML schema, the environment variables and the command-line flags
from these declarations.

Names follow diff_drive_controller where it has one (wheel_separation, wheel_radius,
left_wheel_radius_multiplier, odom_frame_id, base_frame_id, tf_frame_prefix, ...).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from msgspec import field

from schemas.keys import DEFAULT_NS
from schemas.messages import MAX_NAME_LENGTH

from ..odometry.parameters import NAMESPACE_PATTERN, KinematicsParameters, LocalisationParameters
from ..odometry.parameters import Section as _Section
from ..odometry.parameters import described as _d
from ..ros2.parameters import Ros2Parameters
from ..ros2.topics import check_bridge_keys
from ..simulation.parameters import SimulationParameters


class ZenohParameters(_Section):
    mode: Annotated[Literal["client", "peer", "router"], _d("Zenoh session mode")] = "client"
    connect: Annotated[list[str], _d("Zenoh endpoints to connect to")] = field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"]
    )
    listen: Annotated[list[str], _d("Zenoh endpoints to listen on")] = field(default_factory=list)
    config: Annotated[str, _d("a Zenoh JSON5 config file, applied before the flags")] = ""
    multicast_scouting: Annotated[
        bool, _d("Zenoh multicast scouting; off because odos talks through an explicit router")
    ] = False


class RouterParameters(_Section):
    listen: Annotated[list[str], _d("endpoints the router listens on")] = field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"]
    )
    connect: Annotated[
        list[str],
        _d(
            "other routers this one joins (a robot's router joining the external unit's: "
            "tcp/ecu.local:7447); Zenoh retries until they answer, and again after a drop"
        ),
    ] = field(default_factory=list)


class EncoderBridgeParameters(SimulationParameters):
    """The simulator's keys (odos.simulation) and the bridge's own."""

    source: Annotated[
        Literal["auto", "sim", "replay", "ros2"],
        _d(
            "where wheel motion comes from: sim, replay (a log) or ros2 (the robot's wheel speed "
            "topics); auto: ros2 when ros2.format is on, else sim"
        ),
    ] = "auto"
    replay_file: Annotated[
        str,
        _d(
            "wheel log for source replay: CSV t,wr,wl | t,ticks_r,ticks_l | t,phi_r,phi_l "
            "(a fourth column gz is published on {ns}/imu)"
        ),
    ] = ""
    replay_imu_file: Annotated[
        str, _d("a gyro log (CSV t,gz) replayed on {ns}/imu with the wheel log, on its clock")
    ] = ""
    replay_loop: Annotated[bool, _d("restart the log at its end")] = False
    ros2_copy_period: Annotated[
        float,
        _d(
            "s; with source ros2 localisation pairs the robot's wheel topics itself, and the "
            "bridge's copy of the pairs on {ns}/wheels (joint_states, the tools) is taken every "
            "this often, all at once, so it does not take a core from the odometry at each "
            "sample (bench.ros2); 0: a callback per sample",
            ge=0.0,
            le=0.05,
        ),
    ] = 0.01
    cmd_vel_timeout: Annotated[
        float, _d("a command older than this is dropped and the built-in path resumes, s", ge=0.0)
    ] = 0.5
    max_linear_speed: Annotated[
        float, _d("cmd_vel linear.x is clamped to +- this, m/s", gt=0.0, le=100.0)
    ] = 1.0
    max_angular_speed: Annotated[
        float, _d("cmd_vel angular.z is clamped to +- this, rad/s", gt=0.0, le=100.0)
    ] = 5.0


class FramesParameters(_Section):
    """Every frame id, read by each service that stamps or checks one (diff_drive_controller's
    names; REP-105 defaults)."""

    tf_frame_prefix: Annotated[
        str,
        _d(
            "prefix of every frame id of this robot; 'auto': none in the default namespace, "
            "'<ns>/' in any other (as diff_drive_controller's empty tf_frame_prefix)"
        ),
    ] = "auto"
    map_frame_id: Annotated[
        str, _d("the fixed world frame, shared by every robot (never prefixed)", min_length=1)
    ] = "map"
    odom_frame_id: Annotated[str, _d("frame of the published pose", min_length=1)] = "odom"
    base_frame_id: Annotated[str, _d("the robot's frame", min_length=1)] = "base_footprint"
    imu_frame_id: Annotated[
        str,
        _d("the frame the IMU messages must name (its z axis is the robot's, up)", min_length=1),
    ] = "imu_link"


class TfTreeParameters(_Section):
    map_to_odom: Annotated[
        list[float],
        _d("static map -> odom: x, y, z (m), roll, pitch, yaw (rad)", min_length=6, max_length=6),
    ] = field(default_factory=lambda: [0.0] * 6)
    publish_map_to_odom: Annotated[bool, _d("publish the static map -> odom")] = True
    cache_time: Annotated[float, _d("TF buffer length, s", gt=0.0)] = 10.0


class JointStatesParameters(_Section):
    right_wheel_joint: Annotated[str, _d("URDF joint of the right wheel", min_length=1)] = (
        "wheel_right_joint"
    )
    left_wheel_joint: Annotated[str, _d("URDF joint of the left wheel", min_length=1)] = (
        "wheel_left_joint"
    )


class Settings(_Section):
    """The whole configuration of one deployment (one TOML file)."""

    ns: Annotated[str, _d("robot namespace: prefix of every key", pattern=NAMESPACE_PATTERN)] = (
        DEFAULT_NS
    )
    robot_description: Annotated[str, _d("URDF file; empty: the bundled Puzzlebot")] = ""
    health_file: Annotated[
        str,
        _d(
            "a file the service rewrites every second while healthy (no handler stuck for 5 s); "
            "the compose healthcheck reads its age; empty: none"
        ),
    ] = ""
    zenoh: ZenohParameters = field(default_factory=ZenohParameters)
    frames: FramesParameters = field(default_factory=FramesParameters)
    router: RouterParameters = field(default_factory=RouterParameters)
    kinematics: KinematicsParameters = field(default_factory=KinematicsParameters)
    localisation: LocalisationParameters = field(default_factory=LocalisationParameters)
    encoder_bridge: EncoderBridgeParameters = field(default_factory=EncoderBridgeParameters)
    tf_tree: TfTreeParameters = field(default_factory=TfTreeParameters)
    joint_states: JointStatesParameters = field(default_factory=JointStatesParameters)
    ros2: Ros2Parameters = field(default_factory=Ros2Parameters)

    def __post_init__(self) -> None:
        _check_finite(self)
        if self.encoder_bridge.source == "replay" and not self.encoder_bridge.replay_file:
            raise ValueError("encoder_bridge.replay_file: required when source is 'replay'")
        if self.encoder_bridge.source == "ros2" and self.ros2.format == "off":
            raise ValueError("encoder_bridge.source: 'ros2' needs ros2.format rmw_zenoh or bridge")
        check_bridge_keys(self.ros2, self.localisation.robots or [self.ns])
        named: dict[str, str] = {}
        for key in ("map_frame_id", "odom_frame_id", "base_frame_id"):
            # one frame for two roles makes every odom or map->odom message a self-loop, which
            # tf_tree, joint_states and ROS's tf2 refuse: refused here, before anything starts
            frame = self.frame(getattr(self.frames, key))
            if frame in named:
                raise ValueError(
                    f"frames.{key}: {frame!r} is frames.{named[frame]} too; the map, odom and "
                    f"base frames are three frames (REP-105)"
                )
            named[frame] = key
        for key in ("map_frame_id", "odom_frame_id", "base_frame_id", "imu_frame_id"):
            frame = self.frame(getattr(self.frames, key))
            if len(frame) > MAX_NAME_LENGTH:  # every consumer (tf_tree, joint_states, ROS) refuses
                raise ValueError(
                    f"frames.{key}: {frame[:40]!r}... is {len(frame)} characters with its prefix; "
                    f"at most {MAX_NAME_LENGTH} (odos's and ROS tools' messages carry no longer)"
                )

    @property
    def encoder_source(self) -> str:
        """encoder_bridge.source with 'auto' resolved."""
        if self.encoder_bridge.source != "auto":
            return self.encoder_bridge.source
        return "ros2" if self.ros2.format != "off" else "sim"

    @property
    def frame_prefix(self) -> str:
        """The resolved frames.tf_frame_prefix ('' or ends in '/')."""
        if self.frames.tf_frame_prefix == "auto":
            return "" if self.ns == DEFAULT_NS else f"{self.ns}/"
        p = self.frames.tf_frame_prefix
        return p if (not p or p.endswith("/")) else p + "/"

    def frame(self, frame_id: str) -> str:
        """A frame id of this robot with its prefix (the map frame is shared and never prefixed)."""
        return frame_id if frame_id == self.frames.map_frame_id else self.frame_prefix + frame_id


#: Sections, by the name used in TOML tables, flags ("--section.key") and environment variables.
SECTIONS: dict[str, type[_Section]] = {
    "zenoh": ZenohParameters,
    "frames": FramesParameters,
    "router": RouterParameters,
    "kinematics": KinematicsParameters,
    "localisation": LocalisationParameters,
    "encoder_bridge": EncoderBridgeParameters,
    "tf_tree": TfTreeParameters,
    "joint_states": JointStatesParameters,
    "ros2": Ros2Parameters,
}
TOP_LEVEL = ("ns", "robot_description", "health_file")

#: Keys renamed, old -> new. The old name keeps working for one release (in TOML, environment,
#: -p and --section.key flags), with a one-line notice naming the new key; then it goes.
RENAMED = {
    "tf_frame_prefix": "frames.tf_frame_prefix",
    "tf_tree.map_frame_id": "frames.map_frame_id",
    "localisation.odom_frame_id": "frames.odom_frame_id",
    "localisation.base_frame_id": "frames.base_frame_id",
    "localisation.imu_frame_id": "frames.imu_frame_id",
}

#: Short environment names for containers (besides ODOS_<SECTION>_<KEY> for every key).
ENV_ALIASES = {
    "ODOS_CONNECT": ("zenoh", "connect"),
    "ODOS_LISTEN": ("zenoh", "listen"),
    "ODOS_MODE": ("zenoh", "mode"),
    "ODOS_ZENOH_CONFIG": ("zenoh", "config"),
}


def _check_finite(settings: Settings) -> None:
    """Every number of every section finite: a range such as ``gt=0`` lets an infinity through
    (an infinite wheel radius, an initial pose of NaN would make every pose NaN); none of
    odos's parameters means anything at infinity."""
    for section in settings.__struct_fields__:
        values = getattr(settings, section)
        if not isinstance(values, _Section):
            continue
        for name in values.__struct_fields__:
            value = getattr(values, name)
            numbers = value if isinstance(value, (list, tuple)) else [value]
            for number in numbers:
                if isinstance(number, float) and not math.isfinite(number):
                    raise ValueError(f"{section}.{name}: must be a finite number, got {value!r}")
