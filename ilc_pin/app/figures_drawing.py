"""How the figures' canvas draws: matplotlib's Agg, to the same pixels, with less done twice.

matplotlib redoes, at every text and every tick, work whose answer it had
a moment before. The canvas of :mod:`~.figures_canvas` keeps those answers:

* each font's line heights (:func:`font_heights`), which matplotlib 3.11
  reads from the font's tables at every layout of a text;
* each text's size and glyph layout (:func:`text_size`, :func:`draw_text`),
  which matplotlib keeps per renderer, that is per figure, and lays out
  anew at every draw: tick labels such as ``0.5`` recur across a run's
  figures, and laying out a short text takes 60–150 µs;
* it draws each axis's grid lines and tick marks in one call per style
  (:func:`draw_axis`) instead of two lines and a grid line per tick, each
  a line artist with its own graphics context and transforms;
* and while a figure is drawn, each axis finds its ticks once for each of
  its limits and sizes (:func:`ticks_once`): matplotlib finds them again
  for each axis label placed beside shared axes' tick labels.

Each is checked against matplotlib's own canvas, pixel for pixel
(``tests/test_figures_drawing.py``).
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from matplotlib.axis import XAxis, YAxis
from matplotlib.backends.backend_agg import RendererAgg, get_hinting_flag
from matplotlib.font_manager import fontManager, get_font
from matplotlib.lines import Line2D

_HEIGHTS: dict[tuple[Any, float], tuple[float, float, float] | tuple[None, None, None]] = {}
""":func:`font_heights` of each font and resolution asked for in this process."""


def font_heights(prop: Any, dpi: float) -> tuple[float, float, float] | tuple[None, None, None]:
    """The ascent, descent and line gap [px] every line of text in font ``prop`` is given.

    matplotlib (3.11) lays a text out with its font's typographic heights,
    from the font's ``OS/2`` table, else its ``hhea`` one, scaled from font
    units to pixels at ``dpi``, and asks a renderer for them first. Found
    anew for every layout, they were a tenth of the figures' drawing (a
    font lookup and three tables each time: 755 layouts for paper-s1's
    figures); here once per font and resolution, the same numbers. ``None``
    (a font with neither table) lets matplotlib measure the text instead.
    """
    key = (prop.copy(), dpi)  # a font's hash is its state: a copy keeps the key's
    if key not in _HEIGHTS:
        font: Any = get_font(fontManager._find_fonts_by_props(prop))  # its tables by name
        _HEIGHTS[key] = (None, None, None)
        for table_name, gap, ascent, descent in (
            ("OS/2", "sTypoLineGap", "sTypoAscender", "sTypoDescender"),
            ("hhea", "lineGap", "ascent", "descent"),
        ):
            table = font.get_sfnt_table(table_name)
            if table is not None:  # matplotlib's very sum, for the same last bits
                units_per_em = font.get_sfnt_table("head")["unitsPerEm"]
                scale = 1 / units_per_em * prop.get_size_in_points() * dpi / 72
                _HEIGHTS[key] = (table[ascent] * scale, -table[descent] * scale, table[gap] * scale)
                break
    return _HEIGHTS[key]


TEXTS_KEPT = 4096
"""Texts whose size, and whose layout, a process keeps (each cache starts again when full)."""

_SIZES: dict[tuple[Any, ...], tuple[float, float, float]] = {}
""":func:`text_size` of each plain text, by the font object that measured it and its size."""
_LAYOUTS: dict[tuple[Any, ...], list[tuple[Any, int, float, float]]] = {}
""":func:`draw_text`'s glyphs of each plain text: font object, glyph, offset [px]."""

# A layout holds font objects, which a forked child must not use: matplotlib forgets its
# open fonts there (their files' offsets would be shared with the parent's), and so do we.
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_LAYOUTS.clear)


def _kept(cache: dict[tuple[Any, ...], Any], key: tuple[Any, ...], value: Any) -> Any:
    if len(cache) >= TEXTS_KEPT:
        cache.clear()
    cache[key] = value
    return value


def text_size(renderer: RendererAgg, s: str, prop: Any, ismath: Any) -> tuple[float, float, float]:
    """Width, height and descent [px] of ``s`` in ``prop``: Agg's own, measured once per process.

    The key is the font object matplotlib hands the renderer for ``prop``
    (one per font file list, fallbacks and settings, which it keeps), the
    size, the resolution and the hinting asked for: what the measure reads.
    Formulas go to matplotlib's own measure, which has its parser's cache.
    """
    if ismath:
        return RendererAgg.get_text_width_height_descent(renderer, s, prop, ismath)
    font = renderer._prepare_font(prop)
    key = (font, prop.get_size_in_points(), renderer.dpi, get_hinting_flag(), s)
    found = _SIZES.get(key)
    if found is None:
        measured = RendererAgg.get_text_width_height_descent(renderer, s, prop, ismath)
        found = _kept(_SIZES, key, measured)
    return found


_GLYPH_LAYOUTS = hasattr(RendererAgg, "_draw_text_glyphs_and_boxes")
"""matplotlib (3.11 on) draws a text glyph by glyph from a layout it makes at every draw."""


def draw_text(
    renderer: RendererAgg,
    gc: Any,
    x: float,
    y: float,
    s: str,
    prop: Any,
    angle: float,
    ismath: Any = False,
    mtext: Any = None,
) -> None:
    """Agg's ``draw_text``, with the glyph layout of each plain text made once per process.

    The layout (which glyph, from which font, at which offset) is what
    matplotlib 3.11's text shaping gives for the text, font object, size,
    resolution, hinting, font features and language; the glyphs are drawn
    from it exactly as Agg draws them. Formulas, and matplotlib before
    3.11, are drawn by Agg's own ``draw_text``.
    """
    if ismath or not _GLYPH_LAYOUTS:
        RendererAgg.draw_text(renderer, gc, x, y, s, prop, angle, ismath, mtext)
        return
    features = mtext.get_fontfeatures() if mtext is not None else None
    language = mtext.get_language() if mtext is not None else None
    flags = get_hinting_flag()
    font = renderer._prepare_font(prop)
    size = prop.get_size_in_points()
    shaping = (None if features is None else tuple(features), language)
    key = (font, size, renderer.dpi, flags, s, *shaping)
    glyphs = _LAYOUTS.get(key)
    if glyphs is None:
        items = font._layout(s, flags=flags, features=features, language=language)
        glyphs = _kept(_LAYOUTS, key, [(i.ft_object, i.glyph_index, i.x, i.y) for i in items])
    renderer._draw_text_glyphs_and_boxes(
        gc, x, y, angle, ((f, size, glyph, 0, 1, dx, dy) for f, glyph, dx, dy in glyphs), []
    )


def keep_text(renderer: Any) -> None:
    """Have ``renderer`` measure and lay out text with this process's kept answers (above)."""
    renderer._get_font_height_metrics = functools.partial(font_heights, dpi=renderer.dpi)
    renderer.get_text_width_height_descent = functools.partial(text_size, renderer)
    renderer.draw_text = functools.partial(draw_text, renderer)


def batch_axes(figure: Any) -> None:
    """Have every x and y axis of ``figure``'s axes drawn by :func:`draw_axis` from now on."""
    for ax in figure.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if type(axis) in (XAxis, YAxis) and "draw" not in vars(axis):
                axis.draw = functools.partial(draw_axis, axis)


@contextlib.contextmanager
def ticks_once(figure: Any) -> Iterator[None]:
    """Inside the block, each x and y axis of ``figure`` finds its ticks once per limits and size.

    matplotlib's ``Axis._update_ticks`` places every tick (its lines, its
    labels' positions and texts) from the axis's limits, its length on the
    page and its locator, and is called again for every axis label placed
    beside the tick labels of the axes it shares or is aligned with. Here
    the ticks it gave are given again while the axis's limits and its axes'
    box are those it gave them for; a layout engine or an equal aspect
    that moves them in the drawing finds them anew.
    """
    axes = [axis for ax in figure.axes for axis in (ax.xaxis, ax.yaxis)]
    for axis in axes:
        axis._update_ticks = _TicksOnce(axis)
    try:
        yield
    finally:
        for axis in axes:
            vars(axis).pop("_update_ticks", None)


class _TicksOnce:
    """An axis's ``_update_ticks``, which gives its ticks again for the same limits and box."""

    def __init__(self, axis: Any) -> None:
        self.axis = axis
        self.found_for: tuple[Any, ...] | None = None
        self.ticks: list[Any] = []

    def __call__(self) -> list[Any]:
        axis = self.axis
        now = (tuple(axis.get_view_interval()), axis.axes.bbox.bounds)
        if now != self.found_for:
            self.ticks = type(axis)._update_ticks(axis)
            self.found_for = now
        return self.ticks


def draw_axis(axis: Any, renderer: Any) -> None:
    """What matplotlib's ``Axis.draw`` draws, the ticks' lines in batches: the same pixels.

    matplotlib draws each tick in turn: its grid line, its two tick marks,
    its two labels. Here the grid lines of every tick go in one call, then
    each side's tick marks, then the labels (lines of equal style together,
    ``_draw_lines``). An axis's grid lines, its marks and its labels
    do not overlap one another, so the order changes no pixel. An axis label
    without text, or an offset text without an offset (``1e5``), is not
    placed, since it is not drawn; an axis rasterized or filtered is drawn
    by matplotlib.
    """
    if not axis.get_visible():
        return
    if axis.get_rasterized() or axis.get_agg_filter() is not None:
        type(axis).draw(axis, renderer)
        return
    renderer.open_group("matplotlib.axis", gid=axis.get_gid())
    ticks = axis._update_ticks()
    shown = [tick for tick in ticks if tick.get_visible()]
    for part, apart in (("gridline", True), ("tick1line", False), ("tick2line", False)):
        _draw_lines([getattr(tick, part) for tick in shown], renderer, apart)
    for tick in shown:
        tick.label1.draw(renderer)
        tick.label2.draw(renderer)
        tick.stale = False
    if axis.label.get_visible() and axis.label.get_text():
        axis._update_label_position(renderer)
        axis.label.draw(renderer)
    offset = axis.major.formatter.get_offset()
    axis.offsetText.set_text(offset)
    if axis.offsetText.get_visible() and offset:
        axis._update_offset_text_position(*axis._get_ticklabel_bboxes(ticks, renderer))
        axis.offsetText.draw(renderer)
    renderer.close_group("matplotlib.axis")
    axis.stale = False


def _style(line: Any) -> tuple[Any, ...] | None:
    """All that ``Line2D.draw`` reads of a line but its points; ``None`` for one drawn apart."""
    if line.get_path_effects() or line.get_rasterized() or line.get_agg_filter() is not None:
        return None
    marker = line._marker
    return (  # the objects a line shares with others by identity, the values as text
        id(line.get_transform()), id(line.get_clip_box()), id(line.get_clip_path()),
        line.get_clip_on(), line.get_alpha(), line.get_linewidth(), line.get_antialiased(),
        line.get_snap(), line.get_url(), line.get_gid(), line.get_markersize(),
        line.get_markeredgewidth(), str(marker.get_marker()), marker.get_fillstyle(),
        *(str(value) for value in (
            line.get_color(), line.get_linestyle(), getattr(line, "_dash_pattern", None),
            getattr(line, "_gapcolor", None), line.get_dash_capstyle(),
            line.get_dash_joinstyle(), line.get_solid_capstyle(), line.get_solid_joinstyle(),
            line.get_drawstyle(), line.get_sketch_params(), line.get_markevery(),
            line.get_markeredgecolor(), line.get_markerfacecolor(),
            line.get_markerfacecoloralt(),
        )),
    )  # fmt: skip


def _draw_lines(lines: Sequence[Line2D], renderer: Any, apart: bool) -> None:
    """Draw the visible ``lines``, those of one style as one line through all their points.

    ``apart``: the lines' points are joined within each line (grid lines),
    so a NaN between lines keeps them apart; else each line's points are
    markers only (tick marks). The first line of each style draws them all
    and is given back its own points.
    """
    groups: dict[Any, list[Line2D]] = {}
    for k, line in enumerate(lines):
        if line.get_visible():
            style = _style(line)
            groups.setdefault(k if style is None else style, []).append(line)
    for group in groups.values():
        first = group[0]
        if len(group) == 1:
            first.draw(renderer)
            continue
        points = [
            np.broadcast_arrays(
                np.asarray(line.get_xdata(orig=True), float),
                np.asarray(line.get_ydata(orig=True), float),
            )
            for line in group
        ]
        gap = [np.array([np.nan])] if apart else []
        own = first.get_xdata(orig=True), first.get_ydata(orig=True)
        first.set_data(
            np.concatenate([a for x, _ in points for a in (x, *gap)]),
            np.concatenate([a for _, y in points for a in (y, *gap)]),
        )
        first.draw(renderer)
        first.set_data(*own)
