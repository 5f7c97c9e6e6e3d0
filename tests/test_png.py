"""The figures' PNG writer: the pixels come back as drawn, as matplotlib's own file has them."""

from __future__ import annotations

import io
import zlib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from PIL import Image  # noqa: E402

from ilc_pin.app.figures_canvas import DPI, new_figure  # noqa: E402
from ilc_pin.app.figures_common import save  # noqa: E402
from ilc_pin.app.png import png_bytes  # noqa: E402


def test_every_byte_value_and_every_row_difference_comes_back() -> None:
    rng = np.random.default_rng(7)
    pixels = rng.integers(0, 256, size=(37, 53, 4), dtype=np.uint8)
    pixels[5] = 255  # a row above a row of zeros: differences that wrap below 0
    pixels[6] = 0
    image = Image.open(io.BytesIO(png_bytes(pixels, 110.0)))
    image.load()
    assert image.mode == "RGBA" and image.size == (53, 37)
    np.testing.assert_array_equal(np.asarray(image), pixels)
    assert image.info["dpi"] == pytest.approx((110.0, 110.0), abs=0.01)


def test_the_rows_are_stored_as_their_difference_from_the_row_above() -> None:
    pixels = np.arange(3 * 2 * 4, dtype=np.uint8).reshape(3, 2, 4) * 11
    data = png_bytes(pixels, 72.0)
    start = data.index(b"IDAT") + 4
    length = int.from_bytes(data[start - 8 : start - 4], "big")
    rows = np.frombuffer(zlib.decompress(data[start : start + length]), np.uint8).reshape(3, 9)
    assert (rows[:, 0] == 2).all()  # filter type Up on every row
    np.testing.assert_array_equal(rows[0, 1:], pixels[0].ravel())
    np.testing.assert_array_equal(rows[2, 1:], np.full(8, 88, np.uint8))  # 8 values × 11 apart


def test_a_saved_figure_has_the_pixels_matplotlib_writes(tmp_path: Path) -> None:
    fig = new_figure(3.0, 2.0, layout=None)  # constrained layout moves a little at each draw
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0, 2.0], [0.0, 1.0, 0.5], label="x")
    ax.set_title(r"$\|x - x_t\|$ against t")
    ax.legend()
    theirs = io.BytesIO()
    fig.savefig(theirs, dpi=DPI, format="png")
    save(fig, tmp_path / "f.png")
    ours = np.asarray(Image.open(tmp_path / "f.png"))
    assert ours.shape == (2 * DPI, 3 * DPI, 4)
    np.testing.assert_array_equal(ours, np.asarray(Image.open(theirs)))
    assert (ours[..., :3] < 128).any()  # something dark was drawn: not an empty page


def test_only_rgba_pixels_are_taken() -> None:
    with pytest.raises(ValueError, match="RGBA pixels, not 3 channels"):
        png_bytes(np.zeros((2, 2, 3), np.uint8), 110.0)
