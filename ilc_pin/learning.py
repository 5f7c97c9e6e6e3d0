"""Reference-trajectory learners (paper §III.C) and the trial loop.

A learner proposes parameters θ of the reference ``x_r(t; θ)``; every θ it
proposes is run as one **trial** (on hardware, one physical repetition) and
the learner is told the outcome: the cost ``V`` of eq. (7), its residual
vector, or that the trial failed. Failed trials count as infeasible: the
learner backs off and keeps them out of its gradient estimates.

Two learners:

* :class:`PaperLearner`, the law ``θ⁺ = θ − σ V(θ)`` of eq. (12) with the
  learning-rate choice of Remark 2;
* :class:`BroydenLearner`, a trust-region Gauss–Newton method on the
  residuals of ``V`` whose Jacobian starts from the target impedance model
  and is refined by Broyden updates from the trials themselves.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .cost import Cost, CostParts
from .errors import IlcPinError
from .impedance import as_matrix
from .simulate import Rollout


@dataclass
class TrialOutcome:
    """What one trial told the learner.

    Attributes:
        theta: Parameters tried, shape (n_θ,).
        cost: ``V`` and its parts, or None if the trial failed.
        residual: Residual vector ``ρ`` with ``|ρ|² = V`` (see
            :func:`residual_vector`), or None if the trial failed.
        rollout: The trial's record, if kept.
    """

    theta: np.ndarray
    cost: CostParts | None
    residual: np.ndarray | None = None
    rollout: Rollout | None = None

    @property
    def feasible(self) -> bool:
        """True if the trial ran to its end."""
        return self.cost is not None

    @property
    def value(self) -> float:
        """``V``, or +inf for a failed trial."""
        return self.cost.total if self.cost is not None else float("inf")


def residual_vector(rollout: Rollout, cost: Cost) -> np.ndarray:
    """Residuals ``ρ`` of a trial with ``|ρ|² = V`` (trapezoidal weights), shape (2 K m,).

    ``ρ = [√w_k Lᵀ_Q (x_k − x_t,k); √w_k Lᵀ_R f_k]`` with ``Q = L_Q L_Qᵀ``,
    ``R = L_R L_Rᵀ`` and ``w_k`` the trapezoidal weights of the sample times.
    """
    m = rollout.x.shape[1]
    w = _trapezoid_weights(rollout.t)
    L_Q = np.linalg.cholesky(as_matrix(cost.Q, m, "Q"))
    L_R = np.linalg.cholesky(as_matrix(cost.R, m, "R"))
    sw = np.sqrt(w)[:, None]
    return np.concatenate(
        [(sw * ((rollout.x - rollout.x_t) @ L_Q)).ravel(), (sw * (rollout.f_ext @ L_R)).ravel()]
    )


def _trapezoid_weights(t: np.ndarray) -> np.ndarray:
    w = np.zeros(len(t))
    dt = np.diff(t)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    return w


class Learner(ABC):
    """A learner of θ: propose, be told, repeat.

    Attributes:
        best: The best feasible outcome so far, or None.
        history: Every outcome told, in order.
    """

    def __init__(self, theta0: np.ndarray, neutral: np.ndarray | None = None):
        self.theta0 = np.asarray(theta0, dtype=float).ravel()
        self.neutral = (
            np.zeros_like(self.theta0) if neutral is None else np.asarray(neutral, dtype=float)
        )
        self.best: TrialOutcome | None = None
        self.history: list[TrialOutcome] = []

    @abstractmethod
    def propose(self) -> np.ndarray:
        """The next parameters to try, shape (k, n_θ): k trials that may run in parallel."""

    def tell(self, outcomes: list[TrialOutcome]) -> None:
        """Report the outcomes of the proposed trials, in order."""
        for outcome in outcomes:
            self.history.append(outcome)
            if outcome.feasible and (self.best is None or outcome.value < self.best.value):
                self.best = outcome
        self._update(outcomes)

    @abstractmethod
    def _update(self, outcomes: list[TrialOutcome]) -> None:
        """Learner-specific bookkeeping after :meth:`tell`."""

    @property
    def converged(self) -> bool:
        """True once the learner has nothing useful left to try."""
        return False

    def backed_off(self, theta: np.ndarray) -> np.ndarray:
        """Half way from ``theta`` back to the neutral θ (the task itself, for eq. 42)."""
        return self.neutral + 0.5 * (theta - self.neutral)


class PaperLearner(Learner):
    """The paper's law ``θ⁺ = θ − σ V(θ)`` (eq. 12) with Remark 2's learning rate.

    Remark 2: estimate ``|g|`` by the secant of the last two trials
    (eq. 14), form two learning rates ``σ = ±κ / |g|`` (so that
    ``|1 − g σ| = |1 − κ| < 1`` for ``0 < κ < 2``), try both, keep the lower
    ``V``. Each iteration is therefore two trials. The secant of the next
    iteration is the one between those two trials, a central difference
    around the current θ. The first iteration uses ``σ = ±σ₀``.

    **Vector θ.** ``θ − σ V`` is ill-posed for a vector θ with a scalar σ
    (DESIGN item 9). The interpretation implemented here applies the scalar
    law to one coordinate per iteration, cycling through the coordinates;
    each coordinate keeps its own secant estimate ``|g_j|`` from its last
    pair of trials (σ₀ before its first visit).

    **Not monotone.** The law drives V towards 0, but the optimum
    ``V* > 0``: near it, the step ``κ V / |g|`` stays finite while the true
    gradient vanishes, so θ overshoots and V can rise again. ``safeguard=True``
    refuses a step whose two candidates both raise V (θ stays, κ halves).

    Args:
        theta0: Initial θ.
        sigma0: Learning rate of the first iteration of each coordinate.
        kappa: ``κ`` in (0, 2): the fraction of the linear step to V = 0.
        safeguard: Refuse steps that raise V.
        neutral: θ to back off towards when a trial fails with no feasible
            point known yet (default 0).
    """

    def __init__(
        self,
        theta0: np.ndarray,
        sigma0: float = 0.05,
        kappa: float = 0.5,
        safeguard: bool = False,
        neutral: np.ndarray | None = None,
    ):
        super().__init__(theta0, neutral)
        if not 0 < kappa < 2:
            raise IlcPinError(f"kappa must be in (0, 2) for |1 − gσ| < 1, got {kappa}")
        if sigma0 <= 0:
            raise IlcPinError(f"sigma0 must be positive, got {sigma0}")
        n = len(self.theta0)
        self.kappa = np.full(n, float(kappa))
        self.sigma0 = float(sigma0)
        self.safeguard = safeguard
        self.slope: list[float | None] = [None] * n  # |g_j| estimates
        self.current: TrialOutcome | None = None  # θ^i and V(θ^i)
        self.coordinate = 0

    def propose(self) -> np.ndarray:
        """``θ₀`` first; then the two candidates ``θ − σ± V`` along one coordinate."""
        if self.current is None:
            start = self.theta0 if not self.history else self.backed_off(self.history[-1].theta)
            return start[None, :]
        j = self.coordinate
        V = self.current.value
        g = self.slope[j]
        step = self.sigma0 * V if g is None or g == 0 else self.kappa[j] * V / g
        direction = np.zeros(len(self.theta0))
        direction[j] = 1.0
        theta = self.current.theta
        return np.array([theta - step * direction, theta + step * direction])

    def _update(self, outcomes: list[TrialOutcome]) -> None:
        if self.current is None:
            if outcomes[0].feasible:
                self.current = outcomes[0]
            return
        j = self.coordinate
        a, b = outcomes
        if a.feasible and b.feasible and a.theta[j] != b.theta[j]:
            self.slope[j] = abs(a.value - b.value) / abs(a.theta[j] - b.theta[j])  # eq. (14)
        better = min((o for o in outcomes if o.feasible), key=lambda o: o.value, default=None)
        if better is None:
            self.kappa[j] *= 0.5  # both candidates failed: back off
        elif self.safeguard and better.value >= self.current.value:
            self.kappa[j] *= 0.5
        else:
            self.current = better
        self.coordinate = (j + 1) % len(self.theta0)


class BroydenLearner(Learner):
    """Trust-region quasi-Newton on V, fed by the residuals of every trial.

    ``V(θ) = |ρ(θ)|²`` with ``ρ`` the sampled, weighted tracking error and
    force of a trial (:func:`residual_vector`). A trial returns that whole
    residual vector, thousands of numbers, not only V. With the residual
    Jacobian ``J = ∂ρ/∂θ`` the gradient is ``g = 2 Jᵀ ρ`` and the Gauss–Newton
    curvature ``2 JᵀJ``: from far away one such step lands near the optimum
    of a nearly quadratic V, where a gradient law on V alone crawls.

    * ``J`` comes from forward differences at the start (one batch of
      ``n_θ`` trials, which can run in parallel) and is corrected along every
      step taken (Broyden's rank-one update), so later steps cost one trial.
    * The model Hessian starts as ``2 JᵀJ`` and is corrected by BFGS from the
      change of ``g`` along each step. Near the optimum the residuals are not
      small (V* > 0) and ``2 JᵀJ`` overstates the curvature along the valley
      the optimum lies in; the secant correction lets the steps lengthen.
    * Steps are bounded by a trust region and only improvements are
      accepted, so the accepted V never increases. A failed trial shrinks the
      region and is kept out of every update. Two rejections in a row rebuild
      ``J`` and the Hessian by differences at the current θ.
    * On the arm the plant changes from trial to trial (the controller keeps
      adapting its estimate), so an old V can be stale: with ``refresh`` a
      rebuild also runs the current θ again and compares against that.

    Args:
        theta0: Initial θ.
        radius: Initial trust-region radius (θ units); default
            ``max(1, |θ₀ − neutral|)``.
        difference: Relative forward-difference step, ``h_j = difference ·
            max(1, |θ_j|)``.
        tolerance: Converged when the trust region is smaller than this.
        neutral: θ to back off towards when no feasible point is known.
        refresh: Run the current θ again with every rebuild (for plants that
            drift between trials).
    """

    def __init__(
        self,
        theta0: np.ndarray,
        radius: float | None = None,
        difference: float = 1e-2,
        tolerance: float = 1e-4,
        neutral: np.ndarray | None = None,
        refresh: bool = False,
    ):
        super().__init__(theta0, neutral)
        distance = float(np.linalg.norm(self.theta0 - self.neutral))
        self.radius = float(radius) if radius else max(1.0, distance)
        self.difference = difference
        self.tolerance = tolerance
        self.jacobian: np.ndarray | None = None
        self.hessian: np.ndarray | None = None
        self.current: TrialOutcome | None = None
        self.rejections = 0
        self.refresh = refresh
        self._predicted = 0.0
        self._probing = False
        self._stale = False

    def _gradient(self, outcome: TrialOutcome) -> np.ndarray:
        assert self.jacobian is not None and outcome.residual is not None
        return 2.0 * self.jacobian.T @ outcome.residual

    def propose(self) -> np.ndarray:
        """θ₀ (or a backed-off θ); the difference probes; then one trust-region step."""
        if self.current is None:
            start = self.theta0 if not self.history else self.backed_off(self.history[-1].theta)
            return start[None, :]
        theta = self.current.theta
        if self.jacobian is None:
            self._probing = True
            probes = theta + np.diag(self.difference * np.maximum(1.0, np.abs(theta)))
            return np.vstack([theta, probes]) if self._stale else probes
        self._probing = False
        return (theta + self._step())[None, :]

    def _step(self) -> np.ndarray:
        """Minimise ``gᵀΔ + ½ ΔᵀHΔ`` subject to ``|Δ| ≤ radius`` (Levenberg–Marquardt)."""
        assert self.current is not None and self.hessian is not None
        g, H = self._gradient(self.current), self.hessian
        eye = np.eye(len(g))
        lowest = float(np.linalg.eigvalsh(H)[0])
        scale = max(float(np.trace(np.abs(H))) / len(g), 1e-12)
        mu = max(0.0, -lowest + 1e-9 * scale)
        for _ in range(100):
            step = -np.linalg.solve(H + mu * eye, g)
            if np.linalg.norm(step) <= self.radius * (1 + 1e-9):
                break
            mu = max(mu * 4, scale * 1e-8)
        self._predicted = float(max(-(g @ step + 0.5 * step @ H @ step), 0.0))
        return step

    def _update(self, outcomes: list[TrialOutcome]) -> None:
        if self.current is None:
            if outcomes[0].feasible:
                self.current = outcomes[0]
            return
        if self._probing:
            self._difference_jacobian(outcomes)
            return
        (outcome,) = outcomes
        step = outcome.theta - self.current.theta
        length = float(np.linalg.norm(step))
        if not outcome.feasible or outcome.residual is None:
            self.radius = 0.25 * max(length, 1e-12)  # infeasible: back off, learn nothing
            self._rejected()
            return
        assert self.current.residual is not None and self.jacobian is not None
        g_old = self._gradient(self.current)
        if length > 0:
            change = outcome.residual - self.current.residual
            self.jacobian += np.outer(change - self.jacobian @ step, step) / (step @ step)
            self._bfgs(step, self._gradient(outcome) - g_old)
        actual = self.current.value - outcome.value
        if actual <= 0:
            self.radius = 0.5 * length
            self._rejected()
            return
        self.rejections = 0
        ratio = actual / self._predicted if self._predicted > 0 else 1.0
        if ratio > 0.75 and length > 0.8 * self.radius:
            self.radius *= 2.0
        elif ratio < 0.25:
            self.radius = 0.5 * length
        self.current = outcome

    def _bfgs(self, s: np.ndarray, y: np.ndarray) -> None:
        """Secant correction of the model Hessian along the step ``s``."""
        assert self.hessian is not None
        H = self.hessian
        Hs = H @ s
        sHs, ys = float(s @ Hs), float(y @ s)
        if sHs <= 0 or ys <= 1e-12 * np.linalg.norm(y) * np.linalg.norm(s):
            return  # no positive curvature along s: keep the model
        self.hessian = H - np.outer(Hs, Hs) / sHs + np.outer(y, y) / ys

    def _rejected(self) -> None:
        self.rejections += 1
        if self.rejections >= 2:
            self.jacobian = None  # rebuild by differences at the current θ
            self.rejections = 0
            self._stale = self.refresh

    def _difference_jacobian(self, outcomes: list[TrialOutcome]) -> None:
        """Forward differences; a probe better than θ becomes the current θ."""
        assert self.current is not None
        if self._stale:
            again, *outcomes = outcomes
            self._stale = False
            if again.feasible:
                self.current = again  # the same θ, measured on today's plant
        assert self.current.residual is not None
        r0 = self.current.residual
        columns = []
        for j, outcome in enumerate(outcomes):
            h = outcome.theta[j] - self.current.theta[j]
            if outcome.feasible and outcome.residual is not None:
                columns.append((outcome.residual - r0) / h)
            else:
                columns.append(np.zeros_like(r0))  # an infeasible probe tells nothing
        self.jacobian = np.column_stack(columns)
        self.hessian = 2.0 * self.jacobian.T @ self.jacobian
        better = [o for o in outcomes if o.feasible and o.value < self.current.value]
        if better:
            self.current = min(better, key=lambda o: o.value)

    @property
    def converged(self) -> bool:
        """True once the trust region is smaller than ``tolerance``."""
        return (
            self.current is not None
            and self.jacobian is not None
            and (self.radius < self.tolerance)
        )


@dataclass
class LearningHistory:
    """Every trial of a learning run.

    Attributes:
        outcomes: Trial outcomes, in order.
    """

    outcomes: list[TrialOutcome] = field(default_factory=list)

    @property
    def values(self) -> np.ndarray:
        """V of every trial (inf for failed ones), shape (trials,)."""
        return np.array([o.value for o in self.outcomes])

    @property
    def best_so_far(self) -> np.ndarray:
        """The lowest V up to each trial, shape (trials,)."""
        return np.minimum.accumulate(self.values) if self.outcomes else np.array([])

    @property
    def thetas(self) -> np.ndarray:
        """θ of every trial, shape (trials, n_θ)."""
        return np.array([o.theta for o in self.outcomes])

    @property
    def best(self) -> TrialOutcome | None:
        """The best feasible trial."""
        feasible = [o for o in self.outcomes if o.feasible]
        return min(feasible, key=lambda o: o.value) if feasible else None


def learn(
    learner: Learner,
    evaluate: Callable[[np.ndarray], TrialOutcome],
    trials: int,
    on_trial: Callable[[int, TrialOutcome], None] | None = None,
) -> LearningHistory:
    """Run ``learner`` for at most ``trials`` trials (fewer once it has converged).

    Args:
        learner: The learner.
        evaluate: Runs one trial at θ.
        trials: Trial budget.
        on_trial: Called after each trial with its index and outcome.
    """
    history = LearningHistory()
    while len(history.outcomes) < trials and not learner.converged:
        proposal = learner.propose()
        batch = proposal[: trials - len(history.outcomes)]
        outcomes = [evaluate(theta) for theta in batch]
        for outcome in outcomes:
            history.outcomes.append(outcome)
            if on_trial is not None:
                on_trial(len(history.outcomes) - 1, outcome)
        if len(batch) < len(proposal):
            break  # the budget ran out in the middle of an iteration
        learner.tell(outcomes)
    return history
