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
* **No force of a new sign.** Each component of the fitted force keeps the
  sign its neighbours show: held at 0 or above where they are all 0 or
  above, at 0 or below where they are all 0 or below, and between their
  extremes where they have both signs (sensor noise around 0). An affine
  fit across the edge of a field (a force that falls to 0 at a boundary and
  stays 0 past it) carries the slope inside on past the edge: just outside
  the paper's field at K_s = 100 N/m it predicted an inward pull of 0.3 N
  where there is none, which held the predicted paths at the boundary as in
  a well and misjudged V by up to 13 % of the optimum. Held, the fit can
  still fall towards 0 (free space) but never pulls where every sample
  pushed, and invents no force where none was measured.
* **Slopes of a contact where the samples are silent.** The slopes of each
  local fit are pulled, with the weight of the ridge, towards
  ``−K n̂ n̂ᵀ``: a contact that pushes along ``n̂`` (the direction of the
  neighbours' mean force) and pushes harder, at the stiffness ``K`` the
  samples show (:attr:`LearnedEnvironment.stiffness`), the further one
  presses against it. Wherever the samples span a direction they decide
  its slope; across a trial's path, which they do not span, the prior does.
  Pulled towards 0 instead (and with the magnitude held at the extremes
  measured), the model learned from one trial that sweeps past a stiff ball
  (the generic scenario of :mod:`~ilc_pin.experiment.generic`, a UR5e)
  predicted that pressing one ball depth further in costs less (V 4.2,
  where the ideal trial measures 15.3) and that backing away by as much
  keeps the whole force (12.5 against 4.0), so the learner pressed in. With
  the contact's slope it predicts 13.0 and 5.0.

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
    samples span the space and the field's value has the sign of the
    samples' values (the fit never extrapolates past 0).

    Args:
        p: Sample positions, shape (S, d) with d = 1, 2 or 3.
        f: Sample forces, shape (S, d).
        neighbours: Samples per local fit.
        ridge: Regularisation of the local slopes, relative to the fit's
            weight and neighbourhood size: it pulls them towards a contact's
            (see the module's docstring) where the samples do not span a
            direction.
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
        field needs short steps; and the contact slope the local fits are
        pulled towards (:func:`local_linear_fit`).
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
        force = local_linear_fit(
            self.tree, self.f, queries, self.neighbours, self.ridge, self.stiffness
        )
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
    tree: cKDTree,
    f: np.ndarray,
    queries: np.ndarray,
    neighbours: int,
    ridge: float,
    stiffness: float = 0.0,
) -> np.ndarray:
    """At each query point, the value of an affine fit to the nearest samples, shape (Q, d).

    The samples are weighted by a biweight kernel reaching just past the
    farthest neighbour; the slopes ``∂f/∂p`` are pulled towards a contact's,
    ``−K n̂ n̂ᵀ`` (``K = stiffness`` [N/m], ``n̂`` the direction of the
    neighbours' weighted mean force; 0 where that is 0), with the weight
    ``ridge · Σw · h²`` (``h`` that reach), which decides a direction the
    samples do not span. Each component of the value then keeps the sign of
    that component among the neighbours: at least 0 where they are all
    ``≥ 0``, at most 0 where they are all ``≤ 0``, between their extremes
    where they have both signs (see the module's docstring).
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
    rhs = np.einsum("qki,qkj->qij", weighted, near)
    mean = np.einsum("qk,qkj->qj", w, near)
    size = np.linalg.norm(mean, axis=1, keepdims=True)
    n = np.divide(mean, size, out=np.zeros_like(mean), where=size > 0)
    prior = -stiffness * n[:, :, None] * n[:, None, :]  # ∂f_i/∂p_j, symmetric
    rhs[:, 1:, :] += (ridge * w.sum(1) * reach[:, 0] ** 2)[:, None, None] * prior
    value = np.linalg.solve(normal, rhs)[:, 0, :]
    smallest, largest = near.min(axis=1), near.max(axis=1)
    low = np.where(smallest >= 0.0, 0.0, np.where(largest > 0.0, smallest, -np.inf))
    high = np.where(largest <= 0.0, 0.0, np.where(smallest < 0.0, largest, np.inf))
    return np.clip(value, low, high)
