"""The canvas every figure is drawn on, and the part of a figure made before its trials.

A run's output process (:mod:`ilc_pin.app.output_workers`) makes, while the
trials run, the figures' likely axes with their ticks (:func:`make_ahead`,
by :class:`Shape`) and parses their formulas (:func:`parse_ahead`); the
figures, drawn when the run ends, take them (:func:`new_axes`) and are the
same, pixel for pixel, as figures made then.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from ..errors import IlcPinError

try:
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.font_manager import FontProperties
except ImportError as e:  # the app skips the figures with a warning (app.outputs)
    raise IlcPinError("figures need matplotlib: pip install 'ilc-pin[plots]'") from e

from .figures_drawing import batch_axes, keep_text, ticks_once  # noqa: E402 - after matplotlib's check

DPI = 110
"""Resolution of the PNG files [dots per inch]."""

FORMATTER_LIMITS = (-3, 4)
"""Tick labels of axes whose numbers are below 10⁻³ or from 10⁴ up share a power of ten,
written once at the axis's end (``1e5``), so that no label is wider than the margins
:func:`~.figures_common.place` leaves: matplotlib's default writes up to six digits
(``-750000``), and a Doosan M1013's 10⁵-sized errors had its labels cut off at the page's
edge."""


@contextlib.contextmanager
def number_style() -> Iterator[None]:
    """The tick-label style of every figure, for the figures made inside the block.

    Numbers from 10⁴ up or below 10⁻³ share a power of ten (``FORMATTER_LIMITS``).
    Axes read it when they are made, so it holds when they are drawn later;
    matplotlib's own settings are back as they were after the block.
    """
    with rc_context({"axes.formatter.limits": FORMATTER_LIMITS}):
        yield


def new_figure(
    width: float, height: float, layout: Literal["constrained"] | None = "constrained"
) -> Figure:
    """An empty figure of that size [in], drawn by Agg at ``DPI`` dots per inch.

    ``layout="constrained"`` lets matplotlib fit the axes to their labels,
    which costs two extra passes over every tick and text at the drawing;
    ``None`` leaves the placing to :func:`~.figures_common.place` (the figures against time).
    The figure has its Agg canvas from the start, at the resolution it is
    saved at, so that measuring (:func:`~.figures_common.place`) and drawing share one
    renderer and its text metrics.
    """
    fig = Figure(figsize=(width, height), dpi=DPI, layout=layout)
    _Canvas(fig)
    return fig


_MATHTEXT: list[Any] = []
"""The mathtext parser every figure's renderer in this process shares: the first renderer's.

matplotlib gives each renderer a parser of its own, and its cache of
parsed formulas is per parser: every figure parsed its formulas anew, about
10 ms each (a third of ``estimates.png``). Shared, a formula parsed once,
or ahead (:func:`parse_ahead`), is laid out and drawn from the cache; its
glyphs and boxes are the same. The first renderer's parser is the one
kept, so that it is of the kind the installed matplotlib's Agg renderer
uses."""


# A forked child starts a parser of its own, as matplotlib forgets its open fonts there:
# the formulas parsed before the fork hold the parent's open font files, whose offset the
# two processes would share, and a glyph one read while the other moved it came out wrong
# (FreeType's "too many hints", once in 17 runs of two processes drawing side by side).
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_MATHTEXT.clear)


class _Canvas(FigureCanvasAgg):
    """matplotlib's Agg canvas, drawing the same pixels with less done twice.

    Its renderers share one mathtext parser (:data:`_MATHTEXT`) and the
    process's kept text sizes and layouts (:func:`~.figures_drawing.keep_text`);
    its axes draw their ticks in batches (:func:`~.figures_drawing.draw_axis`), each
    found once per drawing (:func:`~.figures_drawing.ticks_once`).
    """

    def get_renderer(self, *args: Any, **kwargs: Any) -> Any:
        renderer = super().get_renderer(*args, **kwargs)
        if not _MATHTEXT:
            _MATHTEXT.append(renderer.mathtext_parser)
        renderer.mathtext_parser = _MATHTEXT[0]
        keep_text(renderer)
        return renderer

    def draw(self) -> None:
        batch_axes(self.figure)
        with ticks_once(self.figure):
            super().draw()


def parse_ahead(
    formulas: Iterable[tuple[str, float | str]], wanted: Callable[[], bool] = lambda: True
) -> None:
    """Parse each ``(text, font size)`` of ``formulas`` into the shared parser's cache now.

    The size is in points, or one of matplotlib's names (``"medium"``), as a
    text artist of that size gives it; the font is the default one, as the
    figures' texts have it. It stops when ``wanted()`` turns false.
    """
    if not _MATHTEXT:
        _Canvas(Figure(figsize=(1.0, 1.0), dpi=DPI)).get_renderer()
    for text, size in formulas:
        if not wanted():
            return
        _MATHTEXT[0].parse(text, DPI, FontProperties(size=size))


class Shape(Protocol):
    """What a figure's axes are made from, and made ahead by (:func:`make_ahead`).

    A :class:`Grid`, or the views of ``trajectories.png``
    (:class:`~ilc_pin.app.figures_space.Views`). Equal shapes make the same axes.
    """

    def make(self, ticks: int = 0) -> tuple[Figure, Any]:
        """A new figure and its axes, each axis with ``ticks`` major ticks made."""
        ...


@dataclass(frozen=True)
class Grid:
    """A figure of ``width`` × ``height`` [in] with ``rows`` × ``columns`` subplots.

    The subplots are placed by :func:`~.figures_common.place`; ``sharex`` is matplotlib's
    (``True``, ``"col"`` or ``False``); ``log_rows`` are the rows whose y axes
    the figure makes logarithmic (:func:`~.figures_common.log_scale`), whose minor ticks
    :func:`make_ahead` makes too.
    """

    width: float
    height: float
    rows: int
    columns: int
    sharex: bool | Literal["col"] = True
    log_rows: tuple[int, ...] = ()

    def make(self, ticks: int = 0) -> tuple[Figure, np.ndarray]:
        """The figure and its subplots (2-D, rows × columns), ``ticks`` made on each axis."""
        with number_style():  # as the figures are made (the axes read it when made)
            fig = new_figure(self.width, self.height, layout=None)
            axes = fig.subplots(self.rows, self.columns, sharex=self.sharex, squeeze=False)
            with_ticks(axes.flat, ticks)
            if ticks:
                for ax in axes[list(self.log_rows)].flat:
                    ax.yaxis.get_minor_ticks(MINOR_TICKS_AHEAD)
        return fig, axes


_AHEAD: dict[Shape, list[tuple[Figure, Any]]] = {}
"""The figures :func:`make_ahead` made and :func:`new_axes` has not handed out yet."""


def new_axes(shape: Shape) -> tuple[Figure, Any]:
    """A figure of ``shape`` and its axes (a grid's: rows × columns); one made ahead if there is.

    Making a figure's axes, with their spines, axis lines and ticks, is a
    good part of its cost (:data:`TICKS_AHEAD`); one made ahead
    (:func:`make_ahead`) and drawn on is the same as a new one, pixel for
    pixel.
    """
    made = _AHEAD.get(shape)
    if made:
        return made.pop()
    return shape.make()


def make_ahead(shapes: Sequence[Shape], wanted: Callable[[], bool] = lambda: True) -> None:
    """Make a figure of each of ``shapes`` and its axes now, for :func:`new_axes` to hand out.

    The output process does it while the trials run, for the shapes the
    figures will likely ask for (:func:`ilc_pin.app.figures.shapes_ahead`);
    one not asked for costs that process's idle time, nothing else. The
    figures are not drawn: a first draw there (the ticks, their labels)
    took 0.46 s of CPU while the trials ran to save 0.19 s when paper-s1's
    figures were drawn, and the axes alone 0.10 s to save 0.15 s. It stops
    when ``wanted()`` turns false.
    """
    for shape in shapes:
        if not wanted():
            return
        _AHEAD.setdefault(shape, []).append(shape.make(ticks=TICKS_AHEAD))


TICKS_AHEAD = 12
"""Major ticks :func:`make_ahead` makes on each axis: the figures' longest axes draw 11.

An axis makes its ticks when it is first drawn, one object of two lines,
a grid line and two texts for each, copied from its first: that was a
third of the figures' drawing. Made ahead, they are styled as the figure
styles its axes (``grid``, ``tick_params``), as the first tick is; an axis
that needs more makes the rest when drawn, one that needs fewer leaves the
others undrawn."""


MINOR_TICKS_AHEAD = 16
"""Minor ticks :func:`make_ahead` makes on a log axis (at 2 and 5 per decade): the Lyapunov
function's 8 decades in ``estimates.png`` draw 16."""


def with_ticks(axes: Iterable[Any], ticks: int) -> None:
    """Make ``ticks`` major ticks on both axes of each of ``axes`` now (see :data:`TICKS_AHEAD`)."""
    for ax in axes:
        ax.xaxis.get_major_ticks(ticks)
        ax.yaxis.get_major_ticks(ticks)
