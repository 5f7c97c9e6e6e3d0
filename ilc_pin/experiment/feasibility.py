"""References the arm cannot follow, found before a trial is spent on them.

A reference ``x_r(t; θ)`` that leaves the arm's workspace makes a trial fail
or degrade: the arm stretches into a singularity and the adaptation
diverges. The paper's θ₀ = [5, 3] puts the 0.9 m arm's reference 2.5 m out.
The learner can tell this without a trial. The target impedance's path in
free space (eq. 6 with f = 0, a batch of the compiled predictions) is where
the controller will try to take the end effector. :class:`ReachCheck`
follows that path by inverse kinematics from ``q0``, inside the joint
limits less :data:`LIMIT_MARGIN` of each range (a path that needs a joint
at its limit fails its trial there, or grazes it). The path is refused
when it cannot be followed: a residual above
:data:`RESIDUAL` × the arm's reach, or a manipulability below
:data:`SINGULAR_MARGIN` × the arm's singular threshold. The learner is
then told that θ failed, and it backs off with no trial run (see
:func:`ilc_pin.learning.loop.learn`).

For the ``"pose"`` task the position and the orientation are judged apart:
a point the arm reaches but cannot turn to is refused for its orientation
(missed by more than :data:`RESIDUAL` rad), never blamed on the reach, and
so is a point that turns the end effector to within
:data:`~ilc_pin.model.task.TURN_MARGIN` of the half turn from the
orientation chart's centre, where the coordinates jump.

The environment is left out: a field or a wall moves the path (by 1–10 cm
in the paper's cases), not the workspace it must stay in.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..control.stability import impedance_problem
from ..environments.free import NoEnvironment
from ..learning.prediction import ideal_batch
from ..model.posture import reach, singular_manipulability
from ..model.task import TURN_MARGIN
from ..sim.checks import limit_span
from .setup import Setup

PATH_PERIOD = 0.05
"""Spacing of the points of the path the inverse kinematics follows [s]."""
RESIDUAL = 1e-3
"""A path point the inverse kinematics misses by more than this × the reach is unreachable (and,
for the pose task, one whose orientation it misses by more than this [rad])."""
SINGULAR_MARGIN = 10.0
"""A path point needs this × the arm's singular manipulability (:mod:`ilc_pin.model.posture`)."""
ITERATIONS = 50
"""Damped least-squares iterations per path point, at most (a few from the previous point)."""
LIMIT_MARGIN = 0.02
"""The fraction of each joint's range (of at most 2π) the followed path keeps from its limits.

Where ``q0`` itself is closer to a limit, the band reaches out to it.
"""
DAMPING = 1e-6
"""Damping of the least-squares steps, times the reach squared."""


class ReachCheck:
    """Whether the arm can follow the free-space path of the target impedance at θ.

    Args:
        setup: The built scenario: its arm, ``q0``, target impedance, reference and task.

    Calling it with θ returns ``""`` for a path the arm can follow, else why not.
    """

    def __init__(self, setup: Setup):
        self.setup = setup
        self.arm = setup.arm
        self.origin = setup.origin
        self.reach = reach(self.arm)
        self.tolerance = RESIDUAL * self.reach
        self.singular = SINGULAR_MARGIN * singular_manipulability(self.arm)
        lower, upper = self.arm.lower_limit, self.arm.upper_limit
        margin = LIMIT_MARGIN * limit_span(lower, upper)
        self.lower = np.minimum(lower + margin, setup.q0)
        self.upper = np.maximum(upper - margin, setup.q0)
        self.steps = max(1, int(round(setup.task.duration / PATH_PERIOD)))
        self.period = setup.task.duration / self.steps
        self.substeps = max(1, int(np.ceil(self.period * setup.gains.rate)))
        self._verdicts: dict[bytes, str] = {}

    def __call__(self, theta: np.ndarray) -> str:
        """``""`` if the arm can follow the path of θ, else the first point it cannot, and why.

        Verdicts are kept: a learner that runs a θ again (the trust region's
        refresh) is answered at once.
        """
        key = np.asarray(theta, dtype=float).tobytes()
        if key not in self._verdicts:
            self._verdicts[key] = self._verdict(theta)
        return self._verdicts[key]

    def _verdict(self, z: np.ndarray) -> str:
        s = self.setup
        theta, impedance = s.trial_of(z)  # with a learned impedance, the candidate's
        thetas = np.asarray(theta, dtype=float)[None, :]
        x, _, kept = ideal_batch(
            impedance,
            NoEnvironment(self.arm.task_dim),
            lambda t: s.reference.sample(t, thetas),
            self.steps,
            self.period,
            self.substeps,
            1e3 * max(self.reach, 1.0),
        )
        if not kept[0]:
            return "its free-space path diverges"
        q = np.array(s.q0, dtype=float)
        for k, target in enumerate(x[:, 0] + self.origin):
            t = k * self.period
            turn = float(np.linalg.norm(target[3:]))
            if turn > np.pi - TURN_MARGIN:
                return (
                    f"its free-space path turns the end effector {np.degrees(turn):.0f}° from "
                    f"its orientation chart's centre at t = {t:.2f} s, near the half turn where "
                    "the orientation coordinates jump"
                )
            q, error, manipulability = self._follow(q, target)
            miss, turn_miss = _norm(error[:3]), _norm(error[3:])
            if miss > self.tolerance:
                return (
                    f"its free-space path leaves the arm's reach at t = {t:.2f} s (missed by "
                    f"{miss:.3g} m; reach {self.reach:.3g} m, {100 * LIMIT_MARGIN:g} % of each "
                    "range inside the joint limits)"
                )
            if turn_miss > RESIDUAL:
                return (
                    f"its free-space path asks for an orientation the arm cannot take at "
                    f"t = {t:.2f} s (missed by {np.degrees(turn_miss):.3g}°, inside the joint "
                    "limits, with the position reached)"
                )
            if manipulability < self.singular:
                return (
                    f"its free-space path comes near a singularity at t = {t:.2f} s "
                    f"(manipulability {manipulability:.2e} < {self.singular:.2e})"
                )
        return ""

    def _follow(self, q: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Damped least squares from ``q`` to ``target`` within the joint limits' margin.

        Returns:
            The configuration, what it leaves of the target (m,), and its manipulability.
        """
        arm = self.arm
        damping = DAMPING * self.reach**2
        x, J = arm.task_position_and_jacobian(q)
        eye = damping * np.eye(len(x))
        for _ in range(ITERATIONS):
            error = target - x
            if math.sqrt(error @ error) <= 0.01 * self.tolerance:
                break
            step = J.T @ np.linalg.solve(J @ J.T + eye, error)
            q = np.clip(q + step, self.lower, self.upper)
            x, J = arm.task_position_and_jacobian(q)
        return q, target - x, math.sqrt(max(_determinant(J @ J.T), 0.0))


def _norm(v: np.ndarray) -> float:
    """The Euclidean norm of a short vector (0 for an empty one)."""
    return math.sqrt(float(v @ v))


def _determinant(A: np.ndarray) -> float:
    """``det A``, in closed form for the 1 × 1 to 3 × 3 Gram matrices of position tasks."""
    if A.shape == (1, 1):
        return float(A[0, 0])
    if A.shape == (2, 2):
        return float(A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0])
    if A.shape == (3, 3):
        return float(
            A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0])
        )
    return float(np.linalg.det(A))


def trial_screen(setup: Setup, plant: str) -> Callable[[np.ndarray], str] | None:
    """What the learner checks before each trial, or None: ``z ↦ ""`` or why it is not run.

    On the arm plant: the :class:`ReachCheck`. With a learned impedance, first
    whether its impedance can be run at all
    (:meth:`~ilc_pin.experiment.impedance_search.ImpedanceSearch.problem`),
    then whether the controller can realise it at its rate
    (:func:`~ilc_pin.control.stability.impedance_problem`; on the arm plant
    with the arm's inertia at ``q0``; the ideal plant stands for the arm, so
    it is checked at the same rate).
    """
    reach = ReachCheck(setup) if plant == "arm" else None
    search = setup.search
    if search is None:
        return reach
    controller = setup.controller() if plant == "arm" else None

    def screen(z: np.ndarray) -> str:
        eta = search.split(z)[1]
        problem = search.problem(eta)
        if not problem:
            impedance = search.impedance(eta)
            if controller is None:
                problem = impedance_problem(impedance, setup.gains)
            else:
                problem = impedance_problem(impedance, controller, setup.arm, setup.q0)
        if problem or reach is None:
            return problem
        return reach(z)

    return screen
