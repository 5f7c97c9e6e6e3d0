"""The controller's readable state: the last tick's, from its compiled run while one is on.

During a run of ``controller.step`` the state lives in the compiled run's
buffers and nothing is copied per tick; these properties read it when asked.
Otherwise they give what the reference tick (``controller.tick``) left.
"""

from __future__ import annotations

import numpy as np

from .realtime import CompiledRun


class ReadableState:
    """The readable attributes of the :class:`~.controller.AdaptiveImpedanceController`."""

    _run: CompiledRun | None
    _record_slices: dict[str, slice]
    _psi: np.ndarray
    _eps: np.ndarray
    _s: np.ndarray
    _x: np.ndarray
    _xdot: np.ndarray
    _tau: np.ndarray
    _tau_held: np.ndarray
    _saturated: bool
    _rate_limited: bool
    _sensor_fault: bool
    _t: float

    def _from_run(self, name: str) -> np.ndarray | None:
        run = self._run
        if run is None or not run.ticked:
            return None
        return run.record[self._record_slices[name]].copy()

    @property
    def psi(self) -> np.ndarray:
        """Base-parameter estimate Ψ̂_b, shape (r,)."""
        value = self._from_run("psi")
        return self._psi if value is None else value

    @psi.setter
    def psi(self, value: np.ndarray) -> None:
        self._psi = value

    @property
    def eps(self) -> np.ndarray:
        """Impedance error ε of the last tick, (m,)."""
        value = self._from_run("eps")
        return self._eps if value is None else value

    @property
    def s(self) -> np.ndarray:
        """Joint sliding variable ``s = q̇ − q̇_r`` of the last tick, (n,)."""
        value = self._from_run("s")
        return self._s if value is None else value

    @property
    def x(self) -> np.ndarray:
        """Task position of the last tick [m], (m,)."""
        value = self._from_run("x")
        return self._x if value is None else value

    @property
    def xdot(self) -> np.ndarray:
        """Task velocity of the last tick [m/s], (m,)."""
        value = self._from_run("dx")
        return self._xdot if value is None else value

    @property
    def tau(self) -> np.ndarray:
        """The last torque returned [N·m], (n,)."""
        run = self._run
        return run.tau.copy() if run is not None and run.ticked else self._tau

    @property
    def tau_held(self) -> np.ndarray:
        """The joint torque held until the next tick [N·m], (n,): ``tau``, + ``g(q)`` (robot)."""
        run = self._run
        if run is not None and run.ticked:
            return run.state[run.slices["tau"]].copy()
        return self._tau_held

    def _flag(self, name: str, value: bool) -> bool:
        run = self._run
        return bool(run.record[self._record_slices[name]][0]) if run and run.ticked else value

    @property
    def saturated(self) -> bool:
        """Whether the last torque hit an effort limit."""
        return self._flag("saturated", self._saturated)

    @property
    def rate_limited(self) -> bool:
        """Whether the torque-rate limit held the last torque back."""
        return self._flag("rate_limited", self._rate_limited)

    @property
    def sensor_fault(self) -> bool:
        """Whether the last force sample was not finite (the last finite one was used)."""
        return self._flag("sensor_fault", self._sensor_fault)

    @property
    def t(self) -> float:
        """Time of the last tick [s]."""
        run = self._run
        return run.t_last if run is not None and run.ticked else self._t
