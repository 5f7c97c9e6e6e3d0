"""Effort limits a URDF does not give, and those it gives that cannot be real ratings.

:func:`estimate_missing_effort` gives a joint without an effort limit one,
from the gravity and inertia it moves. :func:`check_plausible_effort` warns
of limits that look like placeholders: far above anything the arm can need
(1000 N·m on every joint of a 0.5 kg arm), one generous round number on
every joint (the AgileX Piper's 100 N·m, 23 times its gravity load), or
below the gravity torque a joint must hold (a Doosan M1013's 30 N·m on a
shoulder that holds 166 N·m). Each names the joints. A limit is a guard
against a diverging trial (the controller clips its torque to it): a
placeholder above the ratings lets a trial push far harder than the motors
would before anything stops it, and one below them clips every trial.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from .structure import SUPPORTED_JOINTS

EFFORT_FROM_GRAVITY = 10.0
"""An estimated effort limit is this many times the joint's largest gravity torque ..."""
EFFORT_FROM_INERTIA = 20.0
"""... or its largest inertia times this acceleration [rad/s² or m/s²], whichever is larger."""
IMPLAUSIBLE_EFFORT = 50.0
"""An effort limit above this many times the largest gravity torque the arm needs (of joints of
its kind, over the joint range) is not a rating: real arms are rated 1.3–6 times theirs (UR5e 2.6,
Panda 1.6, iiwa 14 about 3), and a tenfold estimate (:data:`EFFORT_FROM_GRAVITY`) is generous."""
ROUND_EFFORT = 3.0
"""One round effort limit on every joint is a placeholder when it is also above this many times
the largest gravity load. A real arm's wrist motors are smaller than its shoulder's: one rating
on every joint is real only on arms of identical servos, and those are rated near their load
(1.5–2×). The placeholders: the Piper's 100 N·m (23× its 4.3 N·m), the iiwa stack's 300 N·m on
every joint of an iiwa 7 (3.3× its 91 N·m; the ratings are 176, 110 and 40 N·m), ABB's 1000 N·m
on an IRB 1200 (8.9×)."""
SAMPLES = 200
"""Configurations the gravity and inertia are sampled at (seeded, within the limits)."""


def largest_loads(model: pin.Model, samples: int = SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's largest gravity torque [N·m] or force [N] and largest inertia ``M_ii``, (n,).

    Over ``samples`` configurations drawn within the limits (±π where
    unlimited), seeded so that a model always gives the same answer.
    """
    data = model.createData()
    rng = np.random.default_rng(0)
    lo = np.maximum(model.lowerPositionLimit, -np.pi)
    hi = np.minimum(model.upperPositionLimit, np.pi)
    gravity, inertia = np.zeros(model.nv), np.zeros(model.nv)
    for q in rng.uniform(lo, hi, size=(samples, model.nq)):
        gravity = np.maximum(gravity, np.abs(pin.computeGeneralizedGravity(model, data, q)))
        inertia = np.maximum(inertia, np.diag(pin.crba(model, data, q)))
    return gravity, inertia


def estimate_missing_effort(
    model: pin.Model, joints: Sequence[str], samples: int = SAMPLES
) -> dict[str, float]:
    """Give joints without an effort limit an estimated one; returns the estimates.

    The estimate is the larger of :data:`EFFORT_FROM_GRAVITY` times the
    joint's largest gravity torque and :data:`EFFORT_FROM_INERTIA` times its
    largest inertia ``M_ii`` (:func:`largest_loads`), and no less than the
    effort of any joint after it on the chain (a real arm's motors do not get
    stronger towards the tip: a base yaw joint, with no gravity torque, is
    rated like the shoulder it turns): enough to hold the arm and accelerate
    it briskly, a guard against a diverging trial rather than a rating. A
    warning names the joints and the values.
    """
    if not joints:
        return {}
    gravity, inertia = largest_loads(model, samples)
    missing = {model.joints[model.getJointId(name)].idx_v: name for name in joints}
    estimates: dict[str, float] = {}
    carried = 0.0  # the largest effort of the joints after this one on the chain
    for i in reversed(range(model.nv)):  # a chain: joint order is base to tip
        if i in missing:
            value = max(EFFORT_FROM_GRAVITY * gravity[i], EFFORT_FROM_INERTIA * inertia[i], carried)
            model.effortLimit[i] = estimates[missing[i]] = float(value)
        carried = max(carried, float(model.effortLimit[i]))
    estimates = {name: estimates[name] for name in joints}
    listed = ", ".join(f"{k} {v:.3g}" for k, v in estimates.items())
    warnings.warn(
        f"the URDF gives no effort limit for {len(estimates)} joint(s); using estimates "
        f"({listed}; {EFFORT_FROM_GRAVITY:g}× the largest gravity torque or "
        f"{EFFORT_FROM_INERTIA:g}× the largest inertia, and no less than a joint it carries) "
        "— set [arm] effort_limit to the real ones",
        stacklevel=3,
    )
    return estimates


def implausible_effort(
    model: pin.Model, skip: Sequence[str] = (), samples: int = SAMPLES
) -> tuple[dict[str, tuple[float, float]], float | None, dict[str, tuple[float, float]]]:
    """The effort limits of ``model`` that cannot be ratings, and why.

    Args:
        model: The chain's model, its ``effortLimit`` the URDF's.
        skip: Joints whose limits are estimates (:func:`estimate_missing_effort`), not the URDF's.
        samples: See :func:`largest_loads`.

    Returns:
        ``(far, same, weak)``: the joints whose limit exceeds :data:`IMPLAUSIBLE_EFFORT`
        times the largest gravity load of the chain's joints of its kind
        (revolute loads in N·m, prismatic in N), each with its limit and that
        load; and the value every joint shares when the chain has at least
        three joints that all carry the same round limit (one significant
        digit: 10, 100, 300) above :data:`ROUND_EFFORT` times the largest
        gravity load, else None. A chain without gravity load of a kind
        (gravity off, or along every axis) is judged by neither rule. And
        the joints whose limit is below their own largest gravity load,
        each with its limit and that load: they cannot hold the arm up
        over their whole range.
    """
    names = list(model.names[1:])
    effort = np.array(model.effortLimit, dtype=float)
    gravity, _ = largest_loads(model, samples)
    kinds = [SUPPORTED_JOINTS.get(model.joints[j].shortname(), "") for j in range(1, model.njoints)]
    far: dict[str, tuple[float, float]] = {}
    generous = []
    for kind in set(kinds):
        rows = [i for i, k in enumerate(kinds) if k == kind]
        need = float(max(gravity[i] for i in rows))
        generous += [need > 0 and effort[i] > ROUND_EFFORT * need for i in rows]
        if need <= 0:
            continue
        for i in rows:
            if names[i] not in skip and effort[i] > IMPLAUSIBLE_EFFORT * need:
                far[names[i]] = (float(effort[i]), need)
    weak = {
        name: (float(effort[i]), float(gravity[i]))
        for i, name in enumerate(names)
        if name not in skip and effort[i] < gravity[i]
    }
    given = {float(effort[i]) for i, n in enumerate(names) if n not in skip}
    same = None
    if len(names) >= 3 and not skip and len(given) == 1 and all(generous):
        value = given.pop()
        same = value if _round(value) else None
    return far, same, weak


def check_plausible_effort(model: pin.Model, skip: Sequence[str] = (), path: str = "") -> None:
    """Warn of effort limits that look like placeholders (:func:`implausible_effort`)."""
    far, same, weak = implausible_effort(model, skip)
    kinds = {SUPPORTED_JOINTS.get(model.joints[j].shortname(), "") for j in range(1, model.njoints)}
    unit = {"revolute": "N·m", "prismatic": "N"}.get(kinds.pop(), "") if len(kinds) == 1 else ""
    unit = unit or "N·m or N"
    where = f"{path}: " if path else ""
    if weak:
        listed = ", ".join(
            f"{name} {limit:.3g} < {need:.3g}" for name, (limit, need) in weak.items()
        )
        warnings.warn(
            f"{where}the URDF's effort limits cannot hold the arm up: {listed} {unit}, the "
            "largest gravity torque each joint must hold over its range — the controller clips "
            "its torque to them, so at such poses the arm sags and a trial runs its limits, "
            "not the impedance; set [arm] effort_limit to the motors' real ratings",
            stacklevel=3,
        )
    if not far and same is None:
        return
    parts = []
    if far:
        need = max(n for _, n in far.values())
        listed = ", ".join(f"{name} {limit:.3g}" for name, (limit, _) in far.items())
        parts.append(
            f"{listed} {unit} exceed {IMPLAUSIBLE_EFFORT:g}× the largest gravity load the arm "
            f"can need over its joint range ({need:.3g} {unit})"
        )
    if same is not None:
        parts.append(
            f"every joint ({', '.join(model.names[1:])}) has the same round limit {same:g}"
        )
    warnings.warn(
        f"{where}the URDF's effort limits look like placeholders, not ratings: "
        f"{'; '.join(parts)} — the controller clips its torque to them, so set [arm] "
        "effort_limit to the motors' real ratings",
        stacklevel=3,
    )


def _round(value: float) -> bool:
    """Whether ``value`` has one significant digit (1, 5, 10, 300, 0.2)."""
    if not math.isfinite(value) or value <= 0:
        return False
    scale = 10.0 ** math.floor(math.log10(value))
    return abs(value / scale - round(value / scale)) < 1e-9
