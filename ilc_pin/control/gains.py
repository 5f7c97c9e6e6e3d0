"""The gains of the adaptive impedance controller, with defaults where the paper is silent.

The paper gives K₁ = K₂ = 1 and leaves the filter cut-off α, the window
τ_d, the excitation threshold λ̄ and the adaptation gain open; the defaults
below are documented with each attribute, and docs/method.md §5, §11 and §12
give the reasoning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arrays import Matrix, Vector, as_matrix, floats, positive_definite
from ..errors import InputError

GRAVITY_MODES = ("command", "robot")
"""Who compensates gravity (:attr:`ControllerGains.gravity`)."""


@dataclass(frozen=True)
class ControllerGains:
    """Gains of :class:`~ilc_pin.control.controller.AdaptiveImpedanceController`.

    The dampings of ``s`` come in two forms. Left out (the default), they are
    shaped by the arm's own inertia, as the controller's initial estimate
    knows it: the task damping is ``K₁ = task_damping · Λ̂₀(q)`` and, on a
    redundant arm, the joint damping ``K_N = null_damping_rate · M̂₀(q)``,
    so that the sampled loop's pole sits at about ``1 − k/rate`` on a heavy
    shoulder and a 0.1 kg wrist alike. Given explicitly (the paper's
    ``K₁ = 1`` N·s/m), they are used as they are, and a run checks that the
    control rate can carry them (:mod:`ilc_pin.control.stability`).

    Attributes:
        K1: Explicit task-space damping ``K₁`` of eq. (27), scalar or (m, m)
            [N·s/m]; None: ``task_damping · Λ̂₀(q)``. The paper uses 1.
        task_damping: ``k₁`` of the shaped task damping [1/s].
        K2: Weight ``K₂`` of the prediction error in eq. (34); 0 disables
            composite learning. The paper uses 1.
        adaptation: Explicit ``Γ⁻¹``, the adaptation rate, scalar or (r,)
            diagonal; None: scaled per base parameter so that every direction
            of the adaptation loop has ``ω² ≈ adaptation_rate`` on this arm
            (:mod:`ilc_pin.control.adaptation`). The paper does not give it.
        adaptation_rate: γ of the scaled adaptation [1/s²].
        null_damping: Explicit joint damping ``K_N`` [N·m·s/rad], scalar,
            (n,) or (n, n); None: ``null_damping_rate · M̂₀(q)`` on a
            redundant arm, 0 on a square one.
        null_damping_rate: ``k_N`` of the shaped joint damping [1/s].
        posture_gain: ``k₀`` of the posture term ``q̇₀ = −k₀ (q − q_rest)`` [1/s].
            With the shaped joint damping its null-space loop is
            ``q̈ + k_N q̇ + k_N k₀ (q − q_rest) ≈ 0``: ω = √(k_N k₀) ≈ 7 rad/s
            and damping ratio √(k_N / 4k₀) ≈ 0.7 at the defaults, stiff enough
            to hold a light wrist against a 50 % gravity error.
        alpha: Cut-off ``α`` of the low-pass ``α / (s + α)`` of eq. (29) [1/s].
        window: Length ``τ_d`` of the sliding window of eq. (33) [s].
        excitation_threshold: ``λ̄``: excitation is reached when
            ``λ_min(Q) ≥ λ̄``.
        excitation_check_period: How often ``λ_min(Q)`` is computed [s]: at the
            multiples of this period after the trial's start.
        rate: Control rate [Hz] (the plant holds each torque for ``1 / rate``), at most
            100 kHz in a scenario.
        estimate_radius: ``ρ`` of the set the estimate is kept in,
            ``(Ψ̂ − Ψ̂₀)ᵀ Γ (Ψ̂ − Ψ̂₀) ≤ ρ² γ̄`` (``γ̄`` the mean of Γ's
            diagonal, so for a scalar Γ it is the ball ``|Ψ̂ − Ψ̂₀| ≤ ρ``);
            None means ``100 · max(|Ψ̂₀|, 1)``: a guard against divergence,
            not a prior. See
            :meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.project`.
        torque_rate_limit: The largest change of the commanded torque per
            second [N·m/s], one number or one per joint; None: unlimited.
            Every torque the controller returns moves from the last one by at
            most ``torque_rate_limit / rate`` (libfranka compares consecutive
            commands at its 1 kHz cycle and refuses more than 1000 N·m/s),
            and then the effort limits clip it.
        gravity: Who compensates gravity: ``"command"`` (the returned torque
            holds the whole law, gravity included) or ``"robot"`` (the robot
            adds its own gravity compensation to every command, as libfranka
            does, so the returned torque leaves out the gravity torque ``g(q)``
            of the arm model the controller was given). The limits apply to
            the returned torque.
    """

    K1: Matrix | np.ndarray | None = None
    task_damping: float = 10.0
    K2: float = 1.0
    adaptation: Vector | np.ndarray | None = None
    adaptation_rate: float = 25.0
    null_damping: Matrix | np.ndarray | None = None
    null_damping_rate: float = 10.0
    posture_gain: float = 5.0
    alpha: float = 10.0
    window: float = 1.0
    excitation_threshold: float = 1e-2
    excitation_check_period: float = 0.02
    rate: float = 1000.0
    estimate_radius: float | None = None
    torque_rate_limit: Vector | np.ndarray | None = None
    gravity: str = "command"

    def __post_init__(self) -> None:
        if self.gravity not in GRAVITY_MODES:
            raise InputError(
                f"controller gravity must be one of {', '.join(map(repr, GRAVITY_MODES))}, got "
                f"{self.gravity!r}: 'robot' when the robot adds its own gravity compensation"
            )
        if self.torque_rate_limit is not None:
            limit = floats(self.torque_rate_limit, "controller torque_rate_limit must be numbers")
            if limit.ndim > 1 or not np.all(limit > 0):
                raise InputError(
                    "controller torque_rate_limit must be a positive number or one per joint "
                    f"[N·m/s], got {self.torque_rate_limit}"
                )
        positive = {
            "rate": self.rate,
            "alpha": self.alpha,
            "window": self.window,
            "excitation_check_period": self.excitation_check_period,
            "estimate_radius": 1.0 if self.estimate_radius is None else self.estimate_radius,
        }
        for name, value in {**positive, **self._non_negative()}.items():
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise InputError(f"controller {name} must be a number, got {value!r}")
        for name, value in positive.items():
            if not value > 0:
                raise InputError(f"controller {name} must be positive, got {value}")
        for name, value in self._non_negative().items():
            if not value >= 0:
                raise InputError(f"controller {name} must be >= 0, got {value}")
        for name in ("adaptation", "K1", "null_damping"):
            wanted = f"controller {name} must be a number or an array of numbers"
            floats(getattr(self, name), wanted)
        if self.adaptation is not None and not np.all(np.asarray(self.adaptation, dtype=float) > 0):
            raise InputError(
                f"controller adaptation (Γ⁻¹) must be positive, got {self.adaptation}: "
                "a non-positive rate makes the estimate diverge"
            )
        if self.K1 is not None:
            K1 = np.asarray(self.K1, dtype=float)
            if not np.all(np.isfinite(K1)) or (K1.ndim < 2 and np.any(K1 <= 0)):
                raise InputError(f"controller K1 must be positive definite, got {self.K1}")
        if self.null_damping is not None:
            K_N = np.asarray(self.null_damping, dtype=float)
            if not np.all(np.isfinite(K_N)) or (K_N.ndim < 2 and np.any(K_N < 0)):
                raise InputError(f"controller null_damping must be >= 0, got {self.null_damping}")

    def _non_negative(self) -> dict[str, float]:
        return {
            "K2": self.K2,
            "posture_gain": self.posture_gain,
            "task_damping": self.task_damping,
            "adaptation_rate": self.adaptation_rate,
            "null_damping_rate": self.null_damping_rate,
            "excitation_threshold": self.excitation_threshold,
        }

    def rate_limits(self, n: int) -> np.ndarray:
        """The torque-rate limit per joint [N·m/s], (n,); ``inf`` where there is none.

        Raises:
            InputError: Per-joint limits of another length than ``n``.
        """
        if self.torque_rate_limit is None:
            return np.full(n, np.inf)
        limit = np.asarray(self.torque_rate_limit, dtype=float)
        if limit.ndim == 0:
            return np.full(n, float(limit))
        if limit.shape != (n,):
            raise InputError(
                f"controller torque_rate_limit has {limit.size} entries for {n} joints; give "
                "one number or one per joint"
            )
        return limit.copy()

    def explicit_dampings(self, m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The explicit ``K₁`` (m, m) and ``K_N`` (n, n); zeros for one left to the shaped form.

        Raises:
            InputError: A gain of the wrong shape, or a ``K₁`` not positive definite.
        """
        K1 = np.zeros((m, m)) if self.K1 is None else positive_definite(self.K1, m, "controller K1")
        K_N = as_matrix(
            0.0 if self.null_damping is None else self.null_damping, n, "controller null_damping"
        )
        return K1, K_N
