"""What every figure of a results folder shares: the trials, their colours and styles, units.

Trials are numbered from 1, as everywhere a user sees them. Each trial has
one colour (light to dark red with the trial number, on a colourbar with
integer ticks); failed and degraded trials are dotted; the best trial is a
thick line with a black edge. The views are fitted to the **framing** trials:
the feasible ones whose path stays within a few times the typical distance
from the task, so that one wild first trial does not shrink the rest to a
corner.

Figures are plain :class:`matplotlib.figure.Figure` objects (no pyplot):
nothing global changes in the caller's process, and nothing needs closing.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_path
from ..errors import IlcPinError
from ..learning.outcome import LearningHistory, best_index
from ..sim.rollout import Rollout
from .png import png_bytes

try:
    import matplotlib.patheffects as path_effects
    from matplotlib import colormaps, rcParams
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.ticker import LogFormatterSciNotation, LogLocator
except ImportError as e:  # the app skips the figures with a warning (app.outputs)
    raise IlcPinError("figures need matplotlib: pip install 'ilc-pin[plots]'") from e

__all__ = ["Figure", "Line2D", "Trials", "colormaps", "coordinates", "log_scale", "place",
           "rcParams", "save", "subscript"]  # fmt: skip

OUTLIER_FACTOR = 3.0
"""A trial farther from the task than this × the typical distance does not frame the views.

The typical distance is the median trial's, or the best trial's if smaller.
"""

POSITION_NAMES = ("x", "y", "z")
ORIENTATION_NAMES = ("rx", "ry", "rz")


def coordinates(m: int) -> list[tuple[str, bool]]:
    """Name of each of the ``m`` task coordinates and whether it is an orientation (rad)."""
    names = [(n, False) for n in POSITION_NAMES[: min(m, 3)]]
    return names + [(n, True) for n in ORIENTATION_NAMES[: max(m - 3, 0)]]


def unit(orientation: bool, kind: str) -> str:
    """The unit of a task coordinate's ``kind`` of quantity: position, velocity or force."""
    table = {
        "position": ("m", "rad"),
        "velocity": ("m/s", "rad/s"),
        "force": ("N", "N·m"),
    }
    return table[kind][1 if orientation else 0]


def place(
    fig: Figure,
    *,
    left: float = 0.95,
    right: float = 0.25,
    top: float = 0.55,
    bottom: float = 0.55,
    gap: float = 0.35,
    column_gap: float = 0.95,
    beside: Sequence[Any] = (),
    below: Sequence[Any] = (),
) -> None:
    """Place a figure's grid of subplots by margins and gaps in inches, no layout engine.

    The margins leave room for what is drawn outside the axes: ``left`` for
    the y tick labels and the y label, ``bottom`` for the x tick labels and
    label, ``top`` for the titles, ``gap`` between rows and ``column_gap``
    between columns (each column has its own y labels). The right margin
    also holds the widest of the ``beside`` artists (legends drawn outside
    the axes, to their right), and the bottom one the tallest of the
    ``below`` ones (a legend at the figure's foot), measured, so that none is
    cut off. Call it before a colourbar takes its share of the axes.
    """
    width, height = fig.get_size_inches()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    wide = max((a.get_window_extent(renderer).width / fig.dpi for a in beside), default=0.0)
    bottom += max((a.get_window_extent(renderer).height / fig.dpi for a in below), default=0.0)
    spec = fig.axes[0].get_subplotspec()
    assert spec is not None, "place() lays out a grid of subplots"
    grid = spec.get_gridspec()
    rows, columns = grid.get_geometry()
    panel_height = (height - top - bottom - (rows - 1) * gap) / rows
    panel_width = (width - left - right - wide - (columns - 1) * column_gap) / columns
    fig.subplots_adjust(
        left=left / width,
        right=1 - (right + wide) / width,
        bottom=bottom / height,
        top=1 - top / height,
        hspace=gap / max(panel_height, 1e-3),
        wspace=column_gap / max(panel_width, 1e-3),
    )


SUPERSCRIPTS = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
SUBSCRIPTS = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")
"""Unicode super- and subscripts: plain text where mathtext would be parsed for each figure."""


def subscript(number: int) -> str:
    """``number`` in subscript digits (``12`` → ``₁₂``)."""
    return str(number).translate(SUBSCRIPTS)


class PlainLogFormatter(LogFormatterSciNotation):
    """matplotlib's log-axis tick labels (``10⁻³``, ``4×10⁻¹``) as plain text, not mathtext.

    Every distinct mathtext label is parsed anew for every figure (most of
    a log axis's cost); the same label in Unicode superscripts is laid out
    like any text. A label of another form is left as matplotlib wrote it.
    """

    def __call__(self, x: float, pos: int | None = None) -> str:
        label = super().__call__(x, pos)
        inner = re.fullmatch(r"\$\\mathdefault\{(.*)\}\$", label)
        if inner is None:
            return label
        text = re.sub(r"\^\{(-?\d+)\}", lambda m: m[1].translate(SUPERSCRIPTS), inner[1])
        return text.replace("\\times", "×").replace("-", "−")


def log_scale(ax: Any, axis: str = "y") -> None:
    """Make ``ax``'s ``axis`` ("x" or "y") logarithmic, with plain-text tick labels.

    Minor ticks sit at 2 and 5 times each decade (matplotlib's default has
    eight, each a tick with its own lines, texts and transforms to draw).
    """
    (ax.set_xscale if axis == "x" else ax.set_yscale)("log")
    target = ax.xaxis if axis == "x" else ax.yaxis
    target.set_major_formatter(PlainLogFormatter())
    target.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
    target.set_minor_formatter(PlainLogFormatter(labelOnlyBase=False))


def save(fig: Figure, path: Path) -> Path:
    """Write a figure as PNG, atomically (a link in its place is replaced, not written through).

    It is drawn at its own resolution (:data:`~.figures_canvas.DPI`, as every figure is
    made) and its pixels encoded by :func:`~.png.png_bytes`, what ``savefig`` would draw.
    """
    canvas: Any = fig.canvas  # Agg's (figures_canvas.new_figure): it has the pixels
    canvas.draw()
    data = png_bytes(np.asarray(canvas.buffer_rgba()), fig.dpi)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


def integer_ticks(count: int) -> list[int]:
    """Trial-number ticks for ``count`` trials: every trial up to 12, else round steps."""
    if count <= 12:
        return list(range(1, count + 1))
    step = next(s for s in (2, 5, 10, 20, 50, 100, 200, 500, 1000) if count / s <= 10)
    if step == 2:
        return list(range(1, count + 1, 2))
    return [1, *range(step, count + 1, step)]


@dataclass
class Trials:
    """The trials of a run that have a record, with their numbers, colours and styles.

    Attributes:
        numbers: Trial numbers (from 1) of the trials with a rollout.
        rollouts: Their rollouts, in the same order.
        values: V of every trial of the run (inf for failed ones).
        count: Number of trials of the run (the colour scale's range).
        best: Number of the best trial, or None if no trial counts.
        framing: Numbers of the trials the views are fitted to.
    """

    numbers: list[int]
    rollouts: list[Rollout]
    values: np.ndarray
    count: int
    best: int | None
    framing: set[int] = field(default_factory=set)

    @classmethod
    def from_history(cls, history: LearningHistory) -> Trials:
        """The trials of a run's history."""
        pairs = [
            (i + 1, o.rollout) for i, o in enumerate(history.outcomes) if o.rollout is not None
        ]
        values = history.values
        index = best_index(values.tolist())
        best = None if index is None else index + 1
        if best is not None and history.outcomes[best - 1].rollout is None:
            best = None
        trials = cls([n for n, _ in pairs], [r for _, r in pairs], values, len(values), best)
        trials.framing = trials._framing()
        return trials

    def __iter__(self):
        return iter(zip(self.numbers, self.rollouts, strict=True))

    def __len__(self) -> int:
        return len(self.numbers)

    def rollout(self, number: int) -> Rollout:
        """The rollout of trial ``number``."""
        return self.rollouts[self.numbers.index(number)]

    @property
    def first(self) -> int | None:
        """Number of the first trial with a record."""
        return self.numbers[0] if self.numbers else None

    def highlighted(self) -> list[int]:
        """The first and the best trial (one number if they are the same trial)."""
        shown = [n for n in (self.first, self.best) if n is not None]
        return sorted(set(shown))

    def _framing(self) -> set[int]:
        """The feasible trials within :data:`OUTLIER_FACTOR` × the typical distance from x_t."""
        pool = [(n, r) for n, r in self if not r.failed] or list(self)
        distance = {n: _max_distance(r) for n, r in pool}
        finite = [d for d in distance.values() if np.isfinite(d)]
        if not finite:
            return set()
        typical = float(np.median(finite))
        if self.best in distance and np.isfinite(distance[self.best]):
            typical = min(typical, distance[self.best])
        limit = OUTLIER_FACTOR * typical + 1e-3
        kept = {n for n, d in distance.items() if d <= limit}
        return kept | ({self.best} if self.best is not None else set())

    # -- colours and styles ---------------------------------------------------

    @functools.cached_property
    def colormap(self) -> ListedColormap:
        """One colour per trial: light (trial 1) to dark red (the last trial).

        Made once per figure set: making one (a copy of matplotlib's ``Reds``
        and its lookup table) takes 0.3 ms, and a figure asks for a trial's
        colour once per line, 250 times in ``force.png`` of 20 trials.
        """
        n = max(self.count, 1)
        return ListedColormap(colormaps["Reds"](np.linspace(0.3, 1.0, n)))

    @functools.cached_property
    def norm(self) -> BoundaryNorm:
        """Trial number → colour index: one bin per trial."""
        n = max(self.count, 1)
        return BoundaryNorm(np.arange(0.5, n + 1.5), n)

    def colour(self, number: int) -> Any:
        """The colour of trial ``number``."""
        return self.colormap(self.norm(number))

    def style(self, number: int, **extra: Any) -> dict[str, Any]:
        """Line keywords for trial ``number``: its colour; dotted if failed; thick if best."""
        failed = self.rollout(number).failed
        style: dict[str, Any] = {"color": self.colour(number), "lw": 1.1, "alpha": 0.9}
        if failed:
            style.update(ls=":", lw=1.4)
        if number == self.best:
            style.update(lw=2.6, alpha=1.0, zorder=5, path_effects=best_edge())
            style["label"] = self.best_label()
        style.update(extra)
        return style

    def best_label(self) -> str:
        """``best: trial k, V = …`` (or that no trial counts)."""
        if self.best is None:
            return "no feasible trial"
        return f"best: trial {self.best}, V = {self.values[self.best - 1]:.4g}"

    def failed_numbers(self) -> list[int]:
        """The numbers of the failed and degraded trials."""
        return [n for n, r in self if r.failed]

    def proxies(self) -> list[Line2D]:
        """Legend entries for what the colours and line styles mean."""
        handles = []
        if self.failed_numbers():
            handles.append(Line2D([], [], color="0.4", ls=":", lw=1.4,
                                  label="failed/degraded trials (dotted)"))  # fmt: skip
        return handles

    def colorbar(self, fig: Figure, axes: Any, **options: Any) -> Any:
        """The trial colourbar beside ``axes``, with integer ticks (``options``: its size)."""
        mappable = ScalarMappable(norm=self.norm, cmap=self.colormap)
        ticks = integer_ticks(max(self.count, 1))
        bar = fig.colorbar(mappable, ax=axes, ticks=ticks, **options)
        bar.set_label("trial")
        bar.minorticks_off()
        return bar


def best_edge() -> list:
    """A black edge under a line: the best trial."""
    return [path_effects.Stroke(linewidth=4.2, foreground="black"), path_effects.Normal()]


def _max_distance(rollout: Rollout) -> float:
    """The largest distance of a trial's path from the task (position coordinates) [m]."""
    p = min(rollout.x.shape[1], 3)
    if len(rollout.x) == 0:
        return float("inf")
    distance = np.linalg.norm(rollout.x[:, :p] - rollout.x_t[:, :p], axis=1)
    distance = distance[np.isfinite(distance)]
    return float(distance.max()) if len(distance) else float("inf")


def fitted_limits(
    series: list[np.ndarray], margin: float = 0.08, floor: float = 1e-9
) -> tuple[float, float] | None:
    """A (low, high) range holding every finite value of ``series``, with a margin."""
    finite = [s[np.isfinite(s)] for s in series]
    finite = [s for s in finite if len(s)]
    if not finite:
        return None
    low = float(min(s.min() for s in finite))
    high = float(max(s.max() for s in finite))
    pad = max(margin * (high - low), floor, 1e-3 * max(abs(low), abs(high)))
    return low - pad, high + pad


def sliced(rollout: Rollout, array: np.ndarray, start: float) -> np.ndarray:
    """The samples of ``array`` (rows of ``rollout.t``) at ``t ≥ start``."""
    return array[rollout.t >= start]


def shade(ax: Any, t: np.ndarray, mask: np.ndarray, colour: Any, label: str | None) -> bool:
    """Shade the samples where ``mask`` is true over the full height of ``ax``; True if any."""
    if not mask.any():
        return False
    ax.fill_between(t, 0, 1, where=mask, step="mid", color=colour, alpha=0.18, lw=0,
                    transform=ax.get_xaxis_transform(), label=label)  # fmt: skip
    return True


def note(ax: Any, text: str) -> None:
    """A small grey note in the lower left of ``ax``."""
    ax.text(0.01, 0.01, text, transform=ax.transAxes, fontsize=7, color="0.3", va="bottom",
            ha="left", bbox={"fc": "white", "ec": "0.7", "alpha": 0.85, "pad": 2})  # fmt: skip


def listed(numbers: list[int], limit: int = 6) -> str:
    """``trial 1`` / ``trials 1, 2, 5`` / ``7 trials``."""
    if len(numbers) == 1:
        return f"trial {numbers[0]}"
    if len(numbers) <= limit:
        return "trials " + ", ".join(str(n) for n in numbers)
    return f"{len(numbers)} trials"
