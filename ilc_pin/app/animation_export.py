"""One trial's animation as a GIF or MP4 for slides, drawn headless with matplotlib.

Each frame shows, framed and seen as in the Meshcat viewer
(:mod:`ilc_pin.app.scene_layout`): the environment's outline, the task
(black), the other feasible trials' paths (faint, viridis by trial), the
animated trial's reference (grey, dashed) and its path so far, the arm as a
line through its joints (Pinocchio's forward kinematics of the setup's arm
model) and the interaction force as a red arrow at the end effector. A planar
task is drawn in its plane, seen from above; a 3-D task in an oblique 3-D view.

Frames are ``FRAMES_PER_SECOND`` of trial time, at most ``MOST_FRAMES`` (a
longer trial plays faster), 640 × 480 pixels. GIFs are written with imageio
(the ``plots`` extra), MP4s too when ``imageio-ffmpeg`` is installed.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_path
from ..environments.shapes import Ball, Box, Plane, Shape
from ..errors import ViewerError
from ..experiment.setup import Setup
from ..sim.rollout import Rollout
from .scene_layout import (
    ForceArrowScale,
    TaskSpace,
    frame_scene,
    joint_positions,
    shown_trials,
    trial_name,
)

try:
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, FancyArrowPatch, Rectangle
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
except ImportError as e:  # pragma: no cover - the plots extra is not installed
    raise ViewerError(f"animations need matplotlib ({e}): pip install 'ilc-pin[plots]'") from e

FRAMES_PER_SECOND = 12
MOST_FRAMES = 150
PIXELS = (640, 480)
DPI = 100
FORMATS = (".gif", ".mp4")
ARM_COLOUR = "#2b5fb4"
FORCE_COLOUR = "#d62728"
ENVIRONMENT_COLOUR = "#9467bd"


def write_animation(
    setup: Setup,
    rollouts: Sequence[Rollout],
    path: str | Path,
    animated: int,
    frames_per_second: int = FRAMES_PER_SECOND,
) -> Path:
    """Write trial ``animated`` (0-based) of a run as an animated GIF or MP4.

    Args:
        setup: The run's built scenario.
        rollouts: Its trials, in order.
        path: The file to write, ending in ``.gif`` or ``.mp4``.
        animated: The trial to animate (see :func:`~ilc_pin.app.scene_layout.pick_trial`).
        frames_per_second: Frames per second of trial time.

    Returns:
        The file written.

    Raises:
        ViewerError: ``path`` cannot be written (another suffix, no such folder,
            a folder itself), or imageio (imageio-ffmpeg for MP4) is missing.
    """
    path = Path(path)
    suffix = _checked_output(path)
    open_writer = _writer_for(suffix)
    film = TrialFilm(setup, rollouts, animated)
    rows = frame_rows(rollouts[animated], frames_per_second)
    with atomic_path(path) as tmp, open_writer(tmp, frames_per_second) as write:
        for k in _progress(rows, path.name):
            write(film.draw(k))
    return path


def frame_rows(rollout: Rollout, frames_per_second: int) -> np.ndarray:
    """Sample rows of ``rollout`` shown by each frame: evenly in time, at most ``MOST_FRAMES``."""
    count = min(int(rollout.t[-1] * frames_per_second) + 1, MOST_FRAMES)
    times = np.linspace(rollout.t[0], rollout.t[-1], max(count, 2))
    return np.searchsorted(rollout.t, times).clip(0, len(rollout.t) - 1)


def _checked_output(path: Path) -> str:
    """The suffix of a writable animation file, or a one-line ViewerError."""
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ViewerError(f"{path}: an animation is written as .gif or .mp4; give such a name")
    if path.is_dir():
        raise ViewerError(f"{path} is a folder; give the name of a .gif or .mp4 file")
    folder = path.parent
    if not folder.is_dir():
        raise ViewerError(f"{path}: there is no folder {folder}; create it or write elsewhere")
    if not os.access(folder, os.W_OK):
        raise ViewerError(f"{path}: the folder {folder} is not writable; write elsewhere")
    return suffix


Writer = Callable[[Path, int], contextlib.AbstractContextManager[Callable[[np.ndarray], None]]]


def _writer_for(suffix: str) -> Writer:
    """A context manager factory ``(file, fps) → write(frame)`` for ``suffix``, checked now."""
    try:
        import imageio.v2 as imageio_v2
        import imageio.v3 as imageio_v3
    except ImportError as e:
        raise ViewerError("animations need imageio: pip install 'ilc-pin[plots]'") from e

    @contextlib.contextmanager
    def gif(file: Path, fps: int) -> Iterator[Callable[[np.ndarray], None]]:
        # bits=8: each frame is kept as 256 colours (a GIF's own), not as RGB, until written
        options: dict[str, Any] = {
            "duration": 1000.0 / fps,
            "loop": 0,
            "bits": 8,
            "is_batch": False,
        }
        with imageio_v3.imopen(file, "w", plugin="pillow", extension=".gif") as out:

            def write(frame: np.ndarray) -> None:
                out.write(frame, **options)

            yield write

    @contextlib.contextmanager
    def mp4(file: Path, fps: int) -> Iterator[Callable[[np.ndarray], None]]:
        staged = file.with_name(f"{file.name}.mp4")  # ffmpeg takes the container from the suffix
        out = imageio_v2.get_writer(staged, format="FFMPEG", mode="I", fps=fps)
        try:
            yield out.append_data
            out.close()
            os.replace(staged, file)
        finally:
            out.close()
            staged.unlink(missing_ok=True)

    if suffix == ".gif":
        return gif
    try:
        import imageio_ffmpeg  # noqa: F401 - only to say it is missing now, not after rendering
    except ImportError as e:
        raise ViewerError(
            "MP4 needs imageio-ffmpeg: pip install imageio-ffmpeg (or write a .gif)"
        ) from e
    return mp4


def _progress(rows: np.ndarray, name: str) -> Iterator[int]:
    """``rows`` with a progress bar on a terminal."""
    from tqdm import tqdm

    yield from tqdm(rows, desc=name, unit="frame", leave=False, disable=None, dynamic_ncols=True)


class TrialFilm:
    """A matplotlib figure of a run's scene that draws one trial at any of its samples.

    Args:
        setup: The run's built scenario.
        rollouts: Its trials, in order.
        animated: The trial drawn moving (0-based).
    """

    def __init__(self, setup: Setup, rollouts: Sequence[Rollout], animated: int):
        self.setup = setup
        self.rollout = rollouts[animated]
        self.name = f"{setup.scenario.name}, {trial_name(animated)}"
        self.space = TaskSpace(setup)
        shown = shown_trials(rollouts, animated)
        self.framing = frame_scene(setup, shown)
        self.arrow_scale = ForceArrowScale.of_run(shown, self.framing.extent)
        self.path = self.space.world(self.rollout.x)
        self.moving = self.rollout.q.shape[1] == setup.arm.model.nq
        self.figure = Figure(figsize=(PIXELS[0] / DPI, PIXELS[1] / DPI), dpi=DPI)
        self.canvas = FigureCanvasAgg(self.figure)
        self.axes: Any = self._make_axes()
        self._draw_still(rollouts, animated)
        self.trace = self._plot(self.path[:1], color=_viridis(animated, len(rollouts)), lw=2.5)
        self.arm = self._plot(
            joint_positions(setup.arm, setup.q0), color=ARM_COLOUR, lw=5, marker="o", ms=6,
            solid_capstyle="round",
        )  # fmt: skip
        self.arrow: Any = None

    def draw(self, k: int) -> np.ndarray:
        """The frame at sample ``k`` of the animated trial, (height, width, 3) RGB."""
        q = self.rollout.q[k] if self.moving else self.setup.q0
        self._move(self.arm, joint_positions(self.setup.arm, q))
        self._move(self.trace, self.path[: k + 1])
        force = self.space.vector(self.rollout.f_ext[k])
        self._draw_arrow(self.path[k], force)
        magnitude = float(np.linalg.norm(force))
        self.axes.set_title(
            f"{self.name}   t = {self.rollout.t[k]:.2f} s   |f| = {magnitude:.3g} N", fontsize=10
        )
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    # ------------------------------------------------------------------ still parts

    def _make_axes(self) -> Any:
        low, high = self.framing.low, self.framing.high
        if self.space.planar:
            box = (0.1, 0.1, 0.86, 0.82)
            ax = self.figure.add_axes(box)
            # widen one side so that a metre is as long on both axes
            aspect = (box[2] * PIXELS[0]) / (box[3] * PIXELS[1])
            centre, half = 0.5 * (low + high), 0.5 * (high - low)
            half_x, half_y = max(half[0], aspect * half[1]), max(half[1], half[0] / aspect)
            ax.set_xlim(centre[0] - half_x, centre[0] + half_x)
            ax.set_ylim(centre[1] - half_y, centre[1] + half_y)
            ax.set_aspect("equal", adjustable="box")
            ax.set(xlabel="x [m]", ylabel="y [m]")
            ax.grid(True, color="#e0e0e0", lw=0.6)
            return ax
        ax3d: Any = self.figure.add_axes((0.0, 0.0, 1.0, 0.93), projection="3d")
        ax3d.set(xlim=(low[0], high[0]), ylim=(low[1], high[1]), zlim=(low[2], high[2]))
        ax3d.set_box_aspect(tuple(high - low))
        eye = self.framing.eye
        elevation = np.degrees(np.arcsin(eye[2] / np.linalg.norm(eye)))
        ax3d.view_init(elev=float(elevation), azim=float(np.degrees(np.arctan2(eye[1], eye[0]))))
        ax3d.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
        ax3d.tick_params(labelsize=7)
        return ax3d

    def _draw_still(self, rollouts: Sequence[Rollout], animated: int) -> None:
        """The environment, the task, the other feasible trials and the animated reference."""
        for shape in self.setup.environment.shapes():
            self._draw_shape(shape)
        setup = self.setup
        task = setup.task.sample(np.linspace(0.0, setup.task.duration, 200))
        self._plot(self.space.world(task), color="black", lw=1.5, label="task")
        for i, rollout in enumerate(rollouts):
            if i != animated and not rollout.failed:
                self._plot(
                    self.space.world(rollout.x), color=_viridis(i, len(rollouts)), lw=1, alpha=0.35
                )
        reference = self.space.world(self.rollout.x_r)
        self._plot(reference, color="#888888", lw=1, ls="--", label="reference")
        self.axes.legend(loc="upper right", fontsize=8, framealpha=0.8)

    def _draw_shape(self, shape: Shape) -> None:
        ax, world = self.axes, self.space.world
        style: dict[str, Any] = {"color": ENVIRONMENT_COLOUR, "label": shape.label or None}
        if isinstance(shape, Ball):
            centre = world(np.asarray(shape.center))
            if self.space.planar:
                disc = Circle((centre[0], centre[1]), shape.radius, fill=False, ls="--", **style)
                ax.add_patch(disc)
                return
            angle = np.linspace(0.0, 2 * np.pi, 97)
            circle = shape.radius * np.stack([np.cos(angle), np.sin(angle)], 1)
            for i, j in ((0, 1), (0, 2), (1, 2)):
                ring = np.tile(centre, (len(angle), 1))
                ring[:, [i, j]] += circle
                self._plot(ring, lw=0.8, ls="--", **style)
                style["label"] = None
        elif isinstance(shape, Plane):
            self._draw_plane(shape, style)
        elif isinstance(shape, Box):
            lower, upper = world(np.asarray(shape.lower)), world(np.asarray(shape.upper))
            if self.space.planar:
                size = upper - lower
                ax.add_patch(Rectangle((lower[0], lower[1]), size[0], size[1], alpha=0.2, **style))
                return
            corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
            points = lower + corners * (upper - lower)
            for a in range(8):
                for b in range(a + 1, 8):
                    if np.sum(corners[a] != corners[b]) == 1:  # an edge
                        self._plot(points[[a, b]], lw=1, **style)
                        style["label"] = None

    def _draw_plane(self, shape: Plane, style: dict[str, Any]) -> None:
        """A wall: a line across a planar view, a translucent square patch in 3-D."""
        normal = self.space.vector(shape.normal)
        point = self.space.world(np.asarray(shape.point))
        half = 0.5 * shape.size
        if self.space.planar:
            along = np.array([-normal[1], normal[0], 0.0])
            self._plot(np.array([point - half * along, point + half * along]), lw=3, **style)
            return
        first = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
        first /= np.linalg.norm(first)
        second = np.cross(normal, first)
        corners = [
            point + half * (a * first + b * second) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ]
        patch = Poly3DCollection([corners], alpha=0.25, facecolor="#8c564b", edgecolor="#8c564b")
        patch.set_label(style["label"])
        self.axes.add_collection3d(patch)

    # ------------------------------------------------------------------ moving parts

    def _plot(self, points: np.ndarray, **style: Any) -> Any:
        """A line through world ``points`` (k, 3), in the plane or in 3-D."""
        columns = points.T[:2] if self.space.planar else points.T
        (line,) = self.axes.plot(*columns, **style)
        return line

    def _move(self, line: Any, points: np.ndarray) -> None:
        if self.space.planar:
            line.set_data(points[:, 0], points[:, 1])
        else:
            line.set_data_3d(points[:, 0], points[:, 1], points[:, 2])

    def _draw_arrow(self, tip: np.ndarray, force: np.ndarray) -> None:
        """The force arrow at the end effector ``tip``, as long as the viewer draws it."""
        if self.arrow is not None:
            self.arrow.remove()
            self.arrow = None
        norm = float(np.linalg.norm(force))
        length = self.arrow_scale.length(norm)
        if length == 0.0:
            return
        end = tip + length * force / norm
        if self.space.planar:
            self.arrow = FancyArrowPatch(
                tuple(tip[:2]), tuple(end[:2]), arrowstyle="-|>", mutation_scale=18, lw=3,
                color=FORCE_COLOUR, zorder=5,
            )  # fmt: skip
            self.axes.add_patch(self.arrow)
        else:
            self.arrow = self.axes.quiver(
                *tip, *(end - tip), color=FORCE_COLOUR, lw=3, arrow_length_ratio=0.3
            )


def _viridis(index: int, total: int) -> tuple[float, float, float, float]:
    """Trial ``index``'s colour (0-based) of ``total``, as the viewer colours it."""
    return matplotlib.colormaps["viridis"](index / max(total - 1, 1))
