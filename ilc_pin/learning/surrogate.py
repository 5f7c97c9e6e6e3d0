"""A model of the environment learned from the trials.

The learner knows the target impedance (eq. 6) but not the environment. Yet
every trial samples the environment along its path: the position and the
measured force at each tick. :class:`LearnedEnvironment` regresses the
force on those samples, and :func:`~ilc_pin.learning.prediction.predicted_costs`
integrates eq. (6) with it for a batch of θ, in compiled code. That predicts
how a new reference would fare, including the nonlinearity that a
quadratic fit of V over a handful of trials cannot capture (a field entered
or left, a wall touched).

The regression is local linear in the position: at a query point ``x``, an
affine fit to the ``k`` nearest samples, weighted by distance, evaluated at
``x``. It reproduces the samples where the trials went, and it extrapolates
the local gradient (a field's stiffness) a little way past them; the trust
region of the learner keeps the predictions close to where the data are.

Two choices make it trustworthy a few centimetres off the sampled paths,
where the learner's candidates go:

* **Neighbours from several paths.** A trial's path is sampled every
  20 ms, 1–5 mm apart, and each fit takes the 24 nearest samples, over about
  6 cm of path: far enough to reach the paths of neighbouring trials, whose
  samples measure how the force changes across the paths. Before, 12
  samples 10 ms apart all lay within a centimetre of one path, and the slope
  across it was left at the ridge's 0.
* **No new force.** Each component of the fitted force is held between 0 and
  the extremes of that component over the neighbours. An affine fit across
  the edge of a field (a force that falls to 0 at a boundary and stays 0
  past it) carries the slope inside on past the edge: just outside the
  paper's field at K_s = 100 N/m it predicted an inward pull of 0.3 N where
  there is none, which held the predicted paths at the boundary as in a well
  and misjudged V by up to 13 % of the optimum. Held, the fit can still fall
  towards 0 (free space) but invents no force larger than, or opposite to,
  every force measured there.

With both, the trust-region learner reaches 1 % of the optimum of the five
paper cases in 3–5 ideal trials from θ₀ = [5, 3] and [0, 0]
(``bench/bench_learner.py``). Without the hold, four of those ten runs are
still 1–13 % above it after 10 trials; with the hold but 12 samples 10 ms
apart, K_s = 10 takes 7 and 8 trials.

The model ignores the velocity: a damping force is averaged into it. Fitting
``f(x, ẋ)`` instead was worse, even for fields of position alone: along a
trial's path, position and velocity change together, so a handful of paths
cannot tell a stiffness from a damping, and the slopes it fits extrapolate
badly (from θ₀ = [0, 0] at K_s = 10 the learner ended 28 % above the
optimum, against 0.0 % with the position alone).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..arrays import checked_number
from ..environments.base import Environment
from ..errors import IlcPinError, InputError
from ..sim.rollout import Rollout

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

SAMPLE_PERIOD = 0.02
"""Spacing of the samples the model keeps from a trial [s]."""

NEIGHBOURS = 24
"""Samples per local fit, by default (see the module's docstring)."""


class LearnedEnvironment(Environment):
    """The force ``f(p)`` on positions, by local linear regression on samples of it.

    Each query runs its own local fit (:func:`local_linear_fit`). With
    ``ridge = 0`` it reproduces an affine field exactly wherever the nearest
    samples span the space and the field's value lies between 0 and the
    samples' values (the fit never extrapolates past them but towards 0).

    Args:
        p: Sample positions, shape (S, d) with d = 1, 2 or 3.
        f: Sample forces, shape (S, d).
        neighbours: Samples per local fit.
        ridge: Regularisation of the local slopes, relative to the fit's
            weight and neighbourhood size (it keeps sparse directions flat).
    """

    def __init__(
        self, p: np.ndarray, f: np.ndarray, neighbours: int = NEIGHBOURS, ridge: float = 1e-4
    ):
        p, f = np.asarray(p, dtype=float), np.asarray(f, dtype=float)
        if p.ndim != 2 or p.shape != f.shape or not 1 <= p.shape[1] <= 3:
            raise InputError(
                f"samples need positions and forces of one shape (S, d), d ≤ 3, "
                f"got {p.shape} and {f.shape}"
            )
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(f))):
            raise InputError("samples must be finite (from_rollouts drops the others)")
        neighbours = int(checked_number(neighbours, "neighbours", low=1, integer=True))
        ridge = checked_number(ridge, "ridge", low=0.0)
        if len(p) < neighbours:
            raise InputError(f"{len(p)} samples are fewer than the {neighbours} neighbours")
        self.dim = p.shape[1]
        self.p = p
        self.f = f
        self.neighbours = neighbours
        self.ridge = ridge
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    @functools.cached_property
    def stiffness(self) -> float:
        """How fast the force changes with the position, as the samples show [N/m].

        The 99th percentile of ``|Δf| / |Δp|`` between consecutive samples
        that are more than 1 µm apart (along each trial's path; the few pairs
        that join two trials count as any other): the paper's field at
        K_s = 500 N/m shows 126 N/m in two trials, its largest ratio 500 N/m.
        It sets the step of the predictions
        (:func:`~ilc_pin.learning.prediction.prediction_period`): a stiff
        field needs short steps.
        """
        dp = np.linalg.norm(np.diff(self.p, axis=0), axis=1)
        df = np.linalg.norm(np.diff(self.f, axis=0), axis=1)
        moved = dp > 1e-6
        return float(np.percentile(df[moved] / dp[moved], 99)) if moved.any() else 0.0

    @functools.cached_property
    def tree(self) -> cKDTree:
        """The k-d tree of the sample positions, for the NumPy queries (built on first use)."""
        from scipy.spatial import cKDTree  # the compiled predictions do not need it

        return cKDTree(self.p)

    @classmethod
    def from_rollouts(cls, rollouts: Sequence[Rollout], **options: float) -> LearnedEnvironment:
        """The model of the measured forces of ``rollouts`` on their positions.

        Only the position part of the task coordinates counts (the first 3;
        see :mod:`ilc_pin.environments.base`); non-finite samples are dropped.
        Trials too short to hold ``neighbours`` samples fit all they hold.
        """
        parts = [_samples(r) for r in rollouts]
        if not parts:
            raise IlcPinError("a learned environment needs at least one trial")
        samples = np.concatenate(parts)
        d = samples.shape[1] // 2
        neighbours = min(int(options.pop("neighbours", NEIGHBOURS)), max(len(samples), 1))
        return cls(samples[:, :d], samples[:, d:], neighbours, **options)

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        """The local linear fit at each ``p``, shape of ``p``.

        The last answer is kept: an integrator records the force at the very
        state its next step starts from.
        """
        if self._last is not None and np.array_equal(self._last[0], p):
            return self._last[1].copy()
        queries = p.reshape(-1, self.dim)
        force = local_linear_fit(self.tree, self.f, queries, self.neighbours, self.ridge)
        self._last = (np.array(p), force.reshape(p.shape))
        return force.reshape(p.shape)


def _samples(rollout: Rollout) -> np.ndarray:
    """Finite rows ``[p, f]`` of a trial, every :data:`SAMPLE_PERIOD`, shape (S, 2d)."""
    d = min(rollout.x.shape[1], 3)
    t = rollout.t
    stride = max(1, round(SAMPLE_PERIOD / float(t[1] - t[0]))) if len(t) > 1 else 1
    rows = np.hstack([rollout.x[:, :d], rollout.f_measured[:, :d]])[::stride]
    return rows[np.all(np.isfinite(rows), axis=1)]


def local_linear_fit(
    tree: cKDTree, f: np.ndarray, queries: np.ndarray, neighbours: int, ridge: float
) -> np.ndarray:
    """At each query point, the value of an affine fit to the nearest samples, shape (Q, d).

    The samples are weighted by a biweight kernel reaching just past the
    farthest neighbour; the slopes are pulled towards 0 with the weight
    ``ridge · Σw · h²`` (``h`` that reach), which keeps a direction the
    samples do not span flat. Each component of the value is then held
    between 0 and the smallest and largest value of that component among the
    neighbours: the fit invents no force (see the module's docstring).
    """
    distance, index = tree.query(queries, k=neighbours)
    reach = np.maximum(distance[:, -1:], 1e-12)
    w = (1.0 - (distance / (1.0001 * reach)) ** 2) ** 2 + 1e-6  # never all zero
    offsets = tree.data[index] - queries[:, None, :]  # (Q, k, d)
    basis = np.concatenate([np.ones((*offsets.shape[:2], 1)), offsets], axis=2)
    weighted = basis * w[..., None]
    normal = np.einsum("qki,qkj->qij", weighted, basis)
    slopes = np.eye(basis.shape[2])
    slopes[0, 0] = 0.0  # the value itself is not regularised
    normal += (ridge * w.sum(1) * reach[:, 0] ** 2)[:, None, None] * slopes
    near = f[index]  # (Q, k, d)
    coefficients = np.linalg.solve(normal, np.einsum("qki,qkj->qij", weighted, near))
    low = np.minimum(near.min(axis=1), 0.0)
    high = np.maximum(near.max(axis=1), 0.0)
    return np.clip(coefficients[:, 0, :], low, high)
