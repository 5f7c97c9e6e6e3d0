"""The adaptation gain Γ⁻¹, scaled to the arm so that the sampled adaptation loop holds.

The gradient part of the update law, ``Ψ̂̇ = −Γ⁻¹ Yᵀ s`` (eq. 34), and the
arm, ``M ṡ = −(C + D) s + Y Ψ̃``, form an oscillator whose frequencies are
``ω² = eig(Γ⁻¹ Yᵀ M⁻¹ Y)``. With one scalar Γ⁻¹ a parameter of a light link
has a huge ``ω``: the inertia of a UR5e's last link about its axis
(1.3e-4 kg·m²) enters ``M⁻¹`` 10⁴ times more than a shoulder's, and at 1 kHz
the loop diverges (its estimate jumped 2000-fold in 0.1 s, its joint spun at
10 rad/s, on a perfect initial estimate). A constant Γ⁻¹ per base parameter,

    Γ⁻¹_i = γ / E[(Yᵀ M̂₀⁻¹ Y)_ii],

with the expectation over states drawn within the joint limits (joint
velocities and reference velocities and accelerations standard normal), puts
every direction at about ``ω² = γ``: the loop's speed no longer depends on
link sizes. Γ stays constant and positive definite, so the Lyapunov argument
of eq. (36–37) is untouched. docs/method.md §11 has the derivation.
"""

from __future__ import annotations

import numpy as np

from ..model.arm import Arm
from ..symbolic.regressors import Regressors

SAMPLES = 64
"""States averaged over."""


def normalized_adaptation(
    reg: Regressors, psi_prior: np.ndarray, arm: Arm, rate: float, seed: int = 0
) -> np.ndarray:
    """``Γ⁻¹`` as an (r,) diagonal with every adaptation direction at ``ω² ≈ rate``.

    Args:
        reg: The arm's regressors.
        psi_prior: Ψ̂₀, whose mass matrix ``M̂₀`` weighs the directions, (r,).
        arm: The arm, whose joint ranges the states are drawn in.
        rate: γ [1/s²].
        seed: Seed of the sampled states.
    """
    sensitivity = adaptation_sensitivity(reg, psi_prior, arm, seed)
    floor = 1e-9 * max(float(sensitivity.max()), 1e-300)
    return rate / np.maximum(sensitivity, floor)


def adaptation_sensitivity(reg: Regressors, psi: np.ndarray, arm: Arm, seed: int = 0) -> np.ndarray:
    """``E[(Yᵀ M⁻¹ Y)_ii]`` per base parameter, (r,): ``ω_i² = Γ⁻¹_i`` times it.

    The expectation is over :data:`SAMPLES` states drawn within the joint
    limits, with joint velocities and reference velocities and accelerations
    standard normal; ``M`` is the mass matrix of the base parameters ``psi``.
    """
    rng = np.random.default_rng(seed)
    sensitivity = np.zeros(reg.n_base)
    for _ in range(SAMPLES):
        q = arm.random_configuration(rng)
        v, vr, ar = rng.normal(size=(3, arm.nv))
        Y = reg.slotine_li_base(q, v, vr, ar)
        sensitivity += np.einsum("ki,ki->i", Y, np.linalg.solve(reg.mass_matrix(q, psi), Y))
    return sensitivity / SAMPLES
