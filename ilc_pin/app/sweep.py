"""Parameter sweeps: a base scenario, axes over its keys, one results folder per run.

A sweep file (TOML) names a base scenario and the values to vary::

    name = "paper-s1"
    base = "paper-s1-ks100"          # a shipped scenario, or a TOML path (relative to this file)

    [set]                            # the same override for every run
    "learning.trials" = 10

    [axes]                           # the cartesian product of these
    "environment.stiffness" = [10, 30, 100, 300, 500]
    seed = [0, 1, 2]
    "cost.R" = { start = 0.1, stop = 100, num = 4, scale = "log" }

    [zip]                            # varied together: the i-th values make the i-th point
    "cost.Q" = [100, 1]
    "cost.R" = [1, 100]

Keys are ``section.key`` of the scenario (see :mod:`ilc_pin.experiment.scenario`);
the bare key ``seed`` sets every seed of the scenario (``arm.estimate_seed``
and, when the scenario has a sensor, ``sensor.seed``). With both ``[axes]``
and ``[zip]`` the runs are the product of the axes with the zipped points.
Running a sweep is :mod:`ilc_pin.app.sweep_runs`.
"""

from __future__ import annotations

import copy
import difflib
import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..experiment.scenario import (
    SCENARIO_DIR,
    SECTIONS,
    Scenario,
    load_scenario,
    read_named_toml,
    section_keys,
)

SWEEP_DIR = SCENARIO_DIR.parent / "sweeps"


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
        """Folder name: the index and the values, e.g. ``003-stiffness=100-seed=0``."""
        leaves = [key.split(".")[-1] for key in self.values]
        names = [
            leaf if leaves.count(leaf) == 1 else key
            for leaf, key in zip(leaves, self.values, strict=True)
        ]
        parts = [f"{n}={_format(v)}" for n, v in zip(names, self.values.values(), strict=True)]
        return re.sub(r"[^A-Za-z0-9.=+_-]", "_", "-".join([f"{self.index:03d}", *parts]))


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
        """Check a sweep dictionary; ``folder`` resolves a relative base scenario path."""
        unknown = set(data) - {"name", "description", "base", "set", "axes", "zip"}
        if unknown:
            raise ConfigError(
                f"sweep has unknown keys {sorted(unknown)}; "
                "known: base, set, axes, zip, name, description"
            )
        if "base" not in data:
            raise ConfigError("a sweep needs 'base': a shipped scenario name or a TOML path")
        base_name = str(data["base"])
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
        base = _apply(base_data, fixed)
        definition = {
            "name": str(data["name"]),
            "base": base.data,
            "axes": axes,
            "zip": zipped,
        }
        sweep = cls(str(data["name"]), base, axes, zipped, definition)
        for point in sweep.points():
            sweep.scenario(point)  # every point must make a valid scenario now, not mid-sweep
        return sweep

    @property
    def keys(self) -> list[str]:
        """The swept keys, axes first."""
        return [*self.axes, *self.zipped]

    def points(self) -> list[SweepPoint]:
        """Every run of the sweep, in order."""
        zipped = [
            dict(zip(self.zipped, row, strict=True))
            for row in zip(*self.zipped.values(), strict=True)
        ]
        products = [
            dict(zip(self.axes, row, strict=True)) for row in itertools.product(*self.axes.values())
        ]
        combos = [{**a, **z} for a in products for z in (zipped or [{}])]
        return [SweepPoint(i, {k: c[k] for k in self.keys}) for i, c in enumerate(combos)]

    def scenario(self, point: SweepPoint) -> Scenario:
        """The scenario of one run."""
        return _apply(self.base.data, point.values, name=f"{self.name}/{point.label}")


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
        if isinstance(value, dict) and not (set(value) and set(value) <= _RANGE_KEYS):
            flat.update(_flatten(value, f"{dotted}."))
        else:
            flat[dotted] = value
    return flat


def _values(key: str, spec: Any) -> list:
    """A list of values, or a range table ``{start, stop, num, scale = "linear"|"log"}``."""
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{key}: empty list of values")
        return spec
    if isinstance(spec, dict):
        missing = {"start", "stop", "num"} - set(spec)
        if missing:
            raise ConfigError(
                f"{key}: a range needs start, stop and num; missing {sorted(missing)}"
            )
        num, scale = spec["num"], spec.get("scale", "linear")
        if not isinstance(num, int) or num < 1:
            raise ConfigError(f"{key}: num must be a positive integer, got {num!r}")
        if scale == "linear":
            return [float(v) for v in np.linspace(spec["start"], spec["stop"], num)]
        if scale == "log":
            if spec["start"] <= 0 or spec["stop"] <= 0:
                raise ConfigError(f"{key}: a log range needs start > 0 and stop > 0")
            return [float(v) for v in np.geomspace(spec["start"], spec["stop"], num)]
        raise ConfigError(f"{key}: scale must be 'linear' or 'log', got {scale!r}")
    raise ConfigError(f"{key}: give a list of values or a range table, got {spec!r}")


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


def _apply(data: dict[str, Any], values: dict[str, Any], name: str | None = None) -> Scenario:
    """The scenario ``data`` with ``section.key`` values (and ``seed``) set; named ``name``."""
    data = copy.deepcopy(data)
    if name is not None:
        data["name"] = name
    for key, value in values.items():
        if key == "seed":
            data.setdefault("arm", {})["estimate_seed"] = value
            if "sensor" in data:
                data["sensor"]["seed"] = value
            continue
        section, _, leaf = key.partition(".")
        data.setdefault(section, {})[leaf] = value
    return Scenario.from_dict(data)


def _format(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}" if math.isfinite(value) else str(value)
    if isinstance(value, list):
        return "x".join(_format(v) for v in value)
    return str(value)
