"""Scenario files: a TOML description of one learning experiment, checked section by section.

A scenario names the arm (a robot name or a URDF), the end-effector frame,
the task space, gravity and the start configuration; the target impedance and
controller gains; the environment; the task trajectory and the parameterised
reference; the cost weights; and the learner, trial budget and plant. The
shipped scenarios live in ``ilc_pin/scenarios/*.toml`` (``ilc-pin scenarios``
lists them); any TOML file of the same shape works with ``--config``.

Each section is one typed record with its defaults
(:class:`~ilc_pin.experiment.sections.ArmSection`,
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
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..control.gains import ControllerGains
from ..cost import Cost
from ..environments import ENVIRONMENT_TYPES, ForceSensor, environment_type
from ..errors import ConfigError, IlcPinError
from ..model.structure import TASK_DIMENSIONS
from .files import apply_overrides, read_named_toml
from .files import read_toml as read_toml
from .files import tomllib as tomllib
from .limits import (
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
from .schema import Key, check_table, dataclass_keys, show, signature_keys, suggest
from .sections import (
    REFERENCE_TYPES,
    SECTIONS,
    ArmSection,
    BezierSection,
    EnvironmentSection,
    ImpedanceSection,
    LearningSection,
    PlantSection,
    QuinticBlendSection,
    SensorSection,
    TaskTrajectorySection,
)

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"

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
    """The typed record of one section's table, checked.

    ``name`` is a key of :data:`~ilc_pin.experiment.sections.SECTIONS`.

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
        if scenario.learning.plant == "ideal" and scenario.plant.engine != "auto":
            realtime = "--realtime runs the arm plant as a robot: leave out --plant ideal, or "
            raise ConfigError(
                f"[plant] engine = {scenario.plant.engine!r} chooses how the arm plant is "
                "integrated, but [learning] plant = 'ideal' runs the target impedance itself "
                "(it has one integrator); "
                + (realtime if scenario.plant.engine == "realtime" else "")
                + "set [learning] plant = 'arm' (--plant arm) to use that engine, or leave the "
                "engine out"
            )
        plant_table = data.get("plant")
        ignored = sorted(k for k in plant_table if k != "engine") if plant_table else []
        if scenario.learning.plant == "ideal" and ignored:
            warnings.warn(
                f"[plant] {', '.join(ignored)} {'apply' if len(ignored) > 1 else 'applies'} to "
                "the arm plant; [learning] plant = 'ideal' runs the target impedance itself and "
                "ignores them",
                stacklevel=2,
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
