"""Inertial parameters: 10 per body in Pinocchio's order, their physical consistency, estimates.

Pinocchio's order per body is ``m, m·c_x, m·c_y, m·c_z, I_xx, I_xy, I_yy,
I_xz, I_yz, I_zz``, with the inertia about the joint frame origin, in the
joint frame [kg], [kg·m], [kg·m²].
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..arrays import floats
from ..errors import ParameterError


def inertial_parameters(model: pin.Model) -> np.ndarray:
    """The inertial parameters π of every moving body, shape (10 · n_bodies,)."""
    return np.concatenate(
        [model.inertias[j].toDynamicParameters() for j in range(1, model.njoints)]
    )


def with_parameters(model: pin.Model, pi: np.ndarray) -> pin.Model:
    """A copy of ``model`` whose bodies carry the parameters ``pi`` (each checked physical).

    Raises:
        ParameterError: Wrong shape, or a body that is not physical (see :func:`check_physical`).
    """
    n_bodies = model.njoints - 1
    pi = floats(pi, f"expected {10 * n_bodies} inertial parameters (numbers)", ParameterError)
    if pi.shape != (10 * n_bodies,):
        raise ParameterError(
            f"expected {10 * n_bodies} inertial parameters (10 per body, "
            f"{n_bodies} bodies), got shape {pi.shape}"
        )
    out = model.copy()
    for j in range(1, model.njoints):
        block = pi[10 * (j - 1) : 10 * j]
        check_physical(block, f"body {model.names[j]!r}")
        out.inertias[j] = pin.Inertia.FromDynamicParameters(block)
    return out


def scaled_parameters(
    pi: np.ndarray, scale: float = 1.0, spread: float = 0.0, seed: int | None = None
) -> np.ndarray:
    """A perturbed, physically consistent guess of π, for a controller to start from.

    Each body's whole parameter block is multiplied by
    ``scale · (1 + spread · u)`` with ``u`` uniform in [−1, 1]; scaling a
    body's mass, first moment and inertia together keeps it physical.

    Args:
        pi: The true parameters, shape (10 · n_bodies,).
        scale: Common factor, e.g. 0.5 for "half the true parameters".
        spread: Relative random spread per body, in [0, 1).
        seed: Seed of the random spread.

    Returns:
        The estimate π̂, shape (10 · n_bodies,).
    """
    numbers_given = all(
        isinstance(v, (int, float, np.number)) and not isinstance(v, bool) for v in (scale, spread)
    )
    if not numbers_given or not scale > 0 or not 0 <= spread < 1:
        raise ParameterError(
            f"need scale > 0 and 0 <= spread < 1, got scale={scale}, spread={spread}"
        )
    rng = np.random.default_rng(seed)
    factors = scale * (1.0 + spread * rng.uniform(-1.0, 1.0, len(pi) // 10))
    return np.asarray(pi, dtype=float) * np.repeat(factors, 10)


def check_physical(block: np.ndarray, body: str, strict: bool = True) -> None:
    """Raise :class:`~.ParameterError` if a body's 10 parameters are not physical.

    Physical means a positive mass (or none at all, as URDFs give for
    pure-rotor links) and an inertia about the centre of mass that is
    positive semi-definite and satisfies the triangle inequalities (each
    principal moment at most the sum of the other two).

    Args:
        block: The body's 10 parameters, Pinocchio's order.
        body: How to name it in the message, e.g. ``"body 'link3'"``.
        strict: Tolerances of round-off (1e-12); else of a URDF's printed
            digits (1e-6 relative), which real files need.
    """
    m = block[0]
    if not np.all(np.isfinite(block)):
        raise ParameterError(f"{body}: parameters are not finite: {block}")
    if m < 0 or (m == 0 and np.any(block[1:4] != 0)):
        raise ParameterError(
            f"{body}: mass must be positive (or 0 with no first moment), got {m:g} kg"
        )
    Ixx, Ixy, Iyy, Ixz, Iyz, Izz = block[4:]
    I_o = np.array([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]])
    I_c = I_o
    if m > 0:  # parallel-axis theorem back to the centre of mass
        S = pin.skew(block[1:4] / m)
        I_c = I_o + m * S @ S
    eig = np.linalg.eigvalsh(I_c)
    tol = (1e-12 if strict else 1e-6) * max(1e-12 if not strict else 1.0, abs(eig).max())
    if eig[0] <= -tol or 2 * eig.max() > eig.sum() + tol:
        raise ParameterError(
            f"{body}: inertia about the centre of mass has principal moments "
            f"{np.array2string(eig, precision=4)} kg·m²; they must be >= 0 and each at most "
            "the sum of the other two (the triangle inequality)"
        )
