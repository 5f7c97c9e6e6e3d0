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

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..environments.base import Environment
from ..environments.shapes import Ball, Box, Plane
from ..experiment.setup import Setup
from .figures_canvas import new_axes, new_figure, number_style, with_ticks
from .figures_common import Figure, Line2D, Trials, listed, note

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
    layout = _Layout.of(lower, upper, p)
    fig, views, spare = layout.figure()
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
        legend = fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 3),
                            fontsize=8, frameon=False, bbox_to_anchor=(0.5, 0.0))  # fmt: skip
        renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
        layout.below(fig, legend.get_window_extent(renderer).height / fig.dpi)
        if outside:
            note(axes[0], outside)
    else:
        spare.axis("off")
        spare.legend(handles=handles, loc="upper left", fontsize=8, frameon=False)
        if outside:
            note(spare, outside)
    trials.colorbar(fig, axes, cax=layout.colorbar)
    fig.suptitle(f"{setup.scenario.name}: end-effector paths x (solid) and references "
                 "xᵣ (thin dashed)", fontsize=11, y=1 - 0.12 / fig.get_figheight(),
                 va="top")  # fmt: skip
    return fig


SCALE = {2: (5.6, 6.0), 3: (8.0, 7.0)}
"""The largest width and height of the views [in], planar and spatial."""

MARGINS = {"left": 0.85, "bottom": 0.55, "top": 0.45, "gap": 0.8, "row_gap": 0.5}
"""Room beside the views [in]: the y tick labels and label (``left``, and ``gap`` between
the spatial views' columns), the x ones (``bottom``, ``row_gap``) and the title (``top``)."""

COLOURBAR = (0.2, 0.22, 0.8)
"""The colourbar's gap from the views, its width and the room for its labels [in]."""


VIEWS = {2: [(0, 1)], 3: [(0, 2), (1, 2), (0, 1)]}
"""The task coordinates ``(i, j)`` of each view: x–y; or x–z (front), y–z (side), x–y (top)."""


@dataclass(frozen=True)
class Views:
    """The axes of ``trajectories.png`` for ``p`` task coordinates (a ``Shape``).

    The views by their coordinates' names (``"xy"``…), the spatial figure's
    spare cell (``"spare"``) and the colourbar's (``"colorbar"``), all
    unplaced, on a figure the layout sizes when it places them. The
    spatial views share the front view's axes: the side its z, the top its x.
    """

    p: int

    def make(self, ticks: int = 0) -> tuple[Figure, dict[str, Any]]:
        """The figure and its axes by name, ``ticks`` major ticks made on each axis."""
        with number_style():  # as the figures are made (the axes read it when made)
            fig = new_figure(*SCALE[self.p], layout=None)
            if self.p == 2:
                axes = {"xy": fig.add_axes((0, 0, 1, 1))}
            else:
                front = fig.add_axes((0, 0, 1, 1))
                side = fig.add_axes((0, 0, 1, 1), sharey=front)
                top = fig.add_axes((0, 0, 1, 1), sharex=front)
                axes = {"xz": front, "yz": side, "xy": top, "spare": fig.add_axes((0, 0, 1, 1))}
            axes["colorbar"] = fig.add_axes((0, 0, 1, 1), label="<colorbar>")  # as matplotlib's
            with_ticks(axes.values(), ticks)
        return fig, axes


@dataclass
class _Layout:
    """Where the views of ``trajectories.png`` go, in inches, at one scale [in/m] for all.

    A planar task has one x–y view. A spatial one has the three projections
    of a technical drawing, which share their scale and axes: x–z (front)
    above x–y (top), y–z (side) beside x–z; the spare fourth cell holds the
    legend. Each view's box has its frame's aspect, so that equal axes fill
    it; the colourbar runs along their right. Placed by hand, not by
    matplotlib's constrained layout, which measured every tick and text of
    the figure twice more (a third of its cost).

    Attributes:
        p: Task coordinates shown (2 or 3).
        boxes: Each view's box ``(left, bottom, width, height)`` [in], and the
            spare cell's and the colourbar's, by name (``"xy"``, ``"colorbar"``…).
        size: The figure's width and height [in], without the room below.
        axes: The axes of each box once :meth:`figure` made them.
    """

    p: int
    boxes: dict[str, tuple[float, float, float, float]]
    size: tuple[float, float]
    axes: dict[str, Any] = field(default_factory=dict)

    @property
    def colorbar(self) -> Any:
        """The colourbar's axes."""
        return self.axes["colorbar"]

    @classmethod
    def of(cls, lower: np.ndarray, upper: np.ndarray, p: int) -> _Layout:
        """The layout of a frame from ``lower`` to ``upper`` [m] of ``p`` coordinates."""
        span = upper - lower
        m = MARGINS
        gap, bar, labels = COLOURBAR
        if p == 2:
            most_wide, most_tall = SCALE[2]
            scale = min(most_wide / span[0], most_tall / span[1])
            w, h = scale * span[0], scale * span[1]
            boxes = {"xy": (m["left"], m["bottom"], w, h)}
            right = m["left"] + w
            bottom, top = m["bottom"], m["bottom"] + h
        else:
            most_wide, most_tall = SCALE[3]
            scale = min(most_wide / (span[0] + span[1]), most_tall / (span[2] + span[1]))
            wx, wy, hz, hy = (scale * span[k] for k in (0, 1, 2, 1))
            x1, y0 = m["left"] + wx + m["gap"], m["bottom"]
            y1 = y0 + hy + m["row_gap"]
            boxes = {
                "xz": (m["left"], y1, wx, hz),
                "yz": (x1, y1, wy, hz),
                "xy": (m["left"], y0, wx, hy),
                "spare": (x1, y0, wy, hy),
            }
            right = x1 + wy
            bottom, top = y0, y1 + hz
        boxes["colorbar"] = (right + gap, bottom, bar, top - bottom)
        return cls(p, boxes, (right + gap + bar + labels, top + m["top"]))

    def figure(self) -> tuple[Figure, list, Any]:
        """The figure, its views ``(axes, (i, j))`` and the spare cell's axes (None if planar)."""
        fig, self.axes = new_axes(Views(self.p))
        views = [(self.axes[AXIS_NAMES[i] + AXIS_NAMES[j]], (i, j)) for i, j in VIEWS[self.p]]
        self.below(fig, 0.0)
        return fig, views, self.axes.get("spare")

    def below(self, fig: Figure, height: float) -> None:
        """Make room for ``height`` [in] at the figure's foot (a legend), and place every box."""
        width, base = self.size
        total = base + height
        fig.set_size_inches(width, total)
        for name, (x, y, w, h) in self.boxes.items():
            ax = self.axes.get(name)
            if ax is not None:
                ax.set_position((x / width, (y + height) / total, w / width, h / total))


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
