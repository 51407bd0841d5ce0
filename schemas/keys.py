"""The Zenoh key expressions that stand in for ROS topics, in one place.

``{ns}`` is the robot's namespace (``puzzlebot`` by default); ``--ns robot1`` moves every key under
``robot1/``. Service bookkeeping (liveliness, info) lives under ``odos/`` so it never collides with
a robot's data.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_NS = "puzzlebot"
_NS_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def validate_ns(ns: str) -> str:
    """A namespace is one or more key chunks of letters, digits, '_' or '-'."""
    if not _NS_RE.match(ns):
        raise ValueError(f"ns: {ns!r} is not a valid namespace (letters, digits, '_', '-', '/')")
    return ns


@dataclass(frozen=True)
class Keys:
    """Key expressions of one robot."""

    ns: str = DEFAULT_NS

    def __post_init__(self) -> None:
        validate_ns(self.ns)

    @classmethod
    def matching(cls, ns_expr: str) -> Keys:
        """The keys of every robot whose namespace matches the key expression ``ns_expr``
        (``*``: any one-chunk namespace), for access rules; a plain namespace is validated."""
        if ns_expr.replace("**", "x").replace("*", "x") == ns_expr:
            return cls(ns_expr)
        keys = object.__new__(cls)
        object.__setattr__(keys, "ns", ns_expr)
        return keys

    @property
    def wheels(self) -> str:
        """odos_msgs/WheelEncoders from encoder_bridge."""
        return f"{self.ns}/wheels"

    @property
    def odom(self) -> str:
        """nav_msgs/Odometry from localisation."""
        return f"{self.ns}/odom"

    @property
    def tf(self) -> str:
        """tf2_msgs/TFMessage, dynamic transforms."""
        return f"{self.ns}/tf"

    @property
    def tf_static(self) -> str:
        """tf2_msgs/TFMessage, static transforms (also answered as a query, for late joiners)."""
        return f"{self.ns}/tf_static"

    @property
    def tf_lookup(self) -> str:
        """Queryable: ``?target=A&source=B&time=T`` answers a TransformStamped."""
        return f"{self.ns}/tf/lookup"

    @property
    def joint_states(self) -> str:
        return f"{self.ns}/joint_states"

    @property
    def imu(self) -> str:
        """sensor_msgs/Imu: the gyro that localisation fuses (localisation.imu_fusion)."""
        return f"{self.ns}/imu"

    @property
    def cmd_vel(self) -> str:
        """geometry_msgs/Twist body velocity command."""
        return f"{self.ns}/cmd_vel"

    @property
    def ground_truth(self) -> str:
        """geometry_msgs/PoseStamped, the simulator's true pose."""
        return f"{self.ns}/ground_truth"

    @property
    def set_pose(self) -> str:
        """Queryable: SetPose request, like diff_drive_controller's ~/set_odometry."""
        return f"{self.ns}/localisation/set_pose"

    @property
    def set_parameters(self) -> str:
        """Queryable: ``?key=K;value=V`` changes one of the simulator's live parameters (ROS's
        ``~/set_parameters``); its reply is the value now in force."""
        return f"{self.ns}/encoder_bridge/set_parameters"

    def all_topics(self) -> dict[str, str]:
        return {
            "wheels": self.wheels,
            "odom": self.odom,
            "tf": self.tf,
            "tf_static": self.tf_static,
            "joint_states": self.joint_states,
            "cmd_vel": self.cmd_vel,
            "imu": self.imu,
            "ground_truth": self.ground_truth,
        }


@dataclass(frozen=True)
class Service:
    """One odos process: its name (``python -m services.<name>``, its liveliness and info keys,
    its security identity) and what it is for."""

    name: str
    role: str


#: The router every process connects to (started first, stopped last).
ROUTER = Service("router", "the Zenoh router every service and tool connects to")

#: The services, in the order of the data flow (and of starting). The one list: odos up, the
#: security identities, bench and the tests read it.
SERVICES = (
    Service("encoder_bridge", "wheel motion in: the simulator, a log, or the robot's ROS 2 topics"),
    Service("localisation", "dead reckoning: wheels (and gyro) to odom, with covariance"),
    Service("tf_tree", "TF: odom -> base_footprint and the URDF's transforms; lookup_transform"),
    Service("joint_states", "the wheel joints' positions and velocities, for the robot model"),
)
SERVICE_NAMES = tuple(s.name for s in SERVICES)

#: localisation, tf_tree and joint_states as components of one process (``odos up --compose``);
#: each component still announces itself under its own service name.
CONTAINER = Service("container", "localisation, tf_tree and joint_states in one process")


#: A service instance's identity: its Zenoh session id (lower-case hex, 128 random bits: at least
#: 16 digits but once in 2^64), unique across restarts and hosts. A pid is not an identity
#: (every container is pid 1), and a key ending in one is not odos's.
_INSTANCE_RE = re.compile(r"^[0-9a-f]{16,32}$")


def is_instance(text: str) -> bool:
    """Whether ``text`` has the shape of an odos instance id (a Zenoh session id)."""
    return bool(_INSTANCE_RE.match(text))


def liveliness_key(ns: str, service: str, instance: str) -> str:
    """Liveliness token of one running service instance (``instance``: its Zenoh session id;
    ``*`` to match every instance)."""
    return f"odos/alive/{ns}/{service}/{instance}"


def info_key(ns: str, service: str, instance: str) -> str:
    """Queryable answering a NodeInfo for one running service instance."""
    return f"odos/info/{ns}/{service}/{instance}"


def parse_instance_key(key: str) -> tuple[str, str, str] | None:
    """(ns, service, instance) of an ``odos/alive/...`` or ``odos/info/...`` key, or None when
    the key does not have the shape odos gives it (a token odos did not make)."""
    parts = key.split("/")
    if len(parts) < 5 or parts[0] != "odos" or parts[1] not in ("alive", "info"):
        return None
    ns, service, instance = "/".join(parts[2:-2]), parts[-2], parts[-1]
    if not (_NS_RE.match(ns) and re.match(r"^[a-z_]+$", service) and is_instance(instance)):
        return None
    return ns, service, instance


LIVELINESS_ALL = "odos/alive/**"
INFO_ALL = "odos/info/**"
