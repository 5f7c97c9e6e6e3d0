"""Operational-space dynamics ``M_x ẍ + C_x ẋ + G_x = u + f_ext`` (paper eq. 4).

For a square invertible ``J`` these are the paper's ``M_x = J⁻ᵀ M J⁻¹``,
``C_x = J⁻ᵀ (C − M J⁻¹ J̇) J⁻¹``, ``G_x = J⁻ᵀ G``. For a redundant arm they
use the dynamically consistent pseudo-inverse ``J̄ = M⁻¹ Jᵀ Λ`` with
``Λ = (J M⁻¹ Jᵀ)⁻¹``: ``M_x = Λ``, ``C_x = J̄ᵀ C J̄ − Λ J̇ J̄``,
``G_x = J̄ᵀ G`` (the same formulas, as ``J̄ = J⁻¹`` when ``J`` is square).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OperationalSpace:
    """Operational-space dynamics at one state.

    Attributes:
        M_x: Task-space inertia Λ, shape (m, m) [kg] or [kg·m²].
        C_x: Task-space Coriolis matrix, shape (m, m).
        G_x: Task-space gravity force, shape (m,).
        J: Task Jacobian, shape (m, n).
        J_bar: Dynamically consistent pseudo-inverse of ``J``, shape (n, m).
        N: Null-space projector ``I − J̄ J``, shape (n, n).
        damping: Damping ``λ`` added to ``J M⁻¹ Jᵀ`` before inverting it
            (0 away from singularities).
        sigma_min: Smallest eigenvalue of ``J M⁻¹ Jᵀ`` before damping.
    """

    M_x: np.ndarray
    C_x: np.ndarray
    G_x: np.ndarray
    J: np.ndarray
    J_bar: np.ndarray
    N: np.ndarray
    damping: float
    sigma_min: float


def operational_space(
    M: np.ndarray,
    C: np.ndarray,
    G: np.ndarray,
    J: np.ndarray,
    dJ: np.ndarray,
    singular_threshold: float = 1e-6,
    max_damping: float = 1e-3,
) -> OperationalSpace:
    """The operational-space quantities from the joint-space ones at one state.

    Near a singularity (smallest eigenvalue ``σ`` of ``J M⁻¹ Jᵀ`` below
    ``singular_threshold``) the inverse is damped,
    ``Λ = (J M⁻¹ Jᵀ + λ I)⁻¹`` with
    ``λ = max_damping · (1 − σ / singular_threshold)``, and the damping is
    reported in the result: the numbers stay finite, never a silent NaN.

    Args:
        M: Joint-space inertia, shape (n, n).
        C: Coriolis matrix ``C(q, q̇)``, shape (n, n).
        G: Gravity torque, shape (n,).
        J: Task Jacobian, shape (m, n).
        dJ: Its time derivative, shape (m, n).
        singular_threshold: Eigenvalue of ``J M⁻¹ Jᵀ`` below which to damp.
        max_damping: Damping at an exact singularity.
    """
    Minv_Jt = np.linalg.solve(M, J.T)
    A = J @ Minv_Jt
    A = 0.5 * (A + A.T)
    sigma_min = float(np.linalg.eigvalsh(A)[0])
    damping = 0.0
    if sigma_min < singular_threshold:
        damping = max_damping * (1.0 - max(sigma_min, 0.0) / singular_threshold)
    Lam = np.linalg.inv(A + damping * np.eye(len(A)))
    J_bar = Minv_Jt @ Lam
    return OperationalSpace(
        M_x=Lam,
        C_x=J_bar.T @ C @ J_bar - Lam @ dJ @ J_bar,
        G_x=J_bar.T @ G,
        J=J,
        J_bar=J_bar,
        N=np.eye(len(M)) - J_bar @ J,
        damping=damping,
        sigma_min=sigma_min,
    )
