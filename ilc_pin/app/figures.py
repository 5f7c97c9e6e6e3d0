"""The paper's figures for a results folder (matplotlib, the ``plots`` extra).

* ``trajectories.png`` (paper Fig. 2): the end-effector path of every trial
  over the environment, coloured by trial, with the task trajectory;
* ``force.png`` (Fig. 3): interaction-force magnitude over time, per trial;
* ``learning.png`` (Fig. 4): V and its parts, and θ, against the trial number.

and, for a sweep, ``sweep.png``: best V and RMS distance from the task
against each swept key (:func:`sweep_figure`).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..environments.base import Environment
from ..environments.shapes import Ball, Box, Plane
from ..errors import IlcPinError
from ..experiment.setup import Setup
from ..learning.outcome import LearningHistory


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise IlcPinError("figures need matplotlib: pip install 'ilc-pin[plots]'") from e
    return plt


def write_figures(folder: Path, setup: Setup, history: LearningHistory) -> list[Path]:
    """Write the three figures into ``folder``; returns their paths."""
    plt = _pyplot()
    rollouts = [o.rollout for o in history.outcomes if o.rollout is not None]
    colours = plt.cm.Reds(np.linspace(0.25, 1.0, max(len(rollouts), 1)))
    paths = []

    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    _draw_environment(ax, setup.environment)
    task = setup.task.sample(np.linspace(0, setup.task.duration, 200))
    for rollout, colour in zip(rollouts, colours, strict=False):
        style = ":" if rollout.failed else "-"
        ax.plot(rollout.x[:, 0], rollout.x[:, 1], style, color=colour, lw=1.2)
    ax.plot(task[:, 0], task[:, 1], "-.", color="purple", lw=2, label="task $x_t$")
    sm = plt.cm.ScalarMappable(cmap="Reds", norm=plt.Normalize(1, max(len(rollouts), 1)))
    fig.colorbar(sm, ax=ax, label="trial")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{setup.scenario.name}: end-effector paths")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    paths.append(_save(fig, folder / "trajectories.png"))

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for rollout, colour in zip(rollouts, colours, strict=False):
        ax.plot(rollout.t, np.linalg.norm(rollout.f_ext, axis=1), color=colour, lw=1.0)
    ax.set(xlabel="t [s]", ylabel="|f_ext| [N]", title="interaction force per trial")
    fig.colorbar(sm, ax=ax, label="trial")
    paths.append(_save(fig, folder / "force.png"))

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True)
    trials = np.arange(1, len(history.outcomes) + 1)
    values = history.values
    ok = np.isfinite(values)
    top.semilogy(trials[ok], values[ok], "o-", label="V")
    top.semilogy(trials, history.best_so_far, "k--", lw=1, label="best so far")
    tracking = [o.cost.tracking if o.cost else np.nan for o in history.outcomes]
    force = [o.cost.force if o.cost else np.nan for o in history.outcomes]
    top.semilogy(trials, tracking, ".:", label="tracking part")
    top.semilogy(trials, force, ".:", label="force part")
    if (~ok).any():
        top.plot(
            trials[~ok],
            np.full((~ok).sum(), np.nanmax(values[ok]) if ok.any() else 1.0),
            "rx",
            label="failed trial",
        )
    top.set(ylabel="V", title="cost and reference parameters per trial")
    top.legend(fontsize=8)
    thetas = history.thetas
    for j in range(thetas.shape[1]):
        bottom.plot(trials, thetas[:, j], "o-", ms=3, label=f"θ[{j}]")
    bottom.set(xlabel="trial", ylabel="θ")
    bottom.legend(fontsize=8)
    paths.append(_save(fig, folder / "learning.png"))
    return paths


def _draw_environment(ax, environment: Environment) -> None:
    """The environment's shapes in the x–y plane, and arrows of its force if it is a field."""
    colours = {Ball: "b", Plane: "b", Box: "blue"}
    for shape in environment.shapes():
        colour = colours[type(shape)]
        if isinstance(shape, Ball):
            c, r = shape.center[:2], shape.radius
            angle = np.linspace(0, 2 * np.pi, 200)
            ax.plot(c[0] + r * np.cos(angle), c[1] + r * np.sin(angle), "--", color=colour,
                    lw=1, label=shape.label)  # fmt: skip
        elif isinstance(shape, Plane):
            p, n = shape.point[:2], shape.normal[:2]
            tangent = np.array([-n[1], n[0]]) / max(float(np.linalg.norm(n)), 1e-12)
            ends = np.array([p - 0.5 * shape.size * tangent, p + 0.5 * shape.size * tangent])
            ax.plot(ends[:, 0], ends[:, 1], "-", color=colour, lw=3, alpha=0.5, label=shape.label)
        else:
            lo, hi = shape.lower[:2], shape.upper[:2]
            ax.fill([lo[0], hi[0], hi[0], lo[0]], [lo[1], lo[1], hi[1], hi[1]], color=colour,
                    alpha=0.15, label=shape.label)  # fmt: skip
    if environment.draws_field and environment.shapes():
        lower, upper = _extent(environment)
        X, Y = np.meshgrid(np.linspace(lower[0], upper[0], 9), np.linspace(lower[1], upper[1], 9))
        points = np.stack([X, Y], axis=-1)
        if environment.dim == 3:  # the field's slice through the middle of its extent
            points = np.concatenate(
                [points, np.full((*X.shape, 1), 0.5 * (lower[2] + upper[2]))], -1
            )
        F = environment.position_force(points, np.zeros_like(points), 0.0)
        ax.quiver(X, Y, F[..., 0], F[..., 1], color="green", alpha=0.6, width=0.003)


def _extent(environment: Environment) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners of the box around every shape of an environment."""
    bounds = [shape.bounds() for shape in environment.shapes()]
    return np.min([b[0] for b in bounds], axis=0), np.max([b[1] for b in bounds], axis=0)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    fig.clf()
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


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
    ok = [r for r in rows if r["success"]]
    keys = [
        k
        for k in swept
        if k != "seed" and len({r[k] for r in ok if isinstance(r[k], (int, float))}) >= 2
    ]
    if not keys:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(len(keys), 2, figsize=(10.0, 3.4 * len(keys)), squeeze=False)
    for (ax_v, ax_d), key in zip(axes, keys, strict=True):
        fixed = set(zipped) if key in zipped else {key}
        others = [k for k in swept if k not in fixed and k != "seed"]
        groups: dict[tuple, list[dict[str, Any]]] = {}
        for r in ok:
            groups.setdefault(tuple(str(r[k]) for k in others), []).append(r)
        for label, members in groups.items():
            xs = sorted({float(r[key]) for r in members})
            name = ", ".join(f"{k}={v}" for k, v in zip(others, label, strict=True)) or None
            for ax, metric in ((ax_v, "V"), (ax_d, "rms_distance")):
                ys = [[float(r[metric]) for r in members if float(r[key]) == x] for x in xs]
                mean = np.array([np.mean(y) for y in ys])
                spread = np.array([[mean[i] - min(y), max(y) - mean[i]] for i, y in enumerate(ys)])
                ax.errorbar(xs, mean, yerr=spread.T, marker="o", capsize=3, label=name)
        values = [float(r[key]) for r in ok]
        for ax, ylabel in ((ax_v, "best V"), (ax_d, "RMS distance from task [m]")):
            if min(values) > 0 and max(values) >= 20 * min(values):
                ax.set_xscale("log")
            ax.set_xlabel(key)
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
        if len(groups) > 1 and len(groups) <= 10:
            ax_v.legend(fontsize=7)
    fig.suptitle(f"sweep {sweep_name}: {len(ok)} of {len(rows)} runs succeeded")
    return _save(fig, path)
