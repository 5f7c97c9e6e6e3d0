"""Start configurations: the checks a ``q0`` must pass, and a default one for any arm.

A trial starting outside the joint limits, in a singular configuration, or
where holding the arm against gravity needs more than a joint's effort limit
fails at its first tick, after the whole build. :func:`check_start` says so
before anything is built, in one line naming the joint.

:func:`default_start` chooses ``q0`` among a fixed set of candidates: the
middle of the joint ranges, zero, and 256 quasi-random configurations (a
Halton sequence) inside the limits shrunk by :data:`LIMIT_MARGIN` of each
range. A candidate is kept if holding it takes at most :data:`EFFORT_MARGIN`
of every effort limit and its end effector is not below the arm's first
joint; among those, the chosen one maximises the smallest singular value of
the position Jacobian (distance from a singularity, in metres per radian),
times one plus the smallest distance to a limit (as a fraction of the
range). The choice is deterministic.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ConfigError
from .arm import Arm

LIMIT_MARGIN = 0.15
"""A default start stays this fraction of each joint's range away from its limits."""
EFFORT_MARGIN = 0.5
"""A default start needs at most this fraction of each effort limit to hold against gravity."""
SINGULAR_MANIPULABILITY = 1e-4
"""Manipulability ``√det(J Jᵀ)`` of an arm of 1 m reach below which it counts as singular."""


def reach(arm: Arm) -> float:
    """Summed lengths of the chain's links and of the end effector's offset [m]."""
    model = arm.model
    links = sum(
        float(np.linalg.norm(model.jointPlacements[j].translation)) for j in range(2, model.njoints)
    )
    return links + float(np.linalg.norm(model.frames[arm.ee_frame_id].placement.translation))


def singular_manipulability(arm: Arm) -> float:
    """``√det(J Jᵀ)`` below which a configuration of ``arm`` counts as singular.

    ``10⁻⁴ · (reach / 1 m)^k`` with ``k`` the task's position dimensions (2
    or 3): the manipulability of a position task scales as the reach to that
    power, so a 0.4 m hobby arm and a 3.5 m industrial one are held to the
    same relative distance from a singularity.
    """
    return SINGULAR_MANIPULABILITY * reach(arm) ** min(arm.task_dim, 3)


def check_start(arm: Arm, q0: Any, where: str = "q0") -> None:
    """Refuse a start outside the limits, singular, or too heavy to hold, in one line.

    Raises:
        ConfigError: Naming the joint and the numbers, and what to do.
    """
    try:
        q0 = np.asarray(q0, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} must be {arm.nv} numbers, one per joint; got {q0!r}") from None
    if q0.shape != (arm.nv,):
        names = ", ".join(arm.joint_names)
        raise ConfigError(
            f"{where} must have {arm.nv} entries, one per joint ({names}), got {q0.size}"
        )
    if not np.all(np.isfinite(q0)):
        raise ConfigError(f"{where} must be finite numbers, got {q0.tolist()}")
    lower, upper = arm.lower_limit, arm.upper_limit
    for j, name in enumerate(arm.joint_names):
        if not lower[j] <= q0[j] <= upper[j]:
            raise ConfigError(
                f"{where}: joint {name!r} starts at {q0[j]:.4g}, outside its limits "
                f"[{lower[j]:.4g}, {upper[j]:.4g}]"
            )
    gravity = np.abs(arm.gravity_torque(q0))
    effort = arm.effort_limit
    for j, name in enumerate(arm.joint_names):
        if 0 < effort[j] < gravity[j]:
            raise ConfigError(
                f"{where}: holding the arm there needs {gravity[j]:.3g} N·m at joint {name!r}, "
                f"above its effort limit {effort[j]:.3g}; choose a start where the arm hangs "
                "less far out, or leave q0 out for a default one"
            )
    J = arm.task_jacobian(q0)
    w = float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))
    if w < singular_manipulability(arm):
        raise ConfigError(
            f"{where} is a singular configuration (manipulability √det(J Jᵀ) = {w:.2e}): "
            "the end effector cannot move in every task direction there; bend the arm"
        )


def default_start(arm: Arm, candidates: int = 256) -> np.ndarray:
    """A start configuration for ``arm`` chosen as the module docstring says, shape (n,)."""
    full_lo, full_hi = arm.sampling_range
    margin = LIMIT_MARGIN * (full_hi - full_lo)
    lo, hi = full_lo + margin, full_hi - margin
    span = np.maximum(full_hi - full_lo, 1e-12)
    cloud = lo + _halton(candidates, arm.nv) * (hi - lo)
    middle = 0.5 * (lo + hi)
    zero = np.clip(np.zeros(arm.nv), lo, hi)
    best, best_score = middle, -np.inf
    base_height = _base_height(arm)
    effort = np.where(arm.effort_limit > 0, arm.effort_limit, np.inf)
    for q in np.vstack([middle, zero, cloud]):
        if np.any(np.abs(arm.gravity_torque(q)) > EFFORT_MARGIN * effort):
            continue
        if arm.frame_placement(q).translation @ _up(arm) < base_height - 1e-9:
            continue
        J = arm.task_jacobian(q)[:3]
        sigma = float(np.linalg.svd(J, compute_uv=False)[-1])
        room = float(np.min(np.minimum(q - arm.lower_limit, arm.upper_limit - q) / span))
        score = sigma * (1.0 + room)
        if score > best_score:
            best, best_score = q, score
    return np.array(best)


def _up(arm: Arm) -> np.ndarray:
    """The upward unit vector: against gravity (z without gravity)."""
    g = arm.gravity
    norm = float(np.linalg.norm(g))
    return -g / norm if norm > 0 else np.array([0.0, 0.0, 1.0])


def _base_height(arm: Arm) -> float:
    """Height of the first joint above the world origin, along :func:`_up`."""
    arm.frame_placement(np.zeros(arm.nv))  # updates the joint placements in arm.data
    return float(arm.data.oMi[1].translation @ _up(arm))


def _halton(count: int, dim: int) -> np.ndarray:
    """The first ``count`` points of the Halton sequence in ``[0, 1]^dim``, shape (count, dim)."""
    primes = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71]
    points = np.zeros((count, dim))
    for d in range(dim):
        base = primes[d % len(primes)]
        for i in range(count):
            f, k, value = 1.0, i + 1, 0.0
            while k:
                f /= base
                value += f * (k % base)
                k //= base
            points[i, d] = value
    return points
