"""The limits of a scenario, and the estimate of a run's size they are checked against.

Everything that sets how much work a run is has a maximum, checked when the
scenario is read, before an arm is loaded or code generated (each is in the
docstring of its key, and its message says what to change):

* ``[plant] substeps`` and ``[learning] substeps``: at most
  :data:`MAX_SUBSTEPS` (each plant substep is unrolled into the generated
  code of the compiled step);
* ``[controller] rate``: at most :data:`MAX_RATE` Hz;
* the samples of one trial (``rate × duration`` on the arm, ``duration /
  1 ms`` on the ideal plant), and the controller's window and excitation
  check period in control ticks: at most :data:`MAX_SAMPLES`;
* the RK4 steps of the ideal plant in one trial (its samples × ``[learning]
  substeps``; on the arm the trust-region learner's model of the plant runs
  at the control rate): at most :data:`MAX_MODEL_STEPS` (they run in Python);
* the memory of a run (every trial's record is kept for the figures), as
  :func:`footprint` estimates it: at most :func:`memory_budget`;
* ``[learning] trials``: at most :data:`MAX_TRIALS`; ``[reference] degree``:
  at most :data:`MAX_DEGREE`;
* every number: magnitude at most :data:`MAX_MAGNITUDE`; every list: at most
  :data:`MAX_ENTRIES` entries; seeds: from 0 to :data:`MAX_SEED`;
* a scenario's ``name``: a plain name of at most :data:`MAX_NAME` characters
  (it names the default results folder);
* a scenario or sweep file: UTF-8 TOML of at most :data:`MAX_FILE_BYTES`,
  nested at most :data:`MAX_DEPTH` levels;
* a log given to ``ilc-pin trials tell``: at most :data:`MAX_LOG_BYTES`; a
  ``summary.json`` read back: at most :data:`MAX_SUMMARY_BYTES` (a URDF:
  :data:`ilc_pin.model.loading.MAX_URDF_BYTES`; a trial file:
  :data:`ilc_pin.sim.rollout.MAX_ROLLOUT_BYTES`; a mesh the viewer reads:
  :data:`MAX_MESH_BYTES`).

Vectors whose size the task fixes (``M_D``, ``C_D``, ``G_D``, ``Q``, ``R``,
``K1``, the sensor's ``bias``, the trajectory's points, ``theta0``, the
environment's points, ``gravity``) are checked against it too
(:func:`check_task_sizes`), and a target impedance whose rates overflow
(:func:`check_impedance`); sizes the arm fixes (``q0``, ``friction``, ...) are
checked when the arm is built (:func:`ilc_pin.experiment.setup.build`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control.impedance import TargetImpedance
from ..errors import ConfigError, IlcPinError
from ..model.structure import TASK_COORDINATES, TASK_DIMENSIONS
from .memory import GiB, machine_memory, process_headroom
from .schema import Limit, number, show

MAX_SUBSTEPS = 64
"""Most RK4 substeps per control period (``[plant]``) or per sample (``[learning]``)."""
MAX_RATE = 100_000.0
"""Highest control rate [Hz]."""
MAX_SAMPLES = 10_000_000
"""Most samples in one trial's record (and control ticks in the window or check period)."""
MAX_MODEL_STEPS = 10_000_000
"""Most RK4 steps of the ideal plant in one trial (it is integrated in Python)."""
MAX_TRIALS = 10_000
"""Largest trial budget."""
MAX_DEGREE = 20
"""Highest degree of a Bézier reference."""
MAX_MAGNITUDE = 1e12
"""Largest magnitude of a number in a scenario (in SI units)."""
MAX_ENTRIES = 10_000
"""Most entries in one list of a scenario."""
MAX_SEED = 2**63 - 1
"""Largest random seed."""
MAX_NAME = 100
"""Longest scenario or sweep name."""
MAX_FILE_BYTES = 16 * 2**20
"""Largest scenario or sweep file [bytes]."""
MAX_LOG_BYTES = 256 * 2**20
"""Largest log of a trial run elsewhere (``ilc-pin trials tell``) [bytes], arrays of an NPZ too."""
MAX_SUMMARY_BYTES = 64 * 2**20
"""Largest ``summary.json`` or ``next/trial.json`` read back [bytes] (10⁴ trials take ~20 MB)."""
MAX_MESH_BYTES = 256 * 2**20
"""Largest mesh file the viewer reads [bytes]; an arm with a larger one is drawn as a skeleton."""
MAX_DEPTH = 16
"""Deepest nesting of tables and lists in a scenario or sweep file."""
IDEAL_PERIOD = 1e-3
"""Sampling period of ideal-plant trials [s] (as :data:`ilc_pin.experiment.setup.IDEAL_PERIOD`)."""


SECTION_LIMITS: dict[str, dict[str, Limit]] = {
    "controller": {
        "rate": Limit(
            0, MAX_RATE, low_open=True, why="the highest control rate",
            fix="1000 Hz is usual; raise [plant] substeps for a finer plant step",
        ),
        "window": Limit(0, low_open=True),
        "excitation_check_period": Limit(0, low_open=True),
        "alpha": Limit(0, low_open=True),
    },
    "sensor": {"seed": Limit(0, MAX_SEED), "noise_std": Limit(0)},
}  # fmt: skip
"""Limits of the keys of sections whose records live elsewhere (``[controller]``:
:class:`~ilc_pin.control.gains.ControllerGains`; ``[sensor]``: :class:`~.ForceSensor`):
``rate`` at most :data:`MAX_RATE` Hz, the sensor's ``seed`` from 0 to :data:`MAX_SEED`.
The keys of this module's records carry theirs in their fields."""

_PLAIN_NAME = re.compile(r"[A-Za-z0-9 _.\-]+")
_SWEEP_RUN = re.compile(r"(?P<sweep>[^/]+)/\d+(-[A-Za-z0-9.=+_\-]*)?")
PLAIN_NAME_RULE = "letters, digits, spaces, '-', '_', '.'"


def check_name(name: Any, what: str = "name", runs: bool = True) -> str:
    """``name`` if it is a plain name (it names a results folder); else one line saying why.

    A plain name has only letters, digits, spaces, ``-``, ``_`` and ``.``,
    does not start with ``.`` and has at most :data:`MAX_NAME` characters: so
    ``results/NAME`` stays inside ``results/``. With ``runs``, the names a
    sweep gives its runs, ``SWEEP/NNN-values`` (see
    :meth:`ilc_pin.app.sweep.Sweep.scenario`) with a plain ``SWEEP``, are valid too.

    Raises:
        ConfigError: Not a string, or not a plain name.
    """
    if not isinstance(name, str):
        raise ConfigError(f"{what} must be a string, got {show(name)}")
    run = _SWEEP_RUN.fullmatch(name) if runs and len(name) <= 2 * MAX_NAME + 1 else None
    plain = run.group("sweep") if run else name
    if (
        0 < len(plain) <= MAX_NAME
        and _PLAIN_NAME.fullmatch(plain)
        and not plain.startswith(".")
        and plain.strip()
    ):
        return name
    raise ConfigError(
        f"{what} must be a plain name: {PLAIN_NAME_RULE}; not starting with '.', at most "
        f"{MAX_NAME} characters (it names the results folder); got {show(name)}"
    )


def plain_name(text: str, fallback: str = "scenario") -> str:
    """``text`` made a plain name (see :func:`check_name`): other characters become ``_``."""
    name = re.sub(r"[^A-Za-z0-9 _.\-]", "_", str(text)).lstrip(". ")[:MAX_NAME].rstrip()
    return name or fallback


def one_line(text: str, most: int = 2000) -> str:
    """``text`` on one line (runs of whitespace, newlines included, become one space), cut short."""
    line = " ".join(str(text).split())
    return line if len(line) <= most else line[: most - 1] + "…"


def check_depth(value: Any, where: str) -> None:
    """Refuse tables and lists nested more than :data:`MAX_DEPTH` levels (without recursing)."""
    stack = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children = list(item.values())
        elif isinstance(item, (list, tuple)):
            children = list(item)
        else:
            continue
        if depth >= MAX_DEPTH:
            raise ConfigError(
                f"{where} is nested more than {MAX_DEPTH} levels deep (tables in tables, lists "
                "in lists); a scenario needs 3"
            )
        stack.extend((child, depth + 1) for child in children)


@dataclass(frozen=True)
class Footprint:
    """The size of one run of a scenario, estimated before anything is built.

    Attributes:
        plant: The plant the trials run on.
        samples: Samples of one trial's record.
        model_steps: RK4 steps of the ideal plant in one trial (0 if none runs):
            the trials themselves on the ideal plant, the trust-region learner's
            model of the plant on the arm.
        memory: Bytes of the run: one trial in flight, and every trial's
            record (a run keeps them for its figures).
        lower_bound: True if the arm's size was not known and the smallest arm
            for the task was assumed (then ``memory`` is at least this).
    """

    plant: str
    samples: int
    model_steps: int
    memory: float
    lower_bound: bool


def memory_budget() -> int:
    """The memory a run may take [bytes]: half of this machine's (or its cgroup's) memory.

    2 GiB where neither can be read; and at most half of what the process's
    own limits (``ulimit -v``, ``ulimit -d``) leave it beyond what it already uses.
    """
    budget = machine_memory() // 2
    left = process_headroom()
    return budget if left is None else max(min(budget, left // 2), 0)


def _bytes(value: float) -> str:
    """``1.5 GiB``, ``230 MiB``."""
    for unit, size in (("TiB", 2**40), ("GiB", GiB), ("MiB", 2**20)):
        if value >= size:
            return f"{value / size:.3g} {unit}"
    return f"{value / 2**10:.3g} KiB"


def check_task_sizes(scenario: Any) -> None:
    """Refuse vectors of a :class:`~ilc_pin.experiment.scenario.Scenario` that do not fit its task.

    One line naming the key, its size, the task's and why; in the order
    :func:`~ilc_pin.experiment.setup.build` would meet them.
    """
    task = scenario.arm.task
    m = TASK_DIMENSIONS[task]
    coords = f"the {task!r} task has {m} ({TASK_COORDINATES[task]})"
    gravity = scenario.arm.gravity
    if len(gravity) != 3:
        raise ConfigError(
            f"[arm] gravity must be 3 finite numbers [m/s²] in the world frame, got "
            f"{_entries(len(gravity))}"
        )
    t = scenario.task_trajectory
    if len(t.start) != m or len(t.end) != m:
        have = (
            f"start and end have {_entries(len(t.start))}"
            if len(t.start) == len(t.end)
            else f"start has {_entries(len(t.start))} and end {len(t.end)}"
        )
        raise ConfigError(
            f"[task_trajectory] {have}, but {coords}; give {m}, or choose the task "
            "the scenario was written for"
        )
    ref = scenario.reference
    theta = ref.theta0 if isinstance(ref.theta0, list) else [ref.theta0]
    if hasattr(ref, "degree"):  # a Bézier reference
        need = (ref.degree - 1) * m
        if len(theta) != need:
            raise ConfigError(
                f"[reference] theta0 must have {need} entries for this reference, got "
                f"{len(theta)}: a degree-{ref.degree} Bézier reference has "
                f"{ref.degree - 1} free control point(s), and {coords}"
            )
    else:
        for key, point in (("base", ref.base), ("direction", ref.direction)):
            if len(point) != m:
                raise ConfigError(
                    f"[reference] {key} has {_entries(len(point))}, but {coords}; give {m}"
                )
        if len(theta) != 1:
            raise ConfigError(
                f"[reference] theta0 must have 1 entry for this reference, got "
                f"{len(theta)}: a quintic_blend reference has one parameter"
            )
    for where, key, value in (
        ("[impedance]", "M_D", scenario.impedance.M_D),
        ("[impedance]", "C_D", scenario.impedance.C_D),
        ("[impedance]", "G_D", scenario.impedance.G_D),
        ("[cost]", "Q", scenario.cost.Q),
        ("[cost]", "R", scenario.cost.R),
        ("[controller]", "K1", scenario.controller.K1),
    ):
        if isinstance(value, list) and len(value) != m:
            shape = (
                f"is a {len(value)}×{len(value)} matrix"
                if isinstance(value[0], list)
                else f"has {_entries(len(value))}"
            )
            raise ConfigError(
                f"{where} {key} {shape}, but {coords}; give a number, {m} numbers "
                f"(a diagonal) or a {m}×{m} matrix"
            )
    bias = scenario.sensor.values.get("bias") if scenario.sensor is not None else None
    if isinstance(bias, list) and len(bias) != m:
        raise ConfigError(
            f"[sensor] bias has {_entries(len(bias))}, but {coords} and the sensor "
            f"measures a force along each; give one number or {m}"
        )
    environment = scenario.environment.build(m)
    positions = min(m, 3)
    if environment.dim > positions:
        sized = [
            k
            for k, v in scenario.environment.values.items()
            if isinstance(v, list) and len(v) > positions
        ]
        keys = " and ".join(sized) or f"the {scenario.environment.type!r} field"
        raise ConfigError(
            f"[environment] {keys} has {_entries(environment.dim)}, but {coords}, of "
            f"which {positions} are positions an environment acts on; give {positions}"
        )


def footprint(scenario: Any, joints: int | None = None, parameters: int | None = None) -> Footprint:
    """How big a run of a scenario is (see :class:`Footprint`), before building anything.

    Args:
        scenario: A :class:`~ilc_pin.experiment.scenario.Scenario`.
        joints: The arm's joints ``n``; default: the fewest the task needs
            (``m``), so that the memory is a lower bound.
        parameters: The controller's base parameters ``r``; default: ``n``.
    """
    m = TASK_DIMENSIONS[scenario.arm.task]
    n = joints or m
    r = parameters or n
    duration, rate = float(scenario.task_trajectory.duration), float(scenario.controller.rate)
    trials = scenario.learning.trials
    plant = scenario.learning.plant
    substeps = scenario.learning.substeps

    def ideal(samples: float, kept: int) -> float:
        # per sample: x, v, f as Python arrays while integrating; x_r at every half step
        working = 3 * (120 + 8 * m) + 16 * substeps * m
        return samples * (working + kept * (8 * (6 * m + 3) + 2))

    if plant == "ideal":
        samples = duration / IDEAL_PERIOD + 1
        return Footprint(plant, _count(samples), _count(samples * substeps),
                         ideal(samples, trials), joints is None)  # fmt: skip
    samples = duration * rate + 1
    working = 5 * n + 8 * m + m * n + r + 5  # the compiled loop's rows, ticks, x_r
    kept = 7 * m + 4 * n + r + 4  # a rollout's arrays
    stride = scenario.controller.excitation_check_period * rate  # the regression block
    memory = 8 * samples * (working + kept * trials) + 8 * stride * (n * r + n)
    model = 0.0
    if scenario.learning.learner == "trust-region":  # its model of the plant: at the control rate
        model = samples * substeps
        memory += ideal(samples, 0)
    return Footprint(plant, _count(samples), _count(model), memory, joints is None)


def check_size(scenario: Any, joints: int | None = None, parameters: int | None = None) -> None:
    """Refuse a run too big for the limits (see the module's docstring), in one line.

    Run when the scenario is read (with the smallest arm for the task, see
    :func:`footprint`); ``joints`` and ``parameters`` give the built arm's.

    Raises:
        ConfigError: Naming the keys, the estimate, the limit and what to change.
    """
    c, duration = scenario.controller, float(scenario.task_trajectory.duration)
    size = footprint(scenario, joints, parameters)
    trial = f"[task_trajectory] duration = {number(duration)} s"
    if size.plant == "arm":
        trial += f" at [controller] rate = {number(c.rate)} Hz"
        ticks = {"window": c.window, "excitation_check_period": c.excitation_check_period}
        for key, seconds in ticks.items():
            count = float(seconds) * float(c.rate)
            if count > MAX_SAMPLES:
                raise ConfigError(
                    f"[controller] {key} = {number(seconds)} s at rate = {number(c.rate)} Hz "
                    f"is {_estimate(count)} control ticks, above the maximum of "
                    f"{number(MAX_SAMPLES)}; give at most the trial's duration, "
                    f"{number(duration)} s"
                )
    else:
        trial += " on the ideal plant (1 kHz)"
    if size.samples > MAX_SAMPLES:
        fix = "shorten the trial or lower the rate" if size.plant == "arm" else "shorten it"
        raise ConfigError(
            f"{trial} is {_estimate(size.samples)} samples per trial, above the maximum of "
            f"{number(MAX_SAMPLES)}; {fix}"
        )
    if size.model_steps > MAX_MODEL_STEPS:
        what = "the ideal plant" if size.plant == "ideal" else "the learner's model"
        raise ConfigError(
            f"{trial} with [learning] substeps = {scenario.learning.substeps} is "
            f"{_estimate(size.model_steps)} RK4 steps of {what} per trial, above the maximum "
            f"of {number(MAX_MODEL_STEPS)} (they run in Python); lower [learning] substeps "
            "or shorten the trial"
        )
    budget = memory_budget()
    if size.memory > budget:
        least = "at least " if size.lower_bound else ""
        raise ConfigError(
            f"{trial} and [learning] trials = {scenario.learning.trials} need {least}"
            f"{_bytes(size.memory)} of memory (every trial's record of "
            f"{_estimate(size.samples)} samples is kept), above the budget of {_bytes(budget)} "
            "(half of this machine's or its cgroup's memory, or of what the process's own "
            "limit, ulimit -v, leaves); shorten the trial, lower the "
            "rate or run fewer trials"
        )


def _estimate(count: float) -> str:
    """A count estimated for a message: exact up to a million, then ``1e+12``."""
    return str(int(count)) if count < 1e6 else f"{float(count):.3g}"


def _entries(count: int) -> str:
    """``"1 entry"``, ``"3 entries"``."""
    return f"{count} entry" if count == 1 else f"{count} entries"


def _count(value: float) -> int:
    """A count estimated in floats, as an int (saturating: ``inf`` is a very large count)."""
    return int(min(value, 1e300)) if math.isfinite(value) else 10**300


def check_numbers(where: str, values: dict[str, Any], keys: dict[str, Any]) -> None:
    """Every number at most :data:`MAX_MAGNITUDE` in size, every list at most :data:`MAX_ENTRIES`.

    Integer keys (seeds, counts) have limits of their own.
    """
    for name, value in values.items():
        if name not in keys or keys[name].kind.name.startswith("an integer"):
            continue
        rows = value if isinstance(value, list) else [value]
        if len(rows) > MAX_ENTRIES or any(
            isinstance(r, list) and len(r) > MAX_ENTRIES for r in rows
        ):
            raise ConfigError(
                f"{where} {name} has more than {MAX_ENTRIES} entries; no key of a scenario "
                "needs so many"
            )
        for row in rows:
            for v in row if isinstance(row, list) else [row]:
                if (
                    isinstance(v, (int, float))
                    and not isinstance(v, bool)
                    and abs(v) > MAX_MAGNITUDE
                ):
                    raise ConfigError(
                        f"{where} {name} = {number(v)} is beyond the largest magnitude a "
                        f"scenario number may have, {number(MAX_MAGNITUDE)} (larger ones overflow "
                        "the simulation's arithmetic); give it in SI units (m, s, kg, N)"
                    )


def check_impedance(scenario: Any) -> None:
    """Refuse a target impedance whose rates Ξ, Ω are not finite or above :data:`MAX_MAGNITUDE`.

    Gains that cannot be factorised at all are left to
    :func:`~ilc_pin.experiment.setup.build` (its :class:`~ilc_pin.errors.UnstableGains`
    says why); this catches those that factorise into overflowing rates (a
    ``M_D`` of 1e-308 kg), which would otherwise fail later, mid-run.
    """
    imp = scenario.impedance
    try:
        with np.errstate(all="ignore"):
            target = TargetImpedance.create(
                imp.M_D, imp.C_D, imp.G_D, TASK_DIMENSIONS[scenario.arm.task], xi=imp.xi
            )
    except (IlcPinError, ValueError, ArithmeticError, np.linalg.LinAlgError):
        return
    rates = np.concatenate([np.ravel(target.Xi), np.ravel(target.Omega)])
    if not np.all(np.isfinite(rates)) or np.max(np.abs(rates)) > MAX_MAGNITUDE:
        raise ConfigError(
            f"[impedance] M_D = {show(imp.M_D)}, C_D = {show(imp.C_D)}, G_D = {show(imp.G_D)} "
            f"give rates Ξ, Ω beyond {number(MAX_MAGNITUDE)} 1/s (or not finite): M_D⁻¹ C_D "
            "and M_D⁻¹ G_D are far too large; give gains of moderate size"
        )
