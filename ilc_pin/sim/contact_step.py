"""Can the plant's RK4 step integrate a contact? The step-size check of the simulated plants.

The plant's own integrator has a limit too. A contact of stiffness ``k`` and
damping ``c`` on an apparent mass ``m`` is the mode ``m ẍ + c ẋ + k x = 0``,
whose roots ``λ`` of ``m λ² + c λ + k = 0`` have modulus ``ω``
(:func:`contact_mode`: ``√(k/m)`` when underdamped, ``(c + √(c² − 4mk))/2m``
when not). The classical RK4 step ``h`` is stable for ``|λ| h`` up to about
:data:`RK4_LIMIT` (2.79 on the negative real axis, 2.83 on the imaginary
one); :func:`check_rk4_step` refuses ``ω h`` beyond :data:`RK4_SAFE` of it.
Outside that region a trial is still ``ok`` (a field the state is thrown out
of stops pushing), but its V depends on the step size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UnstableGains

RK4_LIMIT = 2.785
"""``|λ| h`` up to which RK4 is stable in every direction of the left half plane it is asked for.

The boundary of RK4's stability region crosses the negative real axis at
2.785 and the imaginary axis at 2√2 ≈ 2.83; the smaller is the limit.
"""
RK4_SAFE = 0.25
"""The fraction of :data:`RK4_LIMIT` a contact mode may use: ``ω h ≤ 0.70``.

A safety factor of 4 covers what the estimate of ``ω`` leaves out (the
apparent mass changes along the path; fields are not linear springs), and
at ``ω h = 0.7`` an undamped contact keeps its amplitude to 0.08 % per step
(``|R(iωh)|``, < 1 % per period), where at half the limit it would lose 4 %
per step: stable, but a different contact.
"""


def contact_mode(mass: float, damping: float, stiffness: float) -> float:
    """``ω``: the largest ``|λ|`` of ``mass λ² + damping λ + stiffness = 0`` [rad/s].

    Args:
        mass: Apparent mass ``m`` [kg], > 0.
        damping: ``c`` [N·s/m], >= 0.
        stiffness: ``k`` [N/m], >= 0.
    """
    discriminant = damping**2 - 4.0 * mass * stiffness
    if discriminant < 0:  # underdamped: complex roots of modulus √(k/m)
        return float(np.sqrt(stiffness / mass))
    return float((damping + np.sqrt(discriminant)) / (2.0 * mass))


@dataclass(frozen=True)
class ContactStep:
    """A contact mode against the plant's RK4 step (see :func:`check_rk4_step`).

    Attributes:
        omega: ``ω`` of the mode [rad/s] (:func:`contact_mode`).
        h: The RK4 step [s].
        substeps: RK4 steps per period now.
        needed: Substeps per period that would bring ``ω h`` within
            ``RK4_SAFE · RK4_LIMIT``.
        stiffness_limit: The environment stiffness [N/m] that the current
            step would carry (when the damping alone does not exceed it).
    """

    omega: float
    h: float
    substeps: int
    needed: int
    stiffness_limit: float

    @property
    def omega_h(self) -> float:
        """``ω h``."""
        return self.omega * self.h


def check_rk4_step(
    what: str,
    mass: float,
    damping: float,
    stiffness: float,
    environment_stiffness: float,
    period: float,
    substeps: int,
    fix: str,
) -> ContactStep:
    """Refuse a contact mode that the plant's RK4 step cannot integrate.

    Args:
        what: The plant and its mass, for the message (``"the ideal plant
            (M_D = 0.1 kg)"``).
        mass: The smallest apparent mass the contact acts on [kg].
        damping: The damping of the mode [N·s/m] (environment, and the
            target's on the ideal plant).
        stiffness: The stiffness of the mode [N/m] (environment, and the
            target's on the ideal plant).
        environment_stiffness: The environment's share of ``stiffness`` [N/m].
        period: The sample or control period the substeps divide [s].
        substeps: RK4 steps per period.
        fix: How to raise the substeps, e.g. ``"[learning] substeps"``.

    Returns:
        The mode, when ``ω h ≤ RK4_SAFE · RK4_LIMIT``.

    Raises:
        UnstableGains: One line with the stiffness, ``ω h``, the RK4 limit,
            the substeps that would hold and the stiffness that would.
    """
    h = period / substeps
    safe = RK4_SAFE * RK4_LIMIT
    omega = contact_mode(mass, damping, stiffness)
    needed = int(np.ceil(omega * period / safe))
    own = stiffness - environment_stiffness
    limit = max(mass * (safe / h) ** 2 - own, 0.0) if damping / mass < safe / h else 0.0
    step = ContactStep(omega, h, substeps, max(needed, 1), limit)
    if omega * h <= safe:
        return step
    lower = (
        f"or lower the stiffness to ≤ {limit:.3g} N/m"
        if limit > 0
        else "or lower the damping: the damping alone is too fast for this step"
    )
    raise UnstableGains(
        f"environment stiffness = {environment_stiffness:.4g} N/m on {what} makes a contact "
        f"mode of ω = {omega:.3g} rad/s (damping {damping:.3g} N·s/m): ω·h = {omega * h:.3g} "
        f"with h = {period * 1e3:.4g} ms / {substeps} substeps, beyond what RK4 integrates "
        f"(stable up to ω·h ≈ {RK4_LIMIT:.1f}; ilc-pin asks ≤ {safe:.2f}): raise {fix} to "
        f"≥ {needed}, {lower}"
    )
