"""Parameter sweeps: a base scenario, axes over its keys, one results folder per run.

A sweep file (TOML) names a base scenario and the values to vary::

    name = "paper-s1"
    base = "paper-s1-ks100"          # a shipped scenario, or a TOML path (relative to this file)

    [set]                            # the same override for every run
    "learning.trials" = 10
    "arm.estimate_spread" = 0.1      # something random, so that the seeds differ

    [axes]                           # the cartesian product of these
    "environment.stiffness" = [10, 30, 100, 300, 500]
    seed = [0, 1, 2]
    "cost.R" = { start = 0.1, stop = 100, num = 4, scale = "log" }

    [zip]                            # varied together: the i-th values make the i-th point
    "cost.Q" = [100, 1]
    "cost.R" = [1, 100]

Keys are ``section.key`` of the scenario (see :mod:`ilc_pin.experiment.scenario`);
the bare key ``seed`` sets every seed of the scenario (``arm.estimate_seed``
and, when the scenario has a sensor, ``sensor.seed``); a sweep that varies a
seed of scenarios with nothing random warns that its runs repeat one
another. With both ``[axes]``
and ``[zip]`` the runs are the product of the axes with the zipped points.
Running a sweep is :mod:`ilc_pin.app.sweep_runs`.

Limits: a sweep has at most :data:`MAX_POINTS` points (counted from the
lengths of its axes, before any point is made), a range at most as many
values; its ``name`` is a plain name (it names the default results folder
``results/sweep-NAME``). Points are made one at a time as the sweep runs
(:meth:`Sweep.iter_points`), never all at once. When the sweep is loaded a
sweep of at most :data:`FULL_CHECK` points has every point checked as a
scenario; a larger one has its first point and each swept value checked
(every value's section, and the scenario with each axis's first and last
value), and a point that still fails is recorded as a failed run.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import itertools
import math
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..experiment.files import read_named_toml
from ..experiment.limits import MAX_NAME, check_depth, check_name
from ..experiment.scenario import (
    SCENARIO_DIR,
    SECTIONS,
    Scenario,
    check_section,
    load_scenario,
    section_keys,
)
from ..experiment.schema import number, show

SWEEP_DIR = SCENARIO_DIR.parent / "sweeps"

MAX_POINTS = 100_000
"""Most points (runs) in one sweep; split a larger one into several sweeps."""
FULL_CHECK = 1_000
"""Sweeps of at most this many points have every point checked when loaded."""


def sweep_names() -> list[str]:
    """Names of the shipped sweeps."""
    return sorted(p.stem for p in SWEEP_DIR.glob("*.toml"))


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep.

    Attributes:
        index: Position in the sweep, from 0.
        values: The swept keys and this run's values.
    """

    index: int
    values: dict[str, Any]

    @property
    def label(self) -> str:
        """The folder name, the index and the values, e.g. ``003-stiffness=100-seed=0``."""
        leaves = [key.split(".")[-1] for key in self.values]
        names = [
            leaf if leaves.count(leaf) == 1 else key
            for leaf, key in zip(leaves, self.values, strict=True)
        ]
        parts = [f"{n}={_format(v)}" for n, v in zip(names, self.values.values(), strict=True)]
        label = re.sub(r"[^A-Za-z0-9.=+_-]", "_", "-".join([f"{self.index:03d}", *parts]))
        if len(label) > MAX_NAME:  # a folder name: cut short, kept unique by a hash of it all
            digest = hashlib.sha256(label.encode()).hexdigest()[:10]
            label = f"{label[: MAX_NAME - 11]}-{digest}"
        return label


@dataclass
class Sweep:
    """A parsed, checked sweep file.

    Attributes:
        name: Sweep name.
        base: The base scenario, with ``[set]`` applied.
        axes: Product axes: key → values.
        zipped: Keys varied together: key → values (all of one length).
        definition: The sweep as saved into ``sweep.json``.
    """

    name: str
    base: Scenario
    axes: dict[str, list]
    zipped: dict[str, list]
    definition: dict[str, Any]

    @classmethod
    def load(cls, name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> Sweep:
        """Load a shipped sweep (by name) or a sweep TOML file (by path).

        Args:
            name_or_path: The sweep.
            overrides: ``section.key`` values set for every run, on top of its ``[set]``.
        """
        data = read_named_toml(name_or_path, SWEEP_DIR, "sweep", "or pass a sweep TOML file")
        if overrides:
            data["set"] = {**_flatten(_table(data, "set")), **overrides}
        folder = Path(name_or_path).parent if Path(name_or_path).suffix else SWEEP_DIR
        return cls.from_dict(data, folder)

    @classmethod
    def from_dict(cls, data: dict[str, Any], folder: Path | None = None) -> Sweep:
        """Check a sweep dictionary; ``folder`` resolves a relative base scenario path.

        Raises:
            ConfigError: An unknown key, a bad value, more than :data:`MAX_POINTS`
                points, or a point that is not a valid scenario (see the module).
        """
        if not isinstance(data, dict):
            raise ConfigError(f"a sweep must be a table, got {show(data)}")
        check_depth(data, "the sweep")
        unknown = set(data) - {"name", "description", "base", "set", "axes", "zip"}
        if unknown:
            raise ConfigError(
                f"sweep has unknown keys {sorted(map(str, unknown))}; "
                "known: base, set, axes, zip, name, description"
            )
        if "base" not in data:
            raise ConfigError("a sweep needs 'base': a shipped scenario name or a TOML path")
        if not isinstance(data["base"], str):
            raise ConfigError(f"a sweep's base must be a string, got {show(data['base'])}")
        name = check_name(data.get("name", "sweep"), "the sweep's name", runs=False)
        base_name = data["base"]
        if Path(base_name).suffix and folder is not None and not Path(base_name).is_absolute():
            base_name = str(folder / base_name)
        base_data = load_scenario(base_name)
        fixed = _flatten(_table(data, "set"))
        axes = {k: _values(k, v) for k, v in _flatten(_table(data, "axes")).items()}
        zipped = {k: _values(k, v) for k, v in _flatten(_table(data, "zip")).items()}
        lengths = {len(v) for v in zipped.values()}
        if len(lengths) > 1:
            sizes = ", ".join(f"{k}: {len(v)}" for k, v in zipped.items())
            raise ConfigError(f"[zip] lists must all have one length; got {sizes}")
        both = set(axes) & set(zipped)
        if both:
            raise ConfigError(f"{sorted(both)} appear in both [axes] and [zip]; keep one")
        for key in [*fixed, *axes, *zipped]:
            _check_key(key)
        count = math.prod(len(v) for v in axes.values()) * (max(lengths) if lengths else 1)
        if count > MAX_POINTS:
            sizes = " × ".join(
                [*(str(len(v)) for v in axes.values()), *([str(max(lengths))] if lengths else [])]
            )
            raise ConfigError(
                f"the sweep has {count} points ({sizes}), above the maximum of {MAX_POINTS}; "
                "use fewer values, or split it into several sweeps"
            )
        base = _apply(base_data, fixed)
        definition = {
            "name": name,
            "base": base.data,
            "axes": axes,
            "zip": zipped,
        }
        sweep = cls(name, base, axes, zipped, definition)
        sweep._check_points()  # the points must make valid scenarios now, not mid-sweep
        return sweep

    @property
    def keys(self) -> list[str]:
        """The swept keys, axes first."""
        return [*self.axes, *self.zipped]

    @property
    def count(self) -> int:
        """How many points (runs) the sweep has, counted without making them."""
        rows = len(next(iter(self.zipped.values()))) if self.zipped else 1
        return math.prod(len(v) for v in self.axes.values()) * rows

    def iter_points(self) -> Iterator[SweepPoint]:
        """Every run of the sweep, in order, made one at a time."""
        zipped = [
            dict(zip(self.zipped, row, strict=True))
            for row in zip(*self.zipped.values(), strict=True)
        ] or [{}]
        products = itertools.product(*self.axes.values())
        combos = ({**dict(zip(self.axes, a, strict=True)), **z} for a in products for z in zipped)
        for i, combo in enumerate(combos):
            yield SweepPoint(i, {k: combo[k] for k in self.keys})

    def points(self) -> list[SweepPoint]:
        """Every run of the sweep, in order (a list: :meth:`iter_points` streams them)."""
        return list(self.iter_points())

    def point(self, index: int) -> SweepPoint:
        """The run at ``index`` (from 0), computed from the axes without making the others."""
        if not 0 <= index < self.count:
            raise ConfigError(f"the sweep has {self.count} points; no point {index}")
        rows = len(next(iter(self.zipped.values()))) if self.zipped else 1
        rest, row = divmod(index, rows)
        chosen: dict[str, Any] = {}
        for key in reversed(list(self.axes)):  # the last axis varies fastest
            rest, i = divmod(rest, len(self.axes[key]))
            chosen[key] = self.axes[key][i]
        chosen.update({k: v[row] for k, v in self.zipped.items()})
        return SweepPoint(index, {k: chosen[k] for k in self.keys})

    def scenario(self, point: SweepPoint) -> Scenario:
        """The scenario of one run."""
        return Scenario.from_dict(self.data(point))

    def data(self, point: SweepPoint) -> dict[str, Any]:
        """The scenario table of one run, not yet checked (:meth:`scenario` checks it)."""
        data = _set(self.base.data, point.values)
        data["name"] = f"{self.name}/{point.label}"
        return data

    def _check_points(self) -> None:
        """Every point as a scenario (small sweeps), or every swept value (see the module)."""
        if self.count <= FULL_CHECK:
            _warn_idle_seeds(self.keys, [self.scenario(p) for p in self.iter_points()])
            return
        first = self.point(0)
        checked = [self.scenario(first)]
        columns = zip(*self.zipped.values(), strict=True)
        for row in (dict(zip(self.zipped, r, strict=True)) for r in columns):
            _check_sections(self.base.data, row)
        for key, values in self.axes.items():
            for value in values:
                _check_sections(self.base.data, {key: value})
            for value in (values[0], values[-1]):
                checked.append(self.scenario(SweepPoint(0, {**first.values, key: value})))
        _warn_idle_seeds(self.keys, checked)


SEEDS = {"seed": {"arm", "sensor"}, "arm.estimate_seed": {"arm"}, "sensor.seed": {"sensor"}}
"""The swept keys that set a seed, and the parts of a scenario each one seeds."""


def _random_parts(scenario: Scenario) -> set[str]:
    """Which seeded parts of a scenario draw random numbers: ``arm`` and ``sensor``."""
    parts = set()
    if scenario.arm.estimate_spread > 0:
        parts.add("arm")
    if scenario.sensor is not None and scenario.sensor.values.get("noise_std", 0.0) > 0:
        parts.add("sensor")
    return parts


def _warn_idle_seeds(keys: list[str], scenarios: list[Scenario]) -> None:
    """Warn when a swept seed seeds nothing random: its runs would all be the same run."""
    random = set().union(*(_random_parts(s) for s in scenarios))
    for key in keys:
        if key in SEEDS and not SEEDS[key] & random:
            warnings.warn(
                f"the sweep varies {key!r}, but nothing it seeds is random (arm.estimate_spread "
                "is 0 and the sensor has no noise), so its values repeat the same runs; set "
                "arm.estimate_spread or sensor.noise_std, or drop the key",
                stacklevel=4,
            )


def _table(data: dict, key: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"[{key}] must be a table, got {value!r}")
    return value


_RANGE_KEYS = {"start", "stop", "num", "scale"}


def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    """TOML dotted keys ``{"environment": {"stiffness": v}}`` → ``{"environment.stiffness": v}``."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and not _is_range(value):
            flat.update(_flatten(value, f"{dotted}."))
        else:
            flat[dotted] = value
    return flat


def _is_range(table: dict) -> bool:
    """A range table ``{start, stop, num, scale}`` (perhaps with a wrong key), not a sub-table."""
    if not table or any(isinstance(v, (dict, list)) for v in table.values()):
        return False  # a sub-table of swept keys: {"start": [0, 0]} is task_trajectory.start
    return "num" in table or set(table) <= _RANGE_KEYS


def _values(key: str, spec: Any) -> list:
    """A list of values, or a range table ``{start, stop, num, scale = "linear"|"log"}``.

    At most :data:`MAX_POINTS` values either way (checked before a range is made).
    """
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{key}: empty list of values")
        if len(spec) > MAX_POINTS:
            raise ConfigError(
                f"{key}: {len(spec)} values, above the maximum of {MAX_POINTS} points of a sweep"
            )
        return spec
    if isinstance(spec, dict):
        missing = {"start", "stop", "num"} - set(spec)
        if missing:
            raise ConfigError(
                f"{key}: a range needs start, stop and num; missing {sorted(missing)}"
            )
        extra = set(spec) - _RANGE_KEYS
        if extra:
            raise ConfigError(
                f"{key}: a range has start, stop, num and scale; unknown {sorted(map(str, extra))}"
            )
        num, scale = spec["num"], spec.get("scale", "linear")
        if not isinstance(num, int) or isinstance(num, bool) or num < 1:
            raise ConfigError(f"{key}: num must be a positive integer, got {show(num)}")
        if num > MAX_POINTS:
            raise ConfigError(
                f"{key}: num = {number(num)} is above the maximum of {MAX_POINTS} points of a "
                "sweep; use fewer values"
            )
        start, stop = spec["start"], spec["stop"]
        for end, value in (("start", start), ("stop", stop)):
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not _finite(value):
                raise ConfigError(f"{key}: {end} must be a finite number, got {show(value)}")
        if scale == "linear":
            return [float(v) for v in np.linspace(float(start), float(stop), num)]
        if scale == "log":
            if start <= 0 or stop <= 0:
                raise ConfigError(f"{key}: a log range needs start > 0 and stop > 0")
            return [float(v) for v in np.geomspace(float(start), float(stop), num)]
        raise ConfigError(f"{key}: scale must be 'linear' or 'log', got {show(scale)}")
    raise ConfigError(f"{key}: give a list of values or a range table, got {show(spec)}")


def _finite(value: float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


def _check_key(key: str) -> None:
    """A swept key must name a scenario key (or be ``seed``)."""
    if key == "seed":
        return
    valid = ["seed", *(f"{s}.{k}" for s in SECTIONS for k in sorted(section_keys(s)))]
    section, _, leaf = key.partition(".")
    if section in SECTIONS and leaf in section_keys(section):
        return
    near = difflib.get_close_matches(key, valid, n=3)
    hint = f"; did you mean {' or '.join(near)}?" if near else f"; valid keys: {', '.join(valid)}"
    raise ConfigError(f"unknown scenario key {key!r}{hint}")


def _set(data: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """A copy of the scenario table ``data`` with ``section.key`` values (and ``seed``) set."""
    data = copy.deepcopy(data)
    for key, value in values.items():
        if key == "seed":
            data.setdefault("arm", {})["estimate_seed"] = value
            if isinstance(data.get("sensor"), dict):
                data["sensor"]["seed"] = value
            continue
        section, _, leaf = key.partition(".")
        table = data.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(
                f"[{section}] of the base scenario must be a table, got {show(table)}"
            )
        table[leaf] = value
    return data


def _apply(data: dict[str, Any], values: dict[str, Any], name: str | None = None) -> Scenario:
    """The scenario ``data`` with ``section.key`` values (and ``seed``) set; named ``name``."""
    data = _set(data, values)
    if name is not None:
        data["name"] = name
    return Scenario.from_dict(data)


def _check_sections(data: dict[str, Any], values: dict[str, Any]) -> None:
    """Check only the sections ``values`` change (fast: shallow copies, no cross-section checks)."""
    tables: dict[str, dict] = {}

    def put(section: str, leaf: str, value: Any) -> None:
        base = data.get(section, {})
        tables.setdefault(section, dict(base) if isinstance(base, dict) else {})[leaf] = value

    for key, value in values.items():
        if key == "seed":
            put("arm", "estimate_seed", value)
            if isinstance(data.get("sensor"), dict):
                put("sensor", "seed", value)
            continue
        section, _, leaf = key.partition(".")
        put(section, leaf, value)
    for section, table in sorted(tables.items()):
        check_section(section, table)


def _format(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}" if math.isfinite(value) else str(value)
    if isinstance(value, list):
        return "x".join(_format(v) for v in value)
    return str(value)
