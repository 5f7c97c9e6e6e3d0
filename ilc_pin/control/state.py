"""What the controller carries from one trial to the next, as one typed record.

A trial changes the controller's estimate Ψ̂ and may freeze the excitation
data ``Q_e, r_e`` at ``T_e``; a trial that does not count must undo both,
trials run in other processes must start from the same values, and a
resumed run must take them from the saved trials. All of them go through
:class:`ControllerState`:
:meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.export_state`
makes one and
:meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.load_state`
takes one back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .excitation import Excitation, ExcitationWindow


@dataclass(frozen=True)
class ControllerState:
    """The controller's learning state at one time.

    Attributes:
        psi: Base-parameter estimate Ψ̂_b, shape (r,).
        excitation: The frozen ``T_e, Q_e, r_e`` (eq. 31–35), or None before
            excitation was reached.
        window: The sliding window of eq. (33) at ``time``, or None for an
            empty one (a trial starts with an empty window).
        time: Controller time [s] of the record.
    """

    psi: np.ndarray
    excitation: Excitation | None = None
    window: ExcitationWindow | None = None
    time: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "psi", np.array(self.psi, dtype=float))
        if self.window is not None:
            object.__setattr__(self, "window", self.window.copy())

    @classmethod
    def at_trial_end(
        cls, psi: np.ndarray, T_e: float, Q_e: np.ndarray, r_e: np.ndarray, time: float
    ) -> ControllerState:
        """The state a trial left, from what its record keeps (the estimate and excitation data).

        Args:
            psi: The last estimate, shape (r,).
            T_e: Excitation time [s], NaN if the trial had none.
            Q_e: Frozen ``Q_e``, shape (r, r), or empty.
            r_e: Frozen ``r_e``, shape (r,), or empty.
            time: The trial's last sample time [s].
        """
        excitation = Excitation(float(T_e), np.array(Q_e), np.array(r_e)) if Q_e.size else None
        return cls(psi, excitation, None, float(time))
