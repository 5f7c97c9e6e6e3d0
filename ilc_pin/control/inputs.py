"""What the adaptive impedance controller is given, checked before anything changes.

The controller's setup (arm, impedance, gains, origin, initial estimate,
adaptation gain) and the inputs of its ``reset``, ``tick``, ``start`` and
``step`` (:class:`~ilc_pin.control.controller.AdaptiveImpedanceController`):
each refused in one line that names the argument, the shape or range it
needs and what it got.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Protocol

import numpy as np

from ..arrays import checked_number, checked_vector, show
from ..errors import IlcPinError, InputError, ParameterError
from ..model.arm import Arm
from ..model.task import TURN_MARGIN
from ..symbolic.regressors import Regressors
from .adaptation import normalized_adaptation
from .gains import ControllerGains
from .impedance import TargetImpedance


class Dimensions(Protocol):
    """What the checks read of the controller: its sizes and its time."""

    n: int
    m: int

    @property
    def t(self) -> float:
        """Time of the last tick [s]."""


def checked_setup(
    arm: Arm, impedance: TargetImpedance, gains: ControllerGains, origin: np.ndarray | None
) -> np.ndarray:
    """The task origin (m,), once the impedance, the rate and the origin fit the arm.

    A pose task whose origin is within :data:`~ilc_pin.model.task.TURN_MARGIN`
    of the half turn from the arm's orientation chart centre (an arm left in
    the absolute chart, at a Franka's ready pose) is warned of: its
    orientation coordinates jump there.

    Raises:
        InputError: An impedance of another dimension, a rate that is not a
            finite positive number, or an origin that is not finite (m,).
    """
    for value, kind in ((arm, Arm), (gains, ControllerGains)):
        if not isinstance(value, kind):
            raise InputError(f"the controller needs a {kind.__name__}; got {show(value)}")
    checked_number(gains.rate, "the controller rate [Hz]", low=0.0, low_open=True)
    m = arm.task_dim
    checked_impedance(impedance, m, f"the arm's task {arm.task!r}")
    x0 = np.zeros(m) if origin is None else checked_vector(origin, m, "origin")
    turn = float(np.linalg.norm(x0[3:])) if arm.task == "pose" else 0.0
    if turn > np.pi - TURN_MARGIN:
        warnings.warn(
            f"the pose task's origin is turned {np.degrees(turn):.0f}° from the arm's orientation "
            "chart centre, near the half turn where the orientation coordinates jump; centre "
            "the chart on the start: arm = arm.with_orientation_centre("
            "arm.frame_placement(q0).rotation), origin = arm.task_position(q0)",
            stacklevel=3,
        )
    return x0


def checked_impedance(impedance: TargetImpedance, m: int, what: str) -> None:
    """Refuse what is not a :class:`.TargetImpedance` of dimension ``m``.

    Raises:
        InputError: One line: the impedance's dimension against the ``m`` of ``what``.
    """
    if not isinstance(impedance, TargetImpedance):
        raise InputError(f"the controller needs a TargetImpedance; got {show(impedance)}")
    if impedance.dim != m:
        raise InputError(
            f"the impedance is {impedance.dim}-dimensional but {what} has {m} dimensions"
        )


def base_estimate(reg: Regressors, parameters: np.ndarray) -> np.ndarray:
    """Base parameters Ψ̂_b from the full π̂ (10 per body) or from Ψ̂_b itself."""
    try:
        p = np.asarray(parameters, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ParameterError(
            f"initial parameters must be numbers; got {show(parameters)}"
        ) from None
    if not np.all(np.isfinite(p)):
        raise ParameterError(f"initial parameters must be finite; got {show(p)}")
    if p.size == reg.n_params:
        return reg.base.project(p)
    if p.size == reg.n_base:
        return p.copy()
    raise ParameterError(
        f"initial parameters must have {reg.n_params} entries (full π) or "
        f"{reg.n_base} (base Ψ_b); got {p.size}"
    )


def adaptation_vector(
    gains: ControllerGains, reg: Regressors, psi: np.ndarray, arm: Arm
) -> np.ndarray:
    """Γ⁻¹ as an (r,) diagonal: the explicit gain, or scaled per base parameter."""
    if gains.adaptation is None:
        return normalized_adaptation(reg, psi, arm, gains.adaptation_rate)
    adaptation, r = gains.adaptation, reg.n_base
    a = np.asarray(adaptation, dtype=float)
    if a.ndim == 0:
        a = np.full(r, float(a))
    if a.shape != (r,) or np.any(a <= 0):
        raise IlcPinError(
            f"adaptation (Γ⁻¹) must be a positive scalar or ({r},) vector; "
            f"got {np.asarray(adaptation).tolist()}"
        )
    return a


def joint_state(
    controller: Dimensions, q: np.ndarray, dq: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(q, q̇)`` checked: each finite, shape (n,).

    Raises:
        InputError: Naming the argument, the shape it needs and what it got.
    """
    n = controller.n
    return checked_vector(q, n, "q (joint positions)"), checked_vector(
        dq, n, "dq (joint velocities)"
    )


def reset_inputs(
    controller: Dimensions,
    q: np.ndarray,
    dq: np.ndarray,
    t: float,
    q_rest: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The inputs of :meth:`~.AdaptiveImpedanceController.reset`: ``(q, q̇, t, q_rest)`` checked.

    ``q_rest`` defaults to (a copy of) ``q``.

    Raises:
        InputError: ``q``, ``dq``, ``q_rest`` not finite (n,), or ``t`` not finite.
    """
    q, dq = joint_state(controller, q, dq)
    t = checked_number(t, "t [s]")
    rest = q.copy() if q_rest is None else checked_vector(q_rest, controller.n, "q_rest")
    return q, dq, t, rest


def step_inputs(
    controller: Dimensions, q: np.ndarray, dq: np.ndarray, f_ext: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, q̇, f_ext)`` checked: ``q, q̇`` finite (n,), ``f_ext`` (m,) (NaN is a sensor fault).

    Raises:
        InputError: Naming the argument, the shape it needs and what it got.
    """
    q, dq = joint_state(controller, q, dq)
    return q, dq, checked_vector(f_ext, controller.m, "f_ext (measured force)", finite=False)


def tick_inputs(
    controller: Dimensions,
    t: float,
    q: np.ndarray,
    dq: np.ndarray,
    f_ext: np.ndarray,
    x_r: np.ndarray,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The inputs of :meth:`~.AdaptiveImpedanceController.tick`, checked before anything changes.

    A non-finite force is let through: it is a sensor fault, which the tick handles.

    Raises:
        InputError: A time that is not finite or goes backwards, or a bad vector.
    """
    t = checked_number(t, "t [s]")
    if t < controller.t:
        raise InputError(f"time went backwards: step at t = {t} after t = {controller.t}")
    q, dq, f_ext = step_inputs(controller, q, dq, f_ext)
    return t, q, dq, f_ext, checked_vector(x_r, controller.m, "x_r (reference)")


def checked_start(
    reference: Callable[[float], np.ndarray], reset: dict
) -> Callable[[float], np.ndarray]:
    """The reference of :meth:`~.AdaptiveImpedanceController.start`, once its keywords are known.

    Raises:
        InputError: A keyword :meth:`~.AdaptiveImpedanceController.reset` does
            not take, or a reference that is not callable.
    """
    unknown = sorted(set(reset) - {"keep_estimate", "keep_excitation", "q_rest"})
    if unknown or not callable(reference):
        raise InputError(
            "start takes a reference x_r(t) and keep_estimate, keep_excitation, q_rest; "
            f"got {'unknown ' + ', '.join(unknown) if unknown else show(reference)}"
        )
    return reference
