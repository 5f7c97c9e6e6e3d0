"""Scenario files: a TOML description of one learning experiment, checked section by section.

A scenario names the arm (a robot name or a URDF), the end-effector frame,
the task space, gravity and the start configuration; the target impedance and
controller gains; the environment; the task trajectory and the parameterised
reference; the cost weights; and the learner, trial budget and plant. The
shipped scenarios live in ``ilc_pin/scenarios/*.toml`` (``ilc-pin scenarios``
lists them); any TOML file of the same shape works with ``--config``.

Each section is one typed record with its defaults (:class:`ArmSection`,
:class:`~ilc_pin.control.gains.ControllerGains`, ...); the environment and
the reference are tagged unions on their ``type``, so a key of another type
is refused with the valid keys of this one. Task coordinates are relative to
the end effector at ``q0`` (the paper's operation-space origin), so
environments and trajectories are written in metres from the start point.

Everything that sets how much work a run is has a maximum, checked when the
scenario is read, before an arm is loaded or code generated: each is in the
docstring of its key, and :mod:`ilc_pin.experiment.limits` lists them all
(``[plant] substeps`` at most 64, ``[controller] rate`` at most 100 kHz, at
most 10⁷ samples per trial, the memory of a run, ...). Vectors whose size the
task fixes are checked against it here too; those whose size the arm fixes
(``q0``, ``friction``, ...) when the arm is built
(:func:`ilc_pin.experiment.setup.build`).
"""

from __future__ import annotations

import copy
import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ..arrays import Matrix, Point, Vector
from ..control.gains import ControllerGains
from ..cost import Cost
from ..environments import ENVIRONMENT_TYPES, Environment, ForceSensor, environment_type
from ..errors import ConfigError, IlcPinError
from ..model.structure import TASK_DIMENSIONS
from .files import apply_overrides, read_named_toml
from .files import read_toml as read_toml
from .files import tomllib as tomllib
from .limits import (
    MAX_DEGREE,
    MAX_SEED,
    MAX_SUBSTEPS,
    MAX_TRIALS,
    SECTION_LIMITS,
    Footprint,
    check_depth,
    check_impedance,
    check_name,
    check_numbers,
    check_size,
    check_task_sizes,
    footprint,
    one_line,
)
from .schema import Key, check_table, dataclass_keys, limit, show, signature_keys, suggest

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"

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
    """

    mass_scale: float = field(default=1.0, metadata=limit(1e-3, 1e3))
    friction: Vector = field(default=0.0, metadata=limit(0))
    substeps: int = field(
        default=1,
        metadata=limit(
            1, MAX_SUBSTEPS, why=_SUBSTEPS_WHY, fix="raise [controller] rate for a finer step"
        ),
    )

    def __post_init__(self) -> None:
        if not self.mass_scale > 0:
            raise ConfigError(f"[plant] mass_scale must be positive, got {self.mass_scale}")
        if self.substeps < 1:
            raise ConfigError(f"[plant] substeps must be at least 1, got {self.substeps}")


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
    """

    learner: Literal["paper", "trust-region"] = "trust-region"
    trials: int = field(
        default=20,
        metadata=limit(1, MAX_TRIALS, fix="run fewer trials, or resume the run for more"),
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

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ConfigError(f"[learning] trials must be at least 1, got {self.trials}")
        if self.substeps < 1:
            raise ConfigError(f"[learning] substeps must be at least 1, got {self.substeps}")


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

REQUIRED_SECTIONS = ("arm", "impedance", "task_trajectory", "reference")


def environment_keys(kind: str) -> dict[str, Key]:
    """The keys of an ``[environment]`` section of ``type = kind`` (beside ``type``)."""
    cls = environment_type(kind)
    return signature_keys(cls.__init__, cls.config_parameters(), SECTION_LIMITS.get("environment"))


def section_keys(section: str) -> set[str]:
    """Every key a section may hold (for the environment and the reference: of any type)."""
    if section == "environment":
        return {"type"} | {k for t in ENVIRONMENT_TYPES for k in environment_keys(t)}
    if section == "reference":
        return {"type"} | {k for cls in REFERENCE_TYPES.values() for k in dataclass_keys(cls)}
    if section == "sensor":
        return set(signature_keys(ForceSensor.__init__))
    return set(dataclass_keys(SECTIONS[section]))


def _tagged(where: str, table: Any, types: dict[str, Any], default: str) -> tuple[str, dict]:
    """The ``type`` of a tagged-union section and its other keys."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table, got {show(table)}")
    rest = dict(table)
    kind = rest.pop("type", default)
    if not isinstance(kind, str) or kind not in types:
        raise ConfigError(f"{where} " + suggest(show(kind).strip("'"), sorted(types), "type"))
    return kind, rest


def _section(name: str, table: Any) -> Any:
    """The typed record of one section's table; the records' own checks run now, not mid-run."""
    where = f"[{name}]"
    limits = SECTION_LIMITS.get(name)
    try:
        if name == "environment":
            kind, rest = _tagged(where, table, ENVIRONMENT_TYPES, "none")
            keys = environment_keys(kind)
            values = check_table(where, rest, keys, f"type {kind!r}")
            check_numbers(where, values, keys)
            environment = EnvironmentSection(kind, values)
            environment.build(3)  # radius > 0, a normal that is not zero, ...
            return environment
        if name == "reference":
            kind, rest = _tagged(where, table, REFERENCE_TYPES, "bezier")
            cls = REFERENCE_TYPES[kind]
            keys = dataclass_keys(cls)
            values = check_table(where, rest, keys, f"type {kind!r}")
            check_numbers(where, values, keys)
            return cls(**values)
        if name == "sensor":
            keys = signature_keys(ForceSensor.__init__, limits=limits)
            values = check_table(where, table, keys)
            check_numbers(where, values, keys)
            sensor = SensorSection(values)
            sensor.build()
            return sensor
        cls = SECTIONS[name]
        keys = dataclass_keys(cls, limits)
        values = check_table(where, table, keys)
        check_numbers(where, values, keys)
        return cls(**values)
    except ConfigError as e:
        raise ConfigError(one_line(str(e))) from e
    except IlcPinError as e:
        text = str(e)
        text = text[len(name) + 1 :] if text.startswith(f"{name} ") else text  # "controller K1"
        raise ConfigError(one_line(f"{where} {text}")) from e
    except (ValueError, TypeError, ArithmeticError) as e:  # a value its record cannot take
        raise ConfigError(
            one_line(f"{where} has a value ilc-pin cannot use: {type(e).__name__}: {e}")
        ) from e


def check_section(name: str, table: Any) -> Any:
    """The typed record of one section's table (``name`` as in :data:`SECTIONS`), checked.

    Only this section's own checks run: what must fit other sections (sizes,
    the size of a run) is checked by :meth:`Scenario.from_dict`.

    Raises:
        ConfigError: An unknown section, or a bad key or value in it.
    """
    if name not in SECTIONS:
        raise ConfigError(suggest(str(name), list(SECTIONS), "section"))
    return _section(name, table)


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A parsed, checked scenario: its raw table and one typed record per section.

    Build with :meth:`load` or :meth:`from_dict`; :func:`ilc_pin.experiment.setup.build`
    makes its objects.

    Attributes:
        name: Scenario name.
        data: The full scenario table, as read (and saved into ``summary.json``).
        arm, impedance, controller, environment, plant, task_trajectory,
        reference, cost, learning: The sections.
        sensor: The ``[sensor]`` section, or None for a perfect sensor.
        description: One line about it.
    """

    name: str
    data: dict[str, Any] = field(repr=False)
    arm: ArmSection
    impedance: ImpedanceSection
    controller: ControllerGains
    environment: EnvironmentSection
    sensor: SensorSection | None
    plant: PlantSection
    task_trajectory: TaskTrajectorySection
    reference: BezierSection | QuinticBlendSection
    cost: Cost
    learning: LearningSection
    description: str = ""

    @classmethod
    def load(cls, name_or_path: str | Path) -> Scenario:
        """Load and check a shipped scenario or a TOML file."""
        return cls.from_dict(load_scenario(name_or_path))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        """Check a scenario table: every section and key must be known and of the right kind.

        Also checks what fits the task (vector sizes) and the size of a run
        (:meth:`check_size`), before anything is built.
        """
        if not isinstance(data, dict):
            raise ConfigError(f"a scenario must be a table of sections, got {show(data)}")
        check_depth(data, "the scenario")
        data = copy.deepcopy(data)
        for key in ("name", "description"):
            if key in data and not isinstance(data[key], str):
                raise ConfigError(f"{key} must be a string, got {show(data[key])}")
        if "name" in data:
            check_name(data["name"], "the scenario's name")
        for name in data:
            if name not in SECTIONS and name not in ("name", "description"):
                near = difflib.get_close_matches(str(name), list(SECTIONS), n=1)
                hint = f"did you mean [{near[0]}]? " if near else ""
                raise ConfigError(
                    f"unknown section [{show(name).strip(chr(39))}]; {hint}known sections: "
                    f"{', '.join(SECTIONS)}"
                )
        given = {name: _section(name, data[name]) for name in SECTIONS if name in data}
        for name in REQUIRED_SECTIONS:
            if name not in data:
                raise ConfigError(f"scenario {show(data.get('name', '?'))} has no [{name}] section")
        sections = {name: given[name] if name in data else _section(name, {}) for name in SECTIONS}
        if "sensor" not in data:
            sections["sensor"] = None
        name = str(data.get("name", "scenario"))
        scenario = cls(
            name=name, data=data, description=str(data.get("description", "")), **sections
        )
        check_task_sizes(scenario)
        check_impedance(scenario)
        scenario.check_size()
        return scenario

    @property
    def task_dim(self) -> int:
        """``m``, the task's coordinates (from ``[arm] task``)."""
        return TASK_DIMENSIONS[self.arm.task]

    def footprint(self, joints: int | None = None, parameters: int | None = None) -> Footprint:
        """How big a run of this scenario is: :func:`~ilc_pin.experiment.limits.footprint`."""
        return footprint(self, joints, parameters)

    def check_size(self, joints: int | None = None, parameters: int | None = None) -> None:
        """Refuse a run too big for the limits: :func:`~ilc_pin.experiment.limits.check_size`.

        Run when the scenario is read, with the smallest arm for the task;
        ``joints`` and ``parameters`` give the built arm's.
        """
        check_size(self, joints, parameters)

    def with_overrides(self, **overrides: Any) -> Scenario:
        """A copy with ``section.key`` values replaced, e.g. ``{"learning.trials": 5}``.

        ``name`` and ``description`` (no section) replace the scenario's own.
        A None value leaves the key as it is.
        """
        return Scenario.from_dict(apply_overrides(self.data, overrides))


def scenario_names() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> dict[str, Any]:
    """The raw table of a shipped scenario (by name) or of a TOML file (by path)."""
    return read_named_toml(name_or_path, SCENARIO_DIR, "scenario", "or pass --config FILE")
