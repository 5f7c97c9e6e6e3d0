"""What a trial says beyond its V: how far the arm was from its target impedance, and why.

* **The start burst.** A trial that starts inside a force field (the paper's
  Scenario 1 starts 0.27 m from the centre of a 0.3 m field) feels a force
  at t = 0 that no reference can change, and it is the trial's largest
  force. The burst is the first stretch of the trial until ``|f_ext|`` has
  fallen and then rises again, or has vanished (the arm left the field);
  the peak force after it is the one learning can lower.
* **The impedance residual** ``M_D ẍ + C_D ẋ + G_D (x − x_r) − f_ext``: zero
  when the arm obeys its target impedance (eq. 6) exactly, in N. It equals
  ``M_D (ε̇ + Ω ε)`` (eq. 19), which the tests use as a second way to compute it.
* **The estimate error** ``‖Ψ̂_b − Ψ_b‖ / ‖Ψ_b‖`` at the end of the trial,
  where the true base parameters are known (a simulation).
"""

from __future__ import annotations

import numpy as np

from ..control.impedance import TargetImpedance
from .rollout import Rollout

BURST_TOLERANCE = 1e-3
"""A rise of ``|f_ext|`` by less than this fraction of ``|f(0)|`` still belongs to the burst."""


def start_burst_end(force: np.ndarray) -> int:
    """The index of the first sample after the start burst of ``|f_ext|`` (K,).

    From rest the force may first rise for a few samples; from its first
    fall on, the burst lasts while ``|f|`` keeps within
    :data:`BURST_TOLERANCE` × ``|f(0)|`` of its running minimum and above
    that tolerance: it ends where the force rises again or has vanished. A
    trial that starts without force has no burst (0); one whose force never
    falls is all burst.
    """
    if len(force) == 0 or not force[0] > 0.0:
        return 0
    tolerance = BURST_TOLERANCE * force[0]
    falling = np.diff(force) < 0.0
    if not falling.any():
        return len(force)
    peak = int(np.argmax(falling))
    after = force[peak:]
    over = (after > np.minimum.accumulate(after) + tolerance) | (after <= tolerance)
    return peak + int(np.argmax(over)) if over.any() else len(force)


def impedance_residual(rollout: Rollout, impedance: TargetImpedance) -> np.ndarray:
    """``M_D ẍ + C_D ẋ + G_D (x − x_r) − f_ext`` at every sample [N], (K, m).

    ``ẍ`` is the second-order central difference of the recorded ``ẋ``
    (one-sided at the ends), so a sample where the torque saturates, or a
    contact begins, shows as the jump it is.
    """
    xddot = np.gradient(rollout.xdot, rollout.t, axis=0)
    return (
        xddot @ impedance.M_D.T
        + rollout.xdot @ impedance.C_D.T
        + (rollout.x - rollout.x_r) @ impedance.G_D.T
        - rollout.f_ext
    )


def trial_metrics(
    rollout: Rollout, impedance: TargetImpedance, psi_true: np.ndarray | None = None
) -> dict[str, float | int | None]:
    """The numbers a results table shows for one trial (JSON-ready).

    Args:
        rollout: The trial.
        impedance: Its target impedance.
        psi_true: The true base parameters Ψ_b, or None where they are not
            known (an ideal-plant trial, or a real arm).

    Returns:
        ``start_force`` (the largest ``|f_ext|`` of the start burst [N]),
        ``peak_force`` (after it [N]), ``impedance_rms`` (RMS of the impedance
        residual's norm [N]), ``impedance_peak`` [N], ``saturated_samples``,
        and ``estimate_error`` (``‖Ψ̂_b − Ψ_b‖/‖Ψ_b‖`` at the end, or None).
    """
    force = np.linalg.norm(rollout.f_ext, axis=1)
    burst = start_burst_end(force)
    residual = np.linalg.norm(impedance_residual(rollout, impedance), axis=1)
    estimate_error = None
    if psi_true is not None and rollout.psi.shape[1] == len(psi_true) and len(rollout.psi):
        estimate_error = float(
            np.linalg.norm(rollout.psi[-1] - psi_true) / np.linalg.norm(psi_true)
        )
    return {
        "start_force": float(force[:burst].max(initial=0.0)),
        "peak_force": float(force[burst:].max(initial=0.0)),
        "impedance_rms": float(np.sqrt(np.mean(residual**2))) if len(residual) else 0.0,
        "impedance_peak": float(residual.max(initial=0.0)),
        "saturated_samples": int(rollout.saturated.sum()),
        "estimate_error": estimate_error,
    }
