"""Where a run's scene sits, where it is seen from, and how long its force arrow is.

Shared by the Meshcat scene (:mod:`ilc_pin.app.viewer`) and the GIF/MP4
export (:mod:`ilc_pin.app.animation_export`), so that both frame a run the
same way; neither meshcat nor matplotlib is imported here.

* Task coordinates are relative to the end effector at ``q0``; a planar
  (``xy``) task lies in the horizontal plane at the end-effector height.
* The camera frames the arm at ``q0``, the task, the environment, and the
  feasible trials (status ``ok``: their paths and the arm along them). A
  failed trial that went far off does not widen the view; with no feasible
  trial, the animated one is framed instead.
* A planar task is seen straight down the plane's normal; a 3-D task from
  the front-side (a wall from its free side), obliquely.
* The force arrow is ``ARROW_TYPICAL`` of the scene long for a typical force
  of the run, at least ``ARROW_SHORTEST`` for any nonzero force, and hidden
  when the force is zero.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..environments.shapes import Plane
from ..errors import ViewerError
from ..experiment.setup import Setup
from ..learning.outcome import best_index
from ..model.arm import Arm
from ..sim.rollout import Rollout

FIELD_OF_VIEW = np.radians(75.0)  # Meshcat's vertical field of view
ASPECT = 4.0 / 3.0  # width / height the framing plans for (a browser window is wider)
MARGIN = 1.3  # framed region / the region the points span
SMALLEST_EXTENT = 0.2  # [m] framed even around a single point
ARROW_TYPICAL = 0.15  # arrow length for the run's typical force, as a fraction of the scene
ARROW_SHORTEST = 0.04  # for any nonzero force
ARROW_LONGEST = 0.35  # for the largest
POSES_PER_TRIAL = 25  # arm configurations of each feasible trial that the camera frames


def trial_name(index: int) -> str:
    """The name a person sees for the trial at 0-based ``index``: ``"trial 1"`` first."""
    return f"trial {index + 1}"


def pick_trial(setup: Setup, rollouts: Sequence[Rollout], trial: int | None) -> int:
    """The 0-based index of the trial to animate: ``trial``, else the lowest-V feasible one.

    Args:
        setup: The run's built scenario.
        rollouts: Its trials, in order.
        trial: A 0-based index, or None for the best feasible trial (else the last).

    Raises:
        ViewerError: ``trial`` is not one of the run's trials.
    """
    if trial is not None:
        if not 0 <= trial < len(rollouts):
            raise ViewerError(f"no trial {trial + 1}: the run has trials 1 to {len(rollouts)}")
        return trial
    best = best_index([r.cost(setup.cost).total if not r.failed else np.inf for r in rollouts])
    return len(rollouts) - 1 if best is None else best


def shown_trials(rollouts: Sequence[Rollout], animated: int) -> list[Rollout]:
    """The trials framed and the arrow scaled on: the feasible ones, else the animated one."""
    feasible = [r for r in rollouts if not r.failed]
    return feasible or [rollouts[animated]]


class TaskSpace:
    """Task coordinates placed in the world: ``x = 0`` is the end effector at ``q0``.

    Args:
        setup: The run's built scenario.

    Attributes:
        origin: World position of ``x = 0``, (3,).
        dim: Task coordinates that are positions (2 or 3).
        planar: True for a planar task, seen straight down onto its plane.
    """

    def __init__(self, setup: Setup):
        self.origin = np.array(setup.arm.frame_placement(setup.q0).translation)
        self.dim = min(setup.arm.task_dim, 3)
        self.planar = self.dim == 2

    def world(self, x: np.ndarray) -> np.ndarray:
        """World points of task positions ``x`` (..., m) → (..., 3)."""
        x = np.asarray(x, dtype=float)
        out = np.broadcast_to(self.origin, (*x.shape[:-1], 3)).copy()
        out[..., : self.dim] += x[..., : self.dim]
        return out

    def vector(self, f: np.ndarray) -> np.ndarray:
        """A task-space vector (a force) as a world vector, (m,) → (3,)."""
        out = np.zeros(3)
        out[: self.dim] = np.asarray(f, dtype=float)[: self.dim]
        return out


def joint_positions(arm: Arm, q: np.ndarray) -> np.ndarray:
    """World positions of the chain's joints, base first, and of the end effector, (n + 1, 3)."""
    data = arm.model.createData()
    pin.forwardKinematics(arm.model, data, q)
    pin.updateFramePlacements(arm.model, data)
    joints = [data.oMi[j].translation for j in range(1, arm.model.njoints)]
    return np.array([*joints, data.oMf[arm.ee_frame_id].translation])


@dataclass(frozen=True)
class Framing:
    """What the camera looks at and from where, in world coordinates.

    Attributes:
        centre: The point looked at (on the task plane of a planar task), (3,).
        extent: The largest side of the framed region [m].
        eye: Camera position relative to ``centre``, (3,).
        low, high: Corners of the framed region, (3,) each.
    """

    centre: np.ndarray
    extent: float
    eye: np.ndarray
    low: np.ndarray
    high: np.ndarray

    @property
    def view_direction(self) -> np.ndarray:
        """Unit vector from the camera towards ``centre``."""
        return -self.eye / float(np.linalg.norm(self.eye))


def frame_scene(setup: Setup, rollouts: Sequence[Rollout] = ()) -> Framing:
    """Frame the arm at ``q0``, the task, the environment and ``rollouts`` (see the module doc).

    Args:
        setup: The run's built scenario.
        rollouts: The trials to frame (:func:`shown_trials`); none before a run's first trial.
    """
    space = TaskSpace(setup)
    task = setup.task.sample(np.linspace(0.0, setup.task.duration, 50))
    points = [space.world(task), joint_positions(setup.arm, setup.q0)]
    for shape in setup.environment.shapes():
        points += [space.world(np.asarray(corner)[None]) for corner in shape.bounds()]
    for rollout in rollouts:
        points.append(space.world(rollout.x))
        if rollout.q.shape[1] == setup.arm.model.nq:
            rows = np.linspace(0, len(rollout.q) - 1, POSES_PER_TRIAL).astype(int)
            points += [joint_positions(setup.arm, rollout.q[k]) for k in rows]
    cloud = np.vstack(points)
    low, high = cloud.min(0), cloud.max(0)
    centre = 0.5 * (low + high)
    half = np.maximum(0.5 * (high - low), 0.5 * SMALLEST_EXTENT) * MARGIN
    if space.planar:
        centre[2] = space.origin[2]  # look at the plane itself
        distance = max(half[1], half[0] / ASPECT) / np.tan(0.5 * FIELD_OF_VIEW)
        # down the normal; the hair of −y puts +y at the top of the screen
        eye = distance * np.array([0.0, -1e-4, 1.0])
    else:
        distance = float(np.linalg.norm(half)) / np.sin(0.5 * FIELD_OF_VIEW)
        direction = _oblique_direction(setup)
        eye = distance * direction / np.linalg.norm(direction)
    return Framing(centre, float(2 * half.max()), eye, centre - half, centre + half)


def _oblique_direction(setup: Setup) -> np.ndarray:
    """From the front-side and above; a wall from its free side, a little askew."""
    planes = [s for s in setup.environment.shapes() if isinstance(s, Plane)]
    if planes and len(planes[0].normal) == 3:
        normal = np.asarray(planes[0].normal, dtype=float)
        side = np.cross([0.0, 0.0, 1.0], normal)
        return normal + 0.7 * side + np.array([0.0, 0.0, 1.0])
    return np.array([1.0, -0.8, 1.0])


@dataclass(frozen=True)
class ForceArrowScale:
    """Length of the force arrow [m] for a force magnitude [N].

    Attributes:
        typical: The run's typical force [N]: the median of the nonzero
            magnitudes of its shown trials (0 if they touch nothing).
        extent: The framed scene's size [m] (:attr:`Framing.extent`).
    """

    typical: float
    extent: float

    @classmethod
    def of_run(cls, rollouts: Sequence[Rollout], extent: float) -> ForceArrowScale:
        """The scale for the forces of ``rollouts`` in a scene ``extent`` wide."""
        norms = np.concatenate([np.linalg.norm(r.f_ext, axis=1) for r in rollouts])
        nonzero = norms[norms > 0]
        typical = float(np.median(nonzero)) if len(nonzero) else 0.0
        return cls(typical, extent)

    def length(self, force: float) -> float:
        """Arrow length for a force of magnitude ``force``; 0 (hidden) when it is zero."""
        if self.typical <= 0 or force <= 1e-9 * self.typical:
            return 0.0
        fraction = np.clip(ARROW_TYPICAL * force / self.typical, ARROW_SHORTEST, ARROW_LONGEST)
        return float(fraction * self.extent)
