"""The Lyapunov function of the adaptive controller along a recorded trial.

With the sliding variable ``s = q̇ − q̇_r`` and the estimation error
``Ψ̃ = Ψ̂_b − Ψ_b``, the controller's stability proof (paper §IV) uses

    L = ½ sᵀ M(q) s + ½ Ψ̃ᵀ Γ Ψ̃

where ``Γ⁻¹`` is the adaptation gain (the controller's ``adaptation``
vector). It needs the true arm and its true base parameters, which the
controller never sees: it is a diagnostic for the figures and the tests.
"""

from __future__ import annotations

import numpy as np

from ..model.arm import Arm
from .rollout import Rollout


def lyapunov_terms(
    rollout: Rollout, true_arm: Arm, psi_true: np.ndarray, adaptation: np.ndarray
) -> np.ndarray:
    """``[½ sᵀ M s, ½ Ψ̃ᵀ Γ Ψ̃]`` at every sample of an arm trial, (K, 2).

    Args:
        rollout: An arm trial with its sliding variable ``s`` recorded.
        true_arm: The plant's arm (its true mass matrix).
        psi_true: The true base parameters Ψ_b, (r,).
        adaptation: The adaptation gain ``Γ⁻¹`` per base parameter, (r,).

    Raises:
        ValueError: The rollout has no ``s`` (an ideal-plant trial).
    """
    s, q = rollout.s, rollout.q
    if s.shape != q.shape or s.shape[1] == 0:
        raise ValueError("the Lyapunov function needs an arm trial's recorded s and q")
    error = rollout.psi - psi_true
    terms = np.empty((len(s), 2))
    terms[:, 1] = 0.5 * np.einsum("ki,ki->k", error, error / adaptation)
    for k, (qk, sk) in enumerate(zip(q, s, strict=True)):
        terms[k, 0] = true_arm.kinetic_energy(qk, sk)  # ½ sᵀ M(q) s
    return terms
