"""The figures' canvas draws what matplotlib's own draws, pixel for pixel, with less done twice.

Each figure here is made twice, once on the figures' canvas
(:func:`~ilc_pin.app.figures_canvas.new_figure`) and once on matplotlib's
plain Agg canvas, and the two drawings are compared to the last bit.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from matplotlib.axis import YAxis  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.font_manager import FontProperties  # noqa: E402

from ilc_pin.app import figures_drawing  # noqa: E402
from ilc_pin.app.figures_canvas import DPI, new_figure  # noqa: E402
from ilc_pin.app.figures_drawing import font_heights  # noqa: E402

FONTS = [
    FontProperties(size=7),
    FontProperties(size=11.5, weight="bold"),
    FontProperties(family="serif", size=9, style="italic"),
    FontProperties(family="monospace", size=14),
]


def _both(width: float, height: float) -> tuple[Figure, Figure]:
    ours = new_figure(width, height, layout=None)
    theirs = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(theirs)
    return ours, theirs


def _pixels(fig: Figure) -> np.ndarray:
    return np.asarray(fig.canvas.buffer_rgba()).copy()  # type: ignore[attr-defined]


def _texts(fig: Figure) -> list:
    texts = []
    for k, prop in enumerate(FONTS):
        texts.append(fig.text(0.05, 0.1 + 0.2 * k, "Tq 10⁻³\nsecond line", fontproperties=prop))
    texts.append(fig.text(0.7, 0.5, "rotated", rotation=90, fontproperties=FONTS[1]))
    texts.append(fig.text(0.7, 0.1, r"$\dot{x}_r$ and $f_{ext}$", fontproperties=FONTS[0]))
    return texts


def test_text_is_placed_and_drawn_as_on_matplotlibs_own_canvas() -> None:
    figures_drawing._HEIGHTS.clear()
    ours, theirs = _both(4.0, 3.0)
    for fig in (ours, theirs):
        texts = _texts(fig)
        fig.canvas.draw()  # type: ignore[attr-defined]
        fig.boxes = [t.get_window_extent().bounds for t in texts]  # type: ignore[attr-defined]
    assert ours.boxes == theirs.boxes  # type: ignore[attr-defined]
    np.testing.assert_array_equal(_pixels(ours), _pixels(theirs))
    assert (_pixels(ours)[..., 0] < 100).sum() > 500  # the texts are there to compare
    assert len(figures_drawing._HEIGHTS) == len(FONTS)  # each font's heights found once


def test_a_text_is_measured_and_laid_out_once_in_a_process_for_every_figure() -> None:
    figures_drawing._SIZES.clear()
    figures_drawing._LAYOUTS.clear()
    drawn = []
    for _ in range(3):  # three figures, three renderers, the same texts
        fig = new_figure(4.0, 3.0, layout=None)
        _texts(fig)
        fig.canvas.draw()  # type: ignore[attr-defined]
        drawn.append(_pixels(fig))
        if len(drawn) == 1:
            kept = len(figures_drawing._SIZES), len(figures_drawing._LAYOUTS)
    assert kept == (len(figures_drawing._SIZES), len(figures_drawing._LAYOUTS))
    # plain lines of each font and the rotated one: 2 per font + 1; the formula is mathtext's
    if figures_drawing._GLYPH_LAYOUTS:
        assert kept[1] == 2 * len(FONTS) + 1
    assert kept[0] >= 2 * len(FONTS) + 1
    np.testing.assert_array_equal(drawn[0], drawn[2])


def test_a_text_kept_in_one_size_or_resolution_is_measured_anew_in_another() -> None:
    sizes = []
    for dpi in (72.0, 144.0):
        renderer = RendererAgg(200, 100, dpi)
        figures_drawing.keep_text(renderer)
        for size in (10.0, 20.0):
            prop = FontProperties(size=size)
            ours = renderer.get_text_width_height_descent("Tq 0.5", prop, False)
            theirs = RendererAgg.get_text_width_height_descent(renderer, "Tq 0.5", prop, False)
            assert ours == theirs
            sizes.append(ours[0])
    # twice the points, or twice the resolution, is about twice the width (hinting rounds)
    assert sizes[1] == pytest.approx(2 * sizes[0], rel=0.05)
    assert sizes[2] == pytest.approx(sizes[1], rel=0.05)
    assert sizes[3] == pytest.approx(4 * sizes[0], rel=0.05)


def test_the_kept_texts_are_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(figures_drawing, "TEXTS_KEPT", 3)
    figures_drawing._SIZES.clear()
    renderer = RendererAgg(200, 100, DPI)
    figures_drawing.keep_text(renderer)
    for k in range(10):
        renderer.get_text_width_height_descent(f"label {k}", FontProperties(size=9), False)
        assert len(figures_drawing._SIZES) <= 3


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork")
def test_a_forked_child_lays_its_texts_out_anew() -> None:
    fig = new_figure(2.0, 1.0, layout=None)
    fig.text(0.1, 0.5, "kept before the fork")
    fig.canvas.draw()  # type: ignore[attr-defined]
    assert figures_drawing._LAYOUTS or not figures_drawing._GLYPH_LAYOUTS
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the layouts hold the parent's font objects; the sizes are numbers
        os.write(write, f"{len(figures_drawing._LAYOUTS)} {len(figures_drawing._SIZES)}".encode())
        os._exit(0)
    os.close(write)
    layouts, sizes = map(int, os.read(read, 100).split())
    os.waitpid(pid, 0)
    assert layouts == 0
    assert sizes == len(figures_drawing._SIZES) > 0


def test_line_heights_are_the_fonts_typographic_ones_scaled_to_pixels() -> None:
    prop = FontProperties(family="DejaVu Sans", size=10)
    ascent, descent, gap = font_heights(prop, 72.0)  # at 72 dpi a point is a pixel
    # DejaVu Sans: 2048 units per em, typographic ascender 1556, descender -492, gap 410
    assert (ascent, descent, gap) == pytest.approx((1556 / 204.8, 492 / 204.8, 410 / 204.8))
    assert font_heights(prop, 144.0) == pytest.approx((2 * ascent, 2 * descent, 2 * gap))


def _many_axes(fig: Figure) -> None:
    """Axes with what an axis can draw: log and minor ticks, offsets, twins, odd ticks."""
    axes = fig.subplots(2, 3, sharex="col")
    t = np.linspace(0.0, 4.0, 200)
    axes[0, 0].plot(t, 1e5 + 3e3 * np.sin(t))  # an offset text on y
    axes[0, 0].set_ylabel("force [N]")
    axes[1, 0].plot(t, np.cos(t))
    axes[1, 0].set_xlabel("t [s]")  # the upper one's x label is empty, its labels hidden
    axes[0, 1].semilogy(t, np.exp(-3 * t) + 1e-6)
    axes[0, 1].grid(True, which="both", alpha=0.25)
    axes[1, 1].plot(t, -t)
    axes[1, 1].grid(True, linestyle="--", color="tab:green")
    axes[1, 1].tick_params(direction="inout", length=7, labelrotation=30)
    twin = axes[1, 1].twinx()  # its ticks on the right: the second tick marks
    twin.plot(t, 50 * t, color="tab:red")
    twin.tick_params(axis="y", colors="tab:red")
    axes[0, 2].plot(t, t**2)
    axes[0, 2].tick_params(top=True, right=True, labeltop=True)
    axes[0, 2].minorticks_on()
    image = axes[1, 2].imshow(np.outer(t[:20], t[:20]), aspect="auto")
    fig.colorbar(image, ax=axes[1, 2])
    axes[1, 2].tick_params(bottom=False)  # no marks on x, labels kept
    axes[1, 2].set_yticks([0, 5, 10, 15])
    axes[1, 2].get_yticklines()[2].set_markeredgecolor("tab:orange")  # one tick styled apart
    axes[1, 2].get_yticklines()[4].set_markersize(9)
    axes[1, 2].yaxis.get_major_ticks()[1].set_visible(False)
    fig.subplots_adjust(left=0.12, right=0.92, wspace=0.5, hspace=0.35)


def _count_calls(fig: Figure, names: tuple[str, ...]) -> Callable[[], int]:
    """Count the renderer's calls of ``names`` in ``fig``'s next draw."""
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    calls = [0]
    for name in names:
        method = getattr(renderer, name)

        def counted(*args, _method=method, **kwargs):  # type: ignore[no-untyped-def]
            calls[0] += 1
            return _method(*args, **kwargs)

        setattr(renderer, name, counted)
    return lambda: calls[0]


def test_axes_are_drawn_as_on_matplotlibs_own_canvas_in_fewer_calls() -> None:
    ours, theirs = _both(9.0, 5.0)
    counts = []
    for fig in (ours, theirs):
        _many_axes(fig)
        counts.append(_count_calls(fig, ("draw_path", "draw_markers")))
        fig.canvas.draw()  # type: ignore[attr-defined]
    np.testing.assert_array_equal(_pixels(ours), _pixels(theirs))
    assert counts[0]() < 0.5 * counts[1]()  # the ticks' lines in batches, not one by one
    ours.canvas.draw()  # type: ignore[attr-defined]  # drawn again: the lines have their own points
    np.testing.assert_array_equal(_pixels(ours), _pixels(theirs))


def test_a_tick_styled_apart_is_drawn_in_its_own_style() -> None:
    ours, theirs = _both(3.0, 2.0)
    for fig in (ours, theirs):
        ax = fig.add_subplot()
        ax.plot([0, 1], [0, 1])
        ax.get_xticklines()[4].set_markeredgecolor("red")  # tick 2's bottom mark
        fig.canvas.draw()  # type: ignore[attr-defined]
    pixels = _pixels(ours)
    np.testing.assert_array_equal(pixels, _pixels(theirs))
    red = (pixels[..., 0] > 200) & (pixels[..., 1] < 60) & (pixels[..., 2] < 60)
    assert 3 <= red.sum() <= 40  # one short mark


def _moved_in_the_drawing(fig: Figure) -> None:
    """Axes that a layout engine resizes and an equal aspect re-limits as the figure is drawn."""
    left, right = fig.subplots(2, 1)
    t = np.linspace(0.0, 2 * np.pi, 100)
    left.plot(3 * np.cos(t), np.sin(t))
    left.set_aspect("equal", adjustable="datalim")
    left.set_ylabel("y [m]")
    right.plot(np.linspace(0.0, 7.3, 100), 1e4 * np.sin(t))
    right.set_xlabel("t [s]")
    right.set_ylabel("f [N]", fontsize=70)  # the layout narrows the axes: fewer x ticks


def test_ticks_found_once_follow_a_layout_engine_and_an_equal_aspect() -> None:
    ours = new_figure(5.0, 6.0)  # constrained layout: the axes move before they are drawn
    theirs = Figure(figsize=(5.0, 6.0), dpi=DPI, layout="constrained")
    FigureCanvasAgg(theirs)
    for fig in (ours, theirs):
        _moved_in_the_drawing(fig)
        fig.canvas.draw()  # type: ignore[attr-defined]
    np.testing.assert_array_equal(_pixels(ours), _pixels(theirs))
    unplaced = Figure(figsize=(5.0, 6.0), dpi=DPI)
    FigureCanvasAgg(unplaced)
    _moved_in_the_drawing(unplaced)
    unplaced.canvas.draw()  # type: ignore[attr-defined]
    assert len(ours.axes[1].get_xticks()) < len(unplaced.axes[1].get_xticks())
    assert ours.axes[0].get_ylim() == theirs.axes[0].get_ylim()  # the aspect's new limits
    assert ours.axes[0].get_ylim() != pytest.approx((-1.1, 1.1), abs=0.05)  # moved from the data's


def test_an_axis_finds_its_ticks_once_in_a_drawing(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {"ours": 0, "theirs": 0}
    counting = ["ours"]
    update_ticks = YAxis._update_ticks

    def counted(axis: YAxis) -> list:
        calls[counting[0]] += 1
        return update_ticks(axis)

    monkeypatch.setattr(YAxis, "_update_ticks", counted)
    ours, theirs = _both(4.0, 6.0)
    for name, fig in (("ours", ours), ("theirs", theirs)):
        counting[0] = name
        axes = fig.subplots(3, 1, sharey=True)  # each y label placed beside all three's ticks
        for k, ax in enumerate(axes):
            ax.plot([0, 1], [0, k + 1])
            ax.set_ylabel(f"y{k} [m]")
        fig.canvas.draw()  # type: ignore[attr-defined]
    np.testing.assert_array_equal(_pixels(ours), _pixels(theirs))
    assert calls["ours"] == 3  # once for each y axis
    assert calls["theirs"] >= 2 * 3  # matplotlib: at each axis's draw and each label placed
