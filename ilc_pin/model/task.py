"""The task coordinates ``x = φ(q)`` of an end-effector frame and their derivatives, by Pinocchio.

Coordinates are expressed in the world frame:

* ``"xy"``: planar position ``(x, y)``, ``m = 2``;
* ``"xyz"``: position, ``m = 3``;
* ``"pose"``: position and orientation ``log₃(R R_cᵀ)``, ``m = 6``: the
  rotation vector, in world axes, that turns a fixed orientation ``R_c``
  (the chart's centre) into the frame's ``R``.

The orientation is a chart of SO(3) centred on ``R_c``. ``log₃`` jumps where
the turn from ``R_c`` reaches π (the rotation vector flips from ``+π u`` to
``−π u``) and its Jacobian ``Jlog₃`` is singular there, so ``R_c`` must be
near every orientation a trial reaches. With ``R_c = I`` (an
:class:`~ilc_pin.model.arm.Arm`'s default) the chart is the absolute rotation
vector, which jumps at the Franka's ready pose: its tool pointing straight
down is a half turn from the world's axes. A scenario centres it between
the start orientation and the end of the task
(:func:`ilc_pin.experiment.setup.build`), so that a trial can turn by up to
π each way.

Every formula below is the one for ``R_c = I`` applied to ``R' = R R_cᵀ``,
the orientation of a frame fixed to the end effector whose axes are turned
by ``R_cᵀ``: its body angular velocity is ``R_c ω_b`` (``ω_b = Rᵀ ω``), its
angular Jacobian in its own axes ``R_c J_ω``, and the world moment
``m`` acts on it as on the end effector.

:func:`force` is their dual: the task force whose power ``fᵀ ẋ`` is a
wrench's on the end effector, as far as ``ẋ`` sees it.

The CasADi derivation of the same quantities lives in
:mod:`ilc_pin.symbolic.spatial` and is checked against these in the tests.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

IDENTITY = np.eye(3)
"""The centre of the absolute chart, ``log₃(R)``."""


TURN_MARGIN = 0.25
"""How near [rad] a task's orientation may come to the chart's jump, π from its centre."""


def chart_centre(start: np.ndarray, turn_start: np.ndarray, turn_end: np.ndarray) -> np.ndarray:
    """The orientation chart's centre for a task that turns from ``start`` orientation.

    Args:
        start: The end effector's start orientation ``R₀``, shape (3, 3).
        turn_start: The task's first orientation coordinates, relative to the
            start: a rotation vector in world axes, shape (3,) [rad].
        turn_end: Its last, likewise, shape (3,) [rad].

    Returns:
        ``R_c = exp₃(r_m) R₀`` with ``r_m`` their midpoint, shape (3, 3). In
        this chart the start is at ``−r_m`` and a task coordinate ``r``
        (relative to it) at ``r − r_m``, which is the orientation
        ``exp₃(r) R₀`` whenever ``r`` and ``r_m`` are parallel (a turn about
        one axis, as from ``turn_start = 0``). The task then stays
        ``|turn_end − turn_start| / 2`` from the centre: a turn of up to
        ``2 (π − TURN_MARGIN)``, 331°, keeps clear of the jump.
    """
    middle = 0.5 * (np.asarray(turn_start, dtype=float) + np.asarray(turn_end, dtype=float))
    return pin.exp3(middle) @ np.asarray(start, dtype=float)


def coordinates(task: str, oMf: pin.SE3, centre: np.ndarray = IDENTITY) -> np.ndarray:
    """The task's coordinates of a world placement of the end-effector frame, shape (m,).

    ``centre`` is the chart's ``R_c``, shape (3, 3) (used by ``"pose"`` only).
    """
    if task == "xy":
        return np.array(oMf.translation[:2])
    if task == "xyz":
        return np.array(oMf.translation)
    return np.concatenate([oMf.translation, pin.log3(oMf.rotation @ centre.T)])


def force(
    task: str,
    R: np.ndarray,
    linear: np.ndarray,
    angular: np.ndarray,
    centre: np.ndarray = IDENTITY,
) -> np.ndarray:
    """The task force of a wrench on the end-effector frame, shape (m,) [N] (and [N·m]).

    Args:
        task: ``"xy"``, ``"xyz"`` or ``"pose"``.
        R: The frame's rotation in the world, shape (3, 3).
        linear: The wrench's force in world axes, shape (3,) [N].
        angular: Its moment about the frame's origin in world axes, shape (3,) [N·m].
        centre: The chart's centre ``R_c``, shape (3, 3).

    Returns:
        The task force ``f`` with ``fᵀ ẋ = linearᵀ v + angularᵀ ω`` for every
        motion the task coordinates see (``v``, ``ω`` the frame's linear and
        angular velocity in the world):

        * ``"xy"``: ``(linear_x, linear_y)``; ``linear_z`` and the moment are dropped;
        * ``"xyz"``: ``linear``; the moment is dropped;
        * ``"pose"``: ``(linear, Jexp₃(r)ᵀ R'ᵀ angular)`` with ``R' = R R_cᵀ``
          and ``r = log₃(R')``: since ``ṙ = Jlog₃(R') ω'`` (:func:`jacobian`,
          ``ω' = R'ᵀ ω``) and ``Jexp₃(r) Jlog₃(R') = I``, the moment's power
          is ``angularᵀ R' ω' = (Jexp₃(r)ᵀ R'ᵀ angular)ᵀ ṙ``, and ``Jᵀ f`` is
          the joint torque of the wrench exactly. ``Jexp₃`` is ``Jlog₃``'s
          inverse in closed form, so nothing is solved.
    """
    if task == "xy":
        return np.array(linear[:2])
    if task == "xyz":
        return np.array(linear)
    turned = R @ centre.T
    return np.concatenate([linear, pin.Jexp3(pin.log3(turned)).T @ (turned.T @ angular)])


def jacobian(
    model: pin.Model,
    data: pin.Data,
    frame: int,
    task: str,
    q: np.ndarray,
    centre: np.ndarray = IDENTITY,
) -> np.ndarray:
    """``J = ∂φ/∂q`` at ``q``, shape (m, n); leaves the frame placement in ``data``.

    For ``pose`` the orientation rows are ``Jlog₃(R R_cᵀ) R_c J_ω`` with
    ``J_ω`` the angular rows of the frame Jacobian in the local frame and
    ``R_c`` the chart's ``centre``, shape (3, 3).
    """
    pin.computeJointJacobians(model, data, q)
    oMf = pin.updateFramePlacement(model, data, frame)
    J_world = pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
    if task == "xy":
        return np.array(J_world[:2])
    if task == "xyz":
        return np.array(J_world[:3])
    J_local = pin.getFrameJacobian(model, data, frame, pin.LOCAL)
    return np.vstack([J_world[:3], pin.Jlog3(oMf.rotation @ centre.T) @ centre @ J_local[3:]])


def jacobian_dot(
    model: pin.Model,
    data: pin.Data,
    frame: int,
    task: str,
    q: np.ndarray,
    v: np.ndarray,
    centre: np.ndarray = IDENTITY,
) -> np.ndarray:
    """``J̇(q, q̇)``, shape (m, n).

    For ``pose`` the orientation rows are
    ``Hlog₃(R', ω') R_c J_ω + Jlog₃(R') R_c J̇_ω`` with ``R' = R R_cᵀ`` and
    ``ω' = R_c J_ω q̇`` its body angular velocity (``Hlog₃`` is the
    derivative of ``Jlog₃`` along ω').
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
    R = oMf.rotation @ centre.T
    J_turned, dJ_turned = centre @ J_local, centre @ dJ_local
    omega = J_turned @ v
    return np.vstack([dJ_world[:3], pin.Hlog3(R, omega) @ J_turned + pin.Jlog3(R) @ dJ_turned])
