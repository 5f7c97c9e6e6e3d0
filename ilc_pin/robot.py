"""Arms: a URDF (file or ``example-robot-data`` name) as a Pinocchio model with a task space.

An :class:`Arm` owns one Pinocchio model of the chain from the base to an
end-effector frame. Joints off that chain (a Panda's fingers, say) are locked
at a reference configuration, so every remaining joint is a 1-DoF revolute or
prismatic joint and ``nq == nv``. Continuous URDF joints become revolute
joints without position limits (an angle coordinate instead of Pinocchio's
``(cos, sin)`` pair).

The task space picks the coordinates ``x = φ(q)`` of the end-effector frame,
expressed in the world frame:

* ``"xy"``: planar position ``(x, y)``, ``m = 2``;
* ``"xyz"``: position, ``m = 3``;
* ``"pose"``: position and orientation ``log₃(R)`` (SO(3) logarithm), ``m = 6``.

All numerics here are Pinocchio's. The CasADi derivation of the same
quantities lives in :mod:`ilc_pin.symbolic` and is checked against these.
"""

from __future__ import annotations

import copy
import re
import sysconfig
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from .errors import (
    FrameNotFound,
    JointNotFound,
    ParameterError,
    RobotNotFound,
    TaskError,
    UnsupportedJoint,
    URDFError,
)

if TYPE_CHECKING:
    from .symbolic import Regressors

TASK_DIMENSIONS = {"xy": 2, "xyz": 3, "pose": 6}
"""Task-space names and their dimensions ``m``."""

SUPPORTED_JOINTS = {
    "JointModelRX": "revolute",
    "JointModelRY": "revolute",
    "JointModelRZ": "revolute",
    "JointModelRevoluteUnaligned": "revolute",
    "JointModelPX": "prismatic",
    "JointModelPY": "prismatic",
    "JointModelPZ": "prismatic",
    "JointModelPrismaticUnaligned": "prismatic",
}
"""Pinocchio joint models allowed on the chain, by kind."""

SHIPPED_URDF_DIRS = (
    Path(__file__).resolve().parent / "urdf",  # installed wheel
    Path(__file__).resolve().parent.parent / "urdf",  # source checkout
)

_UNLIMITED = 1.0e10  # position limit written for continuous joints [rad]


def shipped_urdf(name: str) -> Path:
    """Path of a URDF shipped with ilc-pin, e.g. ``"two_link_planar"``.

    Raises:
        RobotNotFound: If no shipped URDF has that name.
    """
    for folder in SHIPPED_URDF_DIRS:
        path = folder / f"{name}.urdf"
        if path.is_file():
            return path
    raise RobotNotFound(name, shipped_robot_names())


def shipped_robot_names() -> list[str]:
    """Names of the URDFs shipped with ilc-pin."""
    names = {p.stem for d in SHIPPED_URDF_DIRS if d.is_dir() for p in d.glob("*.urdf")}
    return sorted(names)


@lru_cache(maxsize=1)
def example_robot_data_share() -> Path | None:
    """The ``share`` folder of the ``example-robot-data`` wheel, or None if not installed.

    The wheel ships data only: URDFs under
    ``<site-packages>/cmeel.prefix/share/example-robot-data/robots``, whose
    ``package://example-robot-data/...`` mesh URIs resolve with this ``share``
    folder as package directory.
    """
    roots = {sysconfig.get_paths()[key] for key in ("purelib", "platlib")}
    for root in roots:
        share = Path(root) / "cmeel.prefix" / "share"
        if (share / "example-robot-data" / "robots").is_dir():
            return share
    return None


@lru_cache(maxsize=1)
def example_robot_index() -> dict[str, Path]:
    """Map robot names to URDF files of ``example-robot-data``.

    A URDF ``ur_description/urdf/ur5_robot.urdf`` is reachable as ``ur5_robot``
    and, since no other file claims it, as ``ur5``; ``panda.urdf`` as ``panda``.
    """
    share = example_robot_data_share()
    if share is None:
        return {}
    files = sorted((share / "example-robot-data" / "robots").glob("*/urdf/*.urdf"))
    index: dict[str, Path] = {p.stem: p for p in files}
    for path in files:
        alias = re.sub(r"_robot$", "", path.stem)
        index.setdefault(alias, path)
    return index


@dataclass(frozen=True)
class OperationalSpace:
    """Operational-space dynamics ``M_x ẍ + C_x ẋ + G_x = u + f_ext`` at one state.

    For a square invertible ``J`` these are the paper's ``M_x = J⁻ᵀ M J⁻¹``,
    ``C_x = J⁻ᵀ (C − M J⁻¹ J̇) J⁻¹``, ``G_x = J⁻ᵀ G`` (eq. 4). For a redundant
    arm they use the dynamically consistent pseudo-inverse
    ``J̄ = M⁻¹ Jᵀ Λ`` with ``Λ = (J M⁻¹ Jᵀ)⁻¹``: ``M_x = Λ``,
    ``C_x = J̄ᵀ C J̄ − Λ J̇ J̄``, ``G_x = J̄ᵀ G`` (the same formulas, as
    ``J̄ = J⁻¹`` when ``J`` is square).

    Attributes:
        M_x: Task-space inertia Λ, shape (m, m) [kg] or [kg·m²].
        C_x: Task-space Coriolis matrix, shape (m, m).
        G_x: Task-space gravity force, shape (m,).
        J: Task Jacobian, shape (m, n).
        J_bar: Dynamically consistent pseudo-inverse of ``J``, shape (n, m).
        N: Null-space projector ``I − J̄ J``, shape (n, n).
        damping: Damping ``λ`` added to ``J M⁻¹ Jᵀ`` before inverting it
            (0 away from singularities).
        sigma_min: Smallest eigenvalue of ``J M⁻¹ Jᵀ`` before damping.
    """

    M_x: np.ndarray
    C_x: np.ndarray
    G_x: np.ndarray
    J: np.ndarray
    J_bar: np.ndarray
    N: np.ndarray
    damping: float
    sigma_min: float


class Arm:
    """A serial arm with an end-effector frame and a task space.

    Build one with :meth:`from_urdf` or :meth:`from_robot`.

    Attributes:
        model: Pinocchio model of the chain (locked joints removed), with the
            gravity given at construction.
        name: Robot name from the URDF.
        ee_frame: End-effector frame name.
        task: Task-space name, one of :data:`TASK_DIMENSIONS`.
        source: URDF file the arm came from.
        urdf_text: The URDF text its model was built from (continuous joints
            rewritten), for whoever needs the rest of the file, e.g. visuals.
        package_dirs: Folders that ``package://`` mesh URIs resolve against.
        locked_joints: Names of the joints locked away, with their values.
        converted_continuous: Continuous joints turned into revolute ones.
    """

    def __init__(
        self,
        model: pin.Model,
        ee_frame: str,
        task: str,
        *,
        source: Path | None = None,
        urdf_text: str | None = None,
        package_dirs: Sequence[Path] = (),
        locked_joints: Mapping[str, float] | None = None,
        converted_continuous: Sequence[str] = (),
    ):
        if task not in TASK_DIMENSIONS:
            raise TaskError(
                f"unknown task {task!r}; valid tasks: {', '.join(TASK_DIMENSIONS)} "
                "(planar position, position, position + orientation)"
            )
        frames = [f.name for f in model.frames]
        if not model.existFrame(ee_frame):
            raise FrameNotFound(ee_frame, frames)
        for jid in range(1, model.njoints):
            kind = model.joints[jid].shortname()
            if kind not in SUPPORTED_JOINTS:
                raise UnsupportedJoint(model.names[jid], kind)
        if TASK_DIMENSIONS[task] > model.nv:
            raise TaskError(
                f"task {task!r} has {TASK_DIMENSIONS[task]} dimensions but the chain to "
                f"{ee_frame!r} has only {model.nv} joints; choose a task with at most "
                f"{model.nv} dimensions ({_tasks_up_to(model.nv)})"
            )
        self.model = model
        self.data = model.createData()
        self.name = model.name
        self.ee_frame = ee_frame
        self.ee_frame_id = model.getFrameId(ee_frame)
        self.task = task
        self.source = source
        self.urdf_text = urdf_text
        self.package_dirs = tuple(Path(p) for p in package_dirs)
        self.locked_joints = dict(locked_joints or {})
        self.converted_continuous = tuple(converted_continuous)

    # ------------------------------------------------------------------ loading

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        ee_frame: str | None = None,
        task: str = "xyz",
        *,
        package_dirs: Iterable[str | Path] = (),
        lock: Iterable[str] = (),
        lock_configuration: Mapping[str, float] | None = None,
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
    ) -> Arm:
        """Load an arm from a URDF file.

        Args:
            path: URDF file.
            ee_frame: End-effector frame; defaults to the last frame of the
                model (the tip of the last link in URDF order).
            task: Task space: ``"xy"``, ``"xyz"`` or ``"pose"``.
            package_dirs: Folders that ``package://`` URIs resolve against
                (only meshes use them; the dynamics need none).
            lock: Extra joints to lock, on top of those off the chain to
                ``ee_frame``.
            lock_configuration: Joint values [rad] or [m] at which locked joints
                are frozen; defaults to 0 clipped to the joint limits.
            gravity: Gravity vector in the world frame [m/s²].

        Raises:
            URDFError: Missing file, malformed XML (with its line), or a URDF
                Pinocchio rejects.
            FrameNotFound: ``ee_frame`` is not a frame of the model.
            JointNotFound: A name in ``lock`` is not a joint.
            UnsupportedJoint: A joint on the chain is not revolute/prismatic.
            TaskError: Unknown task or more task dimensions than joints.
        """
        path = Path(path)
        if not path.is_file():
            hint = " (a directory, not a file)" if path.is_dir() else ""
            raise URDFError(str(path), f"no such URDF file{hint}")
        text = path.read_text(encoding="utf-8", errors="replace")
        text, converted = _continuous_to_revolute(text, str(path))
        try:
            full = pin.buildModelFromXML(text)
        except (RuntimeError, ValueError) as e:
            raise URDFError(str(path), f"Pinocchio could not build a model: {e}") from e
        g = np.asarray(gravity, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ParameterError(
                f"gravity must be 3 finite numbers [m/s²] in the world frame, got {g.tolist()}"
            )
        full.gravity = pin.Motion(g, np.zeros(3))
        frames = [f.name for f in full.frames]
        if ee_frame is None:
            ee_frame = frames[-1]
        if not full.existFrame(ee_frame):
            raise FrameNotFound(ee_frame, frames)
        model, locked = _reduce_to_chain(full, ee_frame, lock, lock_configuration or {})
        model.name = full.name
        dirs = [Path(p) for p in package_dirs]
        return cls(
            model,
            ee_frame,
            task,
            source=path,
            urdf_text=text,
            package_dirs=dirs or [path.parent],
            locked_joints=locked,
            converted_continuous=converted,
        )

    @classmethod
    def from_robot(
        cls,
        name: str,
        ee_frame: str | None = None,
        task: str = "xyz",
        *,
        lock: Iterable[str] = (),
        lock_configuration: Mapping[str, float] | None = None,
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
    ) -> Arm:
        """Load a shipped arm (``two_link_planar``) or an ``example-robot-data`` robot.

        Args:
            name: ``two_link_planar``, or an ``example-robot-data`` URDF name
                such as ``panda``, ``ur5``, ``z1``.
            ee_frame: End-effector frame (see :meth:`from_urdf`).
            task: Task space (see :meth:`from_urdf`).
            lock: Extra joints to lock (see :meth:`from_urdf`).
            lock_configuration: Values of locked joints (see :meth:`from_urdf`).
            gravity: Gravity vector in the world frame [m/s²].

        Raises:
            RobotNotFound: With the list of names that exist.
        """
        package_dirs: list[Path] = []
        if name in shipped_robot_names():
            path = shipped_urdf(name)
        else:
            index = example_robot_index()
            if name not in index:
                raise RobotNotFound(name, [*shipped_robot_names(), *index])
            path = index[name]
            share = example_robot_data_share()
            package_dirs = [share] if share is not None else []
        return cls.from_urdf(
            path,
            ee_frame,
            task,
            package_dirs=package_dirs,
            lock=lock,
            lock_configuration=lock_configuration,
            gravity=gravity,
        )

    @classmethod
    def load(
        cls,
        robot_or_urdf: str | Path,
        ee_frame: str | None = None,
        task: str = "xyz",
        *,
        lock: Iterable[str] = (),
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
    ) -> Arm:
        """Load from a URDF path if the argument looks like one, else by robot name."""
        text = str(robot_or_urdf)
        if text.endswith(".urdf") or "/" in text or Path(text).is_file():
            return cls.from_urdf(text, ee_frame, task, lock=lock, gravity=gravity)
        return cls.from_robot(text, ee_frame, task, lock=lock, gravity=gravity)

    # --------------------------------------------------------------- structure

    @property
    def nv(self) -> int:
        """Number of joints (= nq)."""
        return int(self.model.nv)

    @property
    def task_dim(self) -> int:
        """Task dimension ``m``."""
        return TASK_DIMENSIONS[self.task]

    @property
    def is_redundant(self) -> bool:
        """True if the arm has more joints than task dimensions."""
        return self.nv > self.task_dim

    @property
    def n_bodies(self) -> int:
        """Number of moving bodies (one per joint after merging fixed links)."""
        return int(self.model.njoints - 1)

    @property
    def joint_names(self) -> list[str]:
        """Joint names, in ``q`` order."""
        return list(self.model.names[1:])

    @property
    def joint_kinds(self) -> list[str]:
        """``"revolute"`` or ``"prismatic"`` for each joint."""
        return [
            SUPPORTED_JOINTS[self.model.joints[j].shortname()] for j in range(1, self.model.njoints)
        ]

    @property
    def frame_names(self) -> list[str]:
        """All frame names of the (reduced) model."""
        return [f.name for f in self.model.frames]

    @property
    def gravity(self) -> np.ndarray:
        """Gravity in the world frame, shape (3,) [m/s²]."""
        return np.array(self.model.gravity.linear)

    @property
    def effort_limit(self) -> np.ndarray:
        """Joint torque/force limits from the URDF, shape (n,) [N·m] or [N]."""
        return np.array(self.model.effortLimit)

    @property
    def lower_limit(self) -> np.ndarray:
        """Lower joint position limits, shape (n,) [rad] or [m]."""
        return np.array(self.model.lowerPositionLimit)

    @property
    def upper_limit(self) -> np.ndarray:
        """Upper joint position limits, shape (n,) [rad] or [m]."""
        return np.array(self.model.upperPositionLimit)

    def random_configuration(self, rng: np.random.Generator) -> np.ndarray:
        """A configuration drawn uniformly within the joint limits (±π where unlimited)."""
        lo = np.maximum(self.lower_limit, -np.pi)
        hi = np.minimum(self.upper_limit, np.pi)
        return rng.uniform(lo, hi)

    def model_hash(self) -> str:
        """A hash of everything the dynamics and task kinematics depend on."""
        from .symbolic import model_fingerprint

        return model_fingerprint(self.model, self.ee_frame_id, self.task)

    # ------------------------------------------------------------ parameters

    def inertial_parameters(self) -> np.ndarray:
        """The true inertial parameters π, shape (10 · n_bodies,).

        Pinocchio's order per body: ``m, m·c_x, m·c_y, m·c_z, I_xx, I_xy, I_yy,
        I_xz, I_yz, I_zz``, with the inertia about the joint frame origin, in
        the joint frame [kg], [kg·m], [kg·m²].
        """
        return np.concatenate(
            [self.model.inertias[j].toDynamicParameters() for j in range(1, self.model.njoints)]
        )

    def with_parameters(self, pi: np.ndarray) -> Arm:
        """A copy of this arm whose bodies carry the inertial parameters ``pi``.

        Args:
            pi: Inertial parameters, shape (10 · n_bodies,), Pinocchio's order.

        Raises:
            ParameterError: Wrong shape, or a body with non-positive mass or an
                inertia about its centre of mass that is not positive definite.
        """
        pi = np.asarray(pi, dtype=float)
        if pi.shape != (10 * self.n_bodies,):
            raise ParameterError(
                f"expected {10 * self.n_bodies} inertial parameters (10 per body, "
                f"{self.n_bodies} bodies), got shape {pi.shape}"
            )
        model = self.model.copy()
        for j in range(1, model.njoints):
            block = pi[10 * (j - 1) : 10 * j]
            check_physical(block, self.model.names[j])
            model.inertias[j] = pin.Inertia.FromDynamicParameters(block)
        other = copy.copy(self)
        other.model = model
        other.data = model.createData()
        return other

    def estimated_parameters(
        self, scale: float = 1.0, spread: float = 0.0, seed: int | None = None
    ) -> np.ndarray:
        """A perturbed, physically consistent guess of π, for a controller to start from.

        Each body's whole parameter block is multiplied by
        ``scale · (1 + spread · u)`` with ``u`` uniform in [−1, 1]; scaling a
        body's mass, first moment and inertia together keeps it physical.

        Args:
            scale: Common factor, e.g. 0.5 for "half the true parameters".
            spread: Relative random spread per body, in [0, 1).
            seed: Seed of the random spread.

        Returns:
            The estimate π̂, shape (10 · n_bodies,).
        """
        if scale <= 0 or not 0 <= spread < 1:
            raise ParameterError(
                f"need scale > 0 and 0 <= spread < 1, got scale={scale}, spread={spread}"
            )
        rng = np.random.default_rng(seed)
        factors = scale * (1.0 + spread * rng.uniform(-1.0, 1.0, self.n_bodies))
        return self.inertial_parameters() * np.repeat(factors, 10)

    # ------------------------------------------------------------ kinematics

    def _kinematics(self, q: np.ndarray) -> pin.SE3:
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.ee_frame_id)

    def frame_placement(self, q: np.ndarray) -> pin.SE3:
        """World placement of the end-effector frame at ``q``."""
        return self._kinematics(np.asarray(q, dtype=float)).copy()

    def task_position(self, q: np.ndarray) -> np.ndarray:
        """Task coordinates ``x = φ(q)``, shape (m,) [m] (and [rad] for orientation)."""
        return self._task_coordinates(self._kinematics(np.asarray(q, dtype=float)))

    def _task_coordinates(self, oMf: pin.SE3) -> np.ndarray:
        """The task's coordinates of a world placement of the end-effector frame."""
        if self.task == "xy":
            return np.array(oMf.translation[:2])
        if self.task == "xyz":
            return np.array(oMf.translation)
        return np.concatenate([oMf.translation, pin.log3(oMf.rotation)])

    def task_position_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x, J)`` at ``q`` from one forward-kinematics pass; see :meth:`task_jacobian`."""
        J = self.task_jacobian(q)  # leaves the frame placement in self.data
        return self._task_coordinates(self.data.oMf[self.ee_frame_id]), J

    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Task Jacobian ``J = ∂φ/∂q``, shape (m, n).

        For ``pose`` the orientation rows are ``Jlog₃(R) J_ω`` with ``J_ω`` the
        angular rows of the frame Jacobian in the local frame.
        """
        q = np.asarray(q, dtype=float)
        pin.computeJointJacobians(self.model, self.data, q)
        oMf = pin.updateFramePlacement(self.model, self.data, self.ee_frame_id)
        J_world = pin.getFrameJacobian(
            self.model, self.data, self.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        if self.task == "xy":
            return np.array(J_world[:2])
        if self.task == "xyz":
            return np.array(J_world[:3])
        J_local = pin.getFrameJacobian(self.model, self.data, self.ee_frame_id, pin.LOCAL)
        return np.vstack([J_world[:3], pin.Jlog3(oMf.rotation) @ J_local[3:]])

    def task_jacobian_dot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Time derivative ``J̇(q, q̇)`` of the task Jacobian, shape (m, n).

        For ``pose`` the orientation rows are
        ``Hlog₃(R, ω_b) J_ω + Jlog₃(R) J̇_ω`` with ``ω_b = J_ω q̇`` the body
        angular velocity (``Hlog₃`` is the derivative of ``Jlog₃`` along ω_b).
        """
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.computeJointJacobiansTimeVariation(self.model, self.data, q, v)
        oMf = pin.updateFramePlacement(self.model, self.data, self.ee_frame_id)
        dJ_world = pin.getFrameJacobianTimeVariation(
            self.model, self.data, self.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        if self.task == "xy":
            return np.array(dJ_world[:2])
        if self.task == "xyz":
            return np.array(dJ_world[:3])
        J_local = pin.getFrameJacobian(self.model, self.data, self.ee_frame_id, pin.LOCAL)[3:]
        dJ_local = pin.getFrameJacobianTimeVariation(
            self.model, self.data, self.ee_frame_id, pin.LOCAL
        )[3:]
        R = oMf.rotation
        omega_b = J_local @ v
        rot = pin.Hlog3(R, omega_b) @ J_local + pin.Jlog3(R) @ dJ_local
        return np.vstack([dJ_world[:3], rot])

    def task_velocity(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Task velocity ``ẋ = J q̇``, shape (m,)."""
        return self.task_jacobian(q) @ np.asarray(v, dtype=float)

    # --------------------------------------------------------------- dynamics

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia ``M(q)``, shape (n, n)."""
        M = pin.crba(self.model, self.data, np.asarray(q, dtype=float))
        return np.triu(M) + np.triu(M, 1).T

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Christoffel-consistent Coriolis matrix ``C(q, q̇)`` (``Ṁ − 2C`` skew), shape (n, n)."""
        return np.array(
            pin.computeCoriolisMatrix(
                self.model, self.data, np.asarray(q, dtype=float), np.asarray(v, dtype=float)
            )
        )

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """Generalised gravity ``G(q)``, shape (n,)."""
        return np.array(
            pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, dtype=float))
        )

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``M(q) q̈ + C(q, q̇) q̇ + G(q)`` by RNEA, shape (n,)."""
        return np.array(
            pin.rnea(
                self.model,
                self.data,
                np.asarray(q, dtype=float),
                np.asarray(v, dtype=float),
                np.asarray(a, dtype=float),
            )
        )

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations ``q̈`` under torques ``tau`` by ABA, shape (n,)."""
        return np.array(
            pin.aba(
                self.model,
                self.data,
                np.asarray(q, dtype=float),
                np.asarray(v, dtype=float),
                np.asarray(tau, dtype=float),
            )
        )

    def operational_space(
        self,
        q: np.ndarray,
        v: np.ndarray,
        singular_threshold: float = 1e-6,
        max_damping: float = 1e-3,
    ) -> OperationalSpace:
        """Operational-space dynamics at ``(q, q̇)``; see :class:`OperationalSpace`.

        Near a singularity (smallest eigenvalue ``σ`` of ``J M⁻¹ Jᵀ`` below
        ``singular_threshold``) the inverse is damped,
        ``Λ = (J M⁻¹ Jᵀ + λ I)⁻¹`` with
        ``λ = max_damping · (1 − σ / singular_threshold)``, and the damping is
        reported in the result: the numbers stay finite, never a silent NaN.

        Args:
            q: Joint positions, shape (n,).
            v: Joint velocities, shape (n,).
            singular_threshold: Eigenvalue of ``J M⁻¹ Jᵀ`` below which to damp.
            max_damping: Damping at an exact singularity.
        """
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        M = self.mass_matrix(q)
        C = self.coriolis_matrix(q, v)
        G = self.gravity_torque(q)
        J = self.task_jacobian(q)
        dJ = self.task_jacobian_dot(q, v)
        Minv_Jt = np.linalg.solve(M, J.T)
        A = J @ Minv_Jt
        A = 0.5 * (A + A.T)
        sigma_min = float(np.linalg.eigvalsh(A)[0])
        damping = 0.0
        if sigma_min < singular_threshold:
            damping = max_damping * (1.0 - max(sigma_min, 0.0) / singular_threshold)
        Lam = np.linalg.inv(A + damping * np.eye(len(A)))
        J_bar = Minv_Jt @ Lam
        return OperationalSpace(
            M_x=Lam,
            C_x=J_bar.T @ C @ J_bar - Lam @ dJ @ J_bar,
            G_x=J_bar.T @ G,
            J=J,
            J_bar=J_bar,
            N=np.eye(self.nv) - J_bar @ J,
            damping=damping,
            sigma_min=sigma_min,
        )

    # -------------------------------------------------------------- symbolic

    def regressors(self, backend: str = "auto", cache_dir: str | Path | None = None) -> Regressors:
        """The CasADi regressors of this arm, built once and cached on disk.

        Args:
            backend: ``"auto"`` (compiled C where a compiler exists, else
                CasADi's virtual machine), ``"compiled"`` or ``"vm"``.
            cache_dir: Cache folder; defaults to ``$ILC_PIN_CACHE`` or
                ``~/.cache/ilc-pin``.
        """
        from .symbolic import Regressors

        return Regressors.for_arm(self, backend=backend, cache_dir=cache_dir)

    def __repr__(self) -> str:
        return (
            f"Arm({self.name!r}, ee_frame={self.ee_frame!r}, task={self.task!r}, "
            f"nv={self.nv}, task_dim={self.task_dim})"
        )


def check_physical(block: np.ndarray, body: str) -> None:
    """Raise :class:`ParameterError` if a body's 10 parameters are not physical.

    Physical means ``m > 0`` and the inertia about the centre of mass is
    positive definite and satisfies the triangle inequalities.
    """
    m = block[0]
    if not np.all(np.isfinite(block)):
        raise ParameterError(f"body {body!r}: parameters are not finite: {block}")
    if m <= 0:
        raise ParameterError(f"body {body!r}: mass must be positive, got {m}")
    c = block[1:4] / m
    Ixx, Ixy, Iyy, Ixz, Iyz, Izz = block[4:]
    I_o = np.array([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]])
    S = pin.skew(c)
    I_c = I_o + m * S @ S  # parallel-axis theorem back to the centre of mass
    eig = np.linalg.eigvalsh(I_c)
    tol = 1e-12 * max(1.0, abs(eig).max())
    if eig[0] <= -tol or 2 * eig.max() > eig.sum() + tol:
        raise ParameterError(
            f"body {body!r}: inertia about the centre of mass has principal moments "
            f"{eig}; they must be positive and satisfy the triangle inequality"
        )


def _tasks_up_to(n: int) -> str:
    return ", ".join(t for t, m in TASK_DIMENSIONS.items() if m <= n) or "none"


def _continuous_to_revolute(text: str, path: str) -> tuple[str, list[str]]:
    """Check the XML and rewrite continuous joints as unlimited revolute ones.

    Returns:
        The URDF text to give Pinocchio, and the names of the joints rewritten.

    Raises:
        URDFError: Malformed XML (with the parser's line) or no ``<robot>`` root.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        line, column = e.position
        raise URDFError(path, f"malformed XML at column {column}: {e.msg}", line=line) from e
    if root.tag != "robot":
        raise URDFError(path, f"root element is <{root.tag}>, a URDF needs <robot>", line=1)
    converted = []
    for joint in root.iter("joint"):
        if joint.get("type") != "continuous":
            continue
        joint.set("type", "revolute")
        limit = joint.find("limit")
        if limit is None:
            limit = ET.SubElement(joint, "limit", effort="0", velocity="0")
        limit.set("lower", f"{-_UNLIMITED:g}")
        limit.set("upper", f"{_UNLIMITED:g}")
        converted.append(joint.get("name", "?"))
    if not converted:
        return text, []
    return ET.tostring(root, encoding="unicode"), converted


def _reduce_to_chain(
    full: pin.Model,
    ee_frame: str,
    lock: Iterable[str],
    lock_configuration: Mapping[str, float],
) -> tuple[pin.Model, dict[str, float]]:
    """Lock every joint off the chain to ``ee_frame``, plus those in ``lock``."""
    names = list(full.names)
    for name in [*lock, *lock_configuration]:
        if name not in names[1:]:
            raise JointNotFound(name, names[1:])
    chain = set()
    jid = full.frames[full.getFrameId(ee_frame)].parentJoint
    while jid > 0:
        chain.add(jid)
        jid = full.parents[jid]
    to_lock = [j for j in range(1, full.njoints) if j not in chain or names[j] in set(lock)]
    q_ref = pin.neutral(full)
    locked: dict[str, float] = {}
    for j in to_lock:
        joint = full.joints[j]
        if joint.nq != 1:
            # multi-DoF joints off the chain are frozen at their neutral value
            locked[names[j]] = float("nan")
            continue
        lo, hi = full.lowerPositionLimit[joint.idx_q], full.upperPositionLimit[joint.idx_q]
        value = float(np.clip(lock_configuration.get(names[j], 0.0), lo, hi))
        q_ref[joint.idx_q] = value
        locked[names[j]] = value
    if not to_lock:
        return full.copy(), locked
    return pin.buildReducedModel(full, to_lock, q_ref), locked
