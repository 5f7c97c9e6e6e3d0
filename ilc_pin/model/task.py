"""The task coordinates ``x = φ(q)`` of an end-effector frame and their derivatives, by Pinocchio.

Coordinates are expressed in the world frame:

* ``"xy"``: planar position ``(x, y)``, ``m = 2``;
* ``"xyz"``: position, ``m = 3``;
* ``"pose"``: position and orientation ``log₃(R)`` (SO(3) logarithm), ``m = 6``.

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
