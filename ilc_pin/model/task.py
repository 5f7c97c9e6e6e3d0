"""The task coordinates ``x = φ(q)`` of an end-effector frame and their derivatives, by Pinocchio.

Coordinates are expressed in the world frame:

* ``"xy"``: planar position ``(x, y)``, ``m = 2``;
* ``"xyz"``: position, ``m = 3``;
* ``"pose"``: position and orientation ``log₃(R)`` (SO(3) logarithm), ``m = 6``.

:func:`force` is their dual: the task force whose power ``fᵀ ẋ`` is a
wrench's on the end effector, as far as ``ẋ`` sees it.

The CasADi derivation of the same quantities lives in
:mod:`ilc_pin.symbolic.spatial` and is checked against these in the tests.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def coordinates(task: str, oMf: pin.SE3) -> np.ndarray:
    """The task's coordinates of a world placement of the end-effector frame, shape (m,)."""
    if task == "xy":
        return np.array(oMf.translation[:2])
    if task == "xyz":
        return np.array(oMf.translation)
    return np.concatenate([oMf.translation, pin.log3(oMf.rotation)])


def force(task: str, R: np.ndarray, linear: np.ndarray, angular: np.ndarray) -> np.ndarray:
    """The task force of a wrench on the end-effector frame, shape (m,) [N] (and [N·m]).

    Args:
        task: ``"xy"``, ``"xyz"`` or ``"pose"``.
        R: The frame's rotation in the world, shape (3, 3).
        linear: The wrench's force in world axes, shape (3,) [N].
        angular: Its moment about the frame's origin in world axes, shape (3,) [N·m].

    Returns:
        The task force ``f`` with ``fᵀ ẋ = linearᵀ v + angularᵀ ω`` for every
        motion the task coordinates see (``v``, ``ω`` the frame's linear and
        angular velocity in the world):

        * ``"xy"``: ``(linear_x, linear_y)``; ``linear_z`` and the moment are dropped;
        * ``"xyz"``: ``linear``; the moment is dropped;
        * ``"pose"``: ``(linear, Jexp₃(r)ᵀ Rᵀ angular)`` with ``r = log₃(R)``:
          since ``ṙ = Jlog₃(R) ω_b`` (:func:`jacobian`, ``ω_b = Rᵀ ω``) and
          ``Jexp₃(r) Jlog₃(R) = I``, the moment's power is
          ``angularᵀ R ω_b = (Jexp₃(r)ᵀ Rᵀ angular)ᵀ ṙ``, and ``Jᵀ f`` is the
          joint torque of the wrench exactly. ``Jexp₃`` is ``Jlog₃``'s inverse
          in closed form, so nothing is solved.
    """
    if task == "xy":
        return np.array(linear[:2])
    if task == "xyz":
        return np.array(linear)
    return np.concatenate([linear, pin.Jexp3(pin.log3(R)).T @ (R.T @ angular)])


def jacobian(model: pin.Model, data: pin.Data, frame: int, task: str, q: np.ndarray) -> np.ndarray:
    """``J = ∂φ/∂q`` at ``q``, shape (m, n); leaves the frame placement in ``data``.

    For ``pose`` the orientation rows are ``Jlog₃(R) J_ω`` with ``J_ω`` the
    angular rows of the frame Jacobian in the local frame.
    """
    pin.computeJointJacobians(model, data, q)
    oMf = pin.updateFramePlacement(model, data, frame)
    J_world = pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
    if task == "xy":
        return np.array(J_world[:2])
    if task == "xyz":
        return np.array(J_world[:3])
    J_local = pin.getFrameJacobian(model, data, frame, pin.LOCAL)
    return np.vstack([J_world[:3], pin.Jlog3(oMf.rotation) @ J_local[3:]])


def jacobian_dot(
    model: pin.Model, data: pin.Data, frame: int, task: str, q: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """``J̇(q, q̇)``, shape (m, n).

    For ``pose`` the orientation rows are
    ``Hlog₃(R, ω_b) J_ω + Jlog₃(R) J̇_ω`` with ``ω_b = J_ω q̇`` the body
    angular velocity (``Hlog₃`` is the derivative of ``Jlog₃`` along ω_b).
    """
    pin.computeJointJacobians(model, data, q)
    pin.computeJointJacobiansTimeVariation(model, data, q, v)
    oMf = pin.updateFramePlacement(model, data, frame)
    dJ_world = pin.getFrameJacobianTimeVariation(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
    if task == "xy":
        return np.array(dJ_world[:2])
    if task == "xyz":
        return np.array(dJ_world[:3])
    J_local = pin.getFrameJacobian(model, data, frame, pin.LOCAL)[3:]
    dJ_local = pin.getFrameJacobianTimeVariation(model, data, frame, pin.LOCAL)[3:]
    R = oMf.rotation
    omega_b = J_local @ v
    return np.vstack([dJ_world[:3], pin.Hlog3(R, omega_b) @ J_local + pin.Jlog3(R) @ dJ_local])
