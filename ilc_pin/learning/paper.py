"""The paper's learning law ``θ⁺ = θ − σ V(θ)`` (eq. 12) with the learning rate of Remark 2."""

from __future__ import annotations

import numpy as np

from ..arrays import checked_number
from ..errors import InputError
from .learner import Learner
from .outcome import TrialOutcome


class PaperLearner(Learner):
    """The paper's law ``θ⁺ = θ − σ V(θ)`` (eq. 12) with Remark 2's learning rate.

    Remark 2: estimate ``|g|`` by the secant of the last two trials
    (eq. 14), form two learning rates ``σ = ±κ / |g|`` (so that
    ``|1 − g σ| = |1 − κ| < 1`` for ``0 < κ < 2``), try both, keep the lower
    ``V``. Each iteration is therefore two trials. The secant of the next
    iteration is the one between those two trials, a central difference
    around the current θ. The first iteration uses ``σ = ±σ₀``.

    **Vector θ.** ``θ − σ V`` is ill-posed for a vector θ with a scalar σ
    (see docs/method.md §9). The interpretation implemented here applies the scalar
    law to one coordinate per iteration, cycling through the coordinates;
    each coordinate keeps its own secant estimate ``|g_j|`` from its last
    pair of trials (σ₀ before its first visit).

    **Not monotone.** The law drives V towards 0, but the optimum
    ``V* > 0``: near it, the step ``κ V / |g|`` stays finite while the true
    gradient vanishes, so θ overshoots and V can rise again. ``safeguard=True``
    refuses a step whose two candidates both raise V (θ stays, κ halves).

    **Failed trials.** A candidate that fails (or whose V is not finite) is
    infeasible: it never becomes θ and gives no secant. When both fail, κ_j
    halves and so does the σ₀ step of that coordinate (it is scaled by
    ``κ_j / κ``), so the law backs off towards θ. It never proposes a θ that
    is not finite: if its next step would not be, it stops
    (:attr:`~ilc_pin.learning.learner.Learner.stop_reason` says why).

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
        kappa = checked_number(
            kappa, "kappa", low=0.0, high=2.0, low_open=True, hint="|1 − gσ| < 1"
        )
        if kappa == 2.0:
            raise InputError(f"kappa must be in (0, 2) for |1 − gσ| < 1, got {kappa}")
        self.sigma0 = checked_number(sigma0, "sigma0", low=0.0, low_open=True)
        n = len(self.theta0)
        self.kappa = np.full(n, float(kappa))
        self.kappa0 = float(kappa)
        self.safeguard = safeguard
        self.slope: list[float | None] = [None] * n  # |g_j| estimates
        self.current: TrialOutcome | None = None  # θ^i and V(θ^i)
        self.coordinate = 0

    def propose(self) -> np.ndarray:
        """``θ₀`` first; then the two candidates ``θ − σ± V`` along one coordinate."""
        if self.current is None:
            start = self.theta0 if not self.history else self.backed_off(self.history[-1].theta)
            return start[None, :]
        return self._candidates(self.coordinate)

    def _candidates(self, j: int) -> np.ndarray:
        """``θ ∓ σ V`` along coordinate ``j`` (eq. 12, σ = ±κ/|g| of Remark 2, or ±σ₀).

        ``σ₀`` is scaled by ``κ_j/κ₀`` too, so that the first step of a
        coordinate also halves each time both its candidates fail. A secant
        step that is not finite (``|g|`` underflowed) falls back to ``σ₀``.
        """
        assert self.current is not None
        V = self.current.value
        g = self.slope[j]
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            fallback = self.kappa[j] / self.kappa0 * self.sigma0 * V
            step = fallback if g is None or g == 0 else self.kappa[j] * V / g  # eq. (12)
            if not np.isfinite(step):
                step = fallback
            direction = np.zeros(len(self.theta0))
            direction[j] = 1.0
            theta = self.current.theta
            return np.array([theta - step * direction, theta + step * direction])

    def _update(self, outcomes: list[TrialOutcome]) -> None:
        self._expect(outcomes, 1 if self.current is None else 2)
        if self.current is None:
            if outcomes[0].feasible:
                self.current = outcomes[0]
                self._check_next()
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
        self._check_next()

    def _check_next(self) -> None:
        """Stop if the next candidates would not be finite, or would not move."""
        assert self.current is not None
        candidates = self._candidates(self.coordinate)
        where = f"from θ = {self.current.theta.tolist()} (V = {self.current.value:.4g})"
        if not np.all(np.isfinite(candidates)):
            self.stop(f"the paper law's next step {where} is not finite: σ V overflowed")
        elif np.array_equal(candidates[0], candidates[1]):
            self.stop(f"the paper law's next step {where} is 0: V or κ vanished")
