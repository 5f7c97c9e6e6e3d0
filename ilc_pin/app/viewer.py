"""Meshcat scenes of learning runs: live in the browser, or one self-contained HTML file.

A :class:`RunScene` draws, for one scenario,

* the arm with its URDF visuals (meshes resolved against the arm's package
  folders), or a skeleton of cylinders and spheres when the URDF has none or
  a mesh cannot be loaded;
* the environment, from its shapes: a field's boundary (circle or sphere)
  with a few force arrows, a wall as a translucent plane, a soft body as a
  translucent box;
* the task trajectory (black), and each trial's end-effector path coloured by
  trial number (viridis, the paper's Fig. 2 in 3D) with its reference (grey),
  as the scene-tree node ``trials/trial N`` (numbered from 1), which the
  control panel shows and hides;
* an animation of one trial: the arm moving and the interaction-force arrow
  (red, drawn over everything) at the end effector.

Where the camera looks from and how long the arrow is are decided in
:mod:`ilc_pin.app.scene_layout`: a planar task is seen straight down onto
its plane, a 3-D one obliquely, framed on the feasible trials. The scene is
shifted so that the framed centre is the viewer's origin, which the camera
orbits. ``viewer.html`` is recorded in this process
(:mod:`ilc_pin.app.static_scene`); the live viewer runs meshcat's server.

This module imports meshcat (the ``viewer`` extra); the rest of the
library never imports it.
"""

from __future__ import annotations

import contextlib
import html
import io
import os
import signal
import subprocess
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..atomic import atomic_path
from ..environments.base import Environment
from ..environments.shapes import Ball, Box, Plane
from ..errors import ViewerError
from ..experiment.setup import Setup
from ..sim.rollout import Rollout
from .scene_layout import (
    ForceArrowScale,
    Framing,
    TaskSpace,
    frame_scene,
    pick_trial,
    shown_trials,
    trial_name,
)

try:
    import meshcat
    import meshcat.geometry as mg
    import meshcat.transformations as mtf
    from meshcat.animation import Animation, AnimationFrameVisualizer
    from pinocchio.visualize import MeshcatVisualizer

    from .arm_geometry import ArmGeometry  # needs coal
    from .static_scene import SceneRecorder
except ImportError as e:  # pragma: no cover - the viewer extra is not installed
    raise ViewerError(
        f"the viewer needs meshcat and coal ({e}): pip install 'ilc-pin[viewer]'"
    ) from e

FRAME_RATE = 30  # animation frames per second of trial time
ARROW_COLOUR = 0xD62728
SHAFT_RADIUS = 0.008  # of the force arrow, as fractions of the framed scene
HEAD_RADIUS = 0.022
HEAD_LENGTH = 0.06
HIDDEN = 1e-6  # the scale of a hidden arrow (a zero scale would make three.js divide by zero)
TERMINATING_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
LEGEND_STYLE = (
    "position:fixed;left:8px;bottom:8px;padding:3px 8px;font:12px sans-serif;"
    "background:rgba(255,255,255,0.8);border-radius:4px;pointer-events:none"
)

VIRIDIS = np.array(
    [
        [0.267004, 0.004874, 0.329415],
        [0.278826, 0.175490, 0.483397],
        [0.229739, 0.322361, 0.545706],
        [0.172719, 0.448791, 0.557885],
        [0.127568, 0.566949, 0.550556],
        [0.157851, 0.683765, 0.501686],
        [0.369214, 0.788888, 0.382914],
        [0.678489, 0.863742, 0.189503],
        [0.993248, 0.906157, 0.143936],
    ]
)
"""Matplotlib's viridis at nine evenly spaced points, interpolated by :func:`viridis`."""


def viridis(u: float) -> int:
    """The viridis colour at ``u`` in [0, 1] as a 0xRRGGBB integer (first trial dark)."""
    grid = np.linspace(0.0, 1.0, len(VIRIDIS))
    rgb = [np.interp(min(max(u, 0.0), 1.0), grid, VIRIDIS[:, i]) for i in range(3)]
    return int(rgb[0] * 255) << 16 | int(rgb[1] * 255) << 8 | int(rgb[2] * 255)


@contextlib.contextmanager
def meshcat_server() -> Iterator[meshcat.Visualizer]:
    """A Meshcat visualiser with its own server subprocess, stopped on every way out.

    The server is stopped when the block ends, raises, or is interrupted: in
    the main thread, SIGTERM and SIGHUP raise :class:`KeyboardInterrupt` inside
    the block (as Ctrl-C does) while it runs, so a ``kill`` leaves no server
    holding its ports. A signal that already has a handler, or is ignored
    (``nohup``), is left alone.
    """
    with _signals_interrupt():
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL
            vis = meshcat.Visualizer()
        try:
            yield vis
        finally:
            _stop_server(vis.window.server_proc)


@contextlib.contextmanager
def _signals_interrupt() -> Iterator[None]:
    """Raise KeyboardInterrupt on SIGTERM and SIGHUP while the block runs (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(f"stopped by {signal.Signals(signum).name}")

    defaults = [s for s in TERMINATING_SIGNALS if signal.getsignal(s) is signal.SIG_DFL]
    previous = {s: signal.signal(s, interrupt) for s in defaults}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _stop_server(process: subprocess.Popen | None) -> None:
    """Kill the server and every process of its group (meshcat gives it a session of its own)."""
    if process is None:
        return
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)
    process.kill()
    process.wait()
    for stream in (process.stdout, process.stderr):
        if stream is not None:
            stream.close()


class RunScene:
    """A scenario's scene in a Meshcat visualiser.

    The camera is placed once, framed on the arm, the task, the environment
    and ``framed_on`` (see :func:`~ilc_pin.app.scene_layout.frame_scene`); a
    saved run is shown by :func:`replay`.

    Args:
        setup: The built scenario.
        vis: A Meshcat visualiser (see :func:`meshcat_server`).
        framed_on: Trials the camera frames besides the workspace.

    Attributes:
        framing: Where the camera looks from (see :func:`~ilc_pin.app.scene_layout.frame_scene`).
    """

    def __init__(self, setup: Setup, vis: meshcat.Visualizer, framed_on: Sequence[Rollout] = ()):
        self.setup = setup
        self.vis = vis
        self.arm = setup.arm
        self.space = TaskSpace(setup)
        self.geometry = ArmGeometry.of(self.arm)
        self._arrow_scale = ForceArrowScale(0.0, 1.0)
        self._draw_arm()
        self._draw_environment(setup.environment)
        task = setup.task.sample(np.linspace(0.0, setup.task.duration, 200))
        self._line("task", task, 0x000000)
        vis["/Axes"].set_property("visible", False)  # it would mark the shifted origin
        vis["/Background"].set_property("top_color", [1.0, 1.0, 1.0])
        vis["/Background"].set_property("bottom_color", [0.82, 0.85, 0.9])
        self.framing = self._frame(framed_on)
        self.show_configuration(setup.q0)

    # ------------------------------------------------------------------ geometry

    def world(self, x: np.ndarray) -> np.ndarray:
        """World points of task positions ``x`` (..., m) → (..., 3)."""
        return self.space.world(x)

    def _draw_arm(self) -> None:
        loader = MeshcatVisualizer(self.geometry.model, None, self.geometry.visual)
        loader.initViewer(viewer=self.vis)
        loader.loadViewerModel(rootNodeName="arm")  # nodes arm/visuals/<name>
        # drawn after the opaque scene and over it, front faces only: never hidden by the arm
        material = {"color": ARROW_COLOUR, "emissive": 0x6B1414, "side": 0, "depthTest": False}
        arrow = mg.MeshLambertMaterial(transparent=True, **material)
        self.vis["force/shaft"].set_object(mg.Cylinder(1.0, 1.0), arrow)
        self.vis["force/head"].set_object(mg.Cylinder(1.0, radiusTop=0.0, radiusBottom=1.0), arrow)

    def _draw_environment(self, env: Environment) -> None:
        """Each of the environment's shapes, and a few arrows of its force for a field."""
        node = self.vis["environment"]
        translucent = {"transparent": True, "opacity": 0.25}
        for i, shape in enumerate(env.shapes()):
            name = f"shape{i}"
            if isinstance(shape, Ball) and len(shape.center) == 3:
                node[name].set_object(
                    mg.Sphere(shape.radius), mg.MeshLambertMaterial(color=0x9467BD, **translucent)
                )
                node[name].set_transform(mtf.translation_matrix(self.world(shape.center)))
            elif isinstance(shape, Ball):
                angle = np.linspace(0.0, 2 * np.pi, 97)
                ring = shape.center + shape.radius * np.stack([np.cos(angle), np.sin(angle)], 1)
                self._line(f"environment/{name}", ring, 0x9467BD)
            elif isinstance(shape, Plane):
                T = np.eye(4)
                T[:3, :3] = pin.Quaternion.FromTwoVectors(
                    np.array([0.0, 0.0, 1.0]), self.space.vector(shape.normal)
                ).matrix()
                T[:3, 3] = self.world(shape.point)
                box = mg.Box([shape.size, shape.size, 0.002])
                node[name].set_object(box, mg.MeshLambertMaterial(color=0x8C564B, **translucent))
                node[name].set_transform(T)
            elif isinstance(shape, Box):
                lower, upper = self.world(shape.lower), self.world(shape.upper)
                size = np.where(upper - lower > 0, upper - lower, 0.002)
                node[name].set_object(
                    mg.Box(size.tolist()), mg.MeshLambertMaterial(color=0xFF7F0E, **translucent)
                )
                node[name].set_transform(mtf.translation_matrix(0.5 * (lower + upper)))
        if env.draws_field and env.shapes():
            self._field_arrows(env)

    def _field_arrows(self, env: Environment) -> None:
        """Short segments along the force at the points of a grid over the field where it acts."""
        bounds = [shape.bounds() for shape in env.shapes()]
        lower, upper = np.min([b[0] for b in bounds], 0), np.max([b[1] for b in bounds], 0)
        axes = [np.linspace(lower[i], upper[i], 7) for i in range(2)]
        X, Y = np.meshgrid(*axes)
        points = np.column_stack([X.ravel(), Y.ravel()])
        if env.dim == 3:
            points = np.column_stack([points, np.full(len(points), 0.5 * (lower[2] + upper[2]))])
        force = env.position_force(points, np.zeros_like(points), 0.0)
        norm = np.linalg.norm(force, axis=1)
        keep = norm > 1e-9 * max(float(norm.max(initial=0.0)), 1e-300)
        if not keep.any():
            return
        points, force = points[keep], force[keep]
        reach = 0.12 * float(np.max(upper - lower))
        tips = points + reach * force / float(np.max(np.linalg.norm(force, axis=1)))
        segments = np.stack([self.world(points), self.world(tips)], 1).reshape(-1, 3)
        self.vis["environment"]["field"].set_object(
            mg.LineSegments(
                mg.PointsGeometry(segments.T), mg.LineBasicMaterial(color=0x9467BD, linewidth=2)
            )
        )

    def _line(self, path: str, x: np.ndarray, color: int, linewidth: float = 2.0) -> None:
        points = self.world(x)
        self.vis[path].set_object(
            mg.Line(
                mg.PointsGeometry(points.T), mg.LineBasicMaterial(color=color, linewidth=linewidth)
            )
        )

    # ------------------------------------------------------------------ camera

    def _frame(self, rollouts: Sequence[Rollout]) -> Framing:
        """Point the camera at the arm, task and environment and at ``rollouts``."""
        framing = frame_scene(self.setup, rollouts)
        # The orbit controls turn about the viewer's origin (moving the camera node
        # breaks them), so the scene is shifted to put the framed centre there.
        self.vis.set_transform(mtf.translation_matrix(-framing.centre))
        self._floor(framing)
        eye = framing.eye
        # the camera node sits in a y-up frame: world (x, y, z) is (x, z, −y) there
        self.vis["/Cameras/default/rotated/<object>"].set_property(
            "position", [float(eye[0]), float(eye[2]), float(-eye[1])]
        )
        return framing

    def _floor(self, framing: Framing) -> None:
        """A 0.1 m grid: the plane of motion of a planar task, else the floor z = 0."""
        centre, extent = framing.centre, framing.extent
        height = self.space.origin[2] if self.space.planar else 0.0
        half = 0.1 * np.ceil(0.6 * extent / 0.1)
        ticks = np.arange(-half, half + 1e-9, 0.1)
        x0, y0 = np.round(centre[:2], 1)
        segments = []
        for u in ticks:
            segments += [[x0 + u, y0 - half, height], [x0 + u, y0 + half, height]]
            segments += [[x0 - half, y0 + u, height], [x0 + half, y0 + u, height]]
        self.vis["floor"].set_object(
            mg.LineSegments(
                mg.PointsGeometry(np.array(segments).T), mg.LineBasicMaterial(color=0xB0B0B0)
            )
        )
        self.vis["/Grid"].set_property("visible", False)

    # ------------------------------------------------------------------ trials

    def show_configuration(self, q: np.ndarray, force: np.ndarray | None = None) -> None:
        """Place the arm at ``q`` and the force arrow at the end effector (as last animated)."""
        for name, T in self.geometry.placements(q):
            self.vis["arm/visuals"][name].set_transform(T)
        tip = self.arm.frame_placement(q).translation
        for node, T in self._arrow(tip, force).items():
            self.vis[node].set_transform(T)

    def add_trial(self, index: int, rollout: Rollout, total: int) -> None:
        """Draw trial ``index`` (0-based) of ``total``, node ``trials/trial N``: path, reference."""
        node = f"trials/{trial_name(index)}"
        self._line(f"{node}/path", rollout.x, viridis(index / max(total - 1, 1)), 3.0)
        self._line(f"{node}/reference", rollout.x_r, 0x999999, 1.0)

    def animate(self, rollout: Rollout, scaled_on: Sequence[Rollout] = ()) -> Animation:
        """Record an animation of one trial (arm motion and force arrow) and play it once.

        Args:
            rollout: The trial.
            scaled_on: Trials whose typical force sets the arrow's scale (default ``rollout``).
        """
        extent = self.framing.extent
        self._arrow_scale = ForceArrowScale.of_run(scaled_on or [rollout], extent)
        animation = Animation(default_framerate=FRAME_RATE)
        times = np.arange(0.0, rollout.t[-1] + 1e-9, 1.0 / FRAME_RATE)
        rows = np.searchsorted(rollout.t, times).clip(0, len(rollout.t) - 1)
        moving = rollout.q.shape[1] == self.arm.model.nq
        for frame, k in enumerate(rows):
            with animation.at_frame(self.vis, frame) as f:
                if moving:
                    for name, T in self.geometry.placements(rollout.q[k]):
                        _key(f["arm/visuals"][name], T, rotates=True, scales=False)
                for node, T in self._arrow(self.world(rollout.x[k]), rollout.f_ext[k]).items():
                    _key(f[node], T, rotates=node == "force", scales=True)
        self.vis.set_animation(animation, play=True, repetitions=1)
        return animation

    def _arrow(self, tip: np.ndarray, force: np.ndarray | None) -> dict[str, np.ndarray]:
        """Transforms (with scale) of the arrow's nodes for ``force`` at the end effector ``tip``.

        The node ``force`` sits at the tip with its y axis along the force; its
        unit-sized ``shaft`` and ``head`` are scaled to the arrow's length.
        """
        f = self.space.vector(np.zeros(3) if force is None else force)
        norm = float(np.linalg.norm(f))
        length = self._arrow_scale.length(norm)
        T = mtf.translation_matrix(tip)
        if length == 0.0:
            T[:3, :3] *= HIDDEN
            return {"force": T, "force/shaft": np.eye(4), "force/head": np.eye(4)}
        T[:3, :3] = pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), f / norm).matrix()
        extent = self.framing.extent
        head = min(HEAD_LENGTH * extent, 0.5 * length)
        shaft = length - head
        radius, head_radius = SHAFT_RADIUS * extent, HEAD_RADIUS * extent
        return {
            "force": T,
            "force/shaft": _placed([0.0, 0.5 * shaft, 0.0], [radius, shaft, radius]),
            "force/head": _placed([0.0, shaft + 0.5 * head, 0.0], [head_radius, head, head_radius]),
        }


def replay(
    setup: Setup, vis: meshcat.Visualizer, rollouts: Sequence[Rollout], animated: int
) -> RunScene:
    """A saved run's scene: every trial drawn, framed on the feasible ones, one animated.

    Args:
        setup: The run's built scenario.
        vis: A Meshcat visualiser (see :func:`meshcat_server`).
        rollouts: The run's trials, in order.
        animated: The trial to animate, 0-based (see :func:`~ilc_pin.app.scene_layout.pick_trial`).

    Returns:
        The scene.
    """
    shown = shown_trials(rollouts, animated)
    scene = RunScene(setup, vis, framed_on=shown)
    for i, rollout in enumerate(rollouts):
        scene.add_trial(i, rollout, len(rollouts))
    scene.animate(rollouts[animated], scaled_on=shown)
    return scene


def _placed(position: Sequence[float], scale: Sequence[float]) -> np.ndarray:
    """Translation by ``position`` of a node scaled by ``scale`` along its axes."""
    return mtf.translation_matrix(position) @ np.diag([*scale, 1.0])


def _key(node: AnimationFrameVisualizer, T: np.ndarray, rotates: bool, scales: bool) -> None:
    """Key a node's transform ``T`` in an animation frame: its position, and as asked.

    Meshcat's own ``set_transform`` keys position and rotation and no scale;
    the rotation is taken from ``T`` without its scale (:func:`quaternion`).
    """
    factors = np.linalg.norm(T[:3, :3], axis=0)
    node.set_property("position", "vector3", T[:3, 3].tolist())
    if rotates:
        node.set_property("quaternion", "quaternion", quaternion(T[:3, :3] / factors))
    if scales:
        node.set_property("scale", "vector3", factors.tolist())


def quaternion(rotation: np.ndarray) -> list[float]:
    """A rotation matrix's unit quaternion ``[x, y, z, w]``, ``w ≥ 0``, as Meshcat keys it.

    Meshcat finds it as the eigenvector of a 4 × 4 matrix (an eigensolver per
    key, a tenth of the Panda's page); Pinocchio's closed form gives the
    same quaternion to rounding, for the rotation matrices it is given here.
    """
    q = pin.Quaternion(rotation).coeffs()
    return (q if q[3] >= 0.0 else -q).tolist()


def write_html(
    setup: Setup, rollouts: Sequence[Rollout], path: str | Path, trial: int | None = None
) -> Path:
    """Write a self-contained HTML replay of a run (no server needed to open it).

    Args:
        setup: The run's built scenario.
        rollouts: Its trials, in order.
        path: HTML file to write.
        trial: Trial to animate, 0-based; default the best feasible one (else the last).

    Returns:
        The file written.
    """
    if not rollouts:
        raise ViewerError("no trials to show")
    chosen = pick_trial(setup, rollouts, trial)
    recorder = SceneRecorder()
    replay(setup, meshcat.Visualizer(window=recorder), rollouts, chosen)  # no server
    caption = html.escape(legend(setup, rollouts, chosen))
    overlay = f'<div id="ilc-pin-legend" style="{LEGEND_STYLE}">{caption}</div>\n'
    with atomic_path(path) as tmp, open(tmp, "wb") as file:
        file.writelines(recorder.page(before_end=overlay))  # never the whole page at once
    return Path(path)


def legend(setup: Setup, rollouts: Sequence[Rollout], animated: int) -> str:
    """One line: the trial animated, how trials are told apart, and how to show or hide them."""
    best = " (the best)" if animated == pick_trial(setup, rollouts, None) else ""
    notes = [f"{setup.scenario.name}: {trial_name(animated)}{best} animated", "red arrow: force"]
    if len(rollouts) > 1:
        notes.append(f"paths: {trial_name(0)} dark → {trial_name(len(rollouts) - 1)} yellow")
    failed = [trial_name(i) for i, r in enumerate(rollouts) if r.failed]
    if failed:
        notes.append(f"not feasible: {', '.join(failed)}")
    notes.append("Open Controls › Scene › trials toggles each")
    return " · ".join(notes)
