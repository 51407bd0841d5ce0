"""robot_state_publisher and the map -> odom -> base_footprint chain, without middleware.

Builds TFMessages: the statics (fixed joints and map -> odom) merged into one, odom ->
base_footprint from each Odometry, moving joints from each JointState (stamped with its stamp).
Everything published also goes into a TfBuffer, which answers lookups.

Time (odos's one time policy, odos.odometry.stamps): each input's stamps are checked against its
own clock and the receipt time. One message never clears the buffer: a replayed old odom or a
small step back is refused and counted; a source that restarted (a large jump confirmed by
resync_samples consecutive samples) has its own transforms cleared. As tf2, the whole dynamic
buffer is cleared only when the clock tf_tree runs on jumps back (:meth:`TfTree.clock_now`).
"""

from __future__ import annotations

import logging
import math

from odos.config import Settings
from odos.odometry.stamps import RESYNC, StreamClock
from odos.tf import (
    MOVING_TYPES,
    InvalidTransformError,
    RigidTransform,
    RobotModel,
    TfBuffer,
    insert_message,
    parse_urdf,
    read_robot_description,
    transform_stamped,
    validate_transform,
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


class StampError(ValueError):
    """A stamp the time policy refuses (a step back, a duplicate, off the input's clock)."""


#: the clock tf_tree runs on jumped back by more than this (s): the dynamic buffer is cleared
CLOCK_JUMP_S = 1.0

#: what the service refuses (one line under the reason, counted), never a traceback
REFUSED = (FrameError, JointStateError, StampError, InvalidTransformError)


class TfTree:
    def __init__(self, settings: Settings, robot: RobotModel | None = None):
        self.settings = settings
        self.robot = robot or parse_urdf(read_robot_description(settings.robot_description))
        self.frame = settings.frame
        self.buffer = TfBuffer(settings.tf_tree.cache_time)
        loc = settings.localisation
        self.clocks = {  # per input
            source: StreamClock(
                loc.clock_tolerance,
                loc.resync_samples,
                loc.time_jump_reset,
                max_gap=max(loc.max_gap, 1.0),
                name=f"{source} stamp",
            )
            for source in ("odom", "joint_states")
        }
        self._now: float | None = None  # the clock tf_tree runs on, s
        self.warnings: list[str] = []  # for the service to log through its rate limit

    def clock_now(self, now: float) -> None:
        """The clock tf_tree runs on (s): if it jumped back, every dynamic transform is
        forgotten, as tf2 does when ROS time jumps back."""
        if self._now is not None and now < self._now - CLOCK_JUMP_S:
            self.warnings.append(
                f"the system clock jumped back by {self._now - now:.3f} s: dynamic transforms "
                f"cleared"
            )
            self.buffer.clear()
            for clock in self.clocks.values():
                clock.reset()
        self._now = now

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

    def _admit(self, source: str, stamp: Time, received: float | None, reading=None) -> None:
        """The time policy for one input's stamp (``reading``: what it says, which tells one
        sent again from a new one): raises StampError for a refused one."""
        verdict = self.clocks[source].check(stamp.to_sec(), received, reading)
        if verdict.kind == RESYNC:  # that source restarted: its old transforms are another time
            self.warnings.append(f"{source} restarted ({verdict.reason}): its transforms cleared")
            self.buffer.clear(authority=source)
        elif not verdict.ok:
            raise StampError(verdict.reason)

    def from_odometry(self, msg: Odometry, received: float | None = None) -> TFMessage:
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
        p = msg.pose.pose
        ts = TransformStamped(
            header=Header(stamp=msg.header.stamp, frame_id=msg.header.frame_id),
            child_frame_id=msg.child_frame_id,
            transform=Transform(
                translation=Vector3(x=p.position.x, y=p.position.y, z=p.position.z),
                rotation=p.orientation,
            ),
        )
        t, q = ts.transform.translation, ts.transform.rotation
        validate_transform(odom_frame, base_frame, (t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
        self._admit("odom", msg.header.stamp, received, (t.x, t.y, t.z, q.x, q.y, q.z, q.w))
        insert_message(self.buffer, ts, static=False, authority="odom")
        return TFMessage(transforms=[ts])

    def from_joint_state(self, msg: JointState, received: float | None = None) -> TFMessage:
        """Moving joints at the JointState's stamp; joints the URDF does not know are ignored."""
        if len(msg.name) != len(msg.position):
            raise JointStateError(
                f"JointState has {len(msg.name)} names but {len(msg.position)} positions"
            )
        if not all(math.isfinite(p) for p in msg.position):
            raise JointStateError("JointState position is not finite")
        self._admit("joint_states", msg.header.stamp, received, tuple(msg.position))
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
