"""robot_state_publisher and the map -> odom -> base_footprint chain, without middleware.

Builds TFMessages: the statics (fixed joints and map -> odom) merged into one, odom ->
base_footprint from each Odometry, moving joints from each JointState (stamped with its stamp).
Everything published also goes into a TfBuffer, which answers lookups.
"""

from __future__ import annotations

import logging

from odos.config import Settings
from odos.tf import (
    MOVING_TYPES,
    RigidTransform,
    RobotModel,
    TfBuffer,
    insert_message,
    parse_urdf,
    read_robot_description,
    transform_stamped,
)
from schemas import (
    Header,
    JointState,
    Odometry,
    TFMessage,
    Time,
    Transform,
    TransformStamped,
    Vector3,
)

log = logging.getLogger("odos.tf_tree")


class JointStateError(ValueError):
    pass


class FrameError(ValueError):
    """A message whose frames contradict the URDF or the configured frames."""


class TfTree:
    def __init__(self, settings: Settings, robot: RobotModel | None = None):
        self.settings = settings
        self.robot = robot or parse_urdf(read_robot_description(settings.robot_description))
        self.frame = settings.frame
        self.buffer = TfBuffer(settings.tf_tree.cache_time)
        self._last_stamp: dict[str, int] = {}  # per input: odom, joint_states
        self.warnings: list[str] = []  # for the service to log through its rate limit

    def static_message(self, stamp: Time) -> TFMessage:
        """Every static transform, merged into one message (as /tf_static latches them)."""
        out = []
        p = self.settings.tf_tree
        if p.publish_map_to_odom:
            m = p.map_to_odom
            tf = RigidTransform.from_xyz_rpy(m[:3], m[3:])
            out.append(
                transform_stamped(
                    self.settings.frames.map_frame_id,
                    self.frame(self.settings.frames.odom_frame_id),
                    stamp,
                    tf,
                )
            )
        for j in self.robot.fixed_joints:
            out.append(
                transform_stamped(self.frame(j.parent), self.frame(j.child), stamp, j.transform())
            )
        for msg in out:
            insert_message(self.buffer, msg, static=True, authority="urdf")
        return TFMessage(transforms=out)

    def _time_moved_backwards(self, source: str, stamp: Time) -> bool:
        ns = stamp.to_nanoseconds()
        last = self._last_stamp.get(source)
        self._last_stamp[source] = ns
        if last is not None and ns < last:
            self.warnings.append(
                f"time moved backwards on {source} ({ns / 1e9:.3f} s < "
                f"{last / 1e9:.3f} s): clearing the buffer"
            )
            self.buffer.clear()
            self._last_stamp = {source: ns}
            return True
        return False

    def from_odometry(self, msg: Odometry) -> TFMessage:
        """odom -> base_footprint at the odom's stamp. Frames other than the configured odom
        and base frames are refused: an odom message must not re-parent a URDF frame or make a
        loop (the network is not trusted)."""
        odom_frame = self.frame(self.settings.frames.odom_frame_id)
        base_frame = self.frame(self.settings.frames.base_frame_id)
        if (msg.header.frame_id, msg.child_frame_id) != (odom_frame, base_frame):
            raise FrameError(
                f"odometry frames not the configured ones: "
                f"{msg.header.frame_id!r} -> {msg.child_frame_id!r}, expected "
                f"{odom_frame!r} -> {base_frame!r}"
            )
        self._time_moved_backwards("odom", msg.header.stamp)
        p = msg.pose.pose
        ts = TransformStamped(
            header=Header(stamp=msg.header.stamp, frame_id=msg.header.frame_id),
            child_frame_id=msg.child_frame_id,
            transform=Transform(
                translation=Vector3(x=p.position.x, y=p.position.y, z=p.position.z),
                rotation=p.orientation,
            ),
        )
        insert_message(self.buffer, ts, static=False, authority="odom")
        return TFMessage(transforms=[ts])

    def from_joint_state(self, msg: JointState) -> TFMessage:
        """Moving joints at the JointState's stamp; joints the URDF does not know are ignored."""
        if len(msg.name) != len(msg.position):
            raise JointStateError(
                f"JointState has {len(msg.name)} names but {len(msg.position)} positions"
            )
        self._time_moved_backwards("joint_states", msg.header.stamp)
        out = []
        for name, position in zip(msg.name, msg.position, strict=False):
            j = self.robot.joints.get(name)
            if j is None or j.type not in MOVING_TYPES:
                continue
            ts = transform_stamped(
                self.frame(j.parent), self.frame(j.child), msg.header.stamp, j.transform(position)
            )
            insert_message(self.buffer, ts, static=False, authority="joint_states")
            out.append(ts)
        return TFMessage(transforms=out)
