"""The classical Runge–Kutta step, for NumPy arrays and CasADi expressions alike.

One implementation serves the plant of every engine (the Python reference,
the compiled closed loop, whose step is built symbolically from the same
function) and the ideal plant: it only adds and scales its arguments.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

State = TypeVar("State")


def rk4_step(
    accel: Callable[[Any, Any, Any], Any], x: State, v: State, t: Any, h: Any
) -> tuple[State, State]:
    """One RK4 step of the second-order system ``ẍ = accel(x, ẋ, t)``.

    Args:
        accel: Acceleration at ``(x, ẋ, t)``.
        x: Position at ``t`` (a NumPy array or a CasADi expression).
        v: Velocity at ``t``.
        t: Time [s].
        h: Step [s].

    Returns:
        ``(x, ẋ)`` at ``t + h``.
    """
    a1 = accel(x, v, t)
    x2, v2 = x + 0.5 * h * v, v + 0.5 * h * a1
    a2 = accel(x2, v2, t + 0.5 * h)
    x3, v3 = x + 0.5 * h * v2, v + 0.5 * h * a2
    a3 = accel(x3, v3, t + 0.5 * h)
    x4, v4 = x + h * v3, v + h * a3
    a4 = accel(x4, v4, t + h)
    return (
        x + h / 6 * (v + 2 * v2 + 2 * v3 + v4),
        v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4),
    )
