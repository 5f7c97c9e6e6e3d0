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
        ("tau", n),  # the joint torque held since the last tick: the command (+ g(q), robot)
        ("command", n),  # the torque returned by the last tick (after the limits)
        ("last_force", m),  # the last finite force sample
        ("q_last", n),  # the last joint state a tick took (for a hold on bad measurements)
        ("dq_last", n),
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
    """The constants of :func:`~.law.build_update` for one run.

    The period of a tick is an input of the update, so everything that
    depends on it is computed there from factors that do not: ``Ω = V diag(ω) V⁻¹``
    for the auxiliary filter (eq. 16) and, once excited, the eigen-factors of
    the implicit prediction-error step (eq. 34;
    :meth:`~ilc_pin.control.excitation.CompositeLearning.implicit_factors`).
    """
    return Layout(
        [
            ("origin", m),
            ("q_rest", n),
            ("gains", 5 * m * m + n * n + 3 + r),  # see law.gain_vector
            ("omega", m),  # eigenvalues ω of Ω
            ("omega_V", m * m),  # its eigenvectors V
            ("omega_V_inv", m * m),  # V⁻¹
            ("implicit_left", r * r),  # G^½ U, identity before T_e
            ("implicit_right", r * r),  # Uᵀ G^-½, identity before T_e
            ("implicit_lambda", r),  # eigenvalues of G^½ Q_e G^½, 0 before T_e
            ("implicit_b", r),  # G r_e, 0 before T_e
            ("psi0", r),
            ("metric", r),
            ("radius", 1),
            ("effort", n),
            ("rate_limit", n),  # [N·m/s], inf where unlimited
            ("psi_gravity", r),  # base parameters whose g(q) the robot adds (robot mode)
            ("adaptation", r),
            ("G_prime", m * m),
            ("F_prime", m * m),
            ("dt", 1),  # the nominal period 1 / rate
            ("alpha", 1),
            ("t0", 1),
            ("Y_p0", n * r),
        ]
    )


UPDATE_OUTPUTS = (
    "eps", "s", "x", "dx", "psi", "saturated", "rate_limited", "sensor_fault", "projected",
)  # fmt: skip
"""The per-tick record of :func:`~.law.build_update`, in the order of its ``record`` output."""


def record_layout(n: int, m: int, r: int) -> Layout:
    """The ``record`` output of :func:`~.law.build_update`."""
    sizes = dict(
        eps=m, s=n, x=m, dx=m, psi=r, saturated=1, rate_limited=1, sensor_fault=1, projected=1
    )
    return Layout([(k, sizes[k]) for k in UPDATE_OUTPUTS])


def pack_state(controller: Any, regression: bool) -> np.ndarray:
    """The state of a controller's last tick, as :func:`state_layout` lays it out.

    Before the first tick of a trial (the filters empty) the filter entries
    are zeros: the first tick, with nothing to propagate, leaves them so.

    Args:
        controller: An :class:`~ilc_pin.control.controller.AdaptiveImpedanceController`
            (its attributes are read, never written).
        regression: With the regression filters (before excitation).
    """
    c = controller
    values = dict(
        x_a=c.x_a, x_a_input=c.x_a_input, psi=c.psi, psi_rate=c.psi_rate, tau=c.tau_held,
        command=c.tau, last_force=c.last_force, q_last=c.q_last, dq_last=c.dq_last,
    )  # fmt: skip
    if regression:
        values.update(c.learning.filter_values())
    return state_layout(c.n, c.m, c.r, regression).pack(values)


def pack_parameters(controller: Any) -> np.ndarray:
    """A controller's constants for one run, as :func:`parameter_layout` lays them out.

    Args:
        controller: An :class:`~ilc_pin.control.controller.AdaptiveImpedanceController`
            (read, never written).
    """
    c = controller
    omega, V, V_inv = c.impedance.filter_factors()
    left, right, lam, b = c.learning.implicit_factors(c.gains.K2 * c.adaptation)
    values = dict(
        origin=c.origin, q_rest=c.q_rest, gains=c.gain_vector, omega=omega, omega_V=V,
        omega_V_inv=V_inv, implicit_left=left, implicit_right=right, implicit_lambda=lam,
        implicit_b=b, psi0=c.bound.center, metric=c.bound.metric, radius=c.bound.radius,
        effort=c.effort_limit, rate_limit=c.rate_limit, psi_gravity=c.psi_gravity,
        adaptation=c.adaptation, G_prime=c.impedance.G_prime, F_prime=c.impedance.F_prime,
        dt=c.dt, alpha=c.gains.alpha, t0=c.learning.t0, Y_p0=c.learning.Y_p0,
    )  # fmt: skip
    return parameter_layout(c.n, c.m, c.r).pack(values)
