"""Arms: a URDF (file or robot name) as a Pinocchio model of one chain with a task space.

An :class:`Arm` owns one Pinocchio model of the chain from the base to an
end-effector frame (see :mod:`ilc_pin.model.loading` for how a URDF is
reduced to it) and the task coordinates ``x = φ(q)`` of that frame (see
:mod:`ilc_pin.model.task`). All numerics here are Pinocchio's; the CasADi
derivation of the same quantities lives in :mod:`ilc_pin.symbolic` and is
checked against these.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..arrays import floats, show
from ..atomic import checked_path
from ..errors import InputError
from . import parameters
from . import task as task_space
from .frames import frame_index, unique_frame_names
from .kinematics import TaskKinematics
from .kinematics import joint_vector as _joints
from .loading import LoadedChain, find_robot, is_urdf_path, load_chain
from .operational_space import OperationalSpace, operational_space
from .structure import SUPPORTED_JOINTS, TASK_DIMENSIONS, check_chain, structure_hash
from .wrench import WrenchSensing


class Arm(WrenchSensing, TaskKinematics):
    """A serial arm with an end-effector frame and a task space.

    Build one with :meth:`from_urdf`, :meth:`from_robot` or :meth:`load`.

    Args:
        chain: The loaded chain (:class:`~ilc_pin.model.loading.LoadedChain`).
        task: Task-space name, one of :data:`~ilc_pin.model.structure.TASK_DIMENSIONS`.
        source: URDF file the arm came from.
        package_dirs: Folders that ``package://`` mesh URIs resolve against.

    Attributes:
        model: Pinocchio model of the chain (locked joints removed), gravity set.
        name, ee_frame, task, source, package_dirs: As given or loaded.
        urdf_text: The URDF text its model was built from, e.g. for visuals.
        locked_joints, converted_continuous, estimated_effort: As loaded
            (see :class:`~ilc_pin.model.loading.LoadedChain`).
        orientation_centre: The centre ``R_c`` of the ``"pose"`` task's
            orientation chart, ``log₃(R R_cᵀ)``, shape (3, 3): the identity
            (the absolute rotation vector) unless set by
            :meth:`~ilc_pin.model.kinematics.TaskKinematics.with_orientation_centre`
            (see :mod:`ilc_pin.model.task`).
    """

    def __init__(
        self,
        chain: LoadedChain,
        task: str,
        *,
        source: Path | None = None,
        package_dirs: Sequence[Path] = (),
    ):
        check_chain(chain.model, chain.ee_frame, task)
        self.model = chain.model
        self.data = self.model.createData()
        self.name = self.model.name
        self.ee_frame = chain.ee_frame
        self.ee_frame_id = frame_index(self.model, chain.ee_frame)
        self.task = task
        self.source = source
        self.urdf_text = chain.text
        self.package_dirs = tuple(Path(p) for p in package_dirs)
        self.locked_joints = dict(chain.locked_joints)
        self.converted_continuous = tuple(chain.converted_continuous)
        self.estimated_effort = dict(chain.estimated_effort)
        self.orientation_centre = task_space.IDENTITY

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
        effort_limit: float | Sequence[float] | None = None,
    ) -> Arm:
        """Load an arm from a URDF file (see :func:`~ilc_pin.model.loading.load_chain`).

        Args:
            path: URDF file.
            ee_frame: End-effector frame (default: the tip of the arm's own chain,
                see :func:`~ilc_pin.model.frames.default_ee_frame`).
            task: ``"xy"``, ``"xyz"`` or ``"pose"`` (orientation in the absolute
                chart until
                :meth:`~ilc_pin.model.kinematics.TaskKinematics.with_orientation_centre`).
            package_dirs: Folders ``package://`` mesh URIs resolve against
                (default: the URDF's folder); the dynamics need none.
            lock: Joints to lock, on top of those off the chain to ``ee_frame``.
            lock_configuration: Values [rad] or [m] of locked joints (default 0, clipped).
            gravity: Gravity in the world frame [m/s²].
            effort_limit: Effort limits of the chain's joints, instead of the URDF's.

        Raises:
            ModelError: A missing, malformed or unsupported URDF (``URDFError``,
                ``UnsupportedJoint``), an unknown frame or joint, or a task the
                chain cannot do (``TaskError``).
        """
        path = checked_path(path, "a URDF path")
        lock, package_dirs = _checked_load(ee_frame, task, lock, gravity, package_dirs)
        _check_lock_configuration(lock_configuration)
        chain = load_chain(
            path, ee_frame, lock=lock, lock_configuration=lock_configuration, gravity=gravity,
            effort_limit=effort_limit,
        )  # fmt: skip
        return cls(
            chain, task, source=path, package_dirs=[Path(p) for p in package_dirs] or [path.parent]
        )

    @classmethod
    def from_robot(
        cls,
        name: str,
        ee_frame: str | None = None,
        task: str = "xyz",
        *,
        package_dirs: Iterable[str | Path] = (),
        lock: Iterable[str] = (),
        lock_configuration: Mapping[str, float] | None = None,
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
        effort_limit: float | Sequence[float] | None = None,
    ) -> Arm:
        """Load a shipped arm (``two_link_planar``) or an ``example-robot-data`` robot.

        ``name`` is ``two_link_planar`` or an ``example-robot-data`` URDF name
        such as ``panda``, ``ur5``, ``z1``; the other arguments are those of
        :meth:`from_urdf`.

        Raises:
            RobotNotFound: With the list of names that exist.
        """
        checked_path(name, "a robot name such as 'panda'")
        lock, package_dirs = _checked_load(ee_frame, task, lock, gravity, package_dirs)
        path, dirs = find_robot(name)
        return cls.from_urdf(
            path, ee_frame, task, package_dirs=[*package_dirs, *dirs], lock=lock,
            lock_configuration=lock_configuration, gravity=gravity, effort_limit=effort_limit,
        )  # fmt: skip

    @classmethod
    def load(
        cls,
        robot_or_urdf: str | Path,
        ee_frame: str | None = None,
        task: str = "xyz",
        **options: Any,
    ) -> Arm:
        """:meth:`from_urdf` if the argument names a URDF file, else :meth:`from_robot`.

        ``options`` are the keyword arguments of :meth:`from_urdf`.
        """
        checked_path(robot_or_urdf, "an arm (a robot name or a URDF path)")
        load = cls.from_urdf if is_urdf_path(robot_or_urdf) else cls.from_robot
        return load(str(robot_or_urdf), ee_frame, task, **options)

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
            SUPPORTED_JOINTS[self.model.joints[j].shortname()] for j in range(1, self.n_bodies + 1)
        ]

    @property
    def frame_names(self) -> list[str]:
        """All frame names of the (reduced) model, each once."""
        return unique_frame_names(self.model)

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

    @property
    def sampling_range(self) -> tuple[np.ndarray, np.ndarray]:
        """The joint limits ``(lower, upper)``, ±π where wider (an unlimited revolute joint)."""
        return np.maximum(self.lower_limit, -np.pi), np.minimum(self.upper_limit, np.pi)

    def random_configuration(self, rng: np.random.Generator) -> np.ndarray:
        """A configuration drawn uniformly within :attr:`sampling_range`."""
        return rng.uniform(*self.sampling_range)

    def model_hash(self) -> str:
        """A hash of everything the dynamics and task kinematics depend on, but the inertias."""
        return structure_hash(self.model, self.ee_frame_id, self.task, self.orientation_centre)

    def inertial_parameters(self) -> np.ndarray:
        """The true inertial parameters π, shape (10 · n_bodies,); see :mod:`.parameters`."""
        return parameters.inertial_parameters(self.model)

    def with_parameters(self, pi: np.ndarray) -> Arm:
        """A copy of this arm whose bodies carry the inertial parameters ``pi``.

        Raises:
            ParameterError: Wrong shape, or a body with non-positive mass or an
                inertia about its centre of mass that is not positive definite.
        """
        other = copy.copy(self)
        other.model = parameters.with_parameters(self.model, pi)
        other.data = other.model.createData()
        return other

    def estimated_parameters(
        self, scale: float = 1.0, spread: float = 0.0, seed: int | None = None
    ) -> np.ndarray:
        """A perturbed, physically consistent guess of π (:func:`.parameters.scaled_parameters`)."""
        return parameters.scaled_parameters(self.inertial_parameters(), scale, spread, seed)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia ``M(q)``, shape (n, n)."""
        M = pin.crba(self.model, self.data, _joints(self, q))
        return np.triu(M) + np.triu(M, 1).T

    def kinetic_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """``½ q̇ᵀ M(q) q̇`` [J] at ``q`` moving with ``v`` (Pinocchio's, no matrix formed)."""
        q, v = _joints(self, q), _joints(self, v, "v")
        return float(pin.computeKineticEnergy(self.model, self.data, q, v))

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Christoffel-consistent Coriolis matrix ``C(q, q̇)`` (``Ṁ − 2C`` skew), shape (n, n)."""
        q, v = _joints(self, q), _joints(self, v, "v")
        return np.array(pin.computeCoriolisMatrix(self.model, self.data, q, v))

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """Generalised gravity ``G(q)``, shape (n,)."""
        q = _joints(self, q)
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, q))

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``M(q) q̈ + C(q, q̇) q̇ + G(q)`` by RNEA, shape (n,)."""
        q, v, a = _joints(self, q), _joints(self, v, "v"), _joints(self, a, "a")
        return np.array(pin.rnea(self.model, self.data, q, v, a))

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations ``q̈`` under torques ``tau`` by ABA, shape (n,)."""
        q, v, tau = _joints(self, q), _joints(self, v, "v"), _joints(self, tau, "tau")
        return np.array(pin.aba(self.model, self.data, q, v, tau))

    def operational_space(
        self,
        q: np.ndarray,
        v: np.ndarray,
        singular_threshold: float = 1e-6,
        max_damping: float = 1e-3,
    ) -> OperationalSpace:
        """Operational-space dynamics at ``(q, q̇)`` (n,); see :mod:`.operational_space`."""
        q, v = _joints(self, q), _joints(self, v, "v")
        return operational_space(
            self.mass_matrix(q),
            self.coriolis_matrix(q, v),
            self.gravity_torque(q),
            self.task_jacobian(q),
            self.task_jacobian_dot(q, v),
            singular_threshold,
            max_damping,
        )

    def __repr__(self) -> str:
        return (
            f"Arm({self.name!r}, ee_frame={self.ee_frame!r}, task={self.task!r}, "
            f"nv={self.nv}, task_dim={self.task_dim})"
        )


def _check_load_arguments(ee_frame: Any, task: Any, lock: Any, gravity: Any) -> tuple[str, ...]:
    """Refuse arguments of :meth:`Arm.from_urdf` of the wrong type, before anything is read.

    Returns:
        The joints to lock, as a tuple (``lock`` may be a generator).

    Raises:
        InputError: ``ee_frame`` or ``task`` not a str, ``lock`` not a list of
            joint names, ``gravity`` not numbers.
    """
    if ee_frame is not None and not isinstance(ee_frame, str):
        raise InputError(f"ee_frame must be a frame name (str) or None; got {show(ee_frame)}")
    if not isinstance(task, str):
        raise InputError(f"task must be one of {', '.join(TASK_DIMENSIONS)}; got {show(task)}")
    if isinstance(lock, str) or not isinstance(lock, Iterable):
        raise InputError(f"lock must be a list of joint names, e.g. lock=['j1']; got {show(lock)}")
    names = list(lock)
    if not all(isinstance(n, str) for n in names):
        raise InputError(f"lock must be a list of joint names (str); got {show(names)}")
    floats(gravity, "gravity must be 3 finite numbers [m/s²] in the world frame")
    return tuple(names)


def _checked_folders(folders: Any) -> tuple[Path, ...]:
    """``package_dirs`` as paths.

    Raises:
        InputError: Not a list of paths.
    """
    if isinstance(folders, (str, os.PathLike)) or not isinstance(folders, Iterable):
        raise InputError(f"package_dirs must be a list of folders; got {show(folders)}")
    return tuple(checked_path(f, "each of package_dirs") for f in folders)


def _check_lock_configuration(values: Any) -> None:
    """Refuse a ``lock_configuration`` that is not joint names mapped to finite numbers.

    Raises:
        InputError: Naming what was given.
    """
    if values is None:
        return
    if not isinstance(values, Mapping) or not all(
        isinstance(k, str)
        and isinstance(v, (int, float))
        and not isinstance(v, bool)
        and np.isfinite(v)
        for k, v in values.items()
    ):
        raise InputError(
            "lock_configuration must map joint names to finite values [rad] or [m], e.g. "
            f"{{'j1': 0.5}}; got {show(values)}"
        )


def _checked_load(
    ee_frame: Any, task: Any, lock: Any, gravity: Any, package_dirs: Any
) -> tuple[tuple[str, ...], tuple[Path, ...]]:
    """The joints to lock and the package folders, once the arguments of a load are checked.

    Raises:
        InputError: See :func:`_check_load_arguments` and :func:`_checked_folders`.
    """
    return _check_load_arguments(ee_frame, task, lock, gravity), _checked_folders(package_dirs)
