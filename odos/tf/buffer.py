"""A TF buffer with tf2's semantics, free of any middleware.

- Each frame has exactly one parent; a transform parent -> child maps child data into the parent.
- Samples of a dynamic transform are kept for ``cache_time`` seconds behind the newest one.
- Between two samples: linear interpolation of translation, slerp of rotation. A static transform
  is valid at every time.
- ``lookup_transform(target, source, time)`` maps data in ``source`` into ``target``; time 0 means
  the latest time common to every dynamic transform of the chain.
- Errors, by tf2's names: LookupException (unknown frame), ConnectivityException (different
  trees), ExtrapolationException (after the newest, before the oldest, or only one sample of a
  dynamic transform), InvalidTransformError on insertion (NaN, empty or equal ids,
  quaternion with |q|^2 off 1 by 1e-2 or more), and a loop in the tree.
Times are integer nanoseconds on the buffer's API (no float rounding in comparisons).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import OdosError
from ..geometry import QUATERNION_NORM2_TOLERANCE, RigidTransform

NANOSECONDS_PER_SECOND = 1_000_000_000


class TransformError(OdosError):
    """Base of the lookup errors (tf2's TransformException)."""


class LookupException(TransformError):
    pass


class ConnectivityException(TransformError):
    pass


class ExtrapolationException(TransformError):
    pass


class InvalidTransformError(TransformError, ValueError):
    """A transform refused on insertion."""


class LoopError(TransformError):
    """The tree contains a loop."""


@dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list[int] = field(default_factory=list)  # ns, sorted
    # (translation, unit quaternion) as plain tuples: insertion is the hot path (100 Hz per
    # frame), lookups are rare, so numpy objects are only made when a lookup needs them
    transforms: list[tuple[tuple, tuple]] = field(default_factory=list)
    authority: str = ""


def _check(parent: str, child: str, translation, rotation) -> float:
    """Refuse what tf2 refuses; returns |q|."""
    if not parent or not child:
        raise InvalidTransformError(f"empty frame id (parent {parent!r}, child {child!r})")
    if parent == child:
        raise InvalidTransformError(f"frame_id and child_frame_id are both {child!r}")
    tx, ty, tz = translation
    qx, qy, qz, qw = rotation
    if not math.isfinite(tx + ty + tz + qx + qy + qz + qw):  # any NaN or inf makes the sum so
        raise InvalidTransformError(
            f"NaN or infinite value: {parent} -> {child} {[tx, ty, tz, qx, qy, qz, qw]}"
        )
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    if abs(n2 - 1.0) >= QUATERNION_NORM2_TOLERANCE:
        raise InvalidTransformError(
            f"quaternion not normalised: {parent} -> {child} {list(rotation)} (|q|^2 = {n2:g})"
        )
    return math.sqrt(n2)


def validate_transform(parent: str, child: str, translation, rotation) -> None:
    """Raise InvalidTransformError for what set_transform would refuse (the same checks)."""
    _check(parent, child, translation, rotation)


def _rigid(stored: tuple[tuple, tuple]) -> RigidTransform:
    return RigidTransform(np.array(stored[0]), np.array(stored[1]))


class TfBuffer:
    def __init__(self, cache_time: float = 10.0):
        self.cache_ns = int(cache_time * NANOSECONDS_PER_SECOND)
        self._edges: dict[str, _Edge] = {}  # by child frame

    # --- insertion --------------------------------------------------------------------------

    def set_transform(
        self,
        parent: str,
        child: str,
        stamp_ns: int,
        translation,
        rotation,
        static: bool = False,
        authority: str = "",
    ) -> None:
        norm = _check(parent, child, translation, rotation)
        tf = (tuple(float(v) for v in translation), tuple(float(v) / norm for v in rotation))
        edge = self._edges.get(child)
        if edge is None or edge.static != static or edge.parent != parent:
            # a new parent (re-parenting) or kind replaces what was there, as tf2 does
            edge = self._edges[child] = _Edge(parent, static, authority=authority)
        if static:
            edge.stamps, edge.transforms = [stamp_ns], [tf]
            return
        i = bisect.bisect_left(edge.stamps, stamp_ns)
        if i < len(edge.stamps) and edge.stamps[i] == stamp_ns:
            edge.transforms[i] = tf
        else:
            edge.stamps.insert(i, stamp_ns)
            edge.transforms.insert(i, tf)
        cut = bisect.bisect_left(edge.stamps, edge.stamps[-1] - self.cache_ns)
        if cut:
            del edge.stamps[:cut], edge.transforms[:cut]

    def clear(self, authority: str | None = None) -> None:
        """Forget dynamic transforms (the clock the buffer runs on jumped back), or only those
        of one ``authority`` (a source that restarted); statics stay."""
        for child in [
            c
            for c, e in self._edges.items()
            if not e.static and (authority is None or e.authority == authority)
        ]:
            del self._edges[child]

    # --- queries ----------------------------------------------------------------------------

    def frames(self) -> dict[str, str]:
        """child -> parent for every known frame."""
        return {c: e.parent for c, e in self._edges.items()}

    def latest(self, child: str) -> RigidTransform:
        """The newest transform parent <- child (any kind)."""
        return _rigid(self._edges[child].transforms[-1])

    def edge_info(self, child: str) -> dict:
        e = self._edges[child]
        return {
            "parent": e.parent,
            "static": e.static,
            "samples": len(e.stamps),
            "oldest": e.stamps[0],
            "newest": e.stamps[-1],
            "authority": e.authority,
        }

    def has_frame(self, frame: str) -> bool:
        return frame in self._edges or any(e.parent == frame for e in self._edges.values())

    def _chain(self, frame: str) -> list[str]:
        """frame, its parent, ..., the root."""
        chain = [frame]
        seen = {frame}
        while frame in self._edges:
            frame = self._edges[frame].parent
            if frame in seen:
                raise LoopError(f"the tree has a loop through {frame!r}: {' -> '.join(chain)}")
            chain.append(frame)
            seen.add(frame)
        return chain

    def _path(self, target: str, source: str) -> tuple[list[str], list[str]]:
        for f in (target, source):
            if not self.has_frame(f):
                raise LookupException(
                    f'"{f}" passed to lookupTransform argument '
                    f"{'target_frame' if f == target else 'source_frame'} "
                    f"does not exist."
                )
        up_src = self._chain(source)
        up_tgt = self._chain(target)
        common = set(up_tgt)
        for i, f in enumerate(up_src):
            if f in common:
                return up_src[: i + 1], up_tgt[: up_tgt.index(f) + 1]
        raise ConnectivityException(
            f'Could not find a connection between "{target}" and "{source}" because they are '
            f"not part of the same tree (roots {up_tgt[-1]!r} and {up_src[-1]!r})."
        )

    def _at(self, child: str, t_ns: int) -> RigidTransform:
        e = self._edges[child]
        if e.static or t_ns == 0:
            return _rigid(e.transforms[-1])
        stamps = e.stamps
        name = f"{e.parent} -> {child}"
        if len(stamps) == 1:
            if stamps[0] == t_ns:
                return _rigid(e.transforms[0])
            way = "past" if t_ns < stamps[0] else "future"
            raise ExtrapolationException(
                f"Lookup would require extrapolation into the {way}: only one sample of {name} at "
                f"{stamps[0] / NANOSECONDS_PER_SECOND:.9f}, "
                f"requested {t_ns / NANOSECONDS_PER_SECOND:.9f}"
            )
        if t_ns > stamps[-1]:
            raise ExtrapolationException(
                f"Lookup would require extrapolation into the future: requested "
                f"{t_ns / NANOSECONDS_PER_SECOND:.9f} but the latest data of {name} is at "
                f"{stamps[-1] / NANOSECONDS_PER_SECOND:.9f}"
            )
        if t_ns < stamps[0]:
            raise ExtrapolationException(
                f"Lookup would require extrapolation into the past: requested "
                f"{t_ns / NANOSECONDS_PER_SECOND:.9f} "
                f"but the earliest data of {name} is at {stamps[0] / NANOSECONDS_PER_SECOND:.9f}"
            )
        i = bisect.bisect_left(stamps, t_ns)
        if stamps[i] == t_ns:
            return _rigid(e.transforms[i])
        s = (t_ns - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
        return _rigid(e.transforms[i - 1]).interpolate(_rigid(e.transforms[i]), s)

    def latest_common_time(self, target: str, source: str) -> int:
        """Newest time at which the whole chain is known (0 if it is all static)."""
        up, down = self._path(target, source)
        newest = [
            self._edges[f].stamps[-1] for f in up[:-1] + down[:-1] if not self._edges[f].static
        ]
        return min(newest) if newest else 0

    def lookup_transform(
        self, target: str, source: str, t_ns: int = 0
    ) -> tuple[RigidTransform, int]:
        """The transform target <- source (maps source data into target) and its time (ns)."""
        if target == source:  # tf2 answers identity before it validates the frame ids
            return RigidTransform.identity(), t_ns
        up, down = self._path(target, source)
        if t_ns == 0:
            t_ns = self.latest_common_time(target, source)
        src_to_root = RigidTransform.identity()  # common ancestor <- source
        for f in reversed(up[:-1]):
            src_to_root = src_to_root @ self._at(f, t_ns)
        tgt_to_root = RigidTransform.identity()
        for f in reversed(down[:-1]):
            tgt_to_root = tgt_to_root @ self._at(f, t_ns)
        return tgt_to_root.inverse() @ src_to_root, t_ns
