"""Meshcat scenes of learning runs: live in the browser, or one self-contained HTML file.

A :class:`RunScene` draws, for one scenario,

* the arm with its URDF visuals (meshes resolved against the arm's package
  folders), or a skeleton of cylinders and spheres when the URDF has none or
  a mesh cannot be loaded;
* the environment, from its shapes: a field's boundary (circle or sphere)
  with a few force arrows, a wall as a translucent plane, a soft body as a
  translucent box;
* the task trajectory (black), and each trial's end-effector path coloured by
  trial number (viridis, the paper's Fig. 2 in 3D) with its reference (grey);
* an animation of one trial: the arm moving and the interaction-force arrow
  at the end effector.

Task coordinates are relative to the end effector at ``q0``; a planar (xy)
task lies in the horizontal plane at the end-effector height, so the floor
grid is the plane of motion, and the camera starts above it, looking down on
the whole workspace. The scene is shifted so that the workspace centre is the
viewer's origin, which the camera orbits.

This module imports meshcat (the ``viewer`` extra); the rest of the
library never imports it.
"""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..atomic import write_text
from ..environments.base import Environment
from ..environments.shapes import Ball, Box, Plane
from ..errors import ViewerError
from ..experiment.setup import Setup
from ..learning.outcome import best_index
from ..model.arm import Arm
from ..sim.rollout import Rollout

try:
    import coal
    import meshcat
    import meshcat.geometry as mg
    import meshcat.transformations as mtf
    from meshcat.animation import Animation
    from pinocchio.visualize import MeshcatVisualizer
except ImportError as e:  # pragma: no cover - the viewer extra is not installed
    raise ViewerError(
        f"the viewer needs meshcat and coal ({e}): pip install 'ilc-pin[viewer]'"
    ) from e

FRAME_RATE = 30  # animation frames per second of trial time
FORCE_ARROW_LENGTH = 0.15  # [m] drawn for the largest force of the animated trial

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
    """A Meshcat visualiser with its own server subprocess, stopped on exit."""
    with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL
        vis = meshcat.Visualizer()
    try:
        yield vis
    finally:
        process = vis.window.server_proc
        if process is not None:
            process.kill()
            process.wait()


class ArmGeometry:
    """The arm's visual geometry and how chain configurations place it.

    Geometry hangs on the full URDF model (locked joints at their locked
    values), so grippers and other off-chain links are drawn too. Without
    usable visuals it falls back to a skeleton on the chain itself.

    Attributes:
        model: Model the geometry is attached to.
        visual: Its visual geometry.
        skeleton: True if the URDF visuals were not usable.
    """

    def __init__(self, arm: Arm):
        self.arm = arm
        self.skeleton = False
        loaded = self._urdf_visuals(arm)
        if loaded is None:
            self.skeleton = True
            self.model, self.visual = arm.model, _skeleton(arm)
        else:
            self.model, self.visual = loaded
        self.data = self.model.createData()
        self.visual_data = pin.GeometryData(self.visual)
        self._q = pin.neutral(self.model)
        self._chain_index = []  # (index in arm q, index in model q)
        for jid in range(1, arm.model.njoints):
            target = self.model.getJointId(arm.model.names[jid])
            self._chain_index.append((arm.model.joints[jid].idx_q, self.model.joints[target].idx_q))
        for name, value in arm.locked_joints.items():
            if np.isfinite(value) and self.model.existJointName(name):
                self._q[self.model.joints[self.model.getJointId(name)].idx_q] = value

    @staticmethod
    def _urdf_visuals(arm: Arm) -> tuple[pin.Model, pin.GeometryModel] | None:
        if arm.urdf_text is None:
            return None
        text = arm.urdf_text
        full = pin.buildModelFromXML(text)
        dirs = [str(p) for p in arm.package_dirs]
        try:
            visual = pin.buildGeomFromUrdfString(full, text, pin.GeometryType.VISUAL, None, dirs)
        except (RuntimeError, ValueError) as e:
            warnings.warn(
                f"{arm.source}: visual geometry not loaded ({e}); drawing a skeleton instead. "
                "Pass package_dirs to Arm.from_urdf if meshes use package:// URIs.",
                stacklevel=3,
            )
            return None
        if visual.ngeoms == 0:
            return None
        return full, visual

    def placements(self, q: np.ndarray) -> list[tuple[str, np.ndarray]]:
        """(name, 4×4 transform with mesh scale) of every visual at chain configuration ``q``."""
        full = self._q.copy()
        for i_arm, i_model in self._chain_index:
            full[i_model] = q[i_arm]
        pin.forwardKinematics(self.model, self.data, full)
        pin.updateGeometryPlacements(self.model, self.data, self.visual, self.visual_data)
        out = []
        for k, obj in enumerate(self.visual.geometryObjects):
            T = self.visual_data.oMg[k].homogeneous.copy()
            T[:3, :3] = T[:3, :3] @ np.diag(obj.meshScale)  # as Pinocchio's viewer scales meshes
            out.append((obj.name, T))
        return out


def _skeleton(arm: Arm) -> pin.GeometryModel:
    """Cylinders from each joint to the next (and to the end effector), spheres at joints."""
    model, data = arm.model, arm.model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    pin.updateFramePlacements(model, data)
    geometry = pin.GeometryModel()
    tip = arm.ee_frame_id
    children = {model.parents[j]: j for j in range(1, model.njoints)}
    for jid in range(1, model.njoints):
        start = data.oMi[jid]
        end = data.oMi[children[jid]] if jid in children else data.oMf[tip]
        offset = start.actInv(end).translation  # next joint in this joint's frame
        length = float(np.linalg.norm(offset))
        joint_ball = pin.GeometryObject(f"joint{jid}", jid, pin.SE3.Identity(), coal.Sphere(0.03))
        joint_ball.meshColor = np.array([0.3, 0.3, 0.3, 1.0])
        geometry.addGeometryObject(joint_ball)
        if length < 1e-6:
            continue
        axis = offset / length
        rotation = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis).matrix()
        placement = pin.SE3(rotation, 0.5 * offset)
        link = pin.GeometryObject(f"link{jid}", jid, placement, coal.Cylinder(0.02, length))
        link.meshColor = np.array([0.2, 0.4, 0.8, 1.0])
        geometry.addGeometryObject(link)
    return geometry


class RunScene:
    """A scenario's scene in a Meshcat visualiser.

    Args:
        setup: The built scenario.
        vis: A Meshcat visualiser (see :func:`meshcat_server`).
    """

    def __init__(self, setup: Setup, vis: meshcat.Visualizer):
        self.setup = setup
        self.vis = vis
        self.arm = setup.arm
        self.geometry = ArmGeometry(self.arm)
        placement = self.arm.frame_placement(setup.q0)
        self.origin = np.array(placement.translation)  # world position of task x = 0
        self.dim = min(self.arm.task_dim, 3)
        self._force_scale: float | None = None
        self._draw_arm()
        self._draw_environment(setup.environment)
        task = setup.task.sample(np.linspace(0.0, setup.task.duration, 200))
        self._line("task", task, 0x000000)
        self._place_camera()
        vis["/Axes"].set_property("visible", False)  # it would mark the shifted origin
        vis["/Background"].set_property("top_color", [1.0, 1.0, 1.0])
        vis["/Background"].set_property("bottom_color", [0.82, 0.85, 0.9])
        self.show_configuration(setup.q0)

    # ------------------------------------------------------------------ geometry

    def world(self, x: np.ndarray) -> np.ndarray:
        """World points of task positions ``x`` (..., m) → (..., 3)."""
        x = np.asarray(x, dtype=float)
        out = np.broadcast_to(self.origin, (*x.shape[:-1], 3)).copy()
        out[..., : self.dim] += x[..., : self.dim]
        return out

    def _draw_arm(self) -> None:
        loader = MeshcatVisualizer(self.geometry.model, None, self.geometry.visual)
        loader.initViewer(viewer=self.vis)
        loader.loadViewerModel(rootNodeName="arm")  # nodes arm/visuals/<name>
        arrow = mg.Cylinder(1.0, 0.006)
        self.vis["force"].set_object(arrow, mg.MeshLambertMaterial(color=0xD62728))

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
                normal = np.zeros(3)
                normal[: len(shape.normal)] = shape.normal
                T = np.eye(4)
                T[:3, :3] = pin.Quaternion.FromTwoVectors(
                    np.array([0.0, 0.0, 1.0]), normal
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

    def _place_camera(self) -> None:
        """Look at the workspace: from above for a planar task, from the front-side otherwise."""
        q = self.setup.q0
        task = self.setup.task.sample(np.linspace(0.0, self.setup.task.duration, 50))
        points = [self.world(task), self.world(np.zeros(self.arm.task_dim))[None]]
        points.append(np.array([T[:3, 3] for _, T in self.geometry.placements(q)]))
        env = self.setup.environment
        points += [
            self.world(np.asarray(b)[None]) for shape in env.shapes() for b in shape.bounds()
        ]
        cloud = np.vstack(points)
        centre = 0.5 * (cloud.min(0) + cloud.max(0))
        extent = float(np.max(cloud.max(0) - cloud.min(0))) + 0.2
        distance = 1.1 * extent
        planes = [shape for shape in env.shapes() if isinstance(shape, Plane)]
        if self.arm.task == "xy":
            offset = np.array([0.0, -0.35, 1.0])  # above, tilted towards −y
        elif planes and len(planes[0].normal) == 3:
            normal = planes[0].normal
            side = np.cross([0.0, 0.0, 1.0], normal)  # from the free side, a little askew
            offset = normal + 0.7 * side + np.array([0.0, 0.0, 1.0])
        else:
            offset = np.array([1.0, -0.8, 1.0])
        offset = distance * offset / np.linalg.norm(offset)
        # The orbit controls turn about the viewer's origin (moving the camera node
        # breaks them), so the scene is shifted to put the workspace centre there.
        self.vis.set_transform(mtf.translation_matrix(-centre))
        self._floor(centre, extent)
        # the camera node sits in a y-up frame: world (x, y, z) is (x, z, −y) there
        self.vis["/Cameras/default/rotated/<object>"].set_property(
            "position", [float(offset[0]), float(offset[2]), float(-offset[1])]
        )

    def _floor(self, centre: np.ndarray, extent: float) -> None:
        """A 0.1 m grid: the plane of motion of a planar task, else the floor z = 0."""
        height = self.origin[2] if self.arm.task == "xy" else 0.0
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
        """Place the arm at ``q`` and the force arrow at the end effector."""
        for name, T in self.geometry.placements(q):
            self.vis["arm/visuals"][name].set_transform(T)
        self.vis["force"].set_transform(self._arrow(q, force))

    def add_trial(self, index: int, rollout: Rollout, total: int) -> None:
        """Draw trial ``index`` of ``total``: its end-effector path and reference."""
        rgb = viridis(index / max(total - 1, 1))
        self._line(f"trials/{index:03d}/path", rollout.x, rgb, 3.0)
        self._line(f"trials/{index:03d}/reference", rollout.x_r, 0x999999, 1.0)

    def animate(self, rollout: Rollout) -> Animation:
        """Record an animation of one trial (arm motion and force arrow) and play it once."""
        peak = float(np.max(np.linalg.norm(rollout.f_ext, axis=1), initial=0.0))
        self._force_scale = FORCE_ARROW_LENGTH / peak if peak > 0 else 0.0
        animation = Animation(default_framerate=FRAME_RATE)
        times = np.arange(0.0, rollout.t[-1] + 1e-9, 1.0 / FRAME_RATE)
        rows = np.searchsorted(rollout.t, times).clip(0, len(rollout.t) - 1)
        moving = rollout.q.shape[1] == self.arm.model.nq
        for frame, k in enumerate(rows):
            q = rollout.q[k] if moving else self.setup.q0
            with animation.at_frame(self.vis, frame) as f:
                if moving:
                    for name, T in self.geometry.placements(q):
                        f["arm/visuals"][name].set_transform(T)
                f["force"].set_transform(self._arrow(q, rollout.f_ext[k], rollout.x[k]))
        self.vis.set_animation(animation, play=True, repetitions=1)
        return animation

    def _arrow(
        self, q: np.ndarray, force: np.ndarray | None, x: np.ndarray | None = None
    ) -> np.ndarray:
        """Transform of the force arrow (a unit cylinder along y) at the end effector."""
        tip = self.arm.frame_placement(q).translation if x is None else self.world(x)
        f = np.zeros(3)
        if force is not None:
            f[: self.dim] = np.asarray(force)[: self.dim]
        norm = float(np.linalg.norm(f))
        scale = self._force_scale or 0.0
        length = norm * scale
        if length < 1e-5:
            return mtf.translation_matrix(tip) @ np.diag([1.0, 1e-6, 1.0, 1.0])
        direction = f / norm
        T = np.eye(4)
        T[:3, :3] = pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), direction).matrix()
        T[:3, 3] = tip + 0.5 * length * direction
        return T @ np.diag([1.0, length, 1.0, 1.0])


def write_html(
    setup: Setup, rollouts: Sequence[Rollout], path: str | Path, trial: int | None = None
) -> Path:
    """Write a self-contained HTML replay of a run (no server needed to open it).

    Args:
        setup: The run's built scenario.
        rollouts: Its trials, in order.
        path: HTML file to write.
        trial: Trial to animate; default the best feasible one (else the last).
    """
    if not rollouts:
        raise ViewerError("no trials to show")
    chosen = pick_trial(setup, rollouts, trial)
    path = Path(path)
    with meshcat_server() as vis:
        scene = RunScene(setup, vis)
        for i, rollout in enumerate(rollouts):
            scene.add_trial(i, rollout, len(rollouts))
        scene.animate(rollouts[chosen])
        html = vis.static_html()
    return write_text(path, html)


def pick_trial(setup: Setup, rollouts: Sequence[Rollout], trial: int | None) -> int:
    """The trial to animate: ``trial`` if given, else the lowest-V feasible one."""
    if trial is not None:
        if not 0 <= trial < len(rollouts):
            raise ViewerError(f"no trial {trial + 1}: the run has trials 1 to {len(rollouts)}")
        return trial
    best = best_index([r.cost(setup.cost).total if not r.failed else np.inf for r in rollouts])
    return len(rollouts) - 1 if best is None else best
