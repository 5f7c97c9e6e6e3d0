"""Frames by name, the end-effector frame an arm has when none is named, and the chain to it.

In a URDF a link and a joint may share a name (SO-100's ``gripper``): Pinocchio
then holds two frames of that name, and looking one up by name alone fails.
:func:`frame_index` prefers the link (a ``BODY`` frame), then a fixed joint's
frame, then an operational frame, then a moving joint's frame.

:func:`default_ee_frame` picks the frame at the tip of the arm itself:

1. the arm's joints are the 1-DoF joints that are neither mimic joints nor
   followed by one (a gripper's driver), nor named like a gripper or hand
   part (finger, gripper, jaw, knuckle, claw, thumb, hand, palm), nor
   jaws whatever their names (:func:`jaw_joints`: a prismatic joint at a
   tip, after a revolute one, that travels at most :data:`JAW_TRAVEL` or has
   a twin beside it: the Piper's ``joint7`` and ``joint8``);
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

:func:`reduce_to_chain` locks every joint off the chain to that frame;
:func:`check_chain_joints` and :func:`~ilc_pin.model.chain_inertia.check_chain_inertia`
refuse a chain ilc-pin cannot drive (no moving joint, a multi-DoF joint, a
link whose inertia is not physical, a singular mass matrix). Effort limits
are :mod:`ilc_pin.model.effort`'s.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Iterable, Mapping
from typing import TypeVar

import numpy as np
import pinocchio as pin

from ..errors import FrameNotFound, JointNotFound, ParameterError, UnsupportedJoint, URDFError
from .parameters import check_physical
from .structure import SUPPORTED_JOINTS
from .urdf import MOVING, UrdfFacts

FRAME_PREFERENCE = (pin.BODY, pin.FIXED_JOINT, pin.OP_FRAME, pin.JOINT, pin.SENSOR)
"""Which frame a shared name means, first to last."""

GRIPPER_PARTS = re.compile(r"finger|gripper|jaw|knuckle|claw|thumb|hand|palm", re.IGNORECASE)
TOOL_POINTS = tuple(
    re.compile(pattern, re.IGNORECASE)
    for pattern in ("tcp", "grasp", "tool", "end_?effector", "eef", "(^|[/_])ee([/_]|$)", "flange",
                    "(^|[/_])end_link$")
)  # fmt: skip
"""Names of tool points, the most telling first (a UR's ``tool0`` before its ``ee_link``; an
Elfin's ``elfin_end_link``, the vendor's end effector, before the ``elfin_dummy_gripper`` beside
it, at the same depth but off the flange's axis)."""
SENSORS = re.compile(
    r"camera|optical|depth|color|imu|laser|lidar|sonar|range|accelerometer|kinect|realsense",
    re.IGNORECASE,
)

E = TypeVar("E", bound=Exception)

JAW_TRAVEL = 0.1
"""A prismatic joint at a tip that travels at most this [m] is a jaw (grippers open 2–8 cm a side;
a SCARA's or a gantry's last axis travels more)."""

INERTIA_SIGNIFICANCE = 1e-2
"""A link's inertia that is not physical is reported when it is off by more than this fraction
of the inertia of the body it belongs to (a placeholder of 1e-8 kg·m² on a wrist is not). The
arm is refused only when the body itself is not physical
(:func:`~.chain_inertia.check_chain_inertia`): CAD exports of real arms (Allegro, Romeo) carry
links a few per cent off that merge into physical bodies."""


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
    } - jaw_joints(model)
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


def jaw_joints(model: pin.Model) -> set[int]:
    """The prismatic joints that move a gripper's jaws, whatever they are named.

    A jaw is a 1-DoF prismatic joint with no moving joint after it, a
    revolute joint before it, and either a travel of at most
    :data:`JAW_TRAVEL` or another such joint on the same body (a pair of
    fingers). A gantry's axes (no revolute joint before) and a SCARA's long
    vertical stroke are not jaws.
    """
    has_child = {int(model.parents[j]) for j in range(1, model.njoints)}
    revolute_before: dict[int, bool] = {0: False}
    for j in range(1, model.njoints):  # parents come before children
        parent = int(model.parents[j])
        kind = SUPPORTED_JOINTS.get(model.joints[parent].shortname()) if parent else None
        revolute_before[j] = revolute_before[parent] or kind == "revolute"
    tips = [
        j
        for j in range(1, model.njoints)
        if model.joints[j].nq == 1
        and SUPPORTED_JOINTS.get(model.joints[j].shortname()) == "prismatic"
        and j not in has_child
        and revolute_before[j]
    ]
    jaws = set()
    for j in tips:
        i = model.joints[j].idx_q
        travel = float(model.upperPositionLimit[i] - model.lowerPositionLimit[i])
        twin = any(k != j and model.parents[k] == model.parents[j] for k in tips)
        if travel <= JAW_TRAVEL or twin:
            jaws.add(j)
    return jaws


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
    deepest = max(depth_of[i] for i in bodies)
    tied = [frames[i].name for i in sorted(bodies) if depth_of[i] == deepest]
    if len(tied) > 1:  # the model's order decides: say so
        warnings.warn(
            f"the chain ends in {len(tied)} frames at the same depth ({', '.join(tied)}); the "
            f"end effector is the first, {tied[0]!r}: give the tool point with --ee-frame "
            "([arm] ee_frame) if it is another",
            stacklevel=2,
        )
    return tied[0]  # the first of the deepest


def _tool_rank(name: str) -> int:
    """Index of the first pattern of :data:`TOOL_POINTS` that ``name`` matches (or their count)."""
    return next((k for k, p in enumerate(TOOL_POINTS) if p.search(name)), len(TOOL_POINTS))


def reduce_to_chain(
    full: pin.Model,
    ee_frame_id: int,
    lock: Iterable[str],
    lock_configuration: Mapping[str, float],
    mimic: Mapping[str, str],
    *,
    path: str = "<model>",
    facts: UrdfFacts | None = None,
) -> tuple[pin.Model, dict[str, float]]:
    """Lock every joint off the chain to the frame ``ee_frame_id``, plus those in ``lock``.

    Args:
        full: The full model.
        ee_frame_id: The end-effector frame's index in ``full``.
        lock: Joints to lock on top of those off the chain.
        lock_configuration: Values of locked joints (default 0, clipped to the limits).
        mimic: Mimic joints and the joint each follows.
        path: The URDF file, for messages.
        facts: What the URDF checks learned, for the lines of messages.

    Raises:
        JointNotFound: A joint to lock or a locked value names no joint.
        URDFError: A mimic joint on the chain.
    """
    names = list(full.names)
    lock = list(lock)
    for name in [*lock, *lock_configuration]:
        if name not in names[1:]:
            raise JointNotFound(name, names[1:])
    chain = set()
    jid = full.frames[ee_frame_id].parentJoint
    while jid > 0:
        chain.add(jid)
        jid = full.parents[jid]
    to_lock = [j for j in range(1, full.njoints) if j not in chain or names[j] in set(lock)]
    for j in sorted(set(range(1, full.njoints)) - set(to_lock)):
        if names[j] in mimic:
            followed = mimic[names[j]]
            missing = "" if followed in names else ", which is not a joint of the URDF"
            raise URDFError(
                path,
                f"joint {names[j]!r} on the chain to {full.frames[ee_frame_id].name!r} mimics "
                f"joint {followed!r}{missing}; ilc-pin drives independent joints only, and "
                "driving it as one would lose the coupling: lock it "
                f"(lock=[{names[j]!r}]) or choose an end-effector frame before it",
                facts.line(names[j]) if facts is not None else None,
            )
    q_ref = pin.neutral(full)
    locked: dict[str, float] = {}
    for j in to_lock:
        joint = full.joints[j]
        if joint.nq != 1:
            locked[names[j]] = float("nan")  # multi-DoF joints off the chain: their neutral value
            continue
        lo, hi = full.lowerPositionLimit[joint.idx_q], full.upperPositionLimit[joint.idx_q]
        value = float(np.clip(lock_configuration.get(names[j], 0.0), lo, hi))
        q_ref[joint.idx_q] = value
        locked[names[j]] = value
    if not to_lock:
        return full.copy(), locked
    full = _unique_locked_names(full, to_lock)
    return pin.buildReducedModel(full, to_lock, q_ref), locked


def _unique_locked_names(model: pin.Model, to_lock: list[int]) -> pin.Model:
    """A copy in which no joint frame shares its name with a link, ready to be reduced.

    Pinocchio looks frames up by name when it reduces a model, and a name a
    link and a joint share (SO-100's ``gripper``, Baxter's ``left_hand``) is
    ambiguous there. The joint's frame is renamed ``"<name> (joint)"``; a
    locked joint's name too (it vanishes from the reduced model). Links keep
    their names, which are what an end-effector frame names.
    """
    model = model.copy()
    links = {f.name for f in model.frames if f.type == pin.BODY}
    for i, f in enumerate(model.frames):
        if f.type in (pin.JOINT, pin.FIXED_JOINT) and f.name in links:
            f.name = f"{f.name} (joint)"
            model.frames[i] = f
    for j in to_lock:
        if model.names[j] in links:
            model.names[j] = f"{model.names[j]} (joint)"
    return model


DEGENERATE_RANGE = 1e-6
"""A chain joint whose range (upper − lower limit) is below this [rad or m] cannot move."""


def check_chain_joints(model: pin.Model, ee_frame: str, facts: UrdfFacts, path: str) -> None:
    """Refuse a chain without moving joints or with a multi-DoF joint; warn of unphysical links.

    A link moving with the chain whose inertia tensor is not positive
    semi-definite or breaks the triangle inequality by more than
    :data:`INERTIA_SIGNIFICANCE` of its body's is reported with a warning.

    Raises:
        URDFError: The chain to ``ee_frame`` has no moving joint, or one whose
            limits leave it no range (:data:`DEGENERATE_RANGE`).
        UnsupportedJoint: A floating or planar joint on the chain.
    """
    if model.nv == 0:
        moving = [n for n, (kind, _, _) in facts.joints.items() if kind in MOVING]
        listed = ", ".join(repr(n) for n in moving[:8]) + (" ..." if len(moving) > 8 else "")
        raise URDFError(
            path,
            f"the chain from the root link to {ee_frame!r} has no moving joint (all are fixed "
            f"or locked): choose an end-effector frame after one of the joints {listed}, or "
            "lock fewer joints",
        )
    for j in range(1, model.njoints):
        if model.joints[j].shortname() not in SUPPORTED_JOINTS:
            name = model.names[j]
            kind = facts.joints.get(name, (model.joints[j].shortname(),))[0]
            error = UnsupportedJoint(name, f"{kind} joint ({model.joints[j].nv} DoF)")
            raise located(error, path, facts.line(name))
    for j in range(1, model.njoints):
        k = model.joints[j].idx_q
        low, high = model.lowerPositionLimit[k], model.upperPositionLimit[k]
        if high - low < DEGENERATE_RANGE:
            name = model.names[j]
            unit = "m" if facts.joints.get(name, ("",))[0] == "prismatic" else "rad"
            raise URDFError(
                path,
                f"joint {name!r} on the chain to {ee_frame!r} has lower limit {low:g} and upper "
                f"limit {high:g} {unit}: it cannot move, and a controller driving it would push "
                f"against its limits; widen its <limit>, or lock it (lock=[{name!r}])",
                facts.line(name),
            )
    chain = set(model.names[1:])
    for link, (problem, amount) in facts.unphysical.items():
        joint = facts.carrier(link, chain)
        if joint is None:
            continue  # fixed to the base: it does not move
        inertia = model.inertias[model.getJointId(joint)]
        if not _physical(inertia):
            continue  # the body is refused by check_chain_inertia, naming this link
        body = _largest_moment(inertia.inertia)
        if amount > INERTIA_SIGNIFICANCE * body:  # not if the body's is not finite: see below
            where = f"{path}:{facts.link_lines.get(link)}" if facts.link_lines.get(link) else path
            warnings.warn(
                f"{where}: link {link!r}, moved by joint {joint!r}, is not physical: {problem}; "
                "loaded as it is, since the body it belongs to is (fix the <inertia> of its "
                "<inertial>, about its centre of mass, in its origin's frame)",
                stacklevel=4,
            )


def _physical(inertia: pin.Inertia) -> bool:
    """Whether a body passes :func:`check_physical` (as the chain's inertia check does)."""
    try:
        with np.errstate(all="ignore"):
            check_physical(inertia.toDynamicParameters(), "", strict=False)
    except (ParameterError, np.linalg.LinAlgError):
        return False
    return True


def _largest_moment(inertia: np.ndarray) -> float:
    """The largest principal moment of a 3×3 inertia, or inf if it cannot be computed."""
    try:
        with np.errstate(all="ignore"):
            moments = np.linalg.eigvalsh(inertia)
    except np.linalg.LinAlgError:
        return math.inf
    largest = float(np.abs(moments).max())
    return largest if math.isfinite(largest) else math.inf


def located(error: E, path: str | None, line: int | None = None) -> E:
    """``error`` with its message led by the file (and line), as a :class:`~.URDFError`'s is."""
    if path is not None:
        where = f"{path}:{line}" if line is not None else path
        error.args = (f"{where}: {error}",)
    return error
