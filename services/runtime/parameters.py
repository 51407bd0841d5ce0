"""Every parameter of every odos service, declared once.

Like diff_drive_controller's parameter file, this is the single place that says what can be set,
its type, its default, its valid range and what it means. The config loader builds the TOML
schema, the environment variables and the command-line flags from these declarations.

Names follow diff_drive_controller where it has one (wheel_separation, wheel_radius,
left_wheel_radius_multiplier, odom_frame_id, base_frame_id, ...).
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta, field

from schemas.keys import DEFAULT_NS

Positive = Annotated[float, Meta(gt=0.0)]
NonNegative = Annotated[float, Meta(ge=0.0)]
_F = Annotated[float, Meta(ge=-1e12, le=1e12)]


def _d(text: str, **kw):
    """A constraint with its description (shown by --help and `odos config show`)."""
    return Meta(description=text, **kw)


class _Section(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    pass


class ZenohParameters(_Section):
    mode: Annotated[Literal["client", "peer", "router"], _d("Zenoh session mode")] = "client"
    connect: Annotated[list[str], _d("Zenoh endpoints to connect to")] = field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: Annotated[list[str], _d("Zenoh endpoints to listen on")] = field(default_factory=list)
    config: Annotated[str, _d("a Zenoh JSON5 config file, applied before the flags")] = ""
    multicast_scouting: Annotated[bool, _d(
        "Zenoh multicast scouting; off because odos talks through an explicit router")] = False


class RouterParameters(_Section):
    listen: Annotated[list[str], _d("endpoints the router listens on")] = field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"])


class KinematicsParameters(_Section):
    """The differential-drive model, shared by localisation, joint_states and the simulator."""

    wheel_radius: Annotated[float, _d("nominal wheel radius, m", gt=0.0)] = 0.05
    wheel_separation: Annotated[float, _d("distance between the wheel contact points, m",
                                          gt=0.0)] = 0.19
    left_wheel_radius_multiplier: Annotated[float, _d("calibration factor", gt=0.0)] = 1.0
    right_wheel_radius_multiplier: Annotated[float, _d("calibration factor", gt=0.0)] = 1.0
    wheel_separation_multiplier: Annotated[float, _d("calibration factor", gt=0.0)] = 1.0
    ticks_per_revolution: Annotated[int, _d("encoder ticks per wheel revolution", gt=0)] = 1632
    encoder_counter_bits: Annotated[int, _d(
        "width of the tick counter, which wraps; 0 = never wraps", ge=0, le=64)] = 32


class LocalisationParameters(_Section):
    odom_frame_id: Annotated[str, _d("frame of the published pose", min_length=1)] = "odom"
    base_frame_id: Annotated[str, _d("the robot's frame", min_length=1)] = "base_footprint"
    initial_x: Annotated[float, _d("initial pose x, m")] = 0.0
    initial_y: Annotated[float, _d("initial pose y, m")] = 0.0
    initial_yaw: Annotated[float, _d("initial pose yaw, rad")] = 0.0
    integration_method: Annotated[Literal["exact", "rk2", "euler"], _d(
        "exact: arc; rk2: midpoint heading; euler: the course's formula")] = "exact"
    input: Annotated[Literal["auto", "ticks", "angles", "speeds"], _d(
        "which encoder reading to integrate; auto: ticks, else angles, else speeds")] = "auto"
    kr: Annotated[float, _d(
        "right wheel noise: variance of the angle increment per rad turned, rad^2/rad", ge=0.0)] = 1e-3
    kl: Annotated[float, _d(
        "left wheel noise: variance of the angle increment per rad turned, rad^2/rad", ge=0.0)] = 1e-3
    max_gap: Annotated[float, _d(
        "a longer interval between samples is reported (and, with speeds, not bridged), s",
        gt=0.0)] = 0.5
    min_dt: Annotated[float, _d("a shorter interval is rejected, s", ge=0.0)] = 1e-4
    time_jump_reset: Annotated[float, _d(
        "a stamp this far behind the last one resets the state (a replay restarted), s",
        gt=0.0)] = 1.0
    speed_applies_to: Annotated[Literal["previous_interval", "next_interval"], _d(
        "a speed sample is the mean over the interval before its stamp (encoders) "
        "or a command held until the next sample (logs of commands)")] = "previous_interval"
    wheel_angle_wrap: Annotated[bool, _d(
        "wheel angles are reported wrapped to [-pi, pi]; unwrap them")] = False
    velocity_rolling_window_size: Annotated[int, _d(
        "samples averaged in the published twist only (never the pose)", ge=1)] = 1
    namespaces: Annotated[list[Annotated[str, Meta(pattern=r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")]], _d(
        "robots this one process localises (each with its own keys, frames and state); "
        "empty: the one robot of ns")] = field(default_factory=list)


class EncoderBridgeParameters(_Section):
    source: Annotated[Literal["sim", "replay"], _d("where wheel motion comes from")] = "sim"
    replay_file: Annotated[str, _d("CSV log t,wr,wl (s, rad/s, rad/s) for source replay")] = ""
    replay_loop: Annotated[bool, _d("restart the log at its end")] = False
    rate_hz: Annotated[float, _d("simulator wheel loop rate, Hz", gt=0.0, le=10000.0)] = 100.0
    path: Annotated[Literal["square", "circle", "none"], _d(
        "path driven while no cmd_vel arrives")] = "square"
    square_side: Annotated[float, _d("side of the square path, m", gt=0.0)] = 1.0
    linear_speed: Annotated[float, _d("speed on the built-in path, m/s", gt=0.0)] = 0.2
    angular_speed: Annotated[float, _d("turn rate on the built-in path, rad/s", gt=0.0)] = 0.5
    cmd_vel_timeout: Annotated[float, _d(
        "a command older than this is dropped and the built-in path resumes, s", ge=0.0)] = 0.5
    noise_kr: Annotated[float, _d("simulated right wheel noise, rad^2/rad", ge=0.0)] = 1e-4
    noise_kl: Annotated[float, _d("simulated left wheel noise, rad^2/rad", ge=0.0)] = 1e-4
    seed: Annotated[int, _d("random seed of the simulated noise")] = 1
    right_radius_error: Annotated[float, _d(
        "true right radius = nominal * (1 + this): a systematic error", gt=-0.5, lt=0.5)] = 0.0
    left_radius_error: Annotated[float, _d("as right_radius_error", gt=-0.5, lt=0.5)] = 0.0
    separation_error: Annotated[float, _d(
        "true separation = nominal * (1 + this)", gt=-0.5, lt=0.5)] = 0.0
    initial_ticks_right: Annotated[int, _d("tick counter at start (a restarted robot)")] = 0
    initial_ticks_left: Annotated[int, _d("tick counter at start")] = 0


class TfTreeParameters(_Section):
    map_frame_id: Annotated[str, _d("the fixed world frame", min_length=1)] = "map"
    map_to_odom: Annotated[list[float], _d(
        "static map -> odom: x, y, z (m), roll, pitch, yaw (rad)", min_length=6, max_length=6)] = field(
        default_factory=lambda: [0.0] * 6)
    publish_map_to_odom: Annotated[bool, _d("publish the static map -> odom")] = True
    cache_time: Annotated[float, _d("TF buffer length, s", gt=0.0)] = 10.0


class JointStatesParameters(_Section):
    right_wheel_joint: Annotated[str, _d("URDF joint of the right wheel", min_length=1)] = \
        "wheel_right_joint"
    left_wheel_joint: Annotated[str, _d("URDF joint of the left wheel", min_length=1)] = \
        "wheel_left_joint"


class Settings(_Section):
    """The whole configuration of one deployment (one TOML file)."""

    ns: Annotated[str, _d("robot namespace: prefix of every key",
                          pattern=r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")] = DEFAULT_NS
    tf_frame_prefix: Annotated[str, _d(
        "prefix of every frame id of this robot; 'auto': none in the default namespace, "
        "'<ns>/' in any other (as diff_drive_controller's empty tf_frame_prefix)")] = "auto"
    robot_description: Annotated[str, _d("URDF file; empty: the bundled Puzzlebot")] = ""
    zenoh: ZenohParameters = field(default_factory=ZenohParameters)
    router: RouterParameters = field(default_factory=RouterParameters)
    kinematics: KinematicsParameters = field(default_factory=KinematicsParameters)
    localisation: LocalisationParameters = field(default_factory=LocalisationParameters)
    encoder_bridge: EncoderBridgeParameters = field(default_factory=EncoderBridgeParameters)
    tf_tree: TfTreeParameters = field(default_factory=TfTreeParameters)
    joint_states: JointStatesParameters = field(default_factory=JointStatesParameters)

    def __post_init__(self) -> None:
        if self.encoder_bridge.source == "replay" and not self.encoder_bridge.replay_file:
            raise ValueError("encoder_bridge.replay_file: required when source is 'replay'")

    @property
    def frame_prefix(self) -> str:
        """The resolved tf_frame_prefix ('' or ends in '/')."""
        if self.tf_frame_prefix == "auto":
            return "" if self.ns == DEFAULT_NS else f"{self.ns}/"
        p = self.tf_frame_prefix
        return p if (not p or p.endswith("/")) else p + "/"

    def frame(self, frame_id: str) -> str:
        """A frame id of this robot with its prefix (the map frame is shared and never prefixed)."""
        return frame_id if frame_id == self.tf_tree.map_frame_id else self.frame_prefix + frame_id


#: Sections, by the name used in TOML tables, flags ("--section.key") and environment variables.
SECTIONS: dict[str, type[_Section]] = {
    "zenoh": ZenohParameters,
    "router": RouterParameters,
    "kinematics": KinematicsParameters,
    "localisation": LocalisationParameters,
    "encoder_bridge": EncoderBridgeParameters,
    "tf_tree": TfTreeParameters,
    "joint_states": JointStatesParameters,
}
TOP_LEVEL = ("ns", "tf_frame_prefix", "robot_description")

#: Short environment names for containers (besides ODOS_<SECTION>_<KEY> for every key).
ENV_ALIASES = {
    "ODOS_CONNECT": ("zenoh", "connect"),
    "ODOS_LISTEN": ("zenoh", "listen"),
    "ODOS_MODE": ("zenoh", "mode"),
    "ODOS_ZENOH_CONFIG": ("zenoh", "config"),
}
