"""Scenario files: a TOML description of one learning experiment, and what it builds.

A scenario names the arm (a robot name or a URDF), the end-effector frame,
the task space, gravity and the start configuration; the target impedance and
controller gains; the environment; the task trajectory and the parameterised
reference; the cost weights; and the learner, trial budget and plant. The
shipped scenarios live in ``ilc_pin/scenarios/*.toml`` (``ilc-pin scenarios``
lists them); any TOML file of the same shape works with ``--config``.

Task coordinates are relative to the end effector at ``q0`` (the paper's
operation-space origin), so environments and trajectories are written in
metres from the start point.
"""

from __future__ import annotations

import copy
import difflib
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .controller import AdaptiveImpedanceController, ControllerGains
from .cost import Cost
from .environment import DivergentField, Environment, ForceSensor, NoEnvironment, SoftBody, Wall
from .errors import IlcPinError
from .impedance import TargetImpedance
from .robot import Arm
from .trajectory import Bezier, PointToPoint, QuinticBlend, Reference

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


class ConfigError(IlcPinError):
    """A scenario file that is missing, malformed or inconsistent."""


def scenario_names() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> dict[str, Any]:
    """The raw dictionary of a shipped scenario (by name) or of a TOML file (by path)."""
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
    return data


def read_toml(path: Path) -> dict[str, Any]:
    """The table of a TOML file; a syntax error is a :class:`ConfigError` naming the file."""
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: malformed TOML: {e}") from e


def _section(data: dict, key: str, required: bool = True) -> dict:
    value = data.get(key)
    if value is None:
        if required:
            raise ConfigError(f"scenario {data.get('name', '?')!r} has no [{key}] section")
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"[{key}] must be a table, got {value!r}")
    return value


def _take(section: dict, key: str, name: str, default: Any = None) -> Any:
    if key in section:
        return section[key]
    if default is None:
        raise ConfigError(f"[{name}] needs '{key}'")
    return default


# Every scenario section, the keys it may hold and the kind of value each
# takes; anything else is refused (see _check_value for the kinds).
KNOWN_KEYS: dict[str, dict[str, str]] = {
    "arm": {
        "robot": "text",
        "urdf": "text",
        "ee_frame": "text",
        "task": "text",
        "gravity": "point",
        "q0": "point",
        "estimate_scale": "number",
        "estimate_spread": "number",
        "estimate_seed": "integer",
        "lock": "text list",
    },
    "impedance": {"M_D": "matrix", "C_D": "matrix", "G_D": "matrix", "xi": "text"},
    "controller": {
        "K1": "matrix",
        "K2": "number",
        "adaptation": "vector",
        "null_damping": "number",
        "posture_gain": "number",
        "alpha": "number",
        "window": "number",
        "excitation_threshold": "number",
        "excitation_check_period": "number",
        "rate": "number",
        "estimate_radius": "number",
    },
    "environment": {
        "type": "text",
        "center": "point",
        "radius": "number",
        "stiffness": "number",
        "point": "point",
        "normal": "point",
        "damping": "number",
        "lower": "point",
        "upper": "point",
    },
    "sensor": {"noise_std": "number", "bias": "vector", "seed": "integer"},
    "plant": {"mass_scale": "number", "friction": "vector", "substeps": "integer"},
    "task_trajectory": {
        "start": "point",
        "end": "point",
        "duration": "number",
        "profile": "text",
    },
    "reference": {
        "type": "text",
        "degree": "integer",
        "theta0": "vector",
        "base": "point",
        "direction": "point",
    },
    "cost": {"Q": "matrix", "R": "matrix"},
    "learning": {
        "learner": "text",
        "trials": "integer",
        "plant": "text",
        "sigma0": "number",
        "kappa": "number",
        "safeguard": "bool",
        "difference": "number",
        "predict": "bool",
        "substeps": "integer",
    },
}

_KIND_NAMES = {
    "text": "a string",
    "text list": "a list of strings",
    "bool": "true or false",
    "integer": "an integer",
    "number": "a finite number",
    "vector": "a finite number or a list of finite numbers",
    "point": "a list of finite numbers",
    "matrix": "a finite number, a list of them (a diagonal) or a square list of lists",
}


def _is_number(value: Any) -> bool:
    return (
        isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))
    )


def _is_vector(value: Any) -> bool:
    return _is_number(value) or (
        isinstance(value, list) and len(value) > 0 and all(_is_number(v) for v in value)
    )


def _is_square(value: Any) -> bool:
    return (
        isinstance(value, list)
        and len(value) > 0
        and all(
            isinstance(r, list) and len(r) == len(value) and all(_is_number(v) for v in r)
            for r in value
        )
    )


_KIND_CHECKS = {
    "text": lambda v: isinstance(v, str),
    "text list": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
    "bool": lambda v: isinstance(v, bool),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": _is_number,
    "vector": _is_vector,
    "point": lambda v: isinstance(v, list) and _is_vector(v),
    "matrix": lambda v: _is_vector(v) or _is_square(v),
}


def _check_value(where: str, value: Any, kind: str) -> None:
    """Refuse a value that is not of ``kind`` (one of ``_KIND_NAMES``)."""
    if not _KIND_CHECKS[kind](value):
        raise ConfigError(f"{where} must be {_KIND_NAMES[kind]}, got {value!r}")


def _check_keys(data: dict[str, Any]) -> None:
    """Every section and key known, every value of the right kind; suggest the nearest key."""
    extra = set(data) - set(KNOWN_KEYS) - {"name", "description"}
    for section in sorted(extra):
        near = difflib.get_close_matches(section, list(KNOWN_KEYS), n=1)
        hint = f"did you mean [{near[0]}]? " if near else ""
        raise ConfigError(
            f"unknown section [{section}]; {hint}known sections: {', '.join(KNOWN_KEYS)}"
        )
    for key in ("name", "description"):
        if key in data:
            _check_value(key, data[key], "text")
    for section, kinds in KNOWN_KEYS.items():
        if section not in data:
            continue
        table = data[section]
        if not isinstance(table, dict):
            raise ConfigError(f"[{section}] must be a table, got {table!r}")
        for key in sorted(set(table) - set(kinds)):
            near = difflib.get_close_matches(key, list(kinds), n=1)
            hint = f"did you mean {near[0]!r}? " if near else ""
            raise ConfigError(
                f"[{section}] has an unknown key {key!r}; {hint}known: {', '.join(sorted(kinds))}"
            )
        for key, value in table.items():
            _check_value(f"[{section}] {key}", value, kinds[key])


@dataclass
class Scenario:
    """A parsed, checked scenario; :meth:`build` makes its objects.

    Attributes:
        name: Scenario name.
        data: The full scenario dictionary (as saved into ``summary.json``).
    """

    name: str
    data: dict[str, Any]

    @classmethod
    def load(cls, name_or_path: str | Path) -> Scenario:
        """Load and check a shipped scenario or a TOML file."""
        return cls.from_dict(load_scenario(name_or_path))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        """Check a scenario dictionary: every section and key must be known."""
        if not isinstance(data, dict):
            raise ConfigError(f"a scenario must be a table of sections, got {data!r}")
        data = copy.deepcopy(data)
        _check_keys(data)
        scenario = cls(str(data.get("name", "scenario")), data)
        scenario.learning  # noqa: B018 - validates the learning section early
        return scenario

    def with_overrides(self, **overrides: Any) -> Scenario:
        """A copy with ``section.key`` values replaced, e.g. ``{"learning.trials": 5}``."""
        data = copy.deepcopy(self.data)
        for dotted, value in overrides.items():
            if value is None:
                continue
            section, key = dotted.split(".")
            data.setdefault(section, {})[key] = value
        return Scenario.from_dict(data)

    @property
    def learning(self) -> dict[str, Any]:
        """The learning section with defaults filled in."""
        section = dict(_section(self.data, "learning", required=False))
        section.setdefault("learner", "trust-region")
        section.setdefault("trials", 20)
        section.setdefault("plant", "arm")
        if section["learner"] not in ("paper", "trust-region"):
            raise ConfigError(
                f"unknown learner {section['learner']!r}; use 'paper' or 'trust-region'"
            )
        if section["plant"] not in ("arm", "ideal"):
            raise ConfigError(f"unknown plant {section['plant']!r}; use 'arm' or 'ideal'")
        if int(section["trials"]) < 1:
            raise ConfigError(f"trials must be at least 1, got {section['trials']}")
        return section

    def build(self) -> Setup:
        """Make the arm, impedance, environment, trajectories, cost and controller."""
        arm_section = _section(self.data, "arm")
        task = _take(arm_section, "task", "arm", "xy")
        gravity = arm_section.get("gravity", [0.0, 0.0, -9.81])
        lock = arm_section.get("lock", [])
        ee_frame = arm_section.get("ee_frame")
        if "urdf" in arm_section:
            arm = Arm.from_urdf(arm_section["urdf"], ee_frame, task, gravity=gravity, lock=lock)
        else:
            robot = _take(arm_section, "robot", "arm")
            arm = Arm.from_robot(robot, ee_frame, task, gravity=gravity, lock=lock)
        q0 = np.asarray(_take(arm_section, "q0", "arm"), dtype=float)
        if q0.shape != (arm.nv,):
            raise ConfigError(f"[arm] q0 must have {arm.nv} entries, got {q0.size}")
        m = arm.task_dim
        imp = _section(self.data, "impedance")
        impedance = TargetImpedance.create(
            _take(imp, "M_D", "impedance"),
            _take(imp, "C_D", "impedance"),
            _take(imp, "G_D", "impedance"),
            m,
            xi=imp.get("xi", "larger"),
        )
        gains = ControllerGains(**_section(self.data, "controller", required=False))
        environment = _environment(_section(self.data, "environment", required=False), m)
        sensor_section = _section(self.data, "sensor", required=False)
        sensor = ForceSensor(**sensor_section) if sensor_section else None
        traj = _section(self.data, "task_trajectory")
        task_trajectory = PointToPoint(
            _take(traj, "start", "task_trajectory"),
            _take(traj, "end", "task_trajectory"),
            _take(traj, "duration", "task_trajectory"),
            traj.get("profile", "quadratic"),
        )
        if gains.rate * task_trajectory.duration < 10:
            raise ConfigError(
                f"[controller] rate = {gains.rate:g} Hz gives fewer than 10 control ticks in "
                f"the {task_trajectory.duration:g} s trial; raise the rate (1000 Hz is usual)"
            )
        reference, theta0 = _reference(_section(self.data, "reference"), task_trajectory)
        cost_section = _section(self.data, "cost", required=False)
        cost = Cost(cost_section.get("Q", 1.0), cost_section.get("R", 1.0))
        cost.matrices(m)  # refuse weights that are not positive definite now, not at trial end
        estimate = arm.estimated_parameters(
            scale=arm_section.get("estimate_scale", 1.0),
            spread=arm_section.get("estimate_spread", 0.0),
            seed=arm_section.get("estimate_seed", 0),
        )
        plant_section = _section(self.data, "plant", required=False)
        true_arm = arm
        if "mass_scale" in plant_section:  # the true arm differs from the URDF the controller knows
            true_arm = arm.with_parameters(
                arm.estimated_parameters(scale=plant_section["mass_scale"])
            )
        friction = np.asarray(plant_section.get("friction", 0.0), dtype=float)
        if friction.ndim == 0:
            friction = np.full(arm.nv, float(friction))
        if friction.shape != (arm.nv,) or np.any(friction < 0):
            raise ConfigError(
                f"[plant] friction must be one number or {arm.nv} numbers, all >= 0; "
                f"got {friction.tolist()}"
            )
        substeps = plant_section.get("substeps", 1)
        if substeps < 1:
            raise ConfigError(f"[plant] substeps must be at least 1, got {substeps}")
        return Setup(
            scenario=self,
            arm=arm,
            q0=q0,
            impedance=impedance,
            gains=gains,
            environment=environment,
            sensor=sensor,
            task=task_trajectory,
            reference=reference,
            theta0=theta0,
            cost=cost,
            initial_estimate=estimate,
            true_arm=true_arm,
            friction=friction,
            substeps=int(substeps),
        )


def _environment(section: dict, m: int) -> Environment:
    kind = section.get("type", "none")
    name = "environment"
    if kind == "none":
        return NoEnvironment(min(m, 3))
    if kind == "divergent_field":
        return DivergentField(
            _take(section, "center", name),
            _take(section, "radius", name),
            _take(section, "stiffness", name),
        )
    if kind == "wall":
        return Wall(
            _take(section, "point", name),
            _take(section, "normal", name),
            _take(section, "stiffness", name),
            section.get("damping", 0.0),
        )
    if kind == "soft_body":
        return SoftBody(
            _take(section, "lower", name),
            _take(section, "upper", name),
            _take(section, "stiffness", name),
            section.get("damping", 0.0),
        )
    raise ConfigError(
        f"unknown environment type {kind!r}; use divergent_field, wall, soft_body or none"
    )


def _reference(section: dict, task: PointToPoint) -> tuple[Reference, np.ndarray]:
    kind = section.get("type", "bezier")
    theta0 = np.atleast_1d(np.asarray(_take(section, "theta0", "reference"), dtype=float))
    reference: Reference
    if kind == "bezier":
        reference = Bezier(task.start, task.end, int(section.get("degree", 2)), task.duration)
    elif kind == "quintic_blend":
        reference = QuinticBlend(
            _take(section, "base", "reference"),
            _take(section, "direction", "reference"),
            task.duration,
        )
    else:
        raise ConfigError(f"unknown reference type {kind!r}; use bezier or quintic_blend")
    if theta0.shape != (reference.n_params,):
        raise ConfigError(
            f"[reference] theta0 must have {reference.n_params} entries for this reference, "
            f"got {theta0.size}"
        )
    return reference, theta0


@dataclass
class Setup:
    """Everything a scenario builds (see :meth:`Scenario.build`).

    ``arm`` is the model the controller is given (kinematics, regressor
    structure, effort limits, and its initial estimate); ``true_arm`` and
    ``friction`` (viscous, per joint [N·m·s/rad]) are the plant's, which may
    differ from it (``[plant]`` section): the controller never sees them.
    ``substeps`` is the plant's RK4 steps per control period.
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

    @property
    def origin(self) -> np.ndarray:
        """Task origin: the end effector at ``q0``."""
        return self.arm.task_position(self.q0)

    def controller(self) -> AdaptiveImpedanceController:
        """A fresh controller starting from the scenario's initial estimate."""
        return AdaptiveImpedanceController(
            self.arm, self.impedance, self.initial_estimate, self.gains, origin=self.origin
        )

    def neutral_theta(self) -> np.ndarray:
        """θ whose reference is closest to the task (learners back off towards it)."""
        return self.reference.fit(self.task)
