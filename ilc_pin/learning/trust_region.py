"""A trial-efficient learner: Gauss–Newton openings, then a trust region on predicted trials."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..arrays import checked_number
from ..environments.base import Environment
from ..errors import InputError
from .learner import Learner
from .outcome import TrialOutcome
from .patterns import predicted_step, predicted_to_raise
from .safety import SafetyRule
from .surrogate import LearnedEnvironment


class TrustRegionLearner(Learner):
    """Trust region on a quadratic model of V fitted to the trials themselves.

    Gauss–Newton on the residuals ``ρ`` of V (``V = |ρ|²``) is the natural
    model, and from far away one GN step lands well. Near the optimum of the
    paper's cases it is the wrong model: the interaction force makes ``ρ``
    strongly nonlinear in θ, V falls almost linearly towards its kinked
    minimum, and ``2JᵀJ`` overstates the curvature many times over (from
    θ = [0, 0] at K_s = 500 the GN step is 0.014 long; the optimum is 0.52
    away). So GN only opens, and a model of V itself does the rest:

    1. θ₀ (backing off towards ``neutral`` while trials fail).
    2. With ``free_space`` (the residuals the known target impedance would
       give with no environment, affine in θ, computed without any trial):
       one GN step with that model's Jacobian. From a θ₀ far from the task
       this one trial lands next to the reference that reproduces the task;
       where a trial learned predicts that it raises V, stage 4's step runs.
    3. Forward-difference probes (``n_θ`` trials, which can run in
       parallel) give the residual Jacobian ``J``; one GN step follows.
    4. Then, one trial per iteration: fit ``m(d) = V_c + gᵀd + ½ dᵀHd``
       around the incumbent by least squares to the values of the
       ``fit_points`` nearest trials (rejected ones included: they carry
       information), with ``H`` pulled towards ``2 J_freeᵀ J_free`` (or 0)
       with the weight of a fraction of one trial; minimise it within
       ``|d| ≤ Δ``; accept the trial only if V falls; adjust Δ by the ratio
       of actual to predicted decrease.

    With ``predict`` (the default in scenarios) and trials that record their
    path, stage 3 is skipped and stage 4 chooses the step by prediction
    instead. The force of the environment is fitted to the positions and
    measured forces of every trial so far
    (:class:`~ilc_pin.learning.surrogate.LearnedEnvironment`); ``predict`` integrates
    the known target impedance in it for candidate θ: the quadratic model's
    step and a pattern of steps of length Δ/3, 2Δ/3 and Δ, then finer
    patterns around the best (:mod:`~ilc_pin.learning.patterns`). The best
    predicted one is tried, and its
    predicted decrease sets the ratio. Why: a quadratic in θ cannot follow
    the curved valley that the field makes of V at Q = 100, R = 1 (it ended
    9.6 % above the grid's best from [5, 3] after 10 trials); the predicted
    trials carry the field's nonlinearity, and end within 0.04 % of it. The
    learned environment stands in for the probes' Jacobian too: each
    predicted step is a trial that may also lower V, where a probe only
    measures. With the probes kept, the ten paper case/start pairs reach 1 %
    of the grid's best in 6–9 ideal trials; without them, in 3–5.

    The accepted V never increases. A failed trial shrinks Δ (to a quarter
    of its step, the free-space and Gauss–Newton steps' too) and never
    enters the model. On a plant that drifts between trials (the arm under
    an adapting controller) an old V can be stale: with ``refresh``, two
    rejections in a row run the incumbent again, and its new V replaces the
    old one.

    Args:
        theta0: Initial θ.
        free_space: ``θ ↦ ρ`` of the target impedance without environment, for
            a batch of θ (k, n_θ) → (k, len ρ) (see
            :func:`ilc_pin.experiment.trials.free_space_residuals`), or None.
        radius: Trust-region radius Δ after the Gauss–Newton steps (θ units);
            default 0.4 with ``predict``, else 0.2. Predicted steps can be
            trusted further: every radius from 0.2 to 0.8 brings the ten
            paper case/start pairs within 1 % of the grid best in at most 6
            ideal trials, 0.4 in 3–5 (median 4); the quadratic model alone
            ends 1.5 % above it on one pair with 0.4 and within 1 % on all
            with 0.2.
        difference: Relative forward-difference step, ``h_j = difference ·
            max(1, |θ_j|)``.
        fit_points: Trials the model is fitted to (nearest first).
        prior_weight: Weight of the Hessian prior, in trials.
        tolerance: Converged when Δ is smaller than this.
        neutral: θ to back off towards when no feasible point is known.
        refresh: Re-run the incumbent after two rejections in a row.
        predict: ``(θ batch (P, n_θ), environment) ↦ V (P,)``, the target
            impedance's trials in a model environment (see
            :func:`ilc_pin.experiment.trials.predicted_costs_of`), or None for the
            quadratic model alone.
        affine: The leading coordinates in which ``free_space`` is affine
            (default: all); the others (a learned impedance, see
            :mod:`ilc_pin.experiment.impedance_search`) are differenced.
        bound: Every proposal keeps the coordinates past the first
            ``affine`` within ``[−bound, bound]`` (None: unbounded).
        safety: Shrinks a proposal whose predicted trial breaks its limits
            towards the best θ (:class:`~ilc_pin.learning.safety.SafetyRule`),
            once a trial has measured the environment; or None.

    Attributes:
        forecast: The last proposal's prediction
            (:class:`~ilc_pin.learning.safety.Forecast`), or None before one.
    """

    def __init__(
        self,
        theta0: np.ndarray,
        free_space: Callable[[np.ndarray], np.ndarray] | None = None,
        radius: float | None = None,
        difference: float = 1e-2,
        fit_points: int = 6,
        prior_weight: float = 0.3,
        tolerance: float = 1e-4,
        neutral: np.ndarray | None = None,
        refresh: bool = False,
        predict: Callable[[np.ndarray, Environment], np.ndarray] | None = None,
        affine: int | None = None,
        bound: float | None = None,
        safety: SafetyRule | None = None,
    ):
        super().__init__(theta0, neutral)
        self.free_space = free_space
        self.affine = len(self.theta0) if affine is None else int(affine)
        self.bound = None if bound is None else checked_number(bound, "bound", low=0.0)
        self.predict = predict
        if radius is None:
            radius = 0.4 if predict is not None else 0.2
        self.radius = checked_number(radius, "radius", low=0.0, low_open=True)
        self.difference = checked_number(difference, "difference", low=0.0, low_open=True)
        self.fit_points = int(checked_number(fit_points, "fit_points", low=1, integer=True))
        self.prior_weight = checked_number(prior_weight, "prior_weight", low=0.0)
        self.tolerance = checked_number(tolerance, "tolerance", low=0.0)
        self.refresh = refresh
        self.current: TrialOutcome | None = None
        self.points: list[TrialOutcome] = []  # feasible trials, for the model
        self.jacobian: np.ndarray | None = None
        self.prior_hessian = np.zeros((len(self.theta0), len(self.theta0)))
        self.stage = "start"  # start → free-space → [probe → gauss-newton] → model (⇄ refresh)
        self.rejections = 0
        self._predicted = 0.0
        self.safety = safety

    def propose(self) -> np.ndarray:
        """The next trial(s): see the stages in the class docstring.

        A step that is not finite (a model fitted to values it cannot represent)
        is not proposed: the learner stops (:attr:`~.Learner.stop_reason`), the
        loop runs nothing more, and the incumbent is returned in its place.
        """
        proposal = self._proposal()
        if self.bound is not None:  # the coordinates past θ stay in their box
            tail = proposal[:, self.affine :]
            proposal[:, self.affine :] = np.clip(tail, -self.bound, self.bound)
        if np.all(np.isfinite(proposal)) and self.current is not None:
            return self._safe(proposal)
        if np.all(np.isfinite(proposal)) or self.current is None:
            return proposal
        self.stop(
            f"the trust region's {self.stage} step from θ = {self.current.theta.tolist()} is "
            "not finite; stopped at the incumbent"
        )
        return self.current.theta[None, :]

    def _safe(self, proposal: np.ndarray) -> np.ndarray:
        """``proposal`` shrunk by the safety rule, if one is given and a trial can be predicted."""
        self.forecast = None
        environment = learned_environment(self.points)
        if self.safety is None or self.best is None or environment is None or len(proposal) > 1:
            return proposal
        theta, self.forecast = self.safety.check(proposal[0], self.best, environment)
        if theta is None:
            self.stop(self.forecast.note)
            return self.best.theta[None, :]
        if self.forecast.shrink < 1.0 and self.current is not None:
            self._predicted = max(self.current.value - self.forecast.value, 0.0)
        return theta[None, :]

    def _proposal(self) -> np.ndarray:
        """The next trial(s), before the check of :meth:`propose`."""
        if self.current is None:
            start = self.theta0 if not self.history else self.backed_off(self.history[-1].theta)
            return start[None, :]
        theta = self.current.theta
        assert self.current.residual is not None
        if self.stage in ("free-space", "gauss-newton"):
            if self.stage == "free-space":
                assert self.free_space is not None
                J = free_space_jacobian(self.free_space, theta, self.affine, self.difference)
                self.prior_hessian = 2.0 * J.T @ J
            else:
                assert self.jacobian is not None
                J = self.jacobian
            step = capped(
                _gauss_newton(informative(J, self.affine), self.current.residual),
                self.affine,
                self.radius,
            )
            if self.stage == "free-space":
                step = self._unless_predicted_worse(step)
            return (theta + step)[None, :]
        if self.stage == "probe":
            return theta + np.diag(self.difference * np.maximum(1.0, np.abs(theta)))
        if self.stage == "refresh":
            return theta[None, :]
        g, H = fitted_quadratic(self)
        step = _trust_region_step(g, H, self.radius)
        self._predicted = float(max(-(g @ step + 0.5 * step @ H @ step), 0.0))
        if self.predict is not None:
            step = self._predicted_step(step)
        return (theta + step)[None, :]

    def _unless_predicted_worse(self, step: np.ndarray) -> np.ndarray:
        """The free-space step, or stage 4's where it is predicted to raise V (``patterns``)."""
        assert self.current is not None
        environment = learned_environment(self.points)
        if self.predict is None or environment is None:
            return step
        if predicted_to_raise(self.predict, environment, self.current.theta, step, self.radius):
            return self._predicted_step(step)
        return step

    def _predicted_step(self, quadratic_step: np.ndarray) -> np.ndarray:
        """The step within Δ that the learned environment predicts best (stage 4).

        See :func:`~ilc_pin.learning.patterns.predicted_step`; its predicted
        decrease sets the ratio. Without any recorded trial to learn from,
        the quadratic model's step.
        """
        assert self.current is not None and self.predict is not None
        environment = learned_environment(self.points)
        if environment is None:
            return quadratic_step
        step, self._predicted = predicted_step(
            self.predict, environment, self.current.theta, quadratic_step, self.radius
        )
        return step

    def _update(self, outcomes: list[TrialOutcome]) -> None:
        self._expect(outcomes, len(self.theta0) if self.stage == "probe" else 1)
        self.points.extend(o for o in outcomes if o.feasible and o.residual is not None)
        if self.current is None:
            if outcomes[0].feasible:
                self.current = outcomes[0]
                self.stage = "free-space" if self.free_space is not None else self._after_openings
            return
        if self.stage == "probe":
            self._difference_jacobian(outcomes)
            self.stage = "gauss-newton"
            return
        (outcome,) = outcomes
        if self.stage == "refresh":
            if outcome.feasible:
                self.current = outcome  # the same θ, measured on today's plant
            self.stage = "model"
            return
        step = outcome.theta - self.current.theta
        length = float(np.linalg.norm(step))
        improved = outcome.feasible and outcome.value < self.current.value
        if self.stage in ("free-space", "gauss-newton"):
            self.stage = self._after_openings if self.stage == "free-space" else "model"
            if improved:
                self.current = outcome
            elif not outcome.feasible:  # the model's steps stay well short of it
                self.radius = min(self.radius, 0.25 * length)
            return
        if not outcome.feasible:
            self.radius = 0.25 * length  # infeasible: back off, learn nothing
            return
        actual = self.current.value - outcome.value
        ratio = actual / self._predicted if self._predicted > 0 else 0.0
        if improved:
            self.rejections = 0
            self.current = outcome
            if ratio > 0.75 and length > 0.8 * self.radius:
                self.radius *= 2.0
            elif ratio < 0.25:
                self.radius = 0.5 * min(self.radius, max(length, 0.5 * self.radius))
            return
        self.radius = 0.5 * min(self.radius, max(length, 0.5 * self.radius))
        self.rejections += 1
        if self.refresh and self.rejections >= 2:
            self.rejections = 0
            self.stage = "refresh"

    @property
    def _after_openings(self) -> str:
        """After θ₀ and free space: the model if a recorded trial can teach it, else the probes."""
        learnable = self.predict is not None and learned_environment(self.points) is not None
        return "model" if learnable else "probe"

    def _difference_jacobian(self, outcomes: list[TrialOutcome]) -> None:
        """Forward differences; a probe better than θ becomes the current θ."""
        assert self.current is not None and self.current.residual is not None
        r0 = self.current.residual
        columns = []
        for j, outcome in enumerate(outcomes):
            h = outcome.theta[j] - self.current.theta[j]
            if outcome.feasible and outcome.residual is not None:
                columns.append((outcome.residual - r0) / h)
            else:
                columns.append(np.zeros_like(r0))  # an infeasible probe tells nothing
        self.jacobian = np.column_stack(columns)
        better = [o for o in outcomes if o.feasible and o.value < self.current.value]
        if better:
            self.current = min(better, key=lambda o: o.value)

    @property
    def converged(self) -> bool:
        """True once the trust region is smaller than ``tolerance`` (or the learner stopped)."""
        return bool(self.stop_reason) or (self.stage == "model" and self.radius < self.tolerance)

    def converged_because(self) -> str:  # noqa: D102 - see Learner.convergence
        return f"its trust region shrank to Δ = {self.radius:.2g} < tolerance {self.tolerance:g}"


def fitted_quadratic(learner: TrustRegionLearner) -> tuple[np.ndarray, np.ndarray]:
    """Gradient and Hessian of the quadratic fitted to the learner's trials nearest its θ."""
    assert learner.current is not None
    c, n = learner.current, len(learner.current.theta)
    others = sorted(
        (p for p in learner.points if p is not c),
        key=lambda p: float(np.linalg.norm(p.theta - c.theta)),
    )[: learner.fit_points]
    upper = np.triu_indices(n)
    rows, values = [], []
    for p in others:
        d = p.theta - c.theta
        quadratic = np.outer(d, d)[upper] * np.where(upper[0] == upper[1], 0.5, 1.0)
        w = 1.0 / max(float(np.linalg.norm(d)) / learner.radius, 1.0)  # far points count less
        rows.append(w * np.concatenate([d, quadratic]))
        values.append(w * (p.value - c.value))
    # the prior: H ≈ H₀, weighted like a fraction of one trial at distance Δ
    weight = learner.prior_weight * learner.radius**2
    for k in range(len(upper[0])):
        row = np.zeros(n + len(upper[0]))
        row[n + k] = weight
        rows.append(row)
        values.append(weight * learner.prior_hessian[upper[0][k], upper[1][k]])
    coefficients = np.linalg.lstsq(np.array(rows), np.array(values), rcond=None)[0]
    H = np.zeros((n, n))
    H[upper] = coefficients[n:]
    H = H + np.triu(H, 1).T
    return coefficients[:n], H


def learned_environment(outcomes: list[TrialOutcome]) -> LearnedEnvironment | None:
    """The environment learned from these trials, or None when there is nothing to learn from.

    Nothing: no trial recorded its path, or none measured a finite force.
    """
    rollouts = [o.rollout for o in outcomes if o.rollout is not None]
    if not rollouts:
        return None
    try:
        return LearnedEnvironment.from_rollouts(rollouts)
    except InputError:  # not one finite sample
        return None


WEAK_COLUMN = 1e-6
"""A Jacobian column past θ this much smaller than the largest one is left out of the GN step."""


def capped(step: np.ndarray, affine: int, radius: float) -> np.ndarray:
    """A Gauss–Newton step whose part past the first ``affine`` entries is at most ``radius`` long.

    θ's own part is never capped: from a θ₀ far from the task the free-space
    step must travel far. A learned impedance moves by at most a factor
    ``e^radius`` per trial.
    """
    length = float(np.linalg.norm(step[affine:]))
    if length <= radius:
        return step
    step = step.copy()
    step[affine:] *= radius / length
    return step


def informative(J: np.ndarray, affine: int) -> np.ndarray:
    """``J`` without the columns past the first ``affine`` that the residuals barely feel.

    A learned impedance on an axis the path never moves along changes ρ by
    rounding only; its column would make the Gauss–Newton step enormous.
    Zeroed, the least-norm step leaves it be.
    """
    if affine >= J.shape[1]:
        return J
    norms = np.linalg.norm(J, axis=0)
    weak = norms < WEAK_COLUMN * norms.max()
    weak[:affine] = False
    return np.where(weak[None, :], 0.0, J)


def free_space_jacobian(
    free_space: Callable[[np.ndarray], np.ndarray],
    theta: np.ndarray,
    affine: int,
    difference: float,
) -> np.ndarray:
    """``∂ρ/∂θ`` of the free-space model at θ, without a trial.

    Exact in the first ``affine`` coordinates, in which the model's ρ is
    affine (the reference's θ: unit steps from 0); forward differences of
    relative size ``difference`` in the others (a learned impedance).
    """
    n = len(theta)
    base = theta.copy()
    base[:affine] = 0.0
    rows = [base] + [base + e for e in np.eye(n)[:affine]]
    steps = difference * np.maximum(1.0, np.abs(theta[affine:]))
    if len(steps):
        rows += [theta] + [theta + h * e for h, e in zip(steps, np.eye(n)[affine:], strict=True)]
    rho = free_space(np.vstack(rows))
    exact = (rho[1 : 1 + affine] - rho[0]).T
    if not len(steps):
        return exact
    return np.hstack([exact, (rho[affine + 2 :] - rho[affine + 1]).T / steps])


def _gauss_newton(J: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """The step minimising ``|ρ + J d|``."""
    return -np.linalg.lstsq(J, residual, rcond=None)[0]


def _trust_region_step(g: np.ndarray, H: np.ndarray, radius: float) -> np.ndarray:
    """Minimise ``gᵀd + ½ dᵀHd`` subject to ``|d| ≤ radius`` (Moré–Sorensen by bisection)."""
    eigenvalues, U = np.linalg.eigh(H)
    g_rotated = U.T @ g

    def step(mu: float) -> np.ndarray:
        return -U @ (g_rotated / (eigenvalues + mu))

    if eigenvalues[0] > 0 and np.linalg.norm(step(0.0)) <= radius:
        return step(0.0)  # the model's minimiser lies inside
    low = max(0.0, -eigenvalues[0]) + 1e-15 * max(1.0, abs(eigenvalues[-1]))
    high = low + 1.0
    while np.linalg.norm(step(high)) > radius:
        high = low + 2.0 * (high - low)
    for _ in range(100):
        mid = 0.5 * (low + high)
        if np.linalg.norm(step(mid)) > radius:
            low = mid
        else:
            high = mid
    d = step(high)
    return d * min(1.0, radius / max(float(np.linalg.norm(d)), 1e-300))
