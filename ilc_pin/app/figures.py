"""The figures of a results folder (matplotlib, the ``plots`` extra).

* ``trajectories.png`` (paper Fig. 2): the end-effector paths of every trial
  and their references over the environment, coloured by trial, with the task;
* ``axes.png`` (Fig. 10): x, x_r and x_t per task coordinate against time,
  first and best trial;
* ``force.png`` (Fig. 3): the interaction force per component, every trial;
* ``impedance_error.png`` (arm plant): ε and the impedance residual, first
  and best trial, with the torque saturation shaded;
* ``estimates.png`` (arm plant): the best trial's base-parameter estimates
  against the truth, and the Lyapunov function;
* ``learning.png`` (Fig. 4): V and its parts, and θ, against the trial number;

and, for a sweep, ``sweep.png``: best V and RMS distance from the task
against each swept key (:func:`sweep_figure`).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..experiment.setup import Setup
from ..learning.outcome import LearningHistory
from ..trajectory import Bezier, QuinticBlend
from .figures_canvas import (
    Grid,
    Shape,
    make_ahead,
    new_axes,
    new_figure,
    number_style,
    parse_ahead,
)
from .figures_common import (
    Figure,
    Trials,
    coordinates,
    integer_ticks,
    log_scale,
    place,
    save,
    subscript,
    unit,
)
from .figures_space import Views, trajectories_figure
from .figures_time import (
    axes_figure,
    axes_grid,
    estimates_figure,
    estimates_grid,
    estimation_frame,
    force_figure,
    force_grid,
    formulas,
    impedance_figure,
    impedance_grid,
)

UNITS = {
    "environment.stiffness": "N/m",
    "environment.damping": "N·s/m",
    "environment.radius": "m",
    "impedance.M_D": "kg",
    "impedance.C_D": "N·s/m",
    "impedance.G_D": "N/m",
    "controller.rate": "Hz",
    "controller.K1": "N·s/m",
    "controller.task_damping": "1/s",
    "controller.adaptation_rate": "1/s²",
    "controller.null_damping": "N·m·s/rad",
    "controller.null_damping_rate": "1/s",
    "controller.posture_gain": "1/s",
    "controller.alpha": "1/s",
    "controller.window": "s",
    "controller.excitation_check_period": "s",
    "plant.friction": "N·m·s/rad",
    "task_trajectory.duration": "s",
    "sensor.noise_std": "N",
    "sensor.bias": "N",
}
"""The units of the scenario keys a sweep may vary (keys not listed are shown bare)."""


V_LABEL = "V (eq. 7) [Q·m²·s + R·N²·s]"
"""V weighs squared metres and squared newtons over time: its unit is that of its weights."""


def key_label(key: str) -> str:
    """A swept key with its unit, e.g. ``environment.stiffness [N/m]``."""
    return f"{key} [{UNITS[key]}]" if key in UNITS else key


FIGURES = ("trajectories.png", "axes.png", "force.png", "impedance_error.png",
           "estimates.png", "learning.png")  # fmt: skip
"""The figures of a run, in the order they are written."""


def write_figures(
    folder: Path, setup: Setup, history: LearningHistory, only: Collection[str] = FIGURES
) -> list[Path]:
    """Write a run's figures into ``folder``; returns their paths.

    ``impedance_error.png`` and ``estimates.png`` are written only for
    trials on the arm plant (an ideal-plant trial has no joints). ``only``
    names the figures to write (of :data:`FIGURES`; processes that share a
    run's figures each take some); the others are not drawn.
    """
    folder = Path(folder)
    trials = Trials.from_history(history)
    figures: dict[str, Callable[[], Figure]] = {
        "learning.png": lambda: learning_figure(setup, history, trials)
    }
    if len(trials):
        figures["trajectories.png"] = lambda: trajectories_figure(setup, trials)
        figures["axes.png"] = lambda: axes_figure(setup, trials)
        figures["force.png"] = lambda: force_figure(setup, trials)
        if any(trials.rollout(n).plant == "arm" for n in trials.highlighted()):
            figures["impedance_error.png"] = lambda: impedance_figure(setup, trials)
        estimated = estimated_trial(trials)
        if estimated is not None:
            figures["estimates.png"] = lambda: estimates_figure(setup, trials, estimated)
    written = []
    for name in (name for name in FIGURES if name in figures and name in only):
        with number_style():
            figure = figures[name]()
        written.append(save(figure, folder / name))
    return written


def estimated_trial(trials: Trials) -> int | None:
    """The trial whose estimates ``estimates.png`` shows: the best arm trial, else the last."""
    arm = [n for n, r in trials if r.plant == "arm" and r.psi.ndim == 2 and r.psi.shape[1] > 0]
    if not arm:
        return None
    return trials.best if trials.best in arm else arm[-1]


def prepare(
    setup: Setup, names: Collection[str], wanted: Callable[[], bool] = lambda: True
) -> None:
    """Do the part of the figures ``names`` of a run of ``setup`` that needs no trial.

    Their likely axes, with their ticks (:func:`shapes_ahead`), the plant's
    base parameters for ``estimates.png``, and the formulas they write
    (:func:`~.figures_time.formulas`), parsed: the output process does it
    while the trials run (:mod:`ilc_pin.app.output_workers`), figure by
    figure in the order of ``names`` (it gives them the costliest first,
    :data:`~ilc_pin.app.output_workers.COST`, so that what is left undone
    is cheap), and stops when ``wanted()`` turns false
    (the run has ended: what is left is done as the figures are drawn). The
    parsed formulas serve this process only: a process forked from it parses
    again those it draws.
    """
    if setup.scenario.learning.plant != "arm":
        names = [name for name in names if name not in ("impedance_error.png", "estimates.png")]
    parameters = len(estimation_frame(setup)[0]) if "estimates.png" in names else 0
    for name in names:
        make_ahead(shapes_ahead(setup, [name]), wanted)
        parse_ahead(formulas(setup, [name], parameters), wanted)


def shapes_ahead(setup: Setup, names: Collection[str]) -> list[Shape]:
    """The shapes of axes the figures ``names`` of a run of ``setup`` will likely ask for.

    ``force.png`` has a row per force component that acts in some trial: all
    of them, or one (a wall's normal force), are made. The trajectories'
    views are made unplaced; their sizes follow the paths. The figures an
    ideal plant has no data for are left out of ``names`` by :func:`prepare`.
    """
    shapes: list[Shape] = []
    if "trajectories.png" in names:
        shapes.append(Views(min(setup.arm.task_dim, 3)))
    if "learning.png" in names:
        shapes.append(learning_grid(setup))
    if "axes.png" in names:
        shapes.append(axes_grid(setup))
    if "force.png" in names:
        shapes += [force_grid(rows) for rows in sorted({min(setup.arm.task_dim, 3) + 1, 2})]
    if "impedance_error.png" in names:
        shapes.append(impedance_grid(setup))
    if "estimates.png" in names:
        shapes.append(estimates_grid(2))
    return shapes


def learning_grid(setup: Setup) -> Grid:
    """The grid of ``learning.png``: V, θ, and the learned impedance if there is one."""
    if setup.search is None:
        return Grid(9.0, 6.4, 2, 1, log_rows=(0,))
    return Grid(9.0, 8.8, 3, 1, log_rows=(0, 2))


def learning_figure(setup: Setup, history: LearningHistory, trials: Trials) -> Figure:
    """V and its parts (log scale), θ and a learned impedance, against the trial number."""
    search = setup.search
    fig, grid = new_axes(learning_grid(setup))
    top, bottom, *rest = grid[:, 0]
    count = len(history.outcomes)
    numbers = np.arange(1, count + 1)
    values = history.values
    ok = np.isfinite(values)
    log_scale(top)
    if ok.any():
        top.plot(numbers[ok], values[ok], "o-", color="tab:red", label="V")
        top.plot(numbers, history.best_so_far, "k--", lw=1, label="best so far")
        tracking = [o.cost.tracking if o.cost else np.nan for o in history.outcomes]
        force = [o.cost.force if o.cost else np.nan for o in history.outcomes]
        top.plot(numbers, tracking, ".:", color="tab:blue", label="tracking part")
        top.plot(numbers, force, ".:", color="tab:green", label="force part")
    if trials.best is not None:
        top.plot(trials.best, values[trials.best - 1], "*", color="gold", ms=16, mec="black",
                 zorder=5, label=trials.best_label())  # fmt: skip
    if (~ok).any():
        top.plot(numbers[~ok], np.full((~ok).sum(), 0.95), "x", color="red", ms=9, mew=2,
                 transform=top.get_xaxis_transform(), label="failed/degraded trial")  # fmt: skip
    top.set_ylabel(V_LABEL)
    verdict = "" if ok.any() else " (no trial counts)"
    top.set_title(f"{setup.scenario.name}: cost and reference parameters per trial{verdict}", y=1.0)
    legends = [top.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))]
    top.grid(True, which="both", alpha=0.25)
    thetas = history.thetas
    n_theta = len(setup.theta0)
    labels = theta_labels(setup, min(thetas.shape[1], n_theta) if thetas.ndim == 2 else 0)
    for j, label in enumerate(labels):
        bottom.plot(numbers, thetas[:, j], "o-", ms=3, label=label)
    bottom.set_ylabel(_theta_axis(setup))
    if labels:
        legends.append(bottom.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0)))
    bottom.grid(True, alpha=0.25)
    if search is not None and thetas.ndim == 2 and len(thetas):
        legends.append(_impedance_panel(rest[0], setup, numbers, thetas))
    last = rest[0] if rest else bottom
    last.set_xlabel("trial")
    last.set_xticks(integer_ticks(max(count, 1)))
    last.set_xlim(0.5, max(count, 1) + 0.5)
    place(fig, top=0.4, gap=0.2, beside=legends)
    return fig


IMPEDANCE_UNITS = {"M_D": "kg", "C_D": "N·s/m", "G_D": "N/m"}
"""Units of the target impedance's parameters."""


def _impedance_panel(ax: Any, setup: Setup, numbers: np.ndarray, zs: np.ndarray) -> Any:
    """The learned impedance's parameters per trial (each axis's value, log scale); its legend."""
    assert setup.search is not None
    search = setup.search
    _, etas = search.split(zs)
    values = [search.describe(eta) for eta in etas]
    for name in search.names:
        for axis in range(search.base.dim if search.per_axis else 1):
            suffix = f", axis {axis + 1}" if search.per_axis else ""
            ax.plot(numbers, [v[name][axis] for v in values], "o-", ms=3,
                    label=f"{name}{suffix} [{IMPEDANCE_UNITS[name]}]")  # fmt: skip
    log_scale(ax)
    ax.set_ylabel("learned impedance")
    ax.grid(True, which="both", alpha=0.25)
    return ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def theta_labels(setup: Setup, n: int) -> list[str]:
    """The name (and unit) of each entry of θ."""
    reference = setup.reference
    if isinstance(reference, Bezier):
        names = coordinates(reference.dim)
        return [
            f"P{subscript(j // reference.dim + 1)} {names[j % reference.dim][0]} "
            f"[{unit(names[j % reference.dim][1], 'position')}]"
            for j in range(n)
        ]
    if isinstance(reference, QuinticBlend):
        return ["θ (multiple of the direction) [–]"] * n
    return [f"θ[{j}]" for j in range(n)]


def _theta_axis(setup: Setup) -> str:
    if isinstance(setup.reference, Bezier):
        units = "m, rad" if setup.reference.dim > 3 else "m"
        return f"θ: free Bézier control points [{units}]"
    if isinstance(setup.reference, QuinticBlend):
        return "θ [–]"
    return "θ"


def sweep_figure(
    path: Path,
    sweep_name: str,
    swept: Sequence[str],
    zipped: Collection[str],
    rows: Sequence[dict[str, Any]],
) -> Path | None:
    """Best V and RMS distance from the task against each numeric swept key.

    One line per combination of the other swept keys; runs that differ only
    in ``seed`` are averaged, with their range as error bars. Failed runs are
    left out. Returns None when no key takes two numeric values.

    Args:
        path: The PNG file.
        sweep_name: The sweep's name, for the title.
        swept: The swept keys, in order.
        zipped: Those of them that vary together.
        rows: One row per run (see :mod:`ilc_pin.app.sweep_runs`).
    """
    fig = sweep_plot(sweep_name, swept, zipped, rows)
    return None if fig is None else save(fig, path)


def sweep_plot(
    sweep_name: str,
    swept: Sequence[str],
    zipped: Collection[str],
    rows: Sequence[dict[str, Any]],
) -> Figure | None:
    """The figure of :func:`sweep_figure` (None when no key takes two numeric values)."""
    ok = [r for r in rows if r["success"]]
    keys = [
        k
        for k in swept
        if k != "seed" and len({r[k] for r in ok if isinstance(r[k], (int, float))}) >= 2
    ]
    if not keys:
        return None
    fig = new_figure(10.0, 3.4 * len(keys))
    axes = fig.subplots(len(keys), 2, squeeze=False)
    for (ax_v, ax_d), key in zip(axes, keys, strict=True):
        fixed = set(zipped) if key in zipped else {key}
        others = [k for k in swept if k not in fixed and k != "seed"]
        groups: dict[tuple, list[dict[str, Any]]] = {}
        for r in ok:
            groups.setdefault(tuple(str(r[k]) for k in others), []).append(r)
        for label, members in groups.items():
            xs = sorted({float(r[key]) for r in members})
            name = ", ".join(
                f"{k} = {v}" + (f" {UNITS[k]}" if k in UNITS else "")
                for k, v in zip(others, label, strict=True)
            )
            for ax, metric in ((ax_v, "V"), (ax_d, "rms_distance")):
                ys = [[float(r[metric]) for r in members if float(r[key]) == x] for x in xs]
                mean = np.array([np.mean(y) for y in ys])
                spread = np.array([[mean[i] - min(y), max(y) - mean[i]] for i, y in enumerate(ys)])
                ax.errorbar(xs, mean, yerr=spread.T, marker="o", capsize=3, label=name or None)
        values = [float(r[key]) for r in ok]
        for ax, ylabel in ((ax_v, V_LABEL), (ax_d, "RMS distance from task [m]")):
            if min(values) > 0 and max(values) >= 20 * min(values):
                log_scale(ax, "x")
            ax.set_xlabel(key_label(key))
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
        if len(groups) > 1 and len(groups) <= 10:
            ax_v.legend(fontsize=7)
    fig.suptitle(f"sweep {sweep_name}: {len(ok)} of {len(rows)} runs succeeded")
    return fig
