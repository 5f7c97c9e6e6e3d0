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

Keys are ``section.key`` of the scenario (see :mod:`ilc_pin.config`); the
bare key ``seed`` sets every seed of the scenario (``arm.estimate_seed`` and,
when the scenario has a sensor, ``sensor.seed``). With both ``[axes]`` and
``[zip]`` the runs are the product of the axes with the zipped points.

Results folder::

    sweep.json          the sweep's definition (a rerun checks it is the same sweep)
    sweep.csv           one row per finished run: swept values, best V and parts, ...
    sweep.png           best V and RMS distance from the task versus each swept key
    runs/NNN-.../       each run's folder, as ``ilc-pin run`` writes it

Runs go to a process pool on this machine (``backend="local"``) or to a Dask
cluster (``backend="dask"``): an existing scheduler, or a ``LocalCluster``
started for the sweep. A finished run is never redone; an interrupted one
resumes from its last finished trial; a failed one is recorded with its error
(and ``error.txt`` in its folder) and does not stop the sweep.
"""

from __future__ import annotations

import copy
import csv
import difflib
import itertools
import json
import math
import multiprocessing
import re
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from .config import (
    KNOWN_KEYS,
    SCENARIO_DIR,
    ConfigError,
    Scenario,
    load_scenario,
    read_named_toml,
)
from .runner import read_summary, run
from .simulate import Rollout

SWEEP_DIR = SCENARIO_DIR.parent / "sweeps"
Key = TypeVar("Key")
METRICS = ("success", "V", "tracking", "force", "rms_distance", "peak_force", "trials_used")
"""Result columns of ``sweep.csv`` after the swept values (then ``error`` and ``folder``)."""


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
    def load(cls, name_or_path: str | Path) -> Sweep:
        """Load a shipped sweep (by name) or a sweep TOML file (by path)."""
        data = read_named_toml(name_or_path, SWEEP_DIR, "sweep", "or pass a sweep TOML file")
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
        scenario = _apply(self.base.data, point.values)
        scenario.data["name"] = scenario.name = f"{self.name}/{point.label}"
        return scenario


@dataclass
class SweepResult:
    """What :func:`run_sweep` returns."""

    folder: Path
    rows: list[dict[str, Any]]
    skipped: int

    @property
    def failed(self) -> list[dict[str, Any]]:
        """Rows of the runs that failed."""
        return [r for r in self.rows if not r["success"]]


def run_sweep(
    sweep: Sweep,
    folder: str | Path,
    backend: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
    plots: bool = True,
    viewer: bool = True,
    on_run: Callable[[dict[str, Any]], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Run every point of ``sweep`` not yet finished in ``folder``; write ``sweep.csv``.

    Args:
        sweep: The sweep.
        folder: Results folder (created; an existing one must hold the same sweep).
        backend: ``"local"`` (a process pool) or ``"dask"``.
        workers: Processes (local) or Dask workers of a started ``LocalCluster``;
            default: the number of cores. 1 with ``local`` runs in this process.
        scheduler: Address of a running Dask scheduler (``dask`` only); without
            one a ``LocalCluster`` is started. Its workers must import ilc-pin
            and see ``folder`` (a shared file system): they write the runs.
        plots: Write each run's PNG figures and the sweep's ``sweep.png``.
        viewer: Write each run's ``viewer.html``.
        on_run: Called with each run's row as it finishes (e.g. a progress bar).
        on_start: Called once with (runs already finished, runs in the sweep).
    """
    if backend not in ("local", "dask"):
        raise ConfigError(f"unknown backend {backend!r}; use 'local' or 'dask'")
    if scheduler is not None and backend != "dask":
        raise ConfigError("--scheduler needs --backend dask")
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    folder = Path(folder)
    _claim(folder, sweep)
    points = sweep.points()
    rows: dict[int, dict[str, Any]] = {}
    tasks = []
    for point in points:
        out = folder / "runs" / point.label
        scenario = sweep.scenario(point)
        if _finished(out, scenario):
            rows[point.index] = _row(point, read_run(out))
        else:
            tasks.append((point, (scenario.data, str(out), plots, viewer)))
    if on_start is not None:
        on_start(len(rows), len(points))
    _write_csv(folder / "sweep.csv", sweep, rows)
    for point, metrics in run_points(tasks, backend, workers, scheduler):
        rows[point.index] = _row(point, metrics)
        _write_csv(folder / "sweep.csv", sweep, rows)
        if on_run is not None:
            on_run(rows[point.index])
    ordered = [rows[i] for i in sorted(rows)]
    if plots:
        from .plots import sweep_figure

        sweep_figure(folder / "sweep.png", sweep, ordered)
    return SweepResult(folder, ordered, len(points) - len(tasks))


def run_point(data: dict[str, Any], folder: str, plots: bool, viewer: bool) -> dict[str, Any]:
    """Run (or resume) one sweep point into ``folder``; its metrics (see :func:`read_run`).

    Never raises: a failure is returned as ``{"success": False, "error": ...}``
    and its traceback written to ``folder/error.txt``.
    """
    out = Path(folder)
    error_file = out / "error.txt"
    try:
        scenario = Scenario.from_dict(data)
        resume = (out / "summary.json").is_file()
        run(scenario, out, resume=resume, plots=plots, viewer=viewer, workers=1)  # runs in parallel
        error_file.unlink(missing_ok=True)
        return read_run(out)
    except Exception as e:  # noqa: BLE001 - a failed run must not stop the sweep
        out.mkdir(parents=True, exist_ok=True)
        error_file.write_text(traceback.format_exc())
        return {"success": False, "error": f"{type(e).__name__}: {e}"}


def read_run(folder: Path) -> dict[str, Any]:
    """Metrics of a finished run folder: its best trial's V, parts, distance and force.

    ``rms_distance`` is the RMS of ``|x − x_t|`` over the best trial,
    ``peak_force`` the largest ``|f_ext|`` in it.
    """
    summary = read_summary(folder)
    best = summary["best"]
    if best is None:
        return {
            "success": False,
            "trials_used": summary["trials_used"],
            "error": "no trial succeeded",
        }
    trial = summary["trials"][best["trial"]]
    rollout = Rollout.load(folder / "trials" / f"{best['trial']:03d}.npz")
    return {
        "success": True,
        "V": trial["V"],
        "tracking": trial["tracking"],
        "force": trial["force"],
        "rms_distance": float(np.sqrt(np.mean(np.sum((rollout.x - rollout.x_t) ** 2, axis=1)))),
        "peak_force": float(np.linalg.norm(rollout.f_ext, axis=1).max()),
        "trials_used": summary["trials_used"],
        "error": "",
    }


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``sweep.csv`` as written (strings)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def run_points(
    tasks: list[tuple[Key, tuple]],
    backend: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
) -> Iterator[tuple[Key, dict[str, Any]]]:
    """Run :func:`run_point` on each task's arguments; yield (key, metrics) as they finish.

    Args:
        tasks: ``(key, (scenario data, folder, plots, viewer))`` pairs.
        backend: ``"local"`` or ``"dask"`` (see :func:`run_sweep`).
        workers: Processes or LocalCluster workers; default: the cores.
        scheduler: Address of a running Dask scheduler.
    """
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    if not tasks:
        return
    n = workers or multiprocessing.cpu_count()
    if backend == "local" and n == 1:
        for key, args in tasks:
            yield key, run_point(*args)
        return
    if backend == "local":
        context = multiprocessing.get_context("spawn")  # no fork of a process holding threads
        with ProcessPoolExecutor(max_workers=min(n, len(tasks)), mp_context=context) as pool:
            futures: dict[Future, Key] = {pool.submit(run_point, *args): key for key, args in tasks}
            try:
                for future in as_completed(futures):
                    yield futures[future], future.result()
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
        return
    from distributed import Client, LocalCluster
    from distributed import as_completed as dask_completed

    if scheduler is None:
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
    else:
        cluster, client = None, Client(scheduler)
    try:
        dask_futures = {
            client.submit(
                run_point, *args, pure=False, key=f"ilc-pin-{i}-{Path(args[1]).name}"
            ): key
            for i, (key, args) in enumerate(tasks)
        }
        for future in dask_completed(list(dask_futures)):
            yield dask_futures[future], future.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _claim(folder: Path, sweep: Sweep) -> None:
    """Create ``folder`` for this sweep, or check that it already holds this sweep."""
    path = folder / "sweep.json"
    definition = json.loads(json.dumps(sweep.definition))  # as it reads back
    if path.is_file():
        if json.loads(path.read_text()) != definition:
            raise ConfigError(
                f"{folder} holds another sweep (its sweep.json differs); rerun that sweep "
                "there, or choose a new --out folder"
            )
        return
    if folder.is_dir() and any(folder.iterdir()):
        raise ConfigError(f"{folder} is not empty and holds no sweep; choose a new --out folder")
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(definition, indent=2))
    tmp.replace(path)


def _finished(folder: Path, scenario: Scenario) -> bool:
    try:
        summary = read_summary(folder)
    except ConfigError:
        return False  # missing, or unreadable: running it will say which
    return bool(summary.get("finished")) and summary.get("config") == json.loads(
        json.dumps(scenario.data)
    )


def _row(point: SweepPoint, metrics: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"run": point.index, **point.values}
    for key in METRICS:
        row[key] = metrics.get(key, False if key == "success" else None)
    row["error"] = metrics.get("error", "")
    row["folder"] = f"runs/{point.label}"
    return row


def _write_csv(path: Path, sweep: Sweep, rows: dict[int, dict[str, Any]]) -> None:
    """Rewrite ``sweep.csv`` (atomically) with the rows so far, in sweep order."""
    columns = ["run", *sweep.keys, *METRICS, "error", "folder"]
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        for i in sorted(rows):
            writer.writerow(
                {k: json.dumps(v) if isinstance(v, list) else v for k, v in rows[i].items()}
            )
    tmp.replace(path)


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
    valid = ["seed", *(f"{s}.{k}" for s, keys in KNOWN_KEYS.items() for k in sorted(keys))]
    section, _, leaf = key.partition(".")
    if section in KNOWN_KEYS and leaf in KNOWN_KEYS[section]:
        return
    near = difflib.get_close_matches(key, valid, n=3)
    hint = f"; did you mean {' or '.join(near)}?" if near else f"; valid keys: {', '.join(valid)}"
    raise ConfigError(f"unknown scenario key {key!r}{hint}")


def _apply(data: dict[str, Any], values: dict[str, Any]) -> Scenario:
    """The scenario ``data`` with ``section.key`` values (and ``seed``) replaced."""
    data = copy.deepcopy(data)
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
