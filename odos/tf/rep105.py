"""A REP-105 check of a TF tree: what is wrong, in words a ROS user knows."""

from __future__ import annotations

import numpy as np

from ..geometry import rotation_matrix
from .buffer import TfBuffer


def check_tree(
    buffer: TfBuffer,
    map_frame: str = "map",
    odom_frame: str = "odom",
    base_frame: str = "base_footprint",
    conflicting_parents: dict[str, set[str]] | None = None,
) -> list[str]:
    """Problems found; an empty list means the tree follows REP-105."""
    problems = []
    frames = buffer.frames()  # child -> parent
    if not frames:
        return ["no transforms received: is tf_tree running, and is --ns right?"]
    for child, parents in (conflicting_parents or {}).items():
        if len(parents) > 1:
            problems.append(
                f"frame {child!r} has {len(parents)} parents ({', '.join(sorted(parents))}): "
                f"each frame must have exactly one parent"
            )
    roots = {p for p in frames.values() if p not in frames}
    if len(roots) > 1:
        problems.append(
            f"{len(roots)} roots ({', '.join(sorted(roots))}): the tree must have one "
            f"root; connect them (a static {map_frame} -> odom for each robot)"
        )
    chain = [base_frame, odom_frame, map_frame]
    for child, parent in zip(chain, chain[1:], strict=False):
        actual = frames.get(child)
        if actual is None:
            problems.append(f"{child!r} has no parent: REP-105 wants {parent} -> {child}")
        elif actual != parent:
            problems.append(f"{child!r} hangs from {actual!r}: REP-105 wants {parent} -> {child}")
    if map_frame in frames:
        problems.append(f"{map_frame!r} has a parent ({frames[map_frame]!r}): it should be a root")
    for child in frames:
        info = buffer.edge_info(child)
        q = buffer.latest(child).rotation
        r = rotation_matrix(q)
        if not np.isclose(np.linalg.det(r), 1.0, atol=1e-6):
            problems.append(
                f"{info['parent']} -> {child}: rotation is not right-handed "
                f"(det {np.linalg.det(r):.3f})"
            )
        if child.endswith("_optical"):
            # REP-103: optical frames look along +z, with x right and y down of the body frame
            z_in_parent = r[:, 2]
            if not np.isclose(z_in_parent[0], 1.0, atol=1e-3):
                problems.append(
                    f"{child}: an _optical frame should have z forward (x of "
                    f"{info['parent']}), it has z along {np.round(z_in_parent, 3)}"
                )
    return problems
