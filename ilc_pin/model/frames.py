"""Frames by name without ambiguity, and the end-effector frame an arm has when none is named.

In a URDF a link and a joint may share a name (SO-100's ``gripper``): Pinocchio
then holds two frames of that name, and looking one up by name alone fails.
:func:`frame_index` prefers the link (a ``BODY`` frame), then a fixed joint's
frame, then an operational frame, then a moving joint's frame.

:func:`default_ee_frame` picks the frame at the tip of the arm itself:

1. the arm's joints are the 1-DoF joints that are neither mimic joints nor
   followed by one (a gripper's driver), nor named like a gripper or hand
   part (finger, gripper, jaw, knuckle, claw, thumb, hand, palm);
2. the arm's chain is the longest path of those joints from the root (the
   first in file order among equals: Baxter's left arm);
3. from the link at its end, the frame is the link farthest below it
   through fixed joints only, skipping sensors and what hangs from them
   (camera, optical, depth, color, imu, laser, lidar, sonar, range,
   accelerometer, kinect, realsense), and among those named like a tool
   point (tcp, tool, end effector, grasp, flange, eef, ee) if there are
   any: a UR's ``tool0``, a Gen3's ``end_effector_link``, a Panda's
   ``panda_hand_tcp``, a Jaco's ``end_effector`` rather than its fingertips;
4. but when the link before the chain's last joint carries a frame named
   like a tool point (tcp, tool, end effector, grasp, flange) and the last
   joint's own links do not, that joint moves a gripper's jaw (Koch's
   ``joint_6`` beside ``gripper_tcp``): the chain ends before it.
"""

from __future__ import annotations

import re

import pinocchio as pin

from ..errors import FrameNotFound
from .urdf import UrdfFacts

FRAME_PREFERENCE = (pin.BODY, pin.FIXED_JOINT, pin.OP_FRAME, pin.JOINT, pin.SENSOR)
"""Which frame a shared name means, first to last."""

GRIPPER_PARTS = re.compile(r"finger|gripper|jaw|knuckle|claw|thumb|hand|palm", re.IGNORECASE)
TOOL_POINTS = tuple(
    re.compile(pattern, re.IGNORECASE)
    for pattern in ("tcp", "grasp", "tool", "end_?effector", "eef", "(^|[/_])ee([/_]|$)", "flange")
)
"""Names of tool points, the most telling first (a UR's ``tool0`` before its ``ee_link``)."""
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
    parent = model.parents[tip] if tip > 0 else 0
    if parent > 0 and _tool_points(model, parent) and not _tool_points(model, tip):
        tip = parent  # the tool point sits before the last joint: that joint is a gripper's
    return _deepest_fixed_frame(model, tip)


def _tool_points(model: pin.Model, joint: int) -> list[str]:
    """Frames fixed to ``joint``'s body that are named like a tool point (tcp, tool, ...)."""
    return [
        f.name
        for f in model.frames
        if f.parentJoint == joint and f.type == pin.BODY and _tool_rank(f.name) < len(TOOL_POINTS)
    ]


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
    depth_of = {start: 0}
    stack = [start]
    while stack:
        index = stack.pop()
        for i in children.get(index, []):
            f = frames[i]
            if SENSORS.search(f.name) or f.type not in (pin.FIXED_JOINT, pin.BODY):
                continue  # a sensor's frame, and all below it
            depth_of[i] = depth_of[index] + (f.type == pin.FIXED_JOINT)
            stack.append(i)
    bodies = [i for i in depth_of if frames[i].type == pin.BODY]
    tools = [i for i in bodies if _tool_rank(frames[i].name) < len(TOOL_POINTS)]
    if tools:  # the deepest tool point, the most telling name among equals
        return frames[max(tools, key=lambda i: (depth_of[i], -_tool_rank(frames[i].name), -i))].name
    return frames[max(bodies, key=lambda i: (depth_of[i], -i))].name  # the first of the deepest


def _tool_rank(name: str) -> int:
    """Index of the first pattern of :data:`TOOL_POINTS` that ``name`` matches (or their count)."""
    return next((k for k, p in enumerate(TOOL_POINTS) if p.search(name)), len(TOOL_POINTS))
