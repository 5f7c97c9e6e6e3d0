"""Peer for the controller-step benchmark: a Drake user's operational-space step from Python.

What a user who does not have ilc-pin would write with Drake's
``MultibodyPlant``: one plant and one Context built once, then per call

* ``SetPositions`` / ``SetVelocities`` in the Context;
* ``CalcMassMatrix`` (``M``), ``CalcBiasTerm`` (``C(q, q̇) q̇``),
  ``CalcGravityGeneralizedForces`` (``τ_g = −g(q)``);
* of the hand frame's origin, in the world frame: its position ``x``,
  ``CalcJacobianTranslationalVelocity`` (``J``, 3 × 7, w.r.t. ``q̇``) and
  ``CalcBiasTranslationalAcceleration`` (``J̇ q̇``);
* ``Λ = (J M⁻¹ Jᵀ)⁻¹``, the task force
  ``F = Λ (ẍ_d − J̇ q̇) + K (x_d − x) + D (ẋ_d − ẋ)``, ``ẋ = J q̇``;
* ``τ = Jᵀ F + C q̇ − τ_g + Nᵀ (−k_N q̇)`` with the dynamically consistent
  null-space projector ``Nᵀ = I − Jᵀ Λ J M⁻¹``.

On the rigid arm this gives ``ẍ = ẍ_d + Λ⁻¹ (K e + D ė)`` (the null-space
torque does not reach the task), an impedance with the arm's own apparent
inertia. It is the plain, honest loop: no fixed-size tricks, no compiled
code of our own, NumPy for the 7 × 7 and 3 × 3 algebra.

The Panda is the URDF ilc-pin loads (``Arm.from_robot("panda")``, the
``example-robot-data`` wheel's ``panda_description/urdf/panda.urdf``), with
the two finger joints turned into fixed joints at 0 (ilc-pin locks them at 0,
merging the fingers into the hand) and their ``<mimic>`` removed; the
``package://example-robot-data/...`` mesh URIs resolve through a Drake
``PackageMap`` (the plant has no SceneGraph, so no geometry is registered).
``panda_link0`` is welded to the world and gravity set to (0, 0, −9.81).

:func:`self_check` compares Drake's ``M(q)``, ``g(q)``, the hand position
``x``, ``J`` and ``J̇ q̇`` with ilc-pin's (Pinocchio) at random states.
:func:`drake_step_us` times :meth:`DrakeOperationalSpace.step` with
:func:`timing.per_call_us`. Drake is optional: ``pip install 'ilc-pin[peers]'``.

Run: ``python bench/drake_peer.py [--repeats 20]`` (self-check, then the
Drake step beside ilc-pin's ``controller.step`` on panda-wall, same run).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

INSTALL_HINT = "Drake is not installed: pip install 'ilc-pin[peers]' (or pip install drake)"
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
GRAVITY = (0.0, 0.0, -9.81)


def _pydrake() -> dict[str, Any]:
    """The pydrake names used here, or ImportError with the one-line install hint."""
    try:
        from pydrake.multibody.parsing import Parser
        from pydrake.multibody.plant import MultibodyPlant
        from pydrake.multibody.tree import JacobianWrtVariable
    except ImportError:
        raise ImportError(INSTALL_HINT) from None
    return {"Parser": Parser, "MultibodyPlant": MultibodyPlant, "kV": JacobianWrtVariable.kV}


def panda_urdf() -> tuple[Path, Path]:
    """The Panda URDF ilc-pin loads and the ``share`` folder its ``package://`` URIs need."""
    from ilc_pin.model.loading import example_robot_data_share, find_robot

    path, _ = find_robot("panda")
    share = example_robot_data_share()
    if share is None:
        raise RuntimeError("example-robot-data is not installed (a dependency of ilc-pin)")
    return path, share


def locked_fingers(text: str, joints: tuple[str, ...] = FINGER_JOINTS) -> str:
    """``text`` with ``joints`` made fixed at their zero origin, as ilc-pin locks them.

    Also drops every ``<safety_controller>``, which Drake ignores with a warning.
    """
    root = ET.fromstring(text)
    for joint in root.findall("joint"):
        for element in joint.findall("safety_controller"):  # Drake ignores it, with a warning
            joint.remove(element)
        if joint.get("name") in joints:
            joint.set("type", "fixed")
            for tag in ("axis", "limit", "mimic", "dynamics"):
                for element in joint.findall(tag):
                    joint.remove(element)
    return ET.tostring(root, encoding="unicode")


def _gain(value: float | np.ndarray) -> np.ndarray:
    """A 3 × 3 gain from a number (times I), a diagonal (3,) or a (3, 3) matrix."""
    gain = np.asarray(value, dtype=float)
    return gain * np.eye(3) if gain.ndim == 0 else np.diag(gain) if gain.ndim == 1 else gain


class DrakeOperationalSpace:
    """One operational-space impedance step of the Panda's hand (xyz) per :meth:`step` call.

    Args:
        stiffness: ``K`` [N/m], a number, a diagonal (3,) or (3, 3).
        damping: ``D`` [N·s/m], a number, a diagonal (3,) or (3, 3).
        null_damping: ``k_N`` [N·m·s/rad] of the null-space damping ``−k_N q̇``.
        ee_frame: The task frame (its origin is the task point).

    Attributes:
        plant: The finalised ``MultibodyPlant`` (no SceneGraph).
        context: Its Context, reused by every call.
        frame, world: The hand frame and the world frame.
    """

    def __init__(
        self,
        stiffness: float | np.ndarray = 300.0,
        damping: float | np.ndarray = 40.0,
        null_damping: float = 1.0,
        ee_frame: str = "panda_hand",
    ):
        drake = _pydrake()
        path, share = panda_urdf()
        self.plant = drake["MultibodyPlant"](time_step=0.0)
        parser = drake["Parser"](self.plant)
        parser.package_map().Add("example-robot-data", str(share / "example-robot-data"))
        parser.AddModelsFromString(locked_fingers(path.read_text()), "urdf")
        self.world = self.plant.world_frame()
        self.plant.WeldFrames(self.world, self.plant.GetFrameByName("panda_link0"))
        self.plant.mutable_gravity_field().set_gravity_vector(np.array(GRAVITY))
        self.plant.Finalize()
        if self.plant.num_positions() != 7 or self.plant.num_velocities() != 7:
            raise RuntimeError(f"expected 7 joints, Drake built {self.plant.num_positions()}")
        self.context = self.plant.CreateDefaultContext()
        self.frame = self.plant.GetFrameByName(ee_frame)
        self._kV = drake["kV"]
        self._origin = np.zeros(3)
        self._origin_col = np.zeros((3, 1))
        self.K, self.D = _gain(stiffness), _gain(damping)
        self.k_null = float(null_damping)

    def set_state(self, q: np.ndarray, v: np.ndarray) -> None:
        """Put ``(q, q̇)`` into the reused Context."""
        self.plant.SetPositions(self.context, q)
        self.plant.SetVelocities(self.context, v)

    def mass_matrix(self) -> np.ndarray:
        """``M(q)`` at the Context's state, (7, 7)."""
        return self.plant.CalcMassMatrix(self.context)

    def gravity_torque(self) -> np.ndarray:
        """``g(q) = −τ_g`` at the Context's state (ilc-pin's sign: ``M q̈ + C q̇ + g = τ``), (7,)."""
        return -self.plant.CalcGravityGeneralizedForces(self.context)

    def hand_position(self) -> np.ndarray:
        """World position of the hand frame's origin, (3,)."""
        return self.frame.CalcPoseInWorld(self.context).translation()

    def jacobian(self) -> np.ndarray:
        """Translational Jacobian of the hand origin w.r.t. ``q̇``, world frame, (3, 7)."""
        return self.plant.CalcJacobianTranslationalVelocity(
            self.context, self._kV, self.frame, self._origin, self.world, self.world
        )

    def jacobian_dot_v(self) -> np.ndarray:
        """``J̇ q̇`` of the hand origin, world frame, (3,)."""
        return self.plant.CalcBiasTranslationalAcceleration(
            self.context, self._kV, self.frame, self._origin_col, self.world, self.world
        )[:, 0]

    def step(
        self,
        q: np.ndarray,
        v: np.ndarray,
        x_d: np.ndarray,
        xdot_d: np.ndarray,
        xddot_d: np.ndarray,
    ) -> np.ndarray:
        """One operational-space impedance step: ``τ`` (7,) at ``(q, q̇)`` for the target.

        Args:
            q: Joint positions [rad], (7,).
            v: Joint velocities [rad/s], (7,).
            x_d: Desired hand position [m] (world), (3,).
            xdot_d: Desired hand velocity [m/s], (3,).
            xddot_d: Desired hand acceleration [m/s²], (3,).
        """
        plant, context = self.plant, self.context
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)
        M = plant.CalcMassMatrix(context)
        Cv = plant.CalcBiasTerm(context)
        tau_g = plant.CalcGravityGeneralizedForces(context)
        J = plant.CalcJacobianTranslationalVelocity(
            context, self._kV, self.frame, self._origin, self.world, self.world
        )
        Jdv = plant.CalcBiasTranslationalAcceleration(
            context, self._kV, self.frame, self._origin_col, self.world, self.world
        )[:, 0]
        x = self.frame.CalcPoseInWorld(context).translation()
        xdot = J @ v
        Minv_JT = np.linalg.solve(M, J.T)  # M⁻¹ Jᵀ, (7, 3)
        Lam = np.linalg.inv(J @ Minv_JT)  # Λ = (J M⁻¹ Jᵀ)⁻¹
        F = Lam @ (xddot_d - Jdv) + self.K @ (x_d - x) + self.D @ (xdot_d - xdot)
        tau_0 = -self.k_null * v
        null = tau_0 - J.T @ (Lam @ (Minv_JT.T @ tau_0))  # Nᵀ τ₀, Nᵀ = I − Jᵀ Λ J M⁻¹
        return J.T @ F + Cv - tau_g + null


def self_check(samples: int = 5, seed: int = 0, peer: DrakeOperationalSpace | None = None) -> dict:
    """Drake against ilc-pin (Pinocchio) at random ``(q, q̇)``: worst relative errors.

    ``M``, ``g`` and ``J``: ``max |Δ| / max |·|``; ``x``: ``max |Δ|`` [m];
    ``J̇ q̇``: ``max |Δ| / max(max |J̇ q̇|, 1)``. ``step``: the Drake step's ``τ``
    applied to ilc-pin's arm (Pinocchio ABA) gives the task acceleration
    ``ẍ = J q̈ + J̇ q̇`` the law promises, ``ẍ_d + Λ⁻¹ (K e + D ė)`` (Λ from
    Pinocchio), relative to its size, for a random target.

    Raises:
        AssertionError: If ``M`` or ``g`` differ by more than 1e-8 relative, or
            ``x`` by more than 1e-9 m, or ``J``, ``J̇ q̇``, ``step`` by more than 1e-8.
    """
    import ilc_pin

    arm = ilc_pin.Arm.from_robot("panda", ee_frame="panda_hand", task="xyz", gravity=GRAVITY)
    peer = peer or DrakeOperationalSpace()
    rng = np.random.default_rng(seed)
    worst = dict.fromkeys(("M", "g", "x", "J", "Jdot_v", "step"), 0.0)

    def rel(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))

    for _ in range(samples):
        q = arm.random_configuration(rng)
        v = rng.uniform(-1.0, 1.0, arm.nv)
        peer.set_state(q, v)
        Jdv = arm.task_jacobian_dot(q, v) @ v
        x, J = arm.task_position_and_jacobian(q)
        x_d, xdot_d, xddot_d = x + rng.uniform(-0.05, 0.05, 3), *rng.uniform(-0.5, 0.5, (2, 3))
        tau = peer.step(q, v, x_d, xdot_d, xddot_d)
        xddot = J @ arm.forward_dynamics(q, v, tau) + Jdv
        Lam = np.linalg.inv(J @ np.linalg.solve(arm.mass_matrix(q), J.T))
        promised = xddot_d + np.linalg.solve(Lam, peer.K @ (x_d - x) + peer.D @ (xdot_d - J @ v))
        errors = {
            "M": rel(peer.mass_matrix(), arm.mass_matrix(q)),
            "g": rel(peer.gravity_torque(), arm.gravity_torque(q)),
            "x": float(np.max(np.abs(peer.hand_position() - arm.task_position(q)))),
            "J": rel(peer.jacobian(), arm.task_jacobian(q)),
            "Jdot_v": float(np.max(np.abs(peer.jacobian_dot_v() - Jdv)))
            / max(float(np.max(np.abs(Jdv))), 1.0),
            "step": rel(xddot, promised),
        }
        for key, value in errors.items():
            worst[key] = max(worst[key], value)
    limits = {"M": 1e-8, "g": 1e-8, "x": 1e-9, "J": 1e-8, "Jdot_v": 1e-8, "step": 1e-8}
    failed = {k: worst[k] for k in limits if not worst[k] <= limits[k]}
    assert not failed, f"Drake and ilc-pin disagree: {failed} (limits {limits})"
    return worst


def _per_call_us():  # noqa: ANN202
    """:func:`timing.per_call_us`, whether this module is imported from bench/ or as bench.*."""
    try:
        from timing import per_call_us
    except ImportError:
        from bench.timing import per_call_us
    return per_call_us


PANDA_Q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
"""panda-wall's start posture."""


def drake_step_us(repeats: int = 20, check: bool = True) -> tuple[float, float]:
    """Median and IQR [µs] of one :meth:`DrakeOperationalSpace.step` on the Panda.

    Timed with :func:`timing.per_call_us` (``repeats`` batches of 200 calls) at
    panda-wall's start posture with a small joint velocity, the target 1 cm
    ahead of the hand (so every term is live). ``check`` runs :func:`self_check` first.

    Raises:
        ImportError: Drake is not installed (one line: ``pip install 'ilc-pin[peers]'``).
    """
    per_call_us = _per_call_us()
    peer = DrakeOperationalSpace()
    if check:
        self_check(peer=peer)
    q, v = PANDA_Q0.copy(), np.full(7, 0.1)
    peer.set_state(q, v)
    x_d = peer.hand_position() + np.array([0.01, 0.0, 0.0])
    xdot_d, xddot_d = np.zeros(3), np.zeros(3)
    return per_call_us(lambda: peer.step(q, v, x_d, xdot_d, xddot_d), repeats)


def controller_step_us(repeats: int = 20) -> tuple[float, float]:
    """ilc-pin's compiled ``controller.step`` on panda-wall, as bench_controller times it."""
    from ilc_pin.experiment.scenario import Scenario
    from ilc_pin.experiment.setup import build

    s = build(Scenario.load("panda-wall"))
    c = s.controller()
    q0, dq0, f0 = s.q0.copy(), np.zeros(len(s.q0)), np.zeros(c.m)
    c.start(q0, dq0, s.reference.at(s.theta0))
    return _per_call_us()(lambda: c.step(q0, dq0, f0), repeats)


def main() -> None:
    """Self-check, then the Drake step and ilc-pin's ``controller.step`` timed in one run."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--repeats", type=int, default=20, help="batches of 200 calls")
    args = parser.parse_args()
    from importlib.metadata import version

    worst = self_check()
    print(
        f"drake {version('drake')}; self-check, worst over 5 random (q, q̇): "
        + ", ".join(f"{k} {v:.1e}" for k, v in worst.items())
    )
    print(f"{'Panda, one step':<44}{'median µs':>10}{'IQR µs':>9}")
    rows = [
        ("Drake operational-space step (Python)", drake_step_us(args.repeats, check=False)),
        ("ilc-pin controller.step (compiled)", controller_step_us(args.repeats)),
    ]
    for label, (median, iqr) in rows:
        print(f"{label:<44}{median:10.1f}{iqr:9.1f}")


if __name__ == "__main__":
    main()
