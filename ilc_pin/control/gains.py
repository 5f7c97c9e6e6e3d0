"""The gains of the adaptive impedance controller, with defaults where the paper is silent.

The paper gives K₁ = K₂ = 1 and leaves the filter cut-off α, the window
τ_d, the excitation threshold λ̄ and the adaptation gain open; the defaults
below are documented with each attribute.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arrays import Matrix, Vector
from ..errors import IlcPinError


@dataclass(frozen=True)
class ControllerGains:
    """Gains of :class:`~ilc_pin.control.controller.AdaptiveImpedanceController`.

    Attributes:
        K1: Task-space damping ``K₁`` of eq. (27), scalar or (m, m) [N·s/m].
            The paper uses 1.
        K2: Weight ``K₂`` of the prediction error in eq. (34); 0 disables
            composite learning. The paper uses 1.
        adaptation: ``Γ⁻¹``, the adaptation rate, scalar or (r,) diagonal.
        null_damping: ``K_N``, damping of the null-space motion [N·m·s/rad];
            None means 0 for a square Jacobian and 1 for a redundant arm.
        posture_gain: ``k₀`` of the posture term ``q̇₀ = −k₀ (q − q_rest)`` [1/s].
        alpha: Cut-off ``α`` of the low-pass ``α / (s + α)`` of eq. (29) [1/s].
        window: Length ``τ_d`` of the sliding window of eq. (33) [s].
        excitation_threshold: ``λ̄``: excitation is reached when
            ``λ_min(Q) ≥ λ̄``.
        excitation_check_period: How often ``λ_min(Q)`` is computed [s]: at the
            multiples of this period after the trial's start.
        rate: Control rate [Hz] (the plant holds each torque for ``1 / rate``).
        estimate_radius: ``ρ`` of the set the estimate is kept in,
            ``(Ψ̂ − Ψ̂₀)ᵀ Γ (Ψ̂ − Ψ̂₀) ≤ ρ² γ̄`` (``γ̄`` the mean of Γ's
            diagonal, so for a scalar Γ it is the ball ``|Ψ̂ − Ψ̂₀| ≤ ρ``);
            None means ``100 · max(|Ψ̂₀|, 1)``: a guard against divergence,
            not a prior. See
            :meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.project`.
    """

    K1: Matrix | np.ndarray = 1.0
    K2: float = 1.0
    adaptation: Vector | np.ndarray = 1.0
    null_damping: float | None = None
    posture_gain: float = 1.0
    alpha: float = 10.0
    window: float = 1.0
    excitation_threshold: float = 1e-2
    excitation_check_period: float = 0.02
    rate: float = 1000.0
    estimate_radius: float | None = None

    def __post_init__(self) -> None:
        positive = {
            "rate": self.rate,
            "alpha": self.alpha,
            "window": self.window,
            "excitation_check_period": self.excitation_check_period,
            "estimate_radius": 1.0 if self.estimate_radius is None else self.estimate_radius,
        }
        for name, value in positive.items():
            if not value > 0:
                raise IlcPinError(f"controller {name} must be positive, got {value}")
        non_negative = {
            "K2": self.K2,
            "posture_gain": self.posture_gain,
            "null_damping": self.null_damping or 0.0,
            "excitation_threshold": self.excitation_threshold,
        }
        for name, value in non_negative.items():
            if not value >= 0:
                raise IlcPinError(f"controller {name} must be >= 0, got {value}")
        if not np.all(np.asarray(self.adaptation, dtype=float) > 0):
            raise IlcPinError(
                f"controller adaptation (Γ⁻¹) must be positive, got {self.adaptation}: "
                "a non-positive rate makes the estimate diverge"
            )
        K1 = np.asarray(self.K1, dtype=float)
        if not np.all(np.isfinite(K1)) or (K1.ndim < 2 and np.any(K1 <= 0)):
            raise IlcPinError(f"controller K1 must be positive definite, got {self.K1}")
