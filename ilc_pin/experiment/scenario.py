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
"""

from __future__ import annotations

import copy
import difflib
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ..arrays import Matrix, Point, Vector
from ..control.gains import ControllerGains
from ..cost import Cost
from ..environments import ENVIRONMENT_TYPES, Environment, ForceSensor, environment_type
from ..errors import ConfigError, IlcPinError
from .schema import Key, check_table, dataclass_keys, signature_keys, suggest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"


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
            parameters times this.
        estimate_spread: Relative random spread of that estimate per body.
        estimate_seed: Seed of the spread.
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
    estimate_scale: float = 1.0
    estimate_spread: float = 0.0
    estimate_seed: int = 0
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
        mass_scale: The true links are this much heavier (or lighter).
        friction: Unmodelled viscous joint friction [N·m·s/rad], one or per joint.
        substeps: RK4 steps of the plant per control period.
    """

    mass_scale: float = 1.0
    friction: Vector = 0.0
    substeps: int = 1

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
        duration: Trial length [s].
        profile: ``"quadratic"`` (the paper's eq. 43), ``"linear"`` or ``"quintic"``.
    """

    start: Point
    end: Point
    duration: float
    profile: Literal["quadratic", "linear", "quintic"] = "quadratic"


@dataclass(frozen=True, kw_only=True)
class BezierSection:
    """``[reference]`` of ``type = "bezier"``: eq. (8–9) with fixed end points.

    Attributes:
        degree: N ≥ 2; θ holds the N − 1 free control points.
        theta0: Initial θ.
    """

    degree: int = 2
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
        trials: Trial budget.
        plant: ``"arm"`` (the true arm under the controller) or ``"ideal"``
            (the target impedance itself).
        sigma0: Paper law: learning rate of the first iteration.
        kappa: Paper law: fraction of the linear step to V = 0.
        safeguard: Paper law: refuse steps that raise V.
        difference: Trust region: relative finite-difference step.
        predict: Trust region: choose steps by predicted trials.
        substeps: RK4 steps per 1 ms sample of the ideal plant.
    """

    learner: Literal["paper", "trust-region"] = "trust-region"
    trials: int = 20
    plant: Literal["arm", "ideal"] = "arm"
    sigma0: float | None = None
    kappa: float | None = None
    safeguard: bool | None = None
    difference: float | None = None
    predict: bool = True
    substeps: int = 1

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
    return signature_keys(cls.__init__, cls.config_parameters())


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
        raise ConfigError(f"{where} must be a table, got {table!r}")
    rest = dict(table)
    kind = rest.pop("type", default)
    if kind not in types:
        raise ConfigError(f"{where} " + suggest(str(kind), sorted(types), "type"))
    return kind, rest


def _section(name: str, table: Any) -> Any:
    """The typed record of one section's table; the records' own checks run now, not mid-run."""
    where = f"[{name}]"
    try:
        if name == "environment":
            kind, rest = _tagged(where, table, ENVIRONMENT_TYPES, "none")
            values = check_table(where, rest, environment_keys(kind), f"type {kind!r}")
            environment = EnvironmentSection(kind, values)
            environment.build(3)  # radius > 0, a normal that is not zero, ...
            return environment
        if name == "reference":
            kind, rest = _tagged(where, table, REFERENCE_TYPES, "bezier")
            cls = REFERENCE_TYPES[kind]
            return cls(**check_table(where, rest, dataclass_keys(cls), f"type {kind!r}"))
        if name == "sensor":
            sensor = SensorSection(check_table(where, table, signature_keys(ForceSensor.__init__)))
            sensor.build()
            return sensor
        cls = SECTIONS[name]
        return cls(**check_table(where, table, dataclass_keys(cls)))
    except ConfigError:
        raise
    except IlcPinError as e:
        raise ConfigError(f"{where} {e}") from e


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
        """Check a scenario table: every section and key must be known and of the right kind."""
        if not isinstance(data, dict):
            raise ConfigError(f"a scenario must be a table of sections, got {data!r}")
        data = copy.deepcopy(data)
        for key in ("name", "description"):
            if key in data and not isinstance(data[key], str):
                raise ConfigError(f"{key} must be a string, got {data[key]!r}")
        for name in data:
            if name not in SECTIONS and name not in ("name", "description"):
                near = difflib.get_close_matches(name, list(SECTIONS), n=1)
                hint = f"did you mean [{near[0]}]? " if near else ""
                raise ConfigError(
                    f"unknown section [{name}]; {hint}known sections: {', '.join(SECTIONS)}"
                )
        given = {name: _section(name, data[name]) for name in SECTIONS if name in data}
        for name in REQUIRED_SECTIONS:
            if name not in data:
                raise ConfigError(f"scenario {data.get('name', '?')!r} has no [{name}] section")
        sections = {name: given[name] if name in data else _section(name, {}) for name in SECTIONS}
        if "sensor" not in data:
            sections["sensor"] = None
        name = str(data.get("name", "scenario"))
        return cls(name=name, data=data, description=str(data.get("description", "")), **sections)

    def with_overrides(self, **overrides: Any) -> Scenario:
        """A copy with ``section.key`` values replaced, e.g. ``{"learning.trials": 5}``.

        A None value leaves the key as it is.
        """
        data = copy.deepcopy(self.data)
        for dotted, value in overrides.items():
            if value is None:
                continue
            section, _, key = dotted.partition(".")
            if not key:
                raise ConfigError(f"override {dotted!r} must be section.key, e.g. learning.trials")
            table = data.setdefault(section, {})
            if not isinstance(table, dict):
                raise ConfigError(f"[{section}] must be a table, got {table!r}")
            table[key] = value
        return Scenario.from_dict(data)


def scenario_names() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> dict[str, Any]:
    """The raw table of a shipped scenario (by name) or of a TOML file (by path)."""
    return read_named_toml(name_or_path, SCENARIO_DIR, "scenario", "or pass --config FILE")


def read_named_toml(
    name_or_path: str | Path, folder: Path, kind: str, other: str
) -> dict[str, Any]:
    """A shipped TOML file of ``folder`` by name (no suffix), or any TOML file by path.

    Its table gets ``name`` (the file's stem) unless it names itself.

    Args:
        name_or_path: ``"paper-s1"`` or ``"path/to/file.toml"``.
        folder: Where the shipped files live.
        kind: What they are, for messages ("scenario", "sweep").
        other: How to pass a file of one's own, for messages.
    """
    path = Path(name_or_path)
    if not path.suffix:
        path = folder / f"{name_or_path}.toml"
        if not path.is_file():
            shipped = ", ".join(sorted(p.stem for p in folder.glob("*.toml")))
            raise ConfigError(
                f"no {kind} named {str(name_or_path)!r}; shipped {kind}s: {shipped} ({other})"
            )
    if not path.is_file():
        raise ConfigError(f"{path}: no such {kind} file")
    data = read_toml(path)
    data.setdefault("name", path.stem)
    resolve_paths(data, path.resolve().parent)
    return data


def resolve_paths(data: dict[str, Any], folder: Path) -> None:
    """Make a scenario table's relative ``[arm]`` paths absolute, from ``folder`` (in place)."""
    arm = data.get("arm")
    if not isinstance(arm, dict):
        return
    if isinstance(arm.get("urdf"), str):
        arm["urdf"] = str(folder / Path(arm["urdf"]).expanduser())
    if isinstance(arm.get("package_dirs"), list):
        arm["package_dirs"] = [
            str(folder / Path(p).expanduser()) if isinstance(p, str) else p
            for p in arm["package_dirs"]
        ]


def read_toml(path: Path) -> dict[str, Any]:
    """The table of a TOML file; a syntax error is a :class:`ConfigError` naming the file."""
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: malformed TOML: {e}") from e
