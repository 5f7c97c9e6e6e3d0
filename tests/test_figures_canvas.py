"""The figures' canvas lays text out as matplotlib's own does, from line heights found once."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.font_manager import FontProperties  # noqa: E402

from ilc_pin.app import figures_canvas  # noqa: E402
from ilc_pin.app.figures_canvas import DPI, font_heights, new_figure  # noqa: E402

FONTS = [
    FontProperties(size=7),
    FontProperties(size=11.5, weight="bold"),
    FontProperties(family="serif", size=9, style="italic"),
    FontProperties(family="monospace", size=14),
]


def _texts(fig: Figure) -> list:
    texts = []
    for k, prop in enumerate(FONTS):
        texts.append(fig.text(0.05, 0.1 + 0.2 * k, "Tq 10⁻³\nsecond line", fontproperties=prop))
    texts.append(fig.text(0.7, 0.5, "rotated", rotation=90, fontproperties=FONTS[1]))
    return texts


def test_text_is_placed_and_drawn_as_on_matplotlibs_own_canvas() -> None:
    figures_canvas._HEIGHTS.clear()
    ours = new_figure(4.0, 3.0, layout=None)
    theirs = Figure(figsize=(4.0, 3.0), dpi=DPI)
    FigureCanvasAgg(theirs)
    for fig in (ours, theirs):
        texts = _texts(fig)
        fig.canvas.draw()
        fig.boxes = [t.get_window_extent().bounds for t in texts]  # type: ignore[attr-defined]
    assert ours.boxes == theirs.boxes  # type: ignore[attr-defined]
    pixels = [np.asarray(fig.canvas.buffer_rgba()) for fig in (ours, theirs)]  # type: ignore[attr-defined]
    np.testing.assert_array_equal(*pixels)
    assert (pixels[0][..., 0] < 100).sum() > 500  # the texts are there to compare
    assert len(figures_canvas._HEIGHTS) == len(FONTS)  # each font's heights found once


def test_line_heights_are_the_fonts_typographic_ones_scaled_to_pixels() -> None:
    prop = FontProperties(family="DejaVu Sans", size=10)
    ascent, descent, gap = font_heights(prop, 72.0)  # at 72 dpi a point is a pixel
    # DejaVu Sans: 2048 units per em, typographic ascender 1556, descender -492, gap 410
    assert (ascent, descent, gap) == pytest.approx((1556 / 204.8, 492 / 204.8, 410 / 204.8))
    assert font_heights(prop, 144.0) == pytest.approx((2 * ascent, 2 * descent, 2 * gap))
