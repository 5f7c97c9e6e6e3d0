"""Frames by name without ambiguity, and the end-effector frame an arm has when none is named.

In a URDF a link and a joint may share a name (SO-100's ``gripper``): Pinocchio
then holds two frames of that name, and looking one up by name alone fails.
:func:`frame_index` prefers the link (a ``BODY`` frame), then a fixed joint's
frame, then an operational frame, then a moving joint's frame.

:func:`default_ee_frame` picks the frame at the tip of the arm itself:

1. the arm's joints are the 1-DoF joints that are neither mimic joints nor
   followed by one (a gripper's driver), nor named like a gripper part
   (finger, gripper, jaw, knuckle, claw, thumb);
2. the arm's chain is the longest path of those joints from the root (the
   first in file order among equals: Baxter's left arm);
3. from the link at its end, the frame is the link farthest below it
   through fixed joints only, skipping sensors and what hangs from them
   (camera, optical, depth, color, imu, laser, lidar, sonar, range,
   accelerometer, kinect, realsense): a UR's ``tool0``, a Gen3's
   ``end_effector_link``, a Panda's hand.
"""

from __future__ import annotations

import re

import pinocchio as pin

from ..errors import FrameNotFound
from .urdf import UrdfFacts

FRAME_PREFERENCE = (pin.BODY, pin.FIXED_JOINT, pin.OP_FRAME, pin.JOINT, pin.SENSOR)
"""Which frame a shared name means, first to last."""

GRIPPER_PARTS = re.compile(r"finger|gripper|jaw|knuckle|claw|thumb", re.IGNORECASE)
SENSORS = re.compile(
    r"camera|optical|depth|color|imu|laser|lidar|sonar|range|accelerometer|kinect|realsense",
    re.IGNORECASE,
)


def frame_index(model: pin.Model, name: str) -> int:
    """The index of frame ``name``, a link's frame before a joint's of the same name.

    Raises:
        FrameNotFound: No frame has that name (with the valid ones).
    """
    matches = [i for i, f in enumerate(model.frames) if f.name == name]
    if not matches:
        raise FrameNotFound(name, unique_frame_names(model))
    return min(matches, key=lambda i: FRAME_PREFERENCE.index(model.frames[i].type))


def unique_frame_names(model: pin.Model) -> list[str]:
    """Frame names in model order, each once."""
    return list(dict.fromkeys(f.name for f in model.frames))


def default_ee_frame(model: pin.Model, facts: UrdfFacts) -> str:
    """The frame at the tip of the arm's own chain (see the module docstring)."""
    followed = set(facts.mimic.values())
    arm_joints = {
        j
        for j in range(1, model.njoints)
        if model.joints[j].nq == 1
        and model.names[j] not in facts.mimic
        and model.names[j] not in followed
        and not GRIPPER_PARTS.search(model.names[j])
    }
    depth = {0: 0}
    for j in range(1, model.njoints):  # parents come before children
        depth[j] = depth[model.parents[j]] + (j in arm_joints)
    tip = max(range(model.njoints), key=lambda j: (depth[j], -j))  # first of the deepest
    while tip > 0 and tip not in arm_joints:  # back up to the last arm joint of that branch
        tip = model.parents[tip]
    return _deepest_fixed_frame(model, tip)


def _deepest_fixed_frame(model: pin.Model, joint: int) -> str:
    """The link farthest below ``joint``'s link through fixed joints, sensors skipped."""
    frames = model.frames
    children: dict[int, list[int]] = {}
    for i, f in enumerate(frames):
        if i and f.parentJoint == joint:
            children.setdefault(f.parentFrame, []).append(i)
    start = next(
        (i for i, f in enumerate(frames) if f.parentJoint == joint and f.type == pin.BODY), 0
    )
    best, best_depth = start, 0
    stack = [(start, 0)]
    while stack:
        index, depth = stack.pop()
        for i in children.get(index, []):
            f = frames[i]
            if SENSORS.search(f.name) or f.type not in (pin.FIXED_JOINT, pin.BODY):
                continue  # a sensor's frame, and all below it
            below = depth + (f.type == pin.FIXED_JOINT)
            if f.type == pin.BODY and below > best_depth:
                best, best_depth = i, below
            stack.append((i, below))
    return frames[best].name
