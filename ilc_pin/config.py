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
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            raise ConfigError(
                f"no scenario named {str(name_or_path)!r}; shipped scenarios: "
                f"{', '.join(scenario_names())} (or pass --config FILE)"
            )
    if not path.is_file():
        raise ConfigError(f"{path}: no such scenario file")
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


# Every scenario section and the keys it may hold; anything else is refused.
KNOWN_KEYS: dict[str, set[str]] = {
    "arm": {
        "robot",
        "urdf",
        "ee_frame",
        "task",
        "gravity",
        "q0",
        "estimate_scale",
        "estimate_spread",
        "estimate_seed",
        "lock",
    },
    "impedance": {"M_D", "C_D", "G_D", "xi"},
    "controller": {
        "K1",
        "K2",
        "adaptation",
        "null_damping",
        "posture_gain",
        "alpha",
        "window",
        "excitation_threshold",
        "rate",
    },
    "environment": {
        "type",
        "center",
        "radius",
        "stiffness",
        "point",
        "normal",
        "damping",
        "lower",
        "upper",
    },
    "sensor": {"noise_std", "bias", "seed"},
    "task_trajectory": {"start", "end", "duration", "profile"},
    "reference": {"type", "degree", "theta0", "base", "direction"},
    "cost": {"Q", "R"},
    "learning": {
        "learner",
        "trials",
        "plant",
        "sigma0",
        "kappa",
        "safeguard",
        "difference",
        "substeps",
    },
}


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
        data = copy.deepcopy(data)
        for section, keys in KNOWN_KEYS.items():
            unknown = set(data.get(section, {}) or {}) - keys
            if unknown:
                raise ConfigError(
                    f"[{section}] has unknown keys {sorted(unknown)}; known: {sorted(keys)}"
                )
        extra = set(data) - set(KNOWN_KEYS) - {"name", "description"}
        if extra:
            raise ConfigError(f"unknown sections {sorted(extra)}; known: {sorted(KNOWN_KEYS)}")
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
        reference, theta0 = _reference(_section(self.data, "reference"), task_trajectory)
        cost_section = _section(self.data, "cost", required=False)
        cost = Cost(cost_section.get("Q", 1.0), cost_section.get("R", 1.0))
        estimate = arm.estimated_parameters(
            scale=arm_section.get("estimate_scale", 1.0),
            spread=arm_section.get("estimate_spread", 0.0),
            seed=arm_section.get("estimate_seed", 0),
        )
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
    """Everything a scenario builds (see :meth:`Scenario.build`)."""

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
