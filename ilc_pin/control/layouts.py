"""Named slices of the flat vectors the compiled controller update reads and writes.

The compiled update (:func:`ilc_pin.control.law.build_update`) takes the
controller state and its constants as flat vectors and returns a flat
record; these layouts name their pieces, so that the controller can pack and
unpack them and the compiled closed loop can embed them in its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

import casadi as ca
import numpy as np

V = TypeVar("V", ca.SX, ca.MX, np.ndarray)


class Layout:
    """Named slices of a flat vector: a controller state or a parameter vector.

    Matrices are stored column-major, as CasADi reads them.

    Args:
        sizes: ``(name, number of entries)`` in order.
    """

    def __init__(self, sizes: list[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        offset = 0
        for name, size in sizes:
            self.slices[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def split(self, vector: V) -> dict[str, V]:
        """The named pieces of a vector (symbolic, or NumPy: views)."""
        return {k: vector[sl] for k, sl in self.slices.items()}

    def pack(self, values: Mapping[str, np.ndarray | float]) -> np.ndarray:
        """A vector from named values (matrices flattened column-major)."""
        out = np.zeros(self.size)
        for k, sl in self.slices.items():
            out[sl] = np.asarray(values[k], dtype=float).ravel(order="F")
        return out


def state_layout(n: int, m: int, r: int, regression: bool) -> Layout:
    """The controller state carried from tick to tick by :func:`~.law.build_update`.

    The lean state (``regression=False``) is a prefix of the full one: after
    excitation the regression filters are no longer needed (eq. 32 freezes
    ``Q_e, r_e``), so the lean update drops them.
    """
    sizes = [
        ("x_a", m),
        ("x_a_input", m),  # G' x_r + F' f of the last tick, held until the next
        ("psi", r),
        ("psi_rate", r),  # −Γ⁻¹ Yᵀ s of the last tick
        ("tau", n),  # the torque held since the last tick (saturated)
        ("last_force", m),  # the last finite force sample
    ]
    if regression:
        sizes += [
            ("W_p", n * r),
            ("W_b", n * r),
            ("y", n),
            ("Y_p_prev", n * r),
            ("Y_b_prev", n * r),
            ("tau_ext_prev", n),
        ]
    return Layout(sizes)


def parameter_layout(n: int, m: int, r: int) -> Layout:
    """The constants of :func:`~.law.build_update` for one fixed-rate run."""
    return Layout(
        [
            ("origin", m),
            ("q_rest", n),
            ("gains", 5 * m * m + n * n + 3 + r),  # see law.gain_vector
            ("Phi", m * m),  # x_a ← Φ x_a + Γ_u u: eq. (16) over one period, input held
            ("Gamma_u", m * m),
            ("A_inv", r * r),  # implicit prediction-error step, identity before T_e
            ("b", r),
            ("psi0", r),
            ("metric", r),
            ("radius", 1),
            ("effort", n),
            ("adaptation", r),
            ("G_prime", m * m),
            ("F_prime", m * m),
            ("dt", 1),
            ("filter_decay", 1),  # e^{−α dt}
            ("alpha", 1),
            ("t0", 1),
            ("Y_p0", n * r),
        ]
    )


UPDATE_OUTPUTS = ("eps", "s", "x", "dx", "psi", "saturated", "sensor_fault", "projected")
"""The per-tick record of :func:`~.law.build_update`, in the order of its ``record`` output."""


def record_layout(n: int, m: int, r: int) -> Layout:
    """The ``record`` output of :func:`~.law.build_update`."""
    sizes = dict(eps=m, s=n, x=m, dx=m, psi=r, saturated=1, sensor_fault=1, projected=1)
    return Layout([(k, sizes[k]) for k in UPDATE_OUTPUTS])


def pack_state(controller: Any, regression: bool) -> np.ndarray:
    """The state of a controller's last tick, as :func:`state_layout` lays it out.

    Args:
        controller: An :class:`~ilc_pin.control.controller.AdaptiveImpedanceController`
            that has ticked (its attributes are read, never written).
        regression: With the regression filters (before excitation).
    """
    c = controller
    values = dict(
        x_a=c.x_a, x_a_input=c.x_a_input, psi=c.psi, psi_rate=c.psi_rate, tau=c.tau,
        last_force=c.last_force,
    )  # fmt: skip
    if regression:
        values.update(c.learning.filter_values())
    return state_layout(c.n, c.m, c.r, regression).pack(values)


def pack_parameters(controller: Any) -> np.ndarray:
    """A controller's constants for one fixed-rate run, as :func:`parameter_layout` lays them out.

    Args:
        controller: An :class:`~ilc_pin.control.controller.AdaptiveImpedanceController`
            (read, never written).
    """
    c = controller
    Phi, Gamma_u = c.filter_step(c.dt)
    A_inv, b = np.eye(c.r), np.zeros(c.r)
    if c.excitation is not None and c.gains.K2 != 0:
        A_inv, b = c.implicit_step(c.dt)
    values = dict(
        origin=c.origin, q_rest=c.q_rest, gains=c.gain_vector, Phi=Phi, Gamma_u=Gamma_u,
        A_inv=A_inv, b=b, psi0=c.bound.center, metric=c.bound.metric, radius=c.bound.radius,
        effort=c.effort_limit, adaptation=c.adaptation, G_prime=c.impedance.G_prime,
        F_prime=c.impedance.F_prime, dt=c.dt, filter_decay=np.exp(-c.gains.alpha * c.dt),
        alpha=c.gains.alpha, t0=c.learning.t0, Y_p0=c.learning.Y_p0,
    )  # fmt: skip
    return parameter_layout(c.n, c.m, c.r).pack(values)
