"""The sections of a scenario file: one typed record per TOML table, with its defaults and limits.

:mod:`ilc_pin.experiment.scenario` reads a scenario file into these records
(:data:`SECTIONS` names them); each record checks its own values when it is
made, and the keys' limits are in their docstrings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from ..arrays import Matrix, Point, Vector
from ..control.gains import ControllerGains
from ..cost import Cost
from ..environments import Environment, ForceSensor, environment_type
from ..errors import ConfigError
from ..hardware import engine as _realtime  # noqa: F401 - registers engine = "realtime"
from ..sim.engines import ENGINES
from .limits import (
    MAX_DEGREE,
    MAX_SEED,
    MAX_SUBSTEPS,
    MAX_TRIALS,
)
from .schema import limit, suggest

_SEED = limit(0, MAX_SEED)
_SUBSTEPS_WHY = "each substep is unrolled into the generated code of the compiled step"


@dataclass(frozen=True, kw_only=True)
class ArmSection:
    """``[arm]``: which arm, which frame and task, where it starts, what the controller believes.

    Attributes:
        robot: A shipped or ``example-robot-data`` robot name (or give ``urdf``).
        urdf: A URDF file (relative to the scenario file's folder).
        package_dirs: Folders ``package://`` mesh URIs resolve against
            (relative to the scenario file's folder).
        ee_frame: End-effector frame (default: the tip of the arm's own chain).
        task: ``"xy"``, ``"xyz"`` or ``"pose"``.
        gravity: Gravity in the world frame [m/s²].
        q0: Start configuration [rad] or [m], one entry per joint (default:
            :func:`~ilc_pin.model.posture.default_start`).
        effort_limit: Effort limits [N·m] or [N], one or per joint, instead
            of the URDF's.
        estimate_scale: The controller's initial estimate is the true
            parameters times this (> 0).
        estimate_spread: Relative random spread of that estimate per body,
            from 0 to below 1.
        estimate_seed: Seed of the spread, from 0 to 2⁶³ − 1.
        lock: Joints to lock on top of those off the chain.
    """

    robot: str | None = None
    urdf: str | None = None
    package_dirs: list[str] = field(default_factory=list)
    ee_frame: str | None = None
    task: Literal["xy", "xyz", "pose"] = "xy"
    gravity: Point = (0.0, 0.0, -9.81)
    q0: Point | None = None
    effort_limit: Vector | None = None
    estimate_scale: float = field(default=1.0, metadata=limit(0, low_open=True))
    estimate_spread: float = field(default=0.0, metadata=limit(0, 1, high_open=True))
    estimate_seed: int = field(default=0, metadata=_SEED)
    lock: list[str] = field(default_factory=list)


@dataclass(frozen=True, kw_only=True)
class ImpedanceSection:
    """``[impedance]``: the target model ``M_D ẍ + C_D ẋ + G_D (x − x_r) = f_ext`` (eq. 6).

    Attributes:
        M_D: Desired inertia [kg]: scalar, diagonal or matrix.
        C_D: Desired damping [N·s/m].
        G_D: Desired stiffness [N/m].
        xi: Which root becomes Ξ: ``"larger"`` or ``"smaller"``.
    """

    M_D: Matrix
    C_D: Matrix
    G_D: Matrix
    xi: Literal["larger", "smaller"] = "larger"


@dataclass(frozen=True, kw_only=True)
class PlantSection:
    """``[plant]``: how the simulated arm differs from the model the controller is given.

    Attributes:
        mass_scale: The true links are this much heavier (or lighter), from
            0.001 to 1000.
        friction: Unmodelled viscous joint friction [N·m·s/rad], one or per
            joint, >= 0.
        substeps: RK4 steps of the plant per control period, from 1 to 64
            (:data:`~.limits.MAX_SUBSTEPS`: each is unrolled into the generated code
            of the compiled step).
        engine: What integrates the plant (:mod:`ilc_pin.sim.engines`):
            ``"auto"`` (the compiled closed loop where it applies, else
            Python), ``"compiled"``, ``"python"``, ``"mujoco"`` (MuJoCo, an
            independent plant with its own contact: the ``mujoco`` extra),
            ``"realtime"`` (the stand-in robot by the wall clock, as on
            hardware: :mod:`ilc_pin.hardware.engine`), or the name of an engine registered with
            :func:`~ilc_pin.sim.engines.register_engine`.
    """

    mass_scale: float = field(default=1.0, metadata=limit(1e-3, 1e3))
    friction: Vector = field(default=0.0, metadata=limit(0))
    substeps: int = field(
        default=1,
        metadata=limit(
            1, MAX_SUBSTEPS, why=_SUBSTEPS_WHY, fix="raise [controller] rate for a finer step"
        ),
    )

    engine: str = "auto"

    def __post_init__(self) -> None:
        if not self.mass_scale > 0:
            raise ConfigError(f"[plant] mass_scale must be positive, got {self.mass_scale}")
        if self.substeps < 1:
            raise ConfigError(f"[plant] substeps must be at least 1, got {self.substeps}")
        if self.engine == "mujoco" and "mujoco" not in ENGINES:
            raise ConfigError(
                "[plant] engine = 'mujoco' needs MuJoCo: pip install 'ilc-pin[mujoco]'"
            )
        if self.engine != "auto" and self.engine not in ENGINES:
            raise ConfigError(
                "[plant] "
                + suggest(self.engine, ["auto", *dict.fromkeys([*ENGINES, "mujoco"])], "engine")
            )


@dataclass(frozen=True, kw_only=True)
class TaskTrajectorySection:
    """``[task_trajectory]``: the point-to-point motion ``x_t`` the cost tracks.

    Attributes:
        start: Start point [m], relative to the end effector at ``q0``.
        end: End point [m].
        duration: Trial length [s], > 0; its samples (``rate × duration`` on
            the arm, ``duration / 1 ms`` on the ideal plant) at most
            :data:`~.limits.MAX_SAMPLES` (10⁷).
        profile: ``"quadratic"`` (the paper's eq. 43), ``"linear"`` or ``"quintic"``.
    """

    start: Point
    end: Point
    duration: float = field(metadata=limit(0, low_open=True))
    profile: Literal["quadratic", "linear", "quintic"] = "quadratic"


@dataclass(frozen=True, kw_only=True)
class BezierSection:
    """``[reference]`` of ``type = "bezier"``: eq. (8–9) with fixed end points.

    Attributes:
        degree: N from 2 to 20 (:data:`~.limits.MAX_DEGREE`); θ holds the N − 1 free
            control points.
        theta0: Initial θ: (N − 1) · m numbers, the free control points one
            after another.
    """

    degree: int = field(
        default=2,
        metadata=limit(
            2, MAX_DEGREE, why="each free control point adds one probe trial per task "
            "coordinate to every learning step", fix="use a lower degree",
        ),
    )  # fmt: skip
    theta0: Vector


@dataclass(frozen=True, kw_only=True)
class QuinticBlendSection:
    """``[reference]`` of ``type = "quintic_blend"``: the experiment's ``base + p(t) θ direction``.

    Attributes:
        base: Offset [m].
        direction: Displacement per unit θ [m].
        theta0: Initial θ (one number).
    """

    base: Point
    direction: Point
    theta0: Vector


REFERENCE_TYPES: dict[str, type] = {"bezier": BezierSection, "quintic_blend": QuinticBlendSection}
"""The ``type`` names of ``[reference]`` sections."""


@dataclass(frozen=True, kw_only=True)
class LearningSection:
    """``[learning]``: the learner, its budget and the plant its trials run on.

    The learners' own options default to None: the learner's defaults apply
    (:class:`~ilc_pin.learning.paper.PaperLearner`,
    :class:`~ilc_pin.learning.trust_region.TrustRegionLearner`).

    Attributes:
        learner: ``"trust-region"`` or ``"paper"``.
        trials: Trial budget, from 1 to 10000 (:data:`~.limits.MAX_TRIALS`).
        plant: ``"arm"`` (the true arm under the controller) or ``"ideal"``
            (the target impedance itself).
        sigma0: Paper law: learning rate of the first iteration (> 0).
        kappa: Paper law: fraction of the linear step to V = 0, in (0, 2).
        safeguard: Paper law: refuse steps that raise V.
        difference: Trust region: relative finite-difference step, from 1e-8
            to 1 (smaller steps drown in rounding, and 0 gives no difference).
        predict: Trust region: choose steps by predicted trials.
        substeps: RK4 steps per sample of the ideal plant (1 ms; on the arm,
            of the learner's model at the control rate), from 1 to 64
            (:data:`~.limits.MAX_SUBSTEPS`); samples × substeps at most
            :data:`~.limits.MAX_MODEL_STEPS` (10⁷).
        impedance: Trust region: target-impedance parameters learned with
            the reference, any of ``"M_D"``, ``"C_D"``, ``"G_D"``
            (:mod:`ilc_pin.experiment.impedance_search`); empty: the
            reference alone, as in the paper.
        impedance_per_axis: Learn each task axis's value of them (diagonal
            impedances only) instead of one factor per parameter.
        max_force: Trust region: the next trial's predicted peak ``|f|`` at
            most this [N] (None: no limit); see :mod:`ilc_pin.learning.safety`.
        max_cost_ratio: Trust region: the next trial's predicted V at most
            this times the best V so far (at least 1); a proposal that breaks
            either limit is shrunk towards the best θ.
    """

    learner: Literal["paper", "trust-region"] = "trust-region"
    trials: int = field(
        default=20,
        metadata=limit(
            1, MAX_TRIALS, fix="run fewer trials (a new run can start from this one's best θ)"
        ),
    )
    plant: Literal["arm", "ideal"] = "arm"
    sigma0: float | None = field(default=None, metadata=limit(0, low_open=True))
    kappa: float | None = field(default=None, metadata=limit(0, 2, low_open=True, high_open=True))
    safeguard: bool | None = None
    difference: float | None = field(
        default=None,
        metadata=limit(1e-8, 1, why="a relative step; 0.01 is usual", fix="give 0.01"),
    )
    predict: bool = True
    substeps: int = field(
        default=1,
        metadata=limit(
            1, MAX_SUBSTEPS, why="the ideal plant is integrated in Python",
            fix="use fewer substeps",
        ),
    )  # fmt: skip

    impedance: list[str] = field(default_factory=list)
    impedance_per_axis: bool = False
    max_force: float | None = field(default=None, metadata=limit(0, low_open=True))
    max_cost_ratio: float = field(
        default=2.0, metadata=limit(1, why="a multiple of the best V", fix="give 2")
    )

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ConfigError(f"[learning] trials must be at least 1, got {self.trials}")
        if self.substeps < 1:
            raise ConfigError(f"[learning] substeps must be at least 1, got {self.substeps}")
        names = ("M_D", "C_D", "G_D")
        for name in self.impedance:
            if name not in names:
                raise ConfigError("[learning] impedance: " + suggest(str(name), names, "parameter"))
        if len(set(self.impedance)) != len(self.impedance):
            raise ConfigError(f"[learning] impedance names a parameter twice: {self.impedance}")
        if self.impedance and self.learner != "trust-region":
            raise ConfigError(
                "[learning] impedance is learned by the trust-region learner only; set "
                'learner = "trust-region" or drop impedance'
            )


@dataclass(frozen=True)
class EnvironmentSection:
    """``[environment]``: a registered environment type and its checked constructor arguments."""

    type: str
    values: dict[str, Any]

    def build(self, task_dim: int) -> Environment:
        """The environment, for a task of ``task_dim`` coordinates."""
        return environment_type(self.type).from_config(self.values, task_dim)


@dataclass(frozen=True)
class SensorSection:
    """``[sensor]``: the arguments of :class:`~ilc_pin.environments.sensor.ForceSensor`."""

    values: dict[str, Any]

    def build(self) -> ForceSensor:
        """A fresh sensor (its noise generator restarts at its seed)."""
        return ForceSensor(**self.values)


SECTIONS: dict[str, type] = {
    "arm": ArmSection,
    "impedance": ImpedanceSection,
    "controller": ControllerGains,
    "environment": EnvironmentSection,
    "sensor": SensorSection,
    "plant": PlantSection,
    "task_trajectory": TaskTrajectorySection,
    "reference": BezierSection,
    "cost": Cost,
    "learning": LearningSection,
}
"""Every section of a scenario and the record that holds it."""
