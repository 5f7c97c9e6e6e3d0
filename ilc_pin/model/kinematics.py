"""The task coordinates of an arm's end-effector frame, as methods (Pinocchio numerics).

:class:`TaskKinematics` is the part of :class:`~ilc_pin.model.arm.Arm` that
maps joints to the task space (:mod:`ilc_pin.model.task`), its orientation
chart with it.
"""

from __future__ import annotations

import copy
from typing import Any, TypeVar

import numpy as np
import pinocchio as pin

from ..arrays import checked_vector, show
from ..errors import InputError
from . import task

T = TypeVar("T", bound="TaskKinematics")


class TaskKinematics:
    """The task-space kinematics of :class:`~ilc_pin.model.arm.Arm`, which derives from it.

    It reads the arm's ``model``, ``data`` (whose kinematics it overwrites),
    ``ee_frame_id``, ``task``, ``orientation_centre``, ``nv`` and ``name``.
    """

    model: pin.Model
    data: pin.Data
    ee_frame_id: int
    task: str
    orientation_centre: np.ndarray
    name: str

    @property
    def nv(self) -> int:
        """Number of joints (= nq)."""
        return int(self.model.nv)

    def with_orientation_centre(self: T, rotation: np.ndarray) -> T:
        """A copy of this arm whose ``"pose"`` orientation is ``log₃(R R_cᵀ)``, ``R_c = rotation``.

        Args:
            rotation: The chart's centre ``R_c``, a rotation matrix, shape (3, 3):
                an orientation near all those a trial reaches (see :mod:`.task`).

        Raises:
            InputError: Not a 3 × 3 rotation matrix.
        """
        R = np.asarray(rotation, dtype=float) if isinstance(rotation, np.ndarray) else None
        if (
            R is None
            or R.shape != (3, 3)
            or not np.all(np.isfinite(R))
            or not np.allclose(R.T @ R, np.eye(3), atol=1e-9)
            or np.linalg.det(R) < 0
        ):
            raise InputError(
                f"the orientation centre must be a 3 × 3 rotation matrix; got {show(rotation)}"
            )
        other = copy.copy(self)
        other.data = other.model.createData()
        other.orientation_centre = pin.exp3(pin.log3(R))  # orthonormal to the last bit
        return other

    def frame_placement(self, q: np.ndarray) -> pin.SE3:
        """World placement of the end-effector frame at ``q``."""
        pin.forwardKinematics(self.model, self.data, joint_vector(self, q))
        return pin.updateFramePlacement(self.model, self.data, self.ee_frame_id).copy()

    def task_position(self, q: np.ndarray) -> np.ndarray:
        """Task coordinates ``x = φ(q)``, shape (m,) [m] (and [rad] for orientation)."""
        return task.coordinates(self.task, self.frame_placement(q), self.orientation_centre)

    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Task Jacobian ``J = ∂φ/∂q``, shape (m, n); see :func:`ilc_pin.model.task.jacobian`."""
        q = joint_vector(self, q)
        return task.jacobian(
            self.model, self.data, self.ee_frame_id, self.task, q, self.orientation_centre
        )

    def task_position_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x, J)`` at ``q`` from one forward-kinematics pass."""
        J = self.task_jacobian(q)  # leaves the frame placement in self.data
        placement = self.data.oMf[self.ee_frame_id]
        return task.coordinates(self.task, placement, self.orientation_centre), J

    def task_jacobian_dot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``J̇(q, q̇)``, shape (m, n); see :func:`ilc_pin.model.task.jacobian_dot`."""
        q, v = joint_vector(self, q), joint_vector(self, v, "v")
        return task.jacobian_dot(
            self.model, self.data, self.ee_frame_id, self.task, q, v, self.orientation_centre
        )

    def task_velocity(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Task velocity ``ẋ = J q̇``, shape (m,)."""
        return self.task_jacobian(q) @ joint_vector(self, v, "v")


def joint_vector(arm: TaskKinematics, value: Any, name: str = "q") -> np.ndarray:
    """``value`` as one joint vector (n,) of floats; NaN passes (it gives NaN, not a crash).

    Raises:
        InputError: Another shape, or not numbers (Pinocchio's own error is
            a multi-line C++ signature).
    """
    if type(value) is np.ndarray and value.shape == (arm.nv,) and value.dtype == np.float64:
        return value
    return checked_vector(value, arm.nv, f"{name} of {arm.name!r}", finite=False)
