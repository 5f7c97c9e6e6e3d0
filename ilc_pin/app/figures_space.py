"""``trajectories.png`` (paper Fig. 2): the end-effector paths over the environment.

Every trial's path ``x`` (coloured by trial) and its reference ``x_r`` (thin
dashed, same colour), the task ``x_t`` and the environment's shapes. A planar
task has one x–y view; a spatial one (``xyz``, or the position of a ``pose``)
has x–y, x–z and y–z views.

The frame is fitted to the framing trials (:class:`~.figures_common.Trials`)
and the task, then widened to take in the environment's shapes and the best
trial's reference only where they lie near: a shape that would make the
frame more than :data:`NEAR` times wider is drawn clipped instead. Curves that
leave the frame are named in a note.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..environments.base import Environment
from ..environments.shapes import Ball, Box, Plane
from ..experiment.setup import Setup
from .figures_common import Figure, Line2D, Trials, listed, new_figure, note

NEAR = 2.5
"""A shape or the best reference widens the frame only up to this × the paths' extent."""

MIN_ASPECT = 0.3
"""Each axis of the frame spans at least this fraction of the widest one."""

MARGIN = 0.08
"""Margin around the frame, a fraction of its widest span."""

AXIS_NAMES = "xyz"


def trajectories_figure(setup: Setup, trials: Trials) -> Figure:
    """The paths of every trial over the environment, in one or three views."""
    p = min(setup.arm.task_dim, 3)
    task = setup.task.sample(np.linspace(0.0, setup.task.duration, 400))
    lower, upper = frame(setup, trials, task[:, :p])
    fig, views, spare = _layout(lower, upper, p)
    for ax, (i, j) in views:
        draw_environment(ax, setup.environment, (i, j), lower, upper)
        for number, rollout in trials:
            colour = trials.colour(number)
            ax.plot(rollout.x_r[:, i], rollout.x_r[:, j], "--", color=colour, lw=0.7,
                    alpha=0.55)  # fmt: skip
            ax.plot(rollout.x[:, i], rollout.x[:, j], **trials.style(number))
        ax.plot(task[:, i], task[:, j], "-.", color="purple", lw=2, zorder=1.9, label="task xₜ")
        ax.plot(*task[0, [i, j]], "o", color="purple", ms=5, zorder=7, label="start")
        ax.set_xlim(lower[i], upper[i])
        ax.set_ylim(lower[j], upper[j])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"{AXIS_NAMES[i]} [m]")
        ax.set_ylabel(f"{AXIS_NAMES[j]} [m]")
        ax.grid(True, alpha=0.25)
    axes = [ax for ax, _ in views]
    outside = _leaving(trials, lower, upper, p)
    handles = _legend_handles(axes, trials)
    if spare is None:
        fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 3),
                   fontsize=8, frameon=False)  # fmt: skip
        if outside:
            note(axes[0], outside)
    else:
        spare.axis("off")
        spare.legend(handles=handles, loc="upper left", fontsize=8, frameon=False)
        if outside:
            note(spare, outside)
    trials.colorbar(fig, axes + ([spare] if spare is not None else []))
    fig.suptitle(f"{setup.scenario.name}: end-effector paths x (solid) and references "
                 "xᵣ (thin dashed)", fontsize=11)  # fmt: skip
    return fig


def _layout(lower: np.ndarray, upper: np.ndarray, p: int) -> tuple[Figure, list, Any]:
    """The figure, its views ``(axes, (i, j))`` at the frame's aspect, and a spare cell.

    A planar task has one x–y view. A spatial one has the three projections
    of a technical drawing, which share their scale and axes: x–z (front)
    above x–y (top), y–z (side) beside x–z; the spare fourth cell holds the
    legend.
    """
    span = upper - lower
    if p == 2:
        scale = min(5.6 / span[0], 6.0 / span[1])  # [in/m]: at most 5.6 in wide, 6 in tall
        fig = new_figure(scale * span[0] + 2.1, scale * span[1] + 1.6)
        return fig, [(fig.add_subplot(), (0, 1))], None
    width, height = span[0] + span[1], span[2] + span[1]
    scale = min(8.0 / width, 7.0 / height)
    fig = new_figure(scale * width + 2.6, scale * height + 1.4)
    grid = fig.add_gridspec(2, 2, width_ratios=[span[0], span[1]],
                            height_ratios=[span[2], span[1]])  # fmt: skip
    front = fig.add_subplot(grid[0, 0])
    side = fig.add_subplot(grid[0, 1], sharey=front)
    top = fig.add_subplot(grid[1, 0], sharex=front)
    views = [(front, (0, 2)), (side, (1, 2)), (top, (0, 1))]
    return fig, views, fig.add_subplot(grid[1, 1])


def frame(setup: Setup, trials: Trials, task: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners of the views [m], each (p,)."""
    p = task.shape[1]
    framing = [trials.rollout(n).x[:, :p] for n in sorted(trials.framing)]
    points = np.concatenate([task, *framing])
    points = points[np.all(np.isfinite(points), axis=1)]
    lower, upper = points.min(axis=0), points.max(axis=0)
    extent = max(float(np.max(upper - lower)), 1e-3)
    for low, high in _nearby(setup, trials, p):
        wider_low, wider_high = np.minimum(lower, low), np.maximum(upper, high)
        if np.max(wider_high - wider_low) <= NEAR * extent:
            lower, upper = wider_low, wider_high
    span = upper - lower
    widest = max(float(span.max()), 1e-3)
    grow = np.maximum(MIN_ASPECT * widest - span, 0.0) / 2 + MARGIN * widest
    return lower - grow, upper + grow


def _nearby(setup: Setup, trials: Trials, p: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes the frame may take in: each shape's, and the best trial's reference."""
    boxes = []
    for shape in setup.environment.shapes():
        if isinstance(shape, Plane):  # its drawn patch is arbitrary: only its point matters
            low = high = np.asarray(shape.point, dtype=float)
        else:
            low, high = (np.asarray(b, dtype=float) for b in shape.bounds())
        if len(low) >= p:
            boxes.append((low[:p], high[:p]))
    if trials.best is not None:
        reference = trials.rollout(trials.best).x_r[:, :p]
        reference = reference[np.all(np.isfinite(reference), axis=1)]
        if len(reference):
            boxes.append((reference.min(axis=0), reference.max(axis=0)))
    return boxes


def _leaving(trials: Trials, lower: np.ndarray, upper: np.ndarray, p: int) -> str:
    """A note naming the trials whose path (or only reference) leaves the frame, or ``""``."""

    def out(points: np.ndarray) -> bool:
        points = points[:, :p]
        points = points[np.all(np.isfinite(points), axis=1)]
        return bool(np.any(points < lower) or np.any(points > upper))

    paths = [n for n, r in trials if out(r.x)]
    references = [n for n, r in trials if out(r.x_r) and n not in paths]
    lines = []
    if paths:
        lines.append(f"{listed(paths)}: path leaves the frame (clipped)")
    if references:
        lines.append(f"{listed(references)}: reference leaves the frame")
    return "\n".join(lines)


def _legend_handles(axes: Any, trials: Trials) -> list:
    """One entry per label over all views, then the meaning of the line styles."""
    handles: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    handles["references"] = Line2D([], [], color="0.4", ls="--", lw=0.7,
                                   label="references xᵣ (thin dashed)")  # fmt: skip
    return list(handles.values()) + trials.proxies()


def draw_environment(
    ax: Any,
    environment: Environment,
    view: tuple[int, int],
    lower: np.ndarray,
    upper: np.ndarray,
) -> None:
    """The environment's shapes projected on the ``view`` axes, and arrows of its force field.

    A wall is drawn where it is seen edge-on (its normal lies in the view);
    shapes that do not reach both axes of the view (a planar field in an x–z
    view) are left out.
    """
    i, j = view
    for shape in environment.shapes():
        dim = len(np.asarray(shape.bounds()[0]))
        if max(i, j) >= dim:
            continue
        if isinstance(shape, Ball):
            c, r = np.asarray(shape.center)[[i, j]], shape.radius
            angle = np.linspace(0, 2 * np.pi, 200)
            ax.plot(c[0] + r * np.cos(angle), c[1] + r * np.sin(angle), "--", color="b",
                    lw=1, label=shape.label)  # fmt: skip
        elif isinstance(shape, Plane):
            normal = np.asarray(shape.normal, dtype=float)
            n = normal[[i, j]]
            if np.linalg.norm(n) < 0.99 * np.linalg.norm(normal):  # not edge-on in this view
                continue
            point = np.asarray(shape.point)[[i, j]]
            tangent = np.array([-n[1], n[0]]) / max(float(np.linalg.norm(n)), 1e-12)
            reach = max(0.5 * shape.size, float(np.max(upper - lower)) * 2)
            ends = np.array([point - reach * tangent, point + reach * tangent])
            ax.plot(ends[:, 0], ends[:, 1], "-", color="b", lw=3, alpha=0.5, label=shape.label)
        elif isinstance(shape, Box):
            lo, hi = np.asarray(shape.lower)[[i, j]], np.asarray(shape.upper)[[i, j]]
            ax.fill([lo[0], hi[0], hi[0], lo[0]], [lo[1], lo[1], hi[1], hi[1]], color="blue",
                    alpha=0.15, label=shape.label)  # fmt: skip
    if environment.draws_field and environment.shapes() and max(i, j) < environment.dim:
        _draw_field(ax, environment, view, lower, upper)


def _draw_field(
    ax: Any, environment: Environment, view: tuple[int, int], lower: np.ndarray, upper: np.ndarray
) -> None:
    """Arrows of the force over the frame (a 3-D field: its slice through the frame's middle)."""
    i, j = view
    X, Y = np.meshgrid(np.linspace(lower[i], upper[i], 11), np.linspace(lower[j], upper[j], 11))
    middle = 0.5 * (lower + upper)
    points = np.empty((*X.shape, environment.dim))
    for k in range(environment.dim):
        points[..., k] = middle[k] if k < len(middle) else 0.0
    points[..., i], points[..., j] = X, Y
    F = environment.position_force(points, np.zeros_like(points), 0.0)
    U, V = F[..., i], F[..., j]
    acting = np.hypot(U, V) > 0.0
    if acting.any():  # no dots where the field is zero
        ax.quiver(X[acting], Y[acting], U[acting], V[acting], color="green", alpha=0.5,
                  width=0.003)  # fmt: skip
