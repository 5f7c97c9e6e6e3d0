"""CasADi kinematics and recursive Newton–Euler over a parsed Pinocchio model tree.

pip's ``pin`` wheel has no ``pinocchio.casadi``, so this module walks the
parsed Pinocchio model itself (joint placements, joint axes, parents) and
writes the kinematics and the recursive Newton–Euler algorithm in CasADi
``SX``, with the inertial parameters π symbolic. Everything is linear in π,
so the regressors of :mod:`ilc_pin.symbolic.regressors` are exact Jacobians
of these torques with respect to π.

Spatial vectors are ``(linear, angular)`` pairs in the body frame.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin

from ..model.structure import joint_axis

_SNAP = 1e-15  # numeric constants below this are structural zeros


def _snap(array: np.ndarray) -> np.ndarray:
    out = np.array(array, dtype=float)
    out[np.abs(out) < _SNAP] = 0.0
    return out


class SymbolicArm:
    """Symbolic kinematics and dynamics of a Pinocchio model, linear in symbolic π.

    Args:
        model: Model whose joints are all 1-DoF revolute or prismatic.
        ee_frame_id: Index of the end-effector frame.
        task: ``"xy"``, ``"xyz"`` or ``"pose"``.
        centre: The ``"pose"`` orientation chart's centre ``R_c`` (3, 3): the
            orientation is ``log₃(R R_cᵀ)`` (default the identity; see
            :mod:`ilc_pin.model.task`).

    Attributes:
        n: Number of joints.
        n_bodies: Number of moving bodies.
        pi: Symbolic inertial parameters, shape (10 · n_bodies,).
        parents: Parent body of each body (0 for the base), shape (n_bodies,).
        v_index: Index of each body's joint in ``q``, shape (n_bodies,).
        gravity: Gravity in the world frame [m/s²], shape (3,).
    """

    def __init__(
        self, model: pin.Model, ee_frame_id: int, task: str, centre: np.ndarray | None = None
    ):
        self.n = int(model.nv)
        self._centre_t = _snap(np.eye(3) if centre is None else np.asarray(centre).T)
        self.n_bodies = int(model.njoints - 1)
        self.task = task
        self.pi = ca.SX.sym("pi", 10 * self.n_bodies)
        self.parents = [int(model.parents[j]) for j in range(1, model.njoints)]
        self._revolute = []
        self._axes = []
        self._rotations = []
        self._translations = []
        self.v_index = []
        for j in range(1, model.njoints):
            joint = model.joints[j]
            self._revolute.append(joint.shortname()[len("JointModel")] == "R")
            self._axes.append(joint_axis(joint))
            self._rotations.append(_snap(model.jointPlacements[j].rotation))
            self._translations.append(_snap(model.jointPlacements[j].translation))
            self.v_index.append(int(joint.idx_v))
        frame = model.frames[ee_frame_id]
        self._ee_joint = int(frame.parentJoint)
        self._ee_rotation = _snap(frame.placement.rotation)
        self._ee_translation = _snap(frame.placement.translation)
        self.gravity = np.array(model.gravity.linear, dtype=float)

    # ------------------------------------------------------------ kinematics

    def local_placements(self, q: ca.SX) -> list[tuple[ca.SX, ca.SX]]:
        """``(R, p)`` of each joint frame in its parent's frame at ``q``."""
        return [self._local_placement(k, q[self.v_index[k]]) for k in range(self.n_bodies)]

    def _local_placement(self, k: int, qk: ca.SX) -> tuple[ca.SX, ca.SX]:
        R0 = ca.DM(self._rotations[k])
        p0 = ca.DM(self._translations[k])
        axis = self._axes[k]
        if self._revolute[k]:
            K = ca.DM(pin.skew(axis))
            Rj = ca.DM.eye(3) + ca.sin(qk) * K + (1 - ca.cos(qk)) * ca.DM(K @ K)
            return ca.mtimes(R0, Rj), ca.SX(p0)
        return ca.SX(R0), p0 + ca.mtimes(R0, ca.DM(axis)) * qk

    def world_placements(self, q: ca.SX) -> list[tuple[ca.SX, ca.SX]]:
        """``(R, p)`` of each joint frame in the world frame at ``q``."""
        world: list[tuple[ca.SX, ca.SX]] = []
        for k, (R, p) in enumerate(self.local_placements(q)):
            parent = self.parents[k]
            if parent == 0:
                world.append((R, p))
            else:
                Rp, pp = world[parent - 1]
                world.append((ca.mtimes(Rp, R), pp + ca.mtimes(Rp, p)))
        return world

    def ee_placement(self, q: ca.SX) -> tuple[ca.SX, ca.SX]:
        """``(R, p)`` of the end-effector frame in the world frame."""
        if self._ee_joint == 0:
            return ca.SX(ca.DM(self._ee_rotation)), ca.SX(ca.DM(self._ee_translation))
        R, p = self.world_placements(q)[self._ee_joint - 1]
        return (
            ca.mtimes(R, ca.DM(self._ee_rotation)),
            p + ca.mtimes(R, ca.DM(self._ee_translation)),
        )

    def task_position(self, q: ca.SX) -> ca.SX:
        """Task coordinates ``x = φ(q)``, shape (m,)."""
        R, p = self.ee_placement(q)
        if self.task == "xy":
            return p[:2]
        if self.task == "xyz":
            return p
        return ca.vertcat(p, log3(ca.mtimes(R, ca.DM(self._centre_t))))

    # -------------------------------------------------------------- dynamics

    def motion_subspace(self, k: int) -> tuple[ca.DM, ca.DM]:
        """The motion subspace ``S_k`` of joint ``k``: its axis, as ``(linear, angular)``."""
        axis = ca.DM(self._axes[k])
        zero = ca.DM.zeros(3)
        return (zero, axis) if self._revolute[k] else (axis, zero)

    def _inertia_times(self, k: int, lin: ca.SX, ang: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Spatial inertia of body ``k`` (symbolic π) times a motion ``(lin, ang)``."""
        b = self.pi[10 * k : 10 * k + 10]
        m, h = b[0], b[1:4]
        I_o = ca.vertcat(
            ca.horzcat(b[4], b[5], b[7]),
            ca.horzcat(b[5], b[6], b[8]),
            ca.horzcat(b[7], b[8], b[9]),
        )
        return m * lin - ca.cross(h, ang), ca.mtimes(I_o, ang) + ca.cross(h, lin)

    def spatial_velocities(
        self, placements: list[tuple[ca.SX, ca.SX]], v: ca.SX
    ) -> list[tuple[ca.SX, ca.SX]]:
        """Body spatial velocities ``(linear, angular)`` in the body frames."""
        vel: list[tuple[ca.SX, ca.SX]] = []
        for k, (R, p) in enumerate(placements):
            S_lin, S_ang = self.motion_subspace(k)
            vk = v[self.v_index[k]]
            parent = self.parents[k]
            if parent == 0:
                lin, ang = ca.SX.zeros(3), ca.SX.zeros(3)
            else:
                lin, ang = act_inv(R, p, *vel[parent - 1])
            vel.append((lin + S_lin * vk, ang + S_ang * vk))
        return vel

    def rnea(
        self,
        placements: list[tuple[ca.SX, ca.SX]],
        v: ca.SX,
        a: ca.SX,
        with_gravity: bool,
    ) -> ca.SX:
        """Joint torques ``M a + h(q, v) (+ G)`` by recursive Newton–Euler, shape (n,)."""
        vel = self.spatial_velocities(placements, v)
        acc: list[tuple[ca.SX, ca.SX]] = []
        forces: list[list[ca.SX]] = []
        g = ca.DM(-self.gravity) if with_gravity else ca.DM.zeros(3)
        for k, (R, p) in enumerate(placements):
            S_lin, S_ang = self.motion_subspace(k)
            vk, ak = v[self.v_index[k]], a[self.v_index[k]]
            parent = self.parents[k]
            par = (ca.SX(g), ca.SX.zeros(3)) if parent == 0 else acc[parent - 1]
            lin, ang = act_inv(R, p, *par)
            v_lin, v_ang = vel[k]
            # a_k = X a_parent + S q̈_k + v_k × (S q̇_k)
            j_lin, j_ang = S_lin * vk, S_ang * vk
            lin = lin + S_lin * ak + ca.cross(v_ang, j_lin) + ca.cross(v_lin, j_ang)
            ang = ang + S_ang * ak + ca.cross(v_ang, j_ang)
            acc.append((lin, ang))
            # f_k = I a_k + v_k ×* (I v_k)
            f_lin, f_ang = self._inertia_times(k, lin, ang)
            h_lin, h_ang = self._inertia_times(k, v_lin, v_ang)
            f_lin = f_lin + ca.cross(v_ang, h_lin)
            f_ang = f_ang + ca.cross(v_ang, h_ang) + ca.cross(v_lin, h_lin)
            forces.append([f_lin, f_ang])
        tau = [ca.SX(0)] * self.n
        for k in reversed(range(self.n_bodies)):
            S_lin, S_ang = self.motion_subspace(k)
            f_lin, f_ang = forces[k]
            tau[self.v_index[k]] = ca.dot(S_lin, f_lin) + ca.dot(S_ang, f_ang)
            parent = self.parents[k]
            if parent > 0:
                R, p = placements[k]
                Rf = ca.mtimes(R, f_lin)
                forces[parent - 1][0] = forces[parent - 1][0] + Rf
                forces[parent - 1][1] = (
                    forces[parent - 1][1] + ca.mtimes(R, f_ang) + ca.cross(p, Rf)
                )
        return ca.vertcat(*tau)

    def kinetic_energy(self, placements: list[tuple[ca.SX, ca.SX]], v: ca.SX) -> ca.SX:
        """Kinetic energy ``T = ½ Σ_k v_kᵀ I_k v_k`` (scalar)."""
        T = ca.SX(0)
        for k, (lin, ang) in enumerate(self.spatial_velocities(placements, v)):
            f_lin, f_ang = self._inertia_times(k, lin, ang)
            T = T + 0.5 * (ca.dot(lin, f_lin) + ca.dot(ang, f_ang))
        return T


def act_inv(R: ca.SX, p: ca.SX, lin: ca.SX, ang: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Motion ``(lin, ang)`` in the parent frame, expressed in the child frame ``(R, p)``."""
    return ca.mtimes(R.T, lin - ca.cross(p, ang)), ca.mtimes(R.T, ang)


def log3(R: ca.SX) -> ca.SX:
    """SO(3) logarithm ``θ u`` of a rotation matrix (valid for θ < π), shape (3,).

    Uses ``θ / sin θ`` with a series expansion near θ = 0, where the closed
    form is 0/0, so that values and derivatives stay finite at the identity.
    """
    w = 0.5 * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
    s2 = ca.dot(w, w)  # sin²θ
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1)  # cos θ
    s = ca.sqrt(ca.fmax(s2, 1e-300))
    theta = ca.atan2(s, c)
    small = s2 < 1e-10
    # θ / sin θ = 1 + s²/6 + 3 s⁴/40 + ... for small angles
    ratio = ca.if_else(small, 1 + s2 / 6 + 3 * s2**2 / 40, theta / s)
    return ratio * w
