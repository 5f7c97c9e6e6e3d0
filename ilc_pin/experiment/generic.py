"""A scenario for any arm, designed from the arm itself: a sideways sweep past a soft ball.

``ilc-pin run --urdf ARM`` needs no scenario file: this module writes one.
From the arm at its start ``q0`` (given, or
:func:`~ilc_pin.model.posture.default_start`) it takes

* the **forward** direction ``d``: the horizontal world axis (±x or ±y)
  closest to the direction from the arm's first joint out to the end
  effector, and the **lateral** one ``e`` (the other horizontal axis);
* the **reach** ``L``: the summed lengths of the chain's links;
* the **apparent mass** ``λ = 1 / (dᵀ J M⁻¹ Jᵀ d)`` of the end effector along ``d``;
* the **force it can press with** along ``d``: the largest ``F`` with
  ``|Jᵀ d F + G| ≤`` every effort limit.

and sizes the rest to them. The task moves the end effector ``0.1 L``
sideways along ``e`` in 4 s. A soft ball ahead of it (the paper's divergent
field, eq. 45, as a 3D ball of stiffness 10× the target stiffness) passes
through the start and the end of that path and bulges ``δ`` into its middle,
so the straight path ploughs ``δ`` deep into it, like the paper's task line
through its field. The target impedance has ``M_D = λ``, natural frequency
:data:`OMEGA` and damping ratio 1.5 (so its factors Ξ, Ω are real); ``δ`` is
the depth at which it would press with a fifth of the available force
(between 0.5 % and 2 % of ``L``); the cost ``Q = 1/δ²``, ``R = 4/F²`` makes
the force matter a little more than the tracking. The learner bends the
reference's middle control point to find how far around the ball to go: on
the ideal plant the best bend lies about 1.75 δ back from the ball, where V
is 68 % below the straight reference's (θ = 0), the same on every arm since
every size is the arm's own.
Every number is written into the scenario, so a run of it is reproducible and
resumable like any other. Its name is the robot's made a plain name (a URDF
robot named ``"../x"`` gives ``"_x-ball"``), so that its default results
folder stays inside ``results/``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, TaskError
from ..model.arm import Arm
from ..model.loading import is_urdf_path
from ..model.posture import check_start, default_start, reach
from .limits import MAX_NAME, one_line, plain_name

OMEGA = 10.0
"""Natural frequency of the generic target impedance [rad/s]."""
DURATION = 4.0
"""Length of a generic trial [s]."""


def generic_scenario(
    source: str,
    *,
    ee_frame: str | None = None,
    task: str | None = None,
    q0: Sequence[float] | None = None,
    lock: Sequence[str] = (),
    package_dirs: Sequence[str] = (),
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
    effort_limit: float | Sequence[float] | None = None,
    trials: int = 10,
) -> dict[str, Any]:
    """The sweep-past-a-ball scenario for the arm ``source`` (a URDF path or robot name).

    Args:
        source: URDF file, or a shipped / ``example-robot-data`` robot name.
        ee_frame: End-effector frame (default: the tip of the arm's chain).
        task: ``"xyz"`` (default), ``"xy"`` for an arm in the horizontal plane, or ``"pose"``.
        q0: Start configuration (default: a chosen one).
        lock: Joints to lock on top of those off the chain.
        package_dirs: Folders for ``package://`` mesh URIs.
        gravity: Gravity in the world frame [m/s²].
        effort_limit: Effort limits of the chain's joints, instead of the URDF's: the
            start, the pressing force and the target impedance are sized to them.
        trials: Trial budget.

    Raises:
        ModelError: The arm cannot be loaded.
        ConfigError: ``q0`` does not fit, or the arm cannot reach forward.
    """
    is_file = is_urdf_path(source)
    with warnings.catch_warnings():  # the run's build says them once
        warnings.simplefilter("ignore")
        arm = _load(source, ee_frame, task, lock, package_dirs, gravity, effort_limit)
        start = default_start(arm) if q0 is None else q0
        check_start(arm, start, "q0")
        start = np.asarray(start, dtype=float)
    m = arm.task_dim
    dims = 2 if arm.task == "xy" else 3  # the task's position coordinates
    forward, lateral = _axes(arm, start)
    length = reach(arm)
    J = arm.task_jacobian(start)[:dims]
    d = forward[:dims]
    M = arm.mass_matrix(start)
    mass = 1.0 / float(d @ J @ np.linalg.solve(M, J.T) @ d)  # λ along d
    available = _pressing_force(arm, start, J, d)
    stiffness = mass * OMEGA**2  # G_D
    depth = float(np.clip(0.2 * available / stiffness, 0.005 * length, 0.02 * length))
    force = stiffness * depth
    sweep = 0.1 * length
    # a ball through the start and the end of the sweep that bulges δ into its middle
    behind = (0.25 * sweep**2 - depth**2) / (2 * depth)
    center = 0.5 * sweep * lateral + behind * forward
    radius = behind + depth
    field_stiffness = 10.0 * stiffness
    end = np.zeros(m)
    end[:dims] = (sweep * lateral)[:dims]
    arm_table: dict[str, Any] = {
        ("urdf" if is_file else "robot"): str(Path(source).resolve()) if is_file else source,
        "ee_frame": arm.ee_frame,
        "task": arm.task,
        "gravity": [float(g) for g in arm.gravity],
        "q0": [float(v) for v in start],
        "estimate_scale": 0.8,
        "estimate_spread": 0.1,
    }
    if effort_limit is not None:
        arm_table["effort_limit"] = [float(v) for v in arm.effort_limit]
    if lock:
        arm_table["lock"] = list(lock)
    if package_dirs:
        arm_table["package_dirs"] = [str(Path(p).resolve()) for p in package_dirs]
    robot = plain_name(arm.name or "arm", "arm")[: MAX_NAME - len("-ball")]  # "../x" → "_x"
    return {
        "name": f"{robot}-ball",
        "description": one_line(
            f"{arm.name}: a {100 * sweep:.1f} cm sideways sweep past a soft ball "
            f"(generic scenario, {arm.nv} joints, task {arm.task})"
        ),
        "arm": arm_table,
        "impedance": {"M_D": mass, "C_D": 3.0 * mass * OMEGA, "G_D": stiffness},
        "environment": {
            "type": "divergent_field",
            "center": [float(v) for v in center[:dims]],
            "radius": radius,
            "stiffness": field_stiffness,
        },
        "task_trajectory": {
            "start": [0.0] * m,
            "end": [float(v) for v in end],
            "duration": DURATION,
            "profile": "quadratic",
        },
        "reference": {"type": "bezier", "degree": 2, "theta0": [0.0] * m},
        "cost": {"Q": 1.0 / depth**2, "R": 4.0 / force**2},
        "learning": {"learner": "trust-region", "trials": trials, "plant": "arm"},
    }


def _load(
    source: str,
    ee_frame: str | None,
    task: str | None,
    lock: Sequence[str],
    package_dirs: Sequence[str],
    gravity: Sequence[float],
    effort_limit: float | Sequence[float] | None,
) -> Arm:
    """The arm, with ``xyz`` as its task unless given or it has fewer than 3 joints (``xy``)."""

    def with_task(kind: str) -> Arm:
        return Arm.load(
            source, ee_frame, kind, lock=lock, package_dirs=package_dirs, gravity=gravity,
            effort_limit=effort_limit,
        )  # fmt: skip

    if task is not None:
        return with_task(task)
    try:
        return with_task("xyz")
    except TaskError:  # a chain of fewer than 3 joints: the planar task
        return with_task("xy")


def _axes(arm: Arm, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The forward world axis (±x or ±y nearest the arm's reach at ``q0``) and the lateral one."""
    tip = arm.frame_placement(q0).translation
    out = tip - arm.data.oMi[1].translation
    axis = int(np.argmax(np.abs(out[:2])))
    if abs(out[axis]) < 1e-6:
        raise ConfigError(
            "the end effector is right above the arm's first joint at q0, so there is no "
            "forward direction; give another q0"
        )
    forward, lateral = np.zeros(3), np.zeros(3)
    forward[axis] = np.sign(out[axis])
    lateral[1 - axis] = 1.0
    return forward, lateral


def _pressing_force(arm: Arm, q0: np.ndarray, J: np.ndarray, direction: np.ndarray) -> float:
    """The largest force [N] along ``direction`` the joints can add to holding the arm at ``q0``."""
    lever = np.abs(J.T @ direction)
    spare = arm.effort_limit - np.abs(arm.gravity_torque(q0))
    usable = lever > 1e-6 * max(float(lever.max()), 1e-12)
    if not np.any(usable) or np.any(spare[usable] <= 0):
        raise ConfigError("at q0 the arm has no effort to spare to press forward; give another q0")
    return float(np.min(spare[usable] / lever[usable]))
