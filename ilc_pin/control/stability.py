"""Will the sampled loop hold? The discrete stability margin of a controller on an arm, at a state.

The controller holds each torque for one period ``dt``. Its damping of the
sliding variable, ``τ = −D s`` with ``D = Jᵀ K₁ J + K_N`` (explicit gains)
or their inertia-shaped forms, acts on the arm's velocities as
``q̇⁺ ≈ (I − dt M⁻¹ D) q̇``: for each mode ``v`` of the generalized
eigenproblem ``D v = μ M v`` the discrete pole is ``1 − μ dt``. It is
unstable (the torque flips sign and grows every tick) when ``μ dt > 2`` and
rings when ``μ dt > 1``. The target impedance's own rate Ξ and the posture
gain ``k₀`` enter the loop the same way, scaled by the inertia, so they need
``Ξ dt``, ``k₀ dt`` well below 1 too (docs/method.md §11).

:func:`sampled_margin` computes the worst of these with the arm's URDF
inertia (the best knowledge of the real robot) and names the joint and the
gain; :func:`check_sampled_stability` turns a short margin into one line.

The plant's own integrator has a limit too. A contact of stiffness ``k`` and
damping ``c`` on an apparent mass ``m`` is the mode ``m ẍ + c ẋ + k x = 0``,
whose roots ``λ`` of ``m λ² + c λ + k = 0`` have modulus ``ω``
(:func:`contact_mode`: ``√(k/m)`` when underdamped, ``(c + √(c² − 4mk))/2m``
when not). The classical RK4 step ``h`` is stable for ``|λ| h`` up to about
:data:`RK4_LIMIT` (2.79 on the negative real axis, 2.83 on the imaginary
one); :func:`check_rk4_step` refuses ``ω h`` beyond :data:`RK4_SAFE` of it.
Outside that region a trial is still ``ok`` (a field the state is thrown out
of stops pushing), but its V depends on the step size.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import UnstableGains
from ..model.arm import Arm
from .controller import AdaptiveImpedanceController

RINGING = 1.0
"""``μ dt`` above which the sampled pole is negative (the torque alternates)."""
UNSTABLE = 2.0
"""``μ dt`` above which the sampled pole lies outside the unit circle."""
RK4_LIMIT = 2.785
"""``|λ| h`` up to which RK4 is stable in every direction of the left half plane it is asked for.

The boundary of RK4's stability region crosses the negative real axis at
2.785 and the imaginary axis at 2√2 ≈ 2.83; the smaller is the limit.
"""
RK4_SAFE = 0.25
"""The fraction of :data:`RK4_LIMIT` a contact mode may use: ``ω h ≤ 0.70``.

A safety factor of 4 covers what the estimate of ``ω`` leaves out (the
apparent mass changes along the path; fields are not linear springs), and
at ``ω h = 0.7`` an undamped contact keeps its amplitude to 0.08 % per step
(``|R(iωh)|``, < 1 % per period), where at half the limit it would lose 4 %
per step: stable, but a different contact.
"""


@dataclass(frozen=True)
class Margin:
    """The worst sampled mode of a controller's damping on an arm at one state.

    Attributes:
        mu_dt: ``μ dt`` of that mode (its pole is ``1 − μ dt``).
        gain: The gain that dominates it (``K1``, ``null_damping``, ``Xi``, ``posture_gain``).
        joint: The joint that carries most of its kinetic energy.
        rate: The control rate [Hz] it was computed for.
    """

    mu_dt: float
    gain: str
    joint: str
    rate: float

    @property
    def stable_rate(self) -> float:
        """The lowest control rate [Hz] at which this mode would no longer ring."""
        return self.mu_dt * self.rate / RINGING


def damping_matrices(
    controller: AdaptiveImpedanceController, q: np.ndarray
) -> dict[str, np.ndarray]:
    """The joint-space damping the controller applies at ``q``, by gain name."""
    reg, m = controller.reg, controller.m
    g = controller.gains
    K1, K_N = g.explicit_dampings(m, controller.n)
    J = reg.task_jacobian(q)
    M0 = reg.mass_matrix(q, controller.psi_initial)
    if controller.damping.task_shaped:
        A = J @ np.linalg.solve(M0, J.T)
        task = g.task_damping * J.T @ np.linalg.solve(A + 1e-9 * np.trace(A) / m * np.eye(m), J)
    else:
        task = J.T @ K1 @ J
    null = g.null_damping_rate * M0 if controller.damping.null_shaped else K_N
    return {"K1": task, "null_damping": null}


def sampled_margin(controller: AdaptiveImpedanceController, arm: Arm, q: np.ndarray) -> Margin:
    """The worst sampled mode at ``q`` of the controller's gains on ``arm``'s inertia."""
    dt, rate = controller.dt, controller.gains.rate
    M = arm.mass_matrix(q)
    parts = damping_matrices(controller, q)
    D = parts["K1"] + parts["null_damping"]
    mu, V = scipy.linalg.eigh(0.5 * (D + D.T), M)
    k = int(np.argmax(mu))
    v = V[:, k]
    energy = v * (M @ v)
    joint = arm.joint_names[int(np.argmax(np.abs(energy)))]
    gain = max(parts, key=lambda name: float(v @ parts[name] @ v))
    worst = Margin(float(mu[k] * dt), gain, joint, rate)
    Xi = float(np.max(np.real(np.linalg.eigvals(controller.impedance.Xi))))
    for name, value in (("Xi", Xi), ("posture_gain", controller.gains.posture_gain)):
        if value * dt > worst.mu_dt:
            worst = Margin(value * dt, name, "every joint", rate)
    return worst


def check_sampled_stability(
    controller: AdaptiveImpedanceController, arm: Arm, q: np.ndarray
) -> Margin:
    """Refuse gains the control rate cannot carry at ``q``; warn when they ring.

    Raises:
        UnstableGains: ``μ dt > 2``: one line with the joint, the gain, and a
            rate or gain that would hold.
    """
    margin = sampled_margin(controller, arm, q)
    if margin.mu_dt <= RINGING:
        return margin
    fix = {
        "K1": "lower K1, or leave it out: the default task damping scales with the inertia",
        "null_damping": "lower null_damping, or leave it out: the default scales with the inertia",
        "Xi": "choose a slower target impedance (a larger M_D or a smaller C_D)",
        "posture_gain": "lower posture_gain",
    }[margin.gain]
    scale = RINGING / margin.mu_dt
    line = (
        f"at {margin.rate:g} Hz the {margin.gain} gain acts on joint {margin.joint!r} with "
        f"k·dt/m = {margin.mu_dt:.3g} (the sampled loop needs < {UNSTABLE:g}, and < {RINGING:g} "
        f"not to ring): run at ≥ {margin.stable_rate:.0f} Hz, or scale the gain by ≤ {scale:.2g} "
        f"({fix})"
    )
    if margin.mu_dt > UNSTABLE:
        raise UnstableGains(line)
    warnings.warn(line, stacklevel=2)
    return margin


def contact_mode(mass: float, damping: float, stiffness: float) -> float:
    """``ω``: the largest ``|λ|`` of ``mass λ² + damping λ + stiffness = 0`` [rad/s].

    Args:
        mass: Apparent mass ``m`` [kg], > 0.
        damping: ``c`` [N·s/m], >= 0.
        stiffness: ``k`` [N/m], >= 0.
    """
    discriminant = damping**2 - 4.0 * mass * stiffness
    if discriminant < 0:  # underdamped: complex roots of modulus √(k/m)
        return float(np.sqrt(stiffness / mass))
    return float((damping + np.sqrt(discriminant)) / (2.0 * mass))


@dataclass(frozen=True)
class ContactStep:
    """A contact mode against the plant's RK4 step (see :func:`check_rk4_step`).

    Attributes:
        omega: ``ω`` of the mode [rad/s] (:func:`contact_mode`).
        h: The RK4 step [s].
        substeps: RK4 steps per period now.
        needed: Substeps per period that would bring ``ω h`` within
            ``RK4_SAFE · RK4_LIMIT``.
        stiffness_limit: The environment stiffness [N/m] that the current
            step would carry (when the damping alone does not exceed it).
    """

    omega: float
    h: float
    substeps: int
    needed: int
    stiffness_limit: float

    @property
    def omega_h(self) -> float:
        """``ω h``."""
        return self.omega * self.h


def check_rk4_step(
    what: str,
    mass: float,
    damping: float,
    stiffness: float,
    environment_stiffness: float,
    period: float,
    substeps: int,
    fix: str,
) -> ContactStep:
    """Refuse a contact mode that the plant's RK4 step cannot integrate.

    Args:
        what: The plant and its mass, for the message (``"the ideal plant
            (M_D = 0.1 kg)"``).
        mass: The smallest apparent mass the contact acts on [kg].
        damping: The damping of the mode [N·s/m] (environment, and the
            target's on the ideal plant).
        stiffness: The stiffness of the mode [N/m] (environment, and the
            target's on the ideal plant).
        environment_stiffness: The environment's share of ``stiffness`` [N/m].
        period: The sample or control period the substeps divide [s].
        substeps: RK4 steps per period.
        fix: How to raise the substeps, e.g. ``"[learning] substeps"``.

    Returns:
        The mode, when ``ω h ≤ RK4_SAFE · RK4_LIMIT``.

    Raises:
        UnstableGains: One line with the stiffness, ``ω h``, the RK4 limit,
            the substeps that would hold and the stiffness that would.
    """
    h = period / substeps
    safe = RK4_SAFE * RK4_LIMIT
    omega = contact_mode(mass, damping, stiffness)
    needed = int(np.ceil(omega * period / safe))
    own = stiffness - environment_stiffness
    limit = max(mass * (safe / h) ** 2 - own, 0.0) if damping / mass < safe / h else 0.0
    step = ContactStep(omega, h, substeps, max(needed, 1), limit)
    if omega * h <= safe:
        return step
    lower = (
        f"or lower the stiffness to ≤ {limit:.3g} N/m"
        if limit > 0
        else "or lower the damping: the damping alone is too fast for this step"
    )
    raise UnstableGains(
        f"environment stiffness = {environment_stiffness:.4g} N/m on {what} makes a contact "
        f"mode of ω = {omega:.3g} rad/s (damping {damping:.3g} N·s/m): ω·h = {omega * h:.3g} "
        f"with h = {period * 1e3:.4g} ms / {substeps} substeps, beyond what RK4 integrates "
        f"(stable up to ω·h ≈ {RK4_LIMIT:.1f}; ilc-pin asks ≤ {safe:.2f}): raise {fix} to "
        f"≥ {needed}, {lower}"
    )
