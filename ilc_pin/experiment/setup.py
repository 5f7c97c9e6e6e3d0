"""What a scenario builds: the arm, the target impedance, the environment, the references, the cost.

``arm`` is the model the controller is given (kinematics, regressor
structure, effort limits, and its initial estimate); ``true_arm`` and
``friction`` are the plant's, which may differ from it (``[plant]``
section): the controller never sees them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.controller import AdaptiveImpedanceController
from ..control.gains import ControllerGains
from ..control.impedance import TargetImpedance
from ..cost import Cost
from ..environments.base import Environment
from ..environments.sensor import ForceSensor
from ..errors import ConfigError, InputError
from ..model.arm import Arm
from ..model.posture import check_start, default_start
from ..model.structure import TASK_COORDINATES
from ..model.task import TURN_MARGIN, chart_centre
from ..sim.ideal import check_ideal_contact
from ..sim.trial import check_arm_contact
from ..trajectory import Bezier, PointToPoint, QuinticBlend, Reference
from .impedance_search import ImpedanceSearch
from .scenario import Scenario
from .sections import BezierSection

IDEAL_PERIOD = 1e-3
"""Sampling period of ideal-plant trials [s]."""


@dataclass
class Setup:
    """Everything a scenario builds (see :func:`~.setup.build`).

    Attributes:
        scenario: The scenario.
        arm: The model the controller is given.
        q0: Start configuration, (n,).
        impedance: The target impedance.
        gains: The controller's gains.
        environment: The environment (in task coordinates from the start point).
        sensor: The force sensor, or None for a perfect one.
        task: The task trajectory ``x_t``.
        reference: The parameterised reference ``x_r(t; θ)``.
        theta0: The learner's first θ.
        cost: The cost weights of eq. (7).
        initial_estimate: The controller's initial π̂.
        true_arm: The plant.
        friction: The plant's viscous joint friction [N·m·s/rad], (n,).
        substeps: The plant's RK4 steps per control period.
        search: The target-impedance parameters learned with θ
            (``[learning] impedance``), or None.
    """

    scenario: Scenario
    arm: Arm
    q0: np.ndarray
    impedance: TargetImpedance
    gains: ControllerGains
    environment: Environment
    sensor: ForceSensor | None
    task: PointToPoint
    reference: Reference
    theta0: np.ndarray
    cost: Cost
    initial_estimate: np.ndarray
    true_arm: Arm
    friction: np.ndarray
    substeps: int = 1
    search: ImpedanceSearch | None = None

    @property
    def origin(self) -> np.ndarray:
        """The task origin (the end effector at ``q0``)."""
        return self.arm.task_position(self.q0)

    def choices(self) -> dict:
        """What the run drives: ``summary.json``'s ``"arm"`` block, and the lines a run prints.

        Returns:
            ``ee_frame``, ``chain`` (the driven joints, base to tip),
            ``locked_joints`` (name: value [rad] or [m]; NaN for a multi-DoF
            joint at its neutral), ``q0`` [rad] or [m], and ``picked``: which
            of ``ee_frame`` and ``q0`` ilc-pin's defaults chose because the
            scenario named none (:func:`~ilc_pin.model.frames.default_ee_frame`,
            :func:`~ilc_pin.model.posture.default_start`).
        """
        named = self.scenario.arm
        return {
            "ee_frame": self.arm.ee_frame,
            "chain": self.arm.joint_names,
            "locked_joints": dict(self.arm.locked_joints),
            "q0": [float(v) for v in self.q0],
            "picked": [k for k in ("ee_frame", "q0") if getattr(named, k) is None],
        }

    def controller(self) -> AdaptiveImpedanceController:
        """A fresh controller starting from the scenario's initial estimate."""
        return AdaptiveImpedanceController(
            self.arm, self.impedance, self.initial_estimate, self.gains, origin=self.origin
        )

    def neutral_theta(self) -> np.ndarray:
        """θ whose reference is closest to the task (learners back off towards it)."""
        return self.reference.fit(self.task)

    def learned_start(self, theta: np.ndarray) -> np.ndarray:
        """The learner's vector for θ with the scenario's impedance: θ, then η = 0 if searched."""
        return theta if self.search is None else self.search.start(theta)

    def trial_of(self, z: np.ndarray) -> tuple[np.ndarray, TargetImpedance]:
        """The reference's θ and the target impedance of a learned vector ``z``.

        Raises:
            UnstableGains: The impedance of ``z`` has no real factorisation.
        """
        if self.search is None:
            return np.asarray(z, dtype=float), self.impedance
        theta, eta = self.search.split(z)
        return theta, self.search.impedance(eta)


def _impedance_search(
    scenario: Scenario, impedance: TargetImpedance, n_theta: int
) -> ImpedanceSearch | None:
    """What of the target impedance the learner searches with θ, or None (θ alone)."""
    learning = scenario.learning
    if not learning.impedance:
        return None
    return ImpedanceSearch(
        impedance,
        tuple(learning.impedance),
        learning.impedance_per_axis,
        scenario.impedance.xi,
        n_theta,
    )


def load_arm(scenario: Scenario) -> Arm:
    """The arm of a scenario's ``[arm]`` section."""
    a = scenario.arm
    source = a.urdf or a.robot  # a URDF (say from the command line) replaces the robot name
    if source is None:
        raise ConfigError("[arm] needs 'robot' (a robot name) or 'urdf' (a URDF file)")
    load = Arm.from_robot if a.urdf is None else Arm.from_urdf
    return load(
        source, a.ee_frame, a.task, package_dirs=a.package_dirs, lock=a.lock,
        gravity=a.gravity, effort_limit=a.effort_limit,
    )  # fmt: skip


def build(scenario: Scenario) -> Setup:
    """Make the arm, impedance, environment, trajectories, cost and controller of a scenario.

    Raises:
        ConfigError: Values that fit their sections but not each other (a
            ``q0`` of the wrong length, too few control ticks, ...).
        ModelError: The arm cannot be loaded.
        UnstableGains: An environment too stiff for the plant's RK4 step
            (:func:`check_contact_step`).
    """
    if not isinstance(scenario, Scenario):
        raise InputError(
            f"build needs a Scenario (Scenario.load(name)); got {type(scenario).__name__}"
        )
    arm = load_arm(scenario)
    scenario.check_size(arm.nv, 10 * arm.n_bodies)  # exact now that the arm is known
    q0 = default_start(arm) if scenario.arm.q0 is None else np.asarray(scenario.arm.q0, dtype=float)
    m = arm.task_dim
    imp = scenario.impedance
    impedance = TargetImpedance.create(imp.M_D, imp.C_D, imp.G_D, m, xi=imp.xi)
    gains = scenario.controller
    limit = 0.0 if gains.torque_rate_limit is None else gains.torque_rate_limit
    limits = np.atleast_1d(np.asarray(limit, dtype=float))
    if limits.size not in (1, arm.nv):
        raise ConfigError(
            f"[controller] torque_rate_limit has {limits.size} entries for the arm's {arm.nv} "
            "joints; give one number [N·m/s] or one per joint"
        )
    t = scenario.task_trajectory
    task = PointToPoint(t.start, t.end, t.duration, t.profile)
    if task.dim != m:
        raise ConfigError(
            f"[task_trajectory] start and end have {task.dim} entries, but the {arm.task!r} "
            f"task has {m} ({TASK_COORDINATES[arm.task]}); give {m}, or choose the task "
            "the scenario was written for"
        )
    arm = _centred(arm, q0, task)
    check_start(arm, q0, "[arm] q0")
    if gains.rate * task.duration < 10:
        raise ConfigError(
            f"[controller] rate = {gains.rate:g} Hz gives fewer than 10 control ticks in "
            f"the {task.duration:g} s trial; raise the rate (1000 Hz is usual)"
        )
    reference, theta0 = _reference(scenario, task)
    scenario.cost.matrices(m)  # refuse weights that are not positive definite now, not at trial end
    a = scenario.arm
    estimate = arm.estimated_parameters(a.estimate_scale, a.estimate_spread, a.estimate_seed)
    plant = scenario.plant
    true_arm = arm
    if plant.mass_scale != 1.0:  # the true arm differs from the URDF the controller knows
        true_arm = arm.with_parameters(arm.estimated_parameters(scale=plant.mass_scale))
    friction = np.asarray(plant.friction, dtype=float)
    if friction.ndim == 0:
        friction = np.full(arm.nv, float(friction))
    if friction.shape != (arm.nv,) or np.any(friction < 0):
        raise ConfigError(
            f"[plant] friction must be one number or {arm.nv} numbers, all >= 0; "
            f"got {friction.tolist()}"
        )
    environment = scenario.environment.build(m)
    check_contact_step(scenario, impedance, environment, true_arm, q0)
    return Setup(
        scenario=scenario,
        arm=arm,
        q0=q0,
        impedance=impedance,
        gains=gains,
        environment=environment,
        sensor=scenario.sensor.build() if scenario.sensor is not None else None,
        task=task,
        reference=reference,
        theta0=theta0,
        search=_impedance_search(scenario, impedance, len(theta0)),
        cost=scenario.cost,
        initial_estimate=estimate,
        true_arm=true_arm,
        friction=friction,
        substeps=plant.substeps,
    )


def _centred(arm: Arm, q0: np.ndarray, task: PointToPoint) -> Arm:
    """``arm`` with its pose orientation chart centred on the task's turn from ``q0``.

    See :func:`~ilc_pin.model.task.chart_centre`; other tasks have no chart.

    Raises:
        ConfigError: The task turns too far for one chart (≥ 331°).
    """
    if arm.task != "pose":
        return arm
    turn = float(np.linalg.norm(task.end[3:] - task.start[3:]))
    if turn > 2 * (np.pi - TURN_MARGIN):
        raise ConfigError(
            f"[task_trajectory] turns the end effector by {np.degrees(turn):.0f}° from start "
            f"to end; a pose task can turn by at most {np.degrees(2 * (np.pi - TURN_MARGIN)):.0f}° "
            "(its orientation is a rotation vector, which jumps at a half turn each way): "
            "split the turn into trials of less"
        )
    start = arm.frame_placement(q0).rotation
    return arm.with_orientation_centre(chart_centre(start, task.start[3:], task.end[3:]))


def check_contact_step(
    scenario: Scenario,
    impedance: TargetImpedance,
    environment: Environment,
    true_arm: Arm,
    q0: np.ndarray,
) -> None:
    """Refuse an environment too stiff for the RK4 step of the plant the trials run on.

    On the ideal plant the step is ``1 ms / [learning] substeps`` and the
    contact mode is that of eq. (6) with the environment's stiffness and
    damping added (:func:`~ilc_pin.sim.ideal.check_ideal_contact`); on the
    arm it is ``1 / rate / [plant] substeps`` on the smallest apparent mass
    of the true arm at ``q0`` (:func:`~ilc_pin.sim.trial.check_arm_contact`).
    Outside RK4's stability region a trial still ends ``ok``, with a V that
    depends on the step size.

    Raises:
        UnstableGains: One line: the stiffness, ``ω·h``, the RK4 limit and the
            substeps (or stiffness) that would hold.
    """
    if scenario.learning.plant == "ideal":
        fix = "[learning] substeps (RK4 steps per 1 ms sample of the ideal plant)"
        check_ideal_contact(impedance, environment, IDEAL_PERIOD, scenario.learning.substeps, fix)
    else:
        fix = "[plant] substeps (or [controller] rate)"
        period = 1.0 / scenario.controller.rate
        check_arm_contact(true_arm, q0, environment, period, scenario.plant.substeps, fix)


def _reference(scenario: Scenario, task: PointToPoint) -> tuple[Reference, np.ndarray]:
    section = scenario.reference
    theta0 = np.atleast_1d(np.asarray(section.theta0, dtype=float))
    reference: Reference
    if isinstance(section, BezierSection):
        reference = Bezier(task.start, task.end, section.degree, task.duration)
    else:
        reference = QuinticBlend(section.base, section.direction, task.duration)
    if theta0.shape != (reference.n_params,):
        raise ConfigError(
            f"[reference] theta0 must have {reference.n_params} entries for this reference, "
            f"got {theta0.size}"
        )
    return reference, theta0
