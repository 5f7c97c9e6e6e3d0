"""What an arm's model is made of: task spaces, the joints allowed on the chain, its fingerprint."""

from __future__ import annotations

import hashlib
from typing import TYPE_CHECKING

from ..errors import FrameNotFound, TaskError, UnsupportedJoint

if TYPE_CHECKING:  # the names below are read by the command line's parser: no NumPy there
    import numpy as np
    import pinocchio as pin

TASK_DIMENSIONS = {"xy": 2, "xyz": 3, "pose": 6}
"""Task-space names and their dimensions ``m``: planar position, position, pose."""
TASK_COORDINATES = {
    "xy": "x, y",
    "xyz": "x, y, z",
    "pose": "x, y, z and the turn from the start orientation, a rotation vector in world axes",
}
"""What the coordinates of each task space are."""

SUPPORTED_JOINTS = {
    "JointModelRX": "revolute",
    "JointModelRY": "revolute",
    "JointModelRZ": "revolute",
    "JointModelRevoluteUnaligned": "revolute",
    "JointModelPX": "prismatic",
    "JointModelPY": "prismatic",
    "JointModelPZ": "prismatic",
    "JointModelPrismaticUnaligned": "prismatic",
}
"""Pinocchio joint models allowed on the chain, by kind."""


def tasks_up_to(n: int) -> str:
    """The task names with at most ``n`` dimensions, for messages."""
    return ", ".join(t for t, m in TASK_DIMENSIONS.items() if m <= n) or "none"


def check_chain(model: pin.Model, ee_frame: str, task: str) -> None:
    """Refuse a model an :class:`~ilc_pin.model.arm.Arm` cannot drive in ``task`` at ``ee_frame``.

    Raises:
        TaskError: An unknown task, or more task dimensions than joints.
        FrameNotFound: ``ee_frame`` is not a frame of the model.
        UnsupportedJoint: A joint is not 1-DoF revolute or prismatic.
    """
    if task not in TASK_DIMENSIONS:
        raise TaskError(
            f"unknown task {task!r}; valid tasks: {', '.join(TASK_DIMENSIONS)} "
            "(planar position, position, position + orientation)"
        )
    if not any(f.name == ee_frame for f in model.frames):
        raise FrameNotFound(ee_frame, list(dict.fromkeys(f.name for f in model.frames)))
    for jid in range(1, model.njoints):
        kind = model.joints[jid].shortname()
        if kind not in SUPPORTED_JOINTS:
            raise UnsupportedJoint(model.names[jid], kind)
    if TASK_DIMENSIONS[task] > model.nv:
        raise TaskError(
            f"task {task!r} has {TASK_DIMENSIONS[task]} dimensions but the chain to "
            f"{ee_frame!r} has only {model.nv} joints; give an end-effector frame further "
            "along the arm (--ee-frame, [arm] ee_frame; a default one stops before any joint "
            "that a mimic joint follows) or a task of at most "
            f"{model.nv} dimensions ({tasks_up_to(model.nv)})"
        )


def joint_axis(joint: pin.JointModel) -> np.ndarray:
    """Unit axis of a 1-DoF revolute or prismatic joint, in its joint frame, shape (3,)."""
    import numpy as np

    kind = joint.shortname()
    if kind.endswith("Unaligned"):
        axis = np.array(joint.extract().axis, dtype=float)
        return axis / np.linalg.norm(axis)
    return np.eye(3)["XYZ".index(kind[-1])]


def structure_hash(
    model: pin.Model, ee_frame_id: int, task: str, centre: np.ndarray | None = None
) -> str:
    """Hash of the kinematic structure, the end-effector frame, the task and gravity.

    Inertias are left out: the regressors and the compiled plant take them as
    inputs, so an arm and its estimate share one hash. ``centre``, the
    ``"pose"`` task's orientation chart centre (3, 3), counts for that task
    only, and the identity (the absolute chart) leaves the hash as it was.
    """
    import numpy as np

    h = hashlib.sha256(f"{task}|".encode())
    if task == "pose" and centre is not None and not np.array_equal(centre, np.eye(3)):
        h.update(b"centre|" + (np.round(np.asarray(centre, dtype=float), 15) + 0.0).tobytes())
    for j in range(1, model.njoints):
        joint = model.joints[j]
        h.update(f"{model.parents[j]}|{joint.shortname()}|".encode())
        h.update(np.round(joint_axis(joint), 15).tobytes())
        h.update(np.round(model.jointPlacements[j].homogeneous, 15).tobytes())
    frame = model.frames[ee_frame_id]
    h.update(f"{frame.parentJoint}|".encode())
    h.update(np.round(frame.placement.homogeneous, 15).tobytes())
    h.update(np.round(np.array(model.gravity.linear), 15).tobytes())
    return h.hexdigest()[:20]
