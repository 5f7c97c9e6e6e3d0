"""A force/torque sensor's wrench, in any frame of the arm, as the task force the controller takes.

A wrench ``w = (f, m)`` (N, N·m) given in a frame ``s`` (a URDF link, joint
or fixed frame) is a spatial force: ``f`` is the force and ``m`` the moment
about the origin ``p_s`` of ``s``, in the axes of ``s`` (``reference="local"``,
what a sensor mounted there reports) or in world axes (``"world"``,
Pinocchio's ``LOCAL_WORLD_ALIGNED``). With ``(R_s, p_s)`` and ``(R_e, p_e)``
the world placements of ``s`` and of the end-effector frame ``e`` at ``q``,
the same wrench at ``e``'s origin, in world axes, is

* ``f_o = R_s f`` and ``m_o = R_s m + (p_s − p_e) × f_o`` (``"local"``);
* ``f_o = f`` and ``m_o = m + (p_s − p_e) × f_o`` (``"world"``),

and the task force is :func:`ilc_pin.model.task.force` of ``(f_o, m_o)``:
``f_o`` (its world x, y for ``"xy"``), and for ``"pose"`` also the moment
conjugate to the rates of ``log₃(R')``, ``Jexp₃(log₃ R')ᵀ R'ᵀ m_o`` with
``R' = R_e R_cᵀ`` in the arm's orientation chart (``R_c`` its
``orientation_centre``). It is
the force whose power ``fᵀ ẋ`` (``ẋ = J q̇``, ``J = ∂φ/∂q`` of the task
coordinates ``x = φ(q)``) is the wrench's on the end effector, as far as
``x`` sees it: for ``"xyz"`` the moment about ``p_e`` does work the task
cannot see and is dropped, for ``"xy"`` also ``f_o``'s world z.

The wrench is taken as acting on the end-effector's body:

* on a frame of that body (a UR's ``wrist_3_link`` for ``tool0``, a Panda's
  ``panda_link8`` for ``panda_hand``) the map is a change of point and axes:
  ``fᵀ ẋ = wᵀ V_s`` with ``V_s`` the sensor frame's twist in its own frame,
  and for ``"pose"`` ``Jᵀ f = J_sᵀ w``, the joint torques of the wrench
  (``J_s`` the sensor frame's Jacobian in its own frame); for ``"xy"`` and
  ``"xyz"`` that holds for a wrench with no moment about ``p_e`` (and, for
  ``"xy"``, no world z force), the part the task sees;
* on an earlier link (a sensor before the wrist) the sensor measures the
  wrench passed on to it by the links after it: the environment's on the end
  effector when those links hold still or their weight is tared out, as a
  sensor's bias usually is. Moved to ``p_e`` by the placements at ``q``, it
  loads every joint up to the end effector; ``J_sᵀ w`` would leave out the
  joints between the sensor and the end effector.

Sign: the wrench is the one the **environment exerts on the arm**. A sensor
reporting the arm's wrench on what it touches (MuJoCo's ``force`` and
``torque`` sensors, see :mod:`ilc_pin.sim.mujoco_engine`) gives ``−w``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from ..arrays import checked_vector, show
from ..errors import InputError
from . import task
from .frames import frame_index
from .structure import TASK_DIMENSIONS

REFERENCES = ("local", "world")
"""The axes a wrench may be given in: its frame's own, or the world's."""


class WrenchSensing:
    """The sensor-wrench conversion of :class:`~ilc_pin.model.arm.Arm`, which derives from it.

    It reads the arm's ``model``, ``data`` (whose kinematics it overwrites),
    ``ee_frame_id``, ``task``, ``orientation_centre`` and ``name``.
    """

    model: pin.Model
    data: pin.Data
    ee_frame_id: int
    task: str
    orientation_centre: np.ndarray
    name: str

    def wrench_to_task(
        self, q: np.ndarray, wrench: np.ndarray, frame: str, reference: str = "local"
    ) -> np.ndarray:
        """The task force of a wrench measured in ``frame`` at ``q`` (see the module docstring).

        This is the ``f_ext`` that the controller's ``step`` and ``tick`` take
        (:class:`~ilc_pin.control.controller.AdaptiveImpedanceController`):
        the force the environment exerts on the end effector in the task's
        coordinates, whose joint torque is ``Jᵀ f_ext`` (the plant is
        ``M q̈ + C q̇ + G = τ + Jᵀ f_ext``). Its components are along the world
        axes whatever the task origin (the origin shifts ``x``, not the axes):
        ``(f_x, f_y)`` [N] for ``"xy"``, ``(f_x, f_y, f_z)`` [N] for ``"xyz"``,
        and for ``"pose"`` those three followed by the moment conjugate to the
        rates of ``log₃(R')``, ``Jexp₃(log₃ R')ᵀ R'ᵀ m`` [N·m] with
        ``R' = R R_cᵀ`` (``R_c`` the arm's ``orientation_centre``) and ``m`` the
        moment about the end-effector frame's origin in world axes (``m`` at
        ``R' = I``). One forward-kinematics pass by Pinocchio, no CasADi:
        11–23 µs a call on a Panda or a UR5 for a link's frame (35 µs for a
        joint's, looked up by :func:`~ilc_pin.model.frames.frame_index`), on a
        busy two-core machine.

        Args:
            q: Joint positions, shape (n,) [rad] or [m].
            wrench: ``[f_x, f_y, f_z, m_x, m_y, m_z]`` [N, N·m], shape (6,):
                the wrench the environment exerts on the arm, its moment
                about the origin of ``frame``, in ``frame``'s axes (or the
                world's, see ``reference``). A reading that is not finite
                gives a task force of NaN, which the controller takes as a
                sensor fault (it holds the last force).
            frame: The URDF frame the wrench is expressed in (a link's first,
                when a joint shares its name; see :attr:`~ilc_pin.model.arm.Arm.frame_names`).
            reference: ``"local"``: the wrench is in ``frame``'s own axes, as a
                sensor reports it; ``"world"``: in world axes, its moment
                still about ``frame``'s origin.

        Returns:
            The task force ``f``, shape (m,) [N] (and [N·m] for ``"pose"``).

        Raises:
            InputError: ``q`` not (n,), ``wrench`` not 6 numbers, ``frame`` not
                a str, or ``reference`` neither ``"local"`` nor ``"world"``.
            FrameNotFound: No frame ``frame``, with the valid ones.
        """
        q, w, sensor = self._wrench_inputs(q, wrench, frame, reference)
        if not np.isfinite(w).all():
            return np.full(TASK_DIMENSIONS[self.task], np.nan)
        pin.forwardKinematics(self.model, self.data, q)
        oMs = pin.updateFramePlacement(self.model, self.data, sensor)
        oMe = pin.updateFramePlacement(self.model, self.data, self.ee_frame_id)
        linear, angular = w[:3], w[3:]
        if reference == "local":
            linear, angular = oMs.rotation @ linear, oMs.rotation @ angular
        angular = angular + pin.skew(oMs.translation - oMe.translation) @ linear  # np.cross: 30 µs
        return task.force(self.task, oMe.rotation, linear, angular, self.orientation_centre)

    def _wrench_inputs(
        self, q: Any, wrench: Any, frame: Any, reference: Any
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """``(q, wrench, frame index)`` once checked (see :meth:`wrench_to_task`)."""
        if not (isinstance(reference, str) and reference in REFERENCES):
            raise InputError(
                f"reference must be 'local' (the frame's axes) or 'world'; got {show(reference)}"
            )
        if not isinstance(frame, str):
            raise InputError(f"frame must be a frame name (str); got {show(frame)}")
        n = int(self.model.nv)
        if not (type(q) is np.ndarray and q.shape == (n,) and q.dtype == np.float64):
            q = checked_vector(q, n, f"q of {self.name!r}", finite=False)
        w = checked_vector(
            wrench, 6, "wrench [f_x, f_y, f_z, m_x, m_y, m_z] [N, N·m]", finite=False
        )
        if self.model.existFrame(frame, pin.BODY):  # a link: frame_index's pick, 1/20 its cost
            return q, w, int(self.model.getFrameId(frame, pin.BODY))
        return q, w, frame_index(self.model, frame)
