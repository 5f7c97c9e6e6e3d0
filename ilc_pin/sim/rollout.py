"""The record of one trial, saved and loaded as one ``.npz`` file.

Everything a trial produced, sampled at the control rate, with the trial's
status: ``ok`` trials count for learning; ``failed`` ones stopped early;
``degraded`` ones ran to the end but cannot be trusted (see
:mod:`ilc_pin.sim.checks`).
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_path, checked_path, npz_bytes, open_regular
from ..control.excitation import Excitation
from ..control.state import ControllerState
from ..cost import Cost, CostParts
from ..errors import IlcPinError

Trajectory = Callable[[float], np.ndarray]
"""A task-space trajectory, time [s] → position, shape (m,)."""

MAX_ROLLOUT_BYTES = 4 * 2**30
"""Most bytes of arrays a trial file may hold (the longest trial, 10⁷ samples, takes 2.4 GB)."""


@dataclass
class Rollout:
    """Everything one trial produced, sampled at the control rate.

    Arrays have ``K`` rows (samples). Joint-space arrays of an ideal-plant
    trial have zero columns.

    Attributes:
        t: Sample times [s], (K,).
        x, xdot: Task position [m] and velocity [m/s], (K, m).
        x_r: Reference of the target impedance, (K, m).
        x_t: Task trajectory to track (zeros if none was given), (K, m).
        f_ext: True interaction force [N], (K, m).
        f_measured: Force the controller saw [N], (K, m).
        q, dq: Joint positions and velocities, (K, n).
        tau: Joint torques applied (after saturation) [N·m], (K, n).
        eps: Impedance error ε, (K, m).
        s: Sliding variable ``s = q̇ − q̇_r`` of the controller, (K, n).
        psi: Base-parameter estimate Ψ̂_b, (K, r).
        saturated: Whether the torque hit an effort limit, (K,).
        sensor_fault: Whether the force sensor gave a faulty sample (not finite, or of 1e6 N or
            more), (K,).
        lyapunov: ``[½ sᵀ M s, ½ Ψ̃ᵀ Γ Ψ̃]`` with the true M and Ψ, (K, 2),
            NaN unless the trial recorded it (see :mod:`ilc_pin.sim.lyapunov`).
        Q_e, r_e: The controller's frozen excitation data at the end, (r, r)
            and (r,), or empty before excitation.
        plant: ``"arm"`` or ``"ideal"``.
        status: ``"ok"``; ``"failed"`` (it stopped early); or ``"degraded"``
            (it ran to its end, but the force sensor gave faulty samples
            or the estimate hit its bound). Only ``"ok"`` trials count for
            learning.
        reason: Why a trial failed or is degraded.
        T_e: Excitation time [s] (in the trial that reached it), or NaN.
        meta: JSON-serialisable metadata.
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    x_r: np.ndarray
    x_t: np.ndarray
    f_ext: np.ndarray
    f_measured: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    eps: np.ndarray
    psi: np.ndarray
    saturated: np.ndarray
    lyapunov: np.ndarray
    sensor_fault: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    s: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    Q_e: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    r_e: np.ndarray = field(default_factory=lambda: np.zeros(0))
    plant: str = "arm"
    status: str = "ok"
    reason: str = ""
    T_e: float = float("nan")
    meta: dict = field(default_factory=dict)

    _SCALARS = ("plant", "status", "reason", "T_e", "meta")
    ARRAYS = ("x", "xdot", "x_r", "f_ext", "f_measured", "q", "dq", "tau", "eps", "s", "psi")
    """The per-sample arrays an engine records (beside ``t``, ``x_t`` and the flags)."""

    @property
    def failed(self) -> bool:
        """True if the trial does not count (it stopped early or is degraded)."""
        return self.status != "ok"

    def cost(self, cost: Cost) -> CostParts:
        """``V`` of this trial (eq. 7) and its parts."""
        return cost.evaluate(self.t, self.x, self.x_t, self.f_ext)

    def rms_distance(self) -> float:
        """RMS over the trial of the distance ``|x − x_t|`` from the task [m]."""
        return float(np.sqrt(np.mean(np.sum((self.x - self.x_t) ** 2, axis=1))))

    def final_state(self) -> ControllerState:
        """The controller's learning state this trial left (its last estimate and excitation)."""
        return ControllerState.at_trial_end(self.psi[-1], self.T_e, self.Q_e, self.r_e, self.t[-1])

    def save(self, path: str | Path) -> Path:
        """Write the rollout to an ``.npz`` file; returns its path.

        Not compressed: the samples are floats that deflate by a third only,
        at 30 ms a trial, longer than the trial itself (0.7 ms stored).
        """
        path = Path(path)
        arrays = {
            f.name: getattr(self, f.name) for f in fields(self) if f.name not in self._SCALARS
        }
        header = {k: getattr(self, k) for k in self._SCALARS}
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, header=np.array(json.dumps(header)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Rollout:
        """Read a rollout written by :meth:`save` (at most :data:`MAX_ROLLOUT_BYTES` of arrays).

        A pipe or a device in its place is refused, not waited on.
        """
        path = checked_path(path, "a rollout file")
        try:
            with open_regular(path) as (f, _):
                size = npz_bytes(f)
                if size > MAX_ROLLOUT_BYTES:
                    raise IlcPinError(
                        f"{path} holds {size / 2**30:.1f} GiB of arrays, more than the "
                        f"{MAX_ROLLOUT_BYTES // 2**30} GiB of the longest trial ilc-pin runs; it "
                        "is no trial of a run: rerun the trial"
                    )
                f.seek(0)
                with np.load(f, allow_pickle=False) as data:
                    header = json.loads(str(data["header"]))
                    arrays = {k: data[k] for k in data.files if k != "header"}
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise IlcPinError(f"{path}: not a rollout file written by Rollout.save ({e})") from e
        try:
            return cls(**arrays, **header)
        except TypeError as e:
            raise IlcPinError(
                f"{path}: a rollout of another ilc-pin version ({e}); rerun the trial"
            ) from e


def excitation_fields(excitation: Excitation | None) -> dict[str, Any]:
    """A rollout's ``Q_e``, ``r_e`` and ``T_e`` from the controller's excitation data (or none)."""
    if excitation is None:
        return dict(Q_e=np.zeros((0, 0)), r_e=np.zeros(0), T_e=float("nan"))
    return dict(Q_e=excitation.Q_e, r_e=excitation.r_e, T_e=excitation.T_e)
