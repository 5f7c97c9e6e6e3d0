"""A model of the environment learned from the trials, and the costs it predicts.

The learner knows the target impedance (eq. 6) but not the environment. Yet
every trial samples the environment along its path: the position, velocity
and measured force at each tick. :class:`LearnedEnvironment` regresses the
force on those samples, and :func:`predicted_costs` integrates eq. (6) with
it for a batch of θ. That predicts how a new reference would fare, including
the nonlinearity that a quadratic fit of V over a handful of trials cannot
capture (a field entered or left, a wall touched).

The regression is local linear in the position: at a query point ``x``, an
affine fit to the ``k`` nearest samples, weighted by distance, evaluated at
``x``. It reproduces the samples where the trials went, and it extrapolates
the local gradient (a field's stiffness) a little way past them; the trust
region of the learner keeps the predictions close to where the data are.

The model ignores the velocity: a damping force is averaged into it. Fitting
``f(x, ẋ)`` instead was worse, even for fields of position alone: along a
trial's path, position and velocity change together, so a handful of paths
cannot tell a stiffness from a damping, and the slopes it fits extrapolate
badly (from θ₀ = [0, 0] at K_s = 10 the learner ended 28 % above the
optimum, against 0.0 % with the position alone).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from .cost import Cost
from .environment import Environment
from .errors import IlcPinError
from .impedance import TargetImpedance
from .simulate import Rollout, integrate_ideal

SAMPLE_PERIOD = 0.01
"""Spacing of the samples the model keeps from a trial [s]."""


class LearnedEnvironment(Environment):
    """The force ``f(x)`` by local linear regression on samples of it.

    Args:
        x: Sample positions, shape (S, m).
        f: Sample forces, shape (S, m).
        neighbours: Samples per local fit.
        ridge: Regularisation of the local slopes, relative to the fit's
            weight and neighbourhood size (it keeps sparse directions flat).
    """

    def __init__(
        self,
        x: np.ndarray,
        f: np.ndarray,
        neighbours: int = 12,
        ridge: float = 1e-3,
    ):
        x, f = np.asarray(x, dtype=float), np.asarray(f, dtype=float)
        if x.ndim != 2 or x.shape != f.shape:
            raise IlcPinError(
                f"samples need x and f of one shape (S, m), got {x.shape} and {f.shape}"
            )
        if len(x) < neighbours:
            raise IlcPinError(f"{len(x)} samples are fewer than the {neighbours} neighbours")
        self.dim = x.shape[1]
        self.x = x
        self.f = f
        self.tree = cKDTree(x)
        self.neighbours = neighbours
        self.ridge = ridge

    @classmethod
    def from_rollouts(cls, rollouts: Sequence[Rollout], **options: float) -> LearnedEnvironment:
        """The model of the measured forces of ``rollouts`` (non-finite samples dropped)."""
        parts = []
        for r in rollouts:
            stride = max(1, round(SAMPLE_PERIOD / float(r.t[1] - r.t[0]))) if len(r.t) > 1 else 1
            rows = np.hstack([r.x, r.f_measured])[::stride]
            parts.append(rows[np.all(np.isfinite(rows), axis=1)])
        if not parts:
            raise IlcPinError("a learned environment needs at least one trial")
        samples = np.concatenate(parts)
        m = samples.shape[1] // 2
        return cls(samples[:, :m], samples[:, m:], **options)  # type: ignore[arg-type]

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        """The local linear fit at each ``p``, shape of ``p``."""
        shape = p.shape
        query = p.reshape(-1, self.dim)
        distance, index = self.tree.query(query, k=self.neighbours)
        width = np.maximum(distance[:, -1:], 1e-12)
        w = (1.0 - (distance / (1.0001 * width)) ** 2) ** 2 + 1e-6  # biweight, never all zero
        offsets = self.x[index] - query[:, None, :]  # (Q, k, m)
        basis = np.concatenate([np.ones((*offsets.shape[:2], 1)), offsets], axis=2)
        weighted = basis * w[..., None]
        normal = np.einsum("qki,qkj->qij", weighted, basis)
        slopes = np.eye(basis.shape[2])
        slopes[0, 0] = 0.0  # the value itself is not regularised
        normal += (self.ridge * w.sum(1) * width[:, 0] ** 2)[:, None, None] * slopes
        coefficients = np.linalg.solve(normal, np.einsum("qki,qkj->qij", weighted, self.f[index]))
        return coefficients[:, 0, :].reshape(shape)


def predicted_costs(
    impedance: TargetImpedance,
    environment: Environment,
    reference: Callable[[np.ndarray], np.ndarray],
    task: Callable[[np.ndarray], np.ndarray],
    cost: Cost,
    duration: float,
    batch: int,
    dt: float,
) -> np.ndarray:
    """V (eq. 7) of a batch of trials of the target impedance in ``environment``.

    Args:
        impedance: The target model (eq. 6).
        environment: The environment, e.g. a :class:`LearnedEnvironment`.
        reference: Vectorised batch reference: times (N,) → (N, P, m).
        task: Vectorised task trajectory: times (N,) → (N, m).
        cost: The cost.
        duration: Trial length [s].
        batch: P, the number of trials.
        dt: Sampling period [s].

    Returns:
        V of each trial, shape (P,); +inf where the prediction diverged.
    """
    values = np.full(batch, np.inf)
    alive = np.arange(batch)
    m = impedance.G_D.shape[0]
    steps = int(round(duration / dt))
    while alive.size:
        keep = alive

        def reference_kept(times: np.ndarray, keep: np.ndarray = keep) -> np.ndarray:
            return reference(times)[:, keep]

        t, x, _, _, f = integrate_ideal(
            impedance,
            environment,
            reference_kept,
            duration,
            np.zeros((keep.size, m)),
            dt=dt,
            substeps=1,
        )
        if len(t) == steps + 1 and np.all(np.isfinite(x[-1])):
            tracking, force = cost.evaluate_batch(t, x, task(t), f)
            values[keep] = tracking + force
            break
        finite = np.all(np.isfinite(x[-1]), axis=-1)
        assert not finite.all(), "integrate_ideal stops early only on a non-finite state"
        alive = keep[finite]  # drop the trials that diverged, run the others again
    return values
