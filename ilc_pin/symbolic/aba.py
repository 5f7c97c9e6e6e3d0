"""The true plant's forward dynamics in CasADi, by the Articulated Body Algorithm.

The controller's model of the arm is the RNEA of :mod:`ilc_pin.symbolic.spatial`,
differentiated into regressors that are linear in the inertial parameters π.
The simulated plant is the *true* robot and must not share that derivation:
a mistake in the RNEA would then cancel between model and plant and go
unseen. So the plant gets its own derivation, Featherstone's Articulated Body
Algorithm (Rigid Body Dynamics Algorithms, 2008, Table 7.1), written here in
CasADi ``SX`` and checked against ``pin.aba`` and the closed-form two-link
dynamics in the tests. Only the joint placements (the kinematics, also checked
against Pinocchio) are shared with the controller's side.

The three passes, for body ``i`` with parent ``λ(i)``, motion transform
``X_i`` from the parent to the body frame, joint axis ``S_i`` and joint
armature ``r_i``:

1. outwards: ``v_i = X_i v_λ + S_i q̇_i``, ``c_i = v_i × S_i q̇_i``,
   ``I^A_i = I_i``, ``p^A_i = v_i ×* I_i v_i``;
2. inwards: ``U_i = I^A_i S_i``, ``D_i = S_iᵀ U_i + r_i``,
   ``u_i = τ_i − S_iᵀ p^A_i``, and the parent collects
   ``I^A_λ += X_iᵀ (I^A_i − U_i U_iᵀ / D_i) X_i``,
   ``p^A_λ += X_iᵀ (p^A_i + I^a_i c_i + U_i u_i / D_i)``;
3. outwards: ``a'_i = X_i a_λ + c_i`` (``a_0 = −g``, gravity as a base
   acceleration, as in Pinocchio), ``q̈_i = (u_i − U_iᵀ a'_i) / D_i``,
   ``a_i = a'_i + S_i q̈_i``.

Spatial vectors are ``(linear, angular)`` pairs in the body frame. An
articulated inertia is kept as its three 3×3 blocks
``[[A, B], [Bᵀ, C]]`` (so ``f_lin = A v + B ω``, ``f_ang = Bᵀ v + C ω``),
which gives a smaller expression graph than 6×6 products with ``X``; the
graph grows linearly with the number of bodies.

π (10 per body, Pinocchio's order) and the armature are symbolic inputs of
the compiled function, so one function serves every mass of a parameter
sweep; only the kinematic structure is baked in.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

from ..errors import IlcPinError
from .spatial import SymbolicArm, act_inv


@dataclass(frozen=True)
class _Inertia:
    """A symmetric spatial (articulated) inertia ``[[A, B], [Bᵀ, C]]``, blocks (3, 3)."""

    A: ca.SX
    B: ca.SX
    C: ca.SX

    def times(self, lin: ca.SX | ca.DM, ang: ca.SX | ca.DM) -> tuple[ca.SX, ca.SX]:
        """The force ``I (lin, ang)``."""
        return (
            ca.mtimes(self.A, lin) + ca.mtimes(self.B, ang),
            ca.mtimes(self.B.T, lin) + ca.mtimes(self.C, ang),
        )

    def __add__(self, other: _Inertia) -> _Inertia:
        return _Inertia(self.A + other.A, self.B + other.B, self.C + other.C)

    def minus_outer(self, lin: ca.SX, ang: ca.SX, scale: ca.SX) -> _Inertia:
        """``I − U Uᵀ / scale`` for the spatial vector ``U = (lin, ang)``."""
        return _Inertia(
            self.A - ca.mtimes(lin, lin.T) / scale,
            self.B - ca.mtimes(lin, ang.T) / scale,
            self.C - ca.mtimes(ang, ang.T) / scale,
        )

    def to_parent(self, R: ca.SX, p: ca.SX) -> _Inertia:
        """``Xᵀ I X`` for the motion transform ``X`` of a body at ``(R, p)`` in its parent.

        With ``X = [[Rᵀ, −Rᵀ[p]×], [0, Rᵀ]]``, the rotated blocks
        ``A' = R A Rᵀ`` (likewise ``B'``, ``C'``) and ``P = [p]×``:
        ``Xᵀ I X = [[A', B' − A' P], [·, C' + P B' − B'ᵀ P − P A' P]]``.
        """
        A, B, C = (ca.mtimes(ca.mtimes(R, M), R.T) for M in (self.A, self.B, self.C))
        P = ca.skew(p)
        PA = ca.mtimes(P, A)
        PB = ca.mtimes(P, B)
        return _Inertia(A, B + PA.T, C + PB + PB.T - ca.mtimes(PA, P))


def _body_inertia(pi: ca.SX) -> _Inertia:
    """Spatial inertia of one body from its 10 parameters, about the joint-frame origin.

    ``π = [m, h_x, h_y, h_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` with the
    first moment ``h = m c``: ``I = [[m 1, −[h]×], [[h]×, I_o]]``.
    """
    m, h = pi[0], pi[1:4]
    I_o = ca.vertcat(
        ca.horzcat(pi[4], pi[5], pi[7]),
        ca.horzcat(pi[5], pi[6], pi[8]),
        ca.horzcat(pi[7], pi[8], pi[9]),
    )
    return _Inertia(m * ca.SX.eye(3), -ca.skew(h), I_o)


def _force_to_parent(R: ca.SX, p: ca.SX, lin: ca.SX, ang: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Force ``(lin, ang)`` in a body frame at ``(R, p)``, expressed in the parent: ``Xᵀ f``."""
    R_lin = ca.mtimes(R, lin)
    return R_lin, ca.mtimes(R, ang) + ca.cross(p, R_lin)


def _cross_motion(v_lin: ca.SX, v_ang: ca.SX, m_lin: ca.SX, m_ang: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Spatial motion cross product ``v × m``."""
    return ca.cross(v_ang, m_lin) + ca.cross(v_lin, m_ang), ca.cross(v_ang, m_ang)


def _cross_force(v_lin: ca.SX, v_ang: ca.SX, f_lin: ca.SX, f_ang: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Spatial force cross product ``v ×* f``."""
    return ca.cross(v_ang, f_lin), ca.cross(v_ang, f_ang) + ca.cross(v_lin, f_lin)


def articulated_body_dynamics(
    arm: SymbolicArm, q: ca.SX, v: ca.SX, tau: ca.SX, pi: ca.SX, armature: ca.SX
) -> ca.SX:
    """Joint accelerations ``q̈ = (M(q) + diag r)⁻¹ (τ − C q̇ − G)`` by the ABA.

    See the module docstring for the three passes. The armature (rotor
    inertia reflected through the gearbox) is added to ``D_i``, as
    ``pin.aba`` does with ``model.armature``.

    Args:
        arm: Kinematic structure (joint placements, axes, parents, gravity).
        q: Joint positions, shape (n,) [rad] or [m].
        v: Joint velocities, shape (n,) [rad/s] or [m/s].
        tau: Joint torques, shape (n,) [N·m] or [N].
        pi: Inertial parameters, shape (10 · n_bodies,), Pinocchio's order.
        armature: Joint armatures, shape (n,) [kg·m²] or [kg].

    Returns:
        ``q̈``, shape (n,) [rad/s²] or [m/s²].
    """
    inputs = {"q": q, "v": v, "tau": tau, "pi": pi, "armature": armature}
    for name, value in inputs.items():
        size = 10 * arm.n_bodies if name == "pi" else arm.n
        if value.numel() != size:
            raise IlcPinError(f"{name} must have {size} entries, got {value.numel()}")
    placements = arm.local_placements(q)
    axes = [arm.motion_subspace(k) for k in range(arm.n_bodies)]
    index = arm.v_index

    # pass 1 (outwards): velocities, bias accelerations, rigid-body inertias and forces
    vel: list[tuple[ca.SX, ca.SX]] = []
    bias: list[tuple[ca.SX, ca.SX]] = []
    inertia: list[_Inertia] = []
    force: list[tuple[ca.SX, ca.SX]] = []
    for k, (R, p) in enumerate(placements):
        S_lin, S_ang = axes[k]
        qd = v[index[k]]
        parent = arm.parents[k]
        if parent == 0:
            lin, ang = ca.SX.zeros(3), ca.SX.zeros(3)
        else:
            lin, ang = act_inv(R, p, *vel[parent - 1])
        joint_lin, joint_ang = S_lin * qd, S_ang * qd
        v_lin, v_ang = lin + joint_lin, ang + joint_ang
        vel.append((v_lin, v_ang))
        bias.append(_cross_motion(v_lin, v_ang, joint_lin, joint_ang))
        body = _body_inertia(pi[10 * k : 10 * k + 10])
        inertia.append(body)
        force.append(_cross_force(v_lin, v_ang, *body.times(v_lin, v_ang)))

    # pass 2 (inwards): articulated inertias and bias forces
    U: list[tuple[ca.SX, ca.SX]] = [(ca.SX(), ca.SX())] * arm.n_bodies
    D: list[ca.SX] = [ca.SX()] * arm.n_bodies
    u: list[ca.SX] = [ca.SX()] * arm.n_bodies
    for k in reversed(range(arm.n_bodies)):
        S_lin, S_ang = axes[k]
        IA = inertia[k]
        U_lin, U_ang = IA.times(S_lin, S_ang)
        D[k] = ca.dot(S_lin, U_lin) + ca.dot(S_ang, U_ang) + armature[index[k]]
        u[k] = tau[index[k]] - ca.dot(S_lin, force[k][0]) - ca.dot(S_ang, force[k][1])
        U[k] = (U_lin, U_ang)
        parent = arm.parents[k]
        if parent == 0:
            continue
        Ia = IA.minus_outer(U_lin, U_ang, D[k])
        c_lin, c_ang = Ia.times(*bias[k])
        pa_lin = force[k][0] + c_lin + U_lin * (u[k] / D[k])
        pa_ang = force[k][1] + c_ang + U_ang * (u[k] / D[k])
        R, p = placements[k]
        inertia[parent - 1] = inertia[parent - 1] + Ia.to_parent(R, p)
        f_lin, f_ang = _force_to_parent(R, p, pa_lin, pa_ang)
        force[parent - 1] = (force[parent - 1][0] + f_lin, force[parent - 1][1] + f_ang)

    # pass 3 (outwards): accelerations, with gravity as the base acceleration a_0 = −g
    ddq = [ca.SX(0)] * arm.n
    acc: list[tuple[ca.SX, ca.SX]] = []
    base = (ca.SX(ca.DM(-arm.gravity)), ca.SX.zeros(3))
    for k, (R, p) in enumerate(placements):
        S_lin, S_ang = axes[k]
        parent = arm.parents[k]
        lin, ang = act_inv(R, p, *(base if parent == 0 else acc[parent - 1]))
        a_lin, a_ang = lin + bias[k][0], ang + bias[k][1]
        U_lin, U_ang = U[k]
        qdd = (u[k] - ca.dot(U_lin, a_lin) - ca.dot(U_ang, a_ang)) / D[k]
        ddq[index[k]] = qdd
        acc.append((a_lin + S_lin * qdd, a_ang + S_ang * qdd))
    return ca.vertcat(*ddq)


def build_plant_functions(
    model: pin.Model, ee_frame_id: int, task: str, centre: np.ndarray | None = None
) -> dict[str, ca.Function]:
    """The plant's CasADi functions: forward dynamics and task kinematics.

    Args:
        model: Model whose joints are all 1-DoF revolute or prismatic (an
            :class:`~ilc_pin.model.arm.Arm`'s ``model``). Only its structure, joint
            placements and gravity are used; inertias and armature are inputs.
        ee_frame_id: Index of the end-effector frame.
        task: ``"xy"``, ``"xyz"`` or ``"pose"``.
        centre: The ``"pose"`` orientation chart's centre (see
            :class:`~ilc_pin.symbolic.spatial.SymbolicArm`).

    Returns:
        ``"plant_dynamics"``: ``(q, v, tau, pi, armature) -> ddq``, shapes
        (n,), (n,), (n,), (10 · n_bodies,), (n,) -> (n,), see
        :func:`articulated_body_dynamics`; and ``"plant_task"``:
        ``q -> (x, J)``, the task coordinates ``x``, shape (m,), and their
        Jacobian ``J = ∂x/∂q``, shape (m, n).
    """
    arm = SymbolicArm(model, ee_frame_id, task, centre)
    n = arm.n
    q, v, tau, armature = (ca.SX.sym(name, n) for name in ("q", "v", "tau", "armature"))
    pi = ca.SX.sym("pi", 10 * arm.n_bodies)
    ddq = articulated_body_dynamics(arm, q, v, tau, pi, armature)
    x = arm.task_position(q)
    J = ca.densify(ca.jacobian(x, q))
    return {
        "plant_dynamics": ca.Function(
            "plant_dynamics",
            [q, v, tau, pi, armature],
            [ddq],
            ["q", "v", "tau", "pi", "armature"],
            ["ddq"],
        ),
        "plant_task": ca.Function("plant_task", [q], [x, J], ["q"], ["x", "J"]),
    }
