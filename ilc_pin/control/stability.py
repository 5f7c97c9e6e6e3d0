"""Will the sampled loop hold? The discrete stability margin of a controller on an arm, at a state.

The controller holds each torque for one period ``dt``. Its damping of the
sliding variable, ``τ = −D s`` with ``D = Jᵀ K₁ J + K_N`` (explicit gains)
or their inertia-shaped forms, acts on the arm's velocities as
``q̇⁺ ≈ (I − dt M⁻¹ D) q̇``: for each mode ``v`` of the generalized
eigenproblem ``D v = μ M v`` the discrete pole is ``1 − μ dt``. It is
unstable (the torque flips sign and grows every tick) when ``μ dt > 2`` and
rings when ``μ dt > 1``. The target impedance's own rate Ξ and the posture
gain ``k₀`` enter the loop the same way, scaled by the inertia, so they need
``Ξ dt``, ``k₀ dt`` well below 1 too.

:func:`sampled_margin` computes the worst of these with the arm's URDF
inertia (the best knowledge of the real robot) and names the joint and the
gain; :func:`check_sampled_stability` turns a short margin into one line.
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
