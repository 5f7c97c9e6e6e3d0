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

The gradient part of the update law (eq. 34), ``Ψ̂̇ = −Γ⁻¹ Yᵀ s``, closes a
loop of its own with the arm: an oscillator whose frequency in base-parameter
direction ``i`` is ``ω_i = √(Γ⁻¹_i E[(Yᵀ M⁻¹ Y)_ii])``
(:mod:`ilc_pin.control.adaptation`). The regressor term is stepped
explicitly, so its sampled loop diverges once ``ω dt`` nears the damping
the arm's ``s`` gets, far below the ``μ dt = 2`` of a pure damping: on a
Jaco 2 an explicit ``Γ⁻¹ = 10`` (``ω dt = 0.67`` at 1 kHz) drove the
estimate to its bound in 0.4 s, where ``Γ⁻¹ = 3`` (``ω dt = 0.37``) and the
Panda's ``Γ⁻¹ = 10`` (``ω dt = 0.25``) learned. :func:`adaptation_margin`
refuses ``ω dt`` above :data:`ADAPTATION_UNSTABLE`. The composite-learning
term ``−K₂ Γ⁻¹ (Q Ψ̂ − ...)`` of eq. (34) is stepped implicitly (its
factors are taken once at ``T_e``), which holds for every ``K₂ ≥ 0`` at any
rate, so no ``K₂`` is refused.

:func:`sampled_margin` computes the worst of these with the arm's URDF
inertia (the best knowledge of the real robot) and names the joint and the
gain; :func:`check_sampled_stability` turns a short margin into one line.
:func:`impedance_problem` asks the same of a candidate target impedance
before a trial (one that learning proposes, say): can it be factorised, can
its filter be stepped, and does the sampled loop hold with it at this rate?
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..arrays import show
from ..errors import IlcPinError, InputError, UnstableGains
from ..model.arm import Arm
from .adaptation import adaptation_sensitivity
from .controller import AdaptiveImpedanceController
from .gains import ControllerGains
from .impedance import TargetImpedance

RINGING = 1.0
"""``μ dt`` above which the sampled pole is negative (the torque alternates)."""
UNSTABLE = 2.0
"""``μ dt`` above which the sampled pole lies outside the unit circle."""
ADAPTATION_UNSTABLE = 0.5
"""``ω dt`` of an adaptation direction above which its sampled loop is refused."""
ADAPTATION_RINGING = 0.3
"""``ω dt`` of an adaptation direction above which a run warns."""


@dataclass(frozen=True)
class Margin:
    """The worst sampled mode of a controller's gains on an arm at one state.

    Attributes:
        mu_dt: ``μ dt`` of that mode (for a damping its pole is ``1 − μ dt``;
            for an adaptation direction, ``ω dt``).
        gain: The key of the gain that dominates it (``K1``, ``task_damping``,
            ``null_damping``, ``null_damping_rate``, ``Xi``, ``posture_gain``,
            ``adaptation``, ``adaptation_rate``).
        joint: The joint that carries most of its kinetic energy (for an
            adaptation direction, the joint of the link whose parameter it is).
        rate: The control rate [Hz] it was computed for.
        unstable: The ``mu_dt`` above which this kind of mode is refused.
        ringing: The ``mu_dt`` above which it rings (a run warns).
        value: The gain's value, for the message (None for a matrix).
    """

    mu_dt: float
    gain: str
    joint: str
    rate: float
    unstable: float = UNSTABLE
    ringing: float = RINGING
    value: float | None = None

    @property
    def stable_rate(self) -> float:
        """The lowest control rate [Hz] at which this mode would no longer ring."""
        return self.mu_dt * self.rate / self.ringing

    @property
    def severity(self) -> float:
        """``mu_dt`` as a fraction of the limit of its kind (> 1: refused)."""
        return self.mu_dt / self.unstable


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


def rate_margins(impedance: TargetImpedance, gains: ControllerGains) -> list[Margin]:
    """The modes that are rates alone, on every joint: ``Ξ dt`` (Ξ's largest eigenvalue), ``k₀ dt``.

    Both are rates of the reference velocity, which the torque realises
    through the estimated inertia, so their sampled pole is about ``1 − k dt``
    on every link: the impedance (Ξ) and the gains (rate, ``k₀``) decide it alone.
    """
    rate, dt = gains.rate, 1.0 / gains.rate
    Xi = float(np.max(np.real(np.linalg.eigvals(impedance.Xi))))
    rates = (("Xi", Xi), ("posture_gain", gains.posture_gain))
    return [Margin(value * dt, name, "every joint", rate, value=value) for name, value in rates]


def _damping_key(controller: AdaptiveImpedanceController, gain: str) -> tuple[str, float | None]:
    """The ``[controller]`` key behind a damping (``K1`` or ``null_damping``) and its value.

    A shaped damping is its rate (``task_damping``, ``null_damping_rate``
    [1/s]); an explicit one its own number, or None for a matrix.
    """
    g = controller.gains
    if gain == "K1" and controller.damping.task_shaped:
        return "task_damping", g.task_damping
    if gain == "null_damping" and controller.damping.null_shaped:
        return "null_damping_rate", g.null_damping_rate
    explicit = np.asarray(g.K1 if gain == "K1" else g.null_damping, dtype=float)
    return gain, float(explicit) if explicit.ndim == 0 else None


def generalized_eigh(A: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A v = μ M v`` for symmetric ``A`` and symmetric positive definite ``M``.

    Eigenvalues ascending, eigenvectors M-orthonormal (``Vᵀ M V = I``), as
    LAPACK's ``sygv`` computes them: with ``M = L Lᵀ``, the standard problem
    ``L⁻¹ A L⁻ᵀ w = μ w``, and ``v = L⁻ᵀ w``. In NumPy, so that a run does
    not import scipy.linalg (0.2 s of every process's start) for it.
    """
    L = np.linalg.cholesky(M)
    half = np.linalg.solve(L, A)  # L⁻¹ A
    C = np.linalg.solve(L, half.T).T  # L⁻¹ A L⁻ᵀ (A symmetric)
    mu, W = np.linalg.eigh(0.5 * (C + C.T))
    return mu, np.linalg.solve(L.T, W)


def sampled_margin(
    controller: AdaptiveImpedanceController,
    arm: Arm,
    q: np.ndarray,
    impedance: TargetImpedance | None = None,
) -> Margin:
    """The worst sampled mode at ``q`` of the controller's gains on ``arm``'s inertia.

    Args:
        controller: The controller (its gains, damping form and initial estimate).
        arm: The arm whose URDF inertia the modes are computed on.
        q: Joint positions, (n,).
        impedance: A target impedance in place of the controller's (its Ξ enters).
    """
    dt, rate = controller.dt, controller.gains.rate
    M = arm.mass_matrix(q)
    parts = damping_matrices(controller, q)
    D = parts["K1"] + parts["null_damping"]
    mu, V = generalized_eigh(0.5 * (D + D.T), M)
    k = int(np.argmax(mu))
    v = V[:, k]
    energy = v * (M @ v)
    joint = arm.joint_names[int(np.argmax(np.abs(energy)))]
    gain = max(parts, key=lambda name: float(v @ parts[name] @ v))
    key, value = _damping_key(controller, gain)
    worst = Margin(float(mu[k] * dt), key, joint, rate, value=value)
    for margin in rate_margins(impedance or controller.impedance, controller.gains):
        if margin.mu_dt > worst.mu_dt:
            worst = margin
    return worst


def adaptation_margin(controller: AdaptiveImpedanceController, arm: Arm) -> Margin:
    """The fastest direction of the adaptation loop on ``arm``'s inertia, as ``ω dt``.

    ``ω_i² = Γ⁻¹_i E[(Yᵀ M⁻¹ Y)_ii]`` with the controller's Γ⁻¹ (explicit or
    scaled) and the mass matrix of ``arm``'s own (URDF) parameters, over the
    states :func:`~ilc_pin.control.adaptation.adaptation_sensitivity` draws.
    """
    reg = controller.reg
    psi = reg.base.project(arm.inertial_parameters())
    sensitivity = adaptation_sensitivity(reg, psi, arm)
    omega = np.sqrt(controller.adaptation * sensitivity)
    i = int(np.argmax(omega))
    body = int(reg.base.independent[i]) // 10  # π holds 10 parameters per body
    explicit = controller.gains.adaptation is not None
    return Margin(
        float(omega[i]) / controller.gains.rate,
        "adaptation" if explicit else "adaptation_rate",
        arm.model.names[body + 1],
        controller.gains.rate,
        ADAPTATION_UNSTABLE,
        ADAPTATION_RINGING,
        float(controller.adaptation[i]) if explicit else controller.gains.adaptation_rate,
    )


def check_sampled_stability(
    controller: AdaptiveImpedanceController, arm: Arm, q: np.ndarray
) -> Margin:
    """Refuse gains the control rate cannot carry at ``q``; warn when they ring.

    Every loop a gain closes is checked: the task and joint dampings and the
    rates Ξ and ``k₀`` (:func:`sampled_margin`), and the adaptation loop
    (:func:`adaptation_margin`). The composite-learning term is stepped
    implicitly, so it holds at any ``K₂`` (see the module's notes).

    Returns:
        The worst mode, relative to the limit of its kind.

    Raises:
        UnstableGains: A mode beyond its limit: one line with the joint, the
            gain, its value, and a rate or gain that would hold.
    """
    margins = (sampled_margin(controller, arm, q), adaptation_margin(controller, arm))
    margin = max(margins, key=lambda m: m.severity)
    if margin.mu_dt <= margin.ringing:
        return margin
    line = margin_line(margin)
    if margin.mu_dt > margin.unstable:
        raise UnstableGains(line)
    warnings.warn(line, stacklevel=2)
    return margin


def margin_line(margin: Margin) -> str:
    """One line on a short margin: the rate, the gain, the joint, and a rate or gain that holds."""
    if margin.gain in ("adaptation", "adaptation_rate"):
        return _adaptation_line(margin)
    fix = {
        "K1": "or leave K1 out: the default task damping scales with the inertia",
        "null_damping": "or leave null_damping out: the default scales with the inertia",
        "task_damping": "a rate in 1/s, scaled by the arm's inertia",
        "null_damping_rate": "a rate in 1/s, scaled by the arm's inertia",
        "Xi": "choose a slower target impedance: a larger M_D or a smaller C_D",
        "posture_gain": "a rate in 1/s",
    }[margin.gain]
    scale = RINGING / margin.mu_dt
    where = "every joint" if margin.joint == "every joint" else f"joint {margin.joint!r}"
    if margin.gain == "Xi":
        what, holds = f"the target impedance's rate Ξ = {margin.value:.3g}/s", ""
    elif margin.value is None:
        what, holds = f"[controller] {margin.gain}", f", or scale it by ≤ {scale:.2g}"
    else:
        what = f"[controller] {margin.gain} = {margin.value:.3g}"
        holds = f", or set it ≤ {margin.value * scale:.2g}"
    return (
        f"at {margin.rate:g} Hz {what} acts on {where} with k·dt/m = {margin.mu_dt:.3g} (the "
        f"sampled loop needs < {UNSTABLE:g}, and < {RINGING:g} not to ring): run at ≥ "
        f"{margin.stable_rate:.0f} Hz{holds} ({fix})"
    )


def _adaptation_line(margin: Margin) -> str:
    """:func:`margin_line` for an adaptation direction: ``ω dt``, the key, and a value that holds.

    ``ω`` grows as ``√Γ⁻¹``, so the value that puts it at half the refusal
    limit is ``Γ⁻¹ (ADAPTATION_UNSTABLE / 2 ω dt)²``.
    """
    assert margin.value is not None
    holds = margin.value * (0.5 * margin.unstable / margin.mu_dt) ** 2
    if margin.gain == "adaptation":
        fix = (
            f"[controller] adaptation = {margin.value:.3g} is a raw Γ⁻¹; set it ≤ {holds:.2g}, "
            "or leave it out: adaptation_rate then scales Γ⁻¹ to each parameter of this arm"
        )
    else:
        fix = f"set [controller] adaptation_rate ≤ {holds:.2g} [1/s²]"
    return (
        f"at {margin.rate:g} Hz the adaptation loop is too fast for the link of joint "
        f"{margin.joint!r}: ω·dt = {margin.mu_dt:.3g} (ilc-pin refuses > {margin.unstable:g}, "
        f"warns > {margin.ringing:g}): {fix}"
    )


def impedance_problem(
    impedance: TargetImpedance | Mapping[str, Any],
    rate: float | ControllerGains | AdaptiveImpedanceController,
    arm: Arm | None = None,
    q: np.ndarray | None = None,
    limit: float = UNSTABLE,
) -> str:
    """Why a candidate target impedance cannot be realised at the control rate, or ``""``.

    For a check before a trial, say before
    :meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.set_impedance`.
    The first of these that fails is named in one line:

    1. Ξ, Ω real and positive: gains (``M_D, C_D, G_D``) are factorised by
       :meth:`.TargetImpedance.create`, whose refusal is the reason (``C'² <
       4 G'``, a ``C'`` or ``G'`` not positive, an ``M_D`` not positive
       definite, gains that are not numbers of the task's shape); for a
       :class:`.TargetImpedance`, the eigenvalues of Ξ and Ω must be finite,
       real and positive.
    2. With a controller, the controller's task dimension.
    3. The exact filter step of eq. (16) at ``dt = 1 / rate``: Φ = e^{−Ω dt}
       and Γ_u finite, Φ's poles inside the unit circle.
    4. The sampled loop (docs/method.md §11): the largest ``μ dt`` of
       :func:`rate_margins` (``Ξ dt``, and ``k₀ dt`` when gains are given)
       or, with a controller, an ``arm`` and ``q``, of :func:`sampled_margin`
       with this impedance (the dampings on the arm's inertia as well) is at
       most ``limit``: by default :data:`UNSTABLE`, where
       :func:`check_sampled_stability` refuses; :data:`RINGING` refuses
       ringing as well. The reason is :func:`margin_line`'s.

    Args:
        impedance: A :class:`.TargetImpedance`, or the keywords of
            :meth:`.TargetImpedance.create` (``dim`` defaults to the controller's).
        rate: The control rate [Hz], the :class:`.ControllerGains` (rate and
            ``k₀``) or the controller.
        arm: The arm for the damping modes (with a controller and ``q``).
        q: Joint positions there, (n,).
        limit: The largest ``μ dt`` accepted.

    Raises:
        InputError: Keywords :meth:`.TargetImpedance.create` does not take, or
            no ``dim`` for them; a rate that is not a positive number. Nothing
            else raises: every other problem is the returned reason.
    """
    controller = rate if isinstance(rate, AdaptiveImpedanceController) else None
    gains = controller.gains if controller is not None else rate
    if not isinstance(gains, ControllerGains):
        gains = ControllerGains(rate=gains, posture_gain=0.0)  # type: ignore[arg-type]
    if not isinstance(impedance, TargetImpedance):
        try:
            impedance = _candidate(impedance, controller)
        except UnstableGains as e:
            return str(e)
    problem = _factor_problem(impedance)
    if not problem and controller is not None and impedance.dim != controller.m:
        m = controller.m
        problem = f"the impedance is {impedance.dim}-dimensional; the controller's task has {m}"
    problem = problem or _filter_problem(impedance, gains.rate)
    if problem:
        return problem
    if controller is not None and arm is not None and q is not None:
        worst = sampled_margin(controller, arm, q, impedance)
    else:
        worst = max(rate_margins(impedance, gains), key=lambda margin: margin.mu_dt)
    return margin_line(worst) if worst.mu_dt > limit else ""


def _factor_problem(impedance: TargetImpedance) -> str:
    """Why Ξ or Ω of ``impedance`` is not real positive definite (its eigenvalues), or ``""``."""
    for name, factor in (("Xi", impedance.Xi), ("Omega", impedance.Omega)):
        finite = bool(np.all(np.isfinite(factor)))
        values = np.linalg.eigvals(factor) if finite else np.full(len(factor), np.nan)
        if not (finite and np.all(values.real > 0) and np.all(values.imag == 0)):
            shown = ", ".join(f"{v:.4g}" for v in values)
            return (
                f"{name} of the target impedance has eigenvalues [{shown}]: they must be real "
                "and positive (Ξ + Ω = M_D⁻¹C_D, ΞΩ = M_D⁻¹G_D)"
            )
    return ""


def _filter_problem(impedance: TargetImpedance, rate: float) -> str:
    """Why the exact filter step at ``rate`` is not finite or not contracting, or ``""``."""
    Phi, Gamma_u = impedance.filter_step(1.0 / rate)
    finite = bool(np.all(np.isfinite(Phi)) and np.all(np.isfinite(Gamma_u)))
    poles = np.abs(np.linalg.eigvals(Phi)) if finite else np.full(len(Phi), np.inf)
    if finite and np.all(poles < 1.0):
        return ""
    return (
        f"the auxiliary filter's step Φ = e^(−Ω dt) at {rate:g} Hz has poles of modulus "
        f"{show(poles)}: it needs finite poles inside the unit circle (a better-conditioned Ω)"
    )


def _candidate(
    gains: Mapping[str, Any], controller: AdaptiveImpedanceController | None
) -> TargetImpedance:
    """The :class:`.TargetImpedance` of ``gains`` (the keywords of ``create``).

    Raises:
        UnstableGains: What ``create`` refuses (the reason of :func:`impedance_problem`).
        InputError: Other keywords, or no ``dim``.
    """
    keywords = dict(gains)
    if "dim" not in keywords and controller is not None:
        keywords["dim"] = controller.m
    if not {"M_D", "C_D", "G_D", "dim"} <= set(keywords) <= {"M_D", "C_D", "G_D", "dim", "xi"}:
        raise InputError(
            "a candidate impedance needs M_D, C_D, G_D and dim (or a controller), and may "
            f"give xi; got {sorted(keywords)}"
        )
    try:
        return TargetImpedance.create(**keywords)
    except UnstableGains:
        raise
    except IlcPinError as e:  # not numbers, or another shape
        raise UnstableGains(str(e)) from None
