"""URDF to transforms, with urdfdom-py (``urdf_parser_py``).

URDF defaults apply where an element is missing: origin xyz = rpy = 0, axis = (1, 0, 0).
Fixed joints become static transforms; continuous and revolute joints rotate about their axis by
the joint position (rad); prismatic joints translate along it (m).
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from importlib import resources

import numpy as np
from urdf_parser_py.urdf import URDF

from ..errors import OdosError
from ..geometry import RigidTransform, quaternion_from_axis_angle, quaternion_multiply

BUNDLED_URDF = "puzzlebot.urdf"
MOVING_TYPES = ("continuous", "revolute", "prismatic")


class UrdfError(OdosError, ValueError):
    """A robot description that cannot be used."""


@dataclass(frozen=True)
class JointModel:
    name: str
    type: str
    parent: str
    child: str
    origin: RigidTransform
    axis: np.ndarray

    def transform(self, position: float = 0.0) -> RigidTransform:
        """parent <- child at this joint position."""
        if self.type in ("continuous", "revolute"):
            q = quaternion_from_axis_angle(self.axis, position)
            return RigidTransform(
                self.origin.translation, quaternion_multiply(self.origin.rotation, q)
            )
        if self.type == "prismatic":
            return self.origin @ RigidTransform(self.axis * position, np.array([0, 0, 0, 1.0]))
        return self.origin


@dataclass(frozen=True)
class RobotModel:
    name: str
    root: str
    joints: dict[str, JointModel]

    @property
    def fixed_joints(self) -> list[JointModel]:
        return [j for j in self.joints.values() if j.type not in MOVING_TYPES]


def read_robot_description(path: str = "") -> str:
    """The URDF text of ``path``, or the bundled Puzzlebot's when empty."""
    if not path:
        return resources.files(__package__).joinpath(BUNDLED_URDF).read_text()
    try:
        with open(path) as fh:
            return fh.read()
    except OSError as exc:
        raise UrdfError(f"robot_description: cannot read {path!r}: {exc.strerror}") from None


def parse_urdf(text: str) -> RobotModel:
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr):  # urdf_parser_py prints warnings to stderr
            robot = URDF.from_xml_string(text)
    except Exception as exc:
        raise UrdfError(f"robot_description: not a valid URDF: {exc}") from None
    joints = {}
    for j in robot.joints:
        xyz = list(j.origin.xyz) if j.origin is not None and j.origin.xyz is not None else [0.0] * 3
        rpy = list(j.origin.rpy) if j.origin is not None and j.origin.rpy is not None else [0.0] * 3
        axis = np.asarray(j.axis if j.axis is not None else [1.0, 0.0, 0.0], dtype=float)
        if j.type in MOVING_TYPES and not np.linalg.norm(axis) > 0:
            raise UrdfError(f"robot_description: joint {j.name!r} has a zero axis")
        joints[j.name] = JointModel(
            j.name,
            j.type,
            j.parent,
            j.child,
            RigidTransform.from_xyz_rpy(xyz, rpy),
            axis / np.linalg.norm(axis) if np.linalg.norm(axis) else axis,
        )
    try:
        root = robot.get_root()
    except Exception as exc:
        raise UrdfError(f"robot_description: {exc}") from None
    return RobotModel(robot.name, root, joints)
