"""The trust region's predicted steps: a pattern of candidates refined around the best.

The trust-region learner (:mod:`~ilc_pin.learning.trust_region`) chooses
its step by predicting trials in the environment it learned. The
candidates: the quadratic model's step and a pattern of steps of length
Δ/3, 2Δ/3 and Δ; then finer patterns around the best, of Δ/6, Δ/12, ...
(:data:`REFINEMENTS` of them), each around the best so far.

Why the finer patterns: with Δ = 0.8 the finest candidates (Δ/6) all lay
0.13 from the best coarse one, and the paper's case at K_s = 10 from
θ₀ = [0, 0] sat four trials 1.3 % above its optimum, 0.1 away, taking the
quadratic model's steps of 10⁻⁴ while the prediction knew the way down.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..environments.base import Environment

REFINEMENTS = 4
"""Finer patterns of predicted steps around the best, of Δ/6, Δ/12, Δ/24 and Δ/48."""


def predicted_step(
    predict: Callable[[np.ndarray, Environment], np.ndarray],
    environment: Environment,
    theta: np.ndarray,
    quadratic_step: np.ndarray,
    radius: float,
) -> tuple[np.ndarray, float]:
    """The step within ``radius`` from ``theta`` predicted best, and its predicted decrease of V.

    Args:
        predict: ``(θ batch (P, n_θ), environment) ↦ V (P,)``.
        environment: The environment learned from the trials.
        theta: The incumbent θ, (n_θ,).
        quadratic_step: The quadratic model's step, (n_θ,): one candidate.
        radius: The trust radius Δ (θ units).

    Returns:
        ``(step, decrease)``: the step, and V at ``theta`` less V after it
        as predicted (0 where that is not a finite decrease).
    """
    n = len(theta)
    coarse = np.vstack(
        [np.zeros(n), quadratic_step]
        + [fraction * radius * directions(n, 12) for fraction in (1 / 3, 2 / 3, 1.0)]
    )
    values = predict(theta + coarse, environment)
    k = 1 + int(np.argmin(values[1:]))
    step, value = coarse[k], float(values[k])
    for level in range(REFINEMENTS):
        fine = step + radius / (6 * 2**level) * directions(n, 8)
        fine *= np.minimum(1.0, radius / np.linalg.norm(fine, axis=1))[:, None]
        fine_values = predict(theta + fine, environment)
        if fine_values.min() < value:
            step, value = fine[int(np.argmin(fine_values))], float(fine_values.min())
    decrease = float(values[0]) - value
    return step, decrease if np.isfinite(decrease) and decrease > 0 else 0.0


def predicted_to_raise(
    predict: Callable[[np.ndarray, Environment], np.ndarray],
    environment: Environment,
    theta: np.ndarray,
    step: np.ndarray,
    radius: float,
) -> bool:
    """True if the learned environment predicts that the free-space step raises V.

    The free-space model knows the target impedance but not the
    environment, so its Gauss–Newton step cancels the tracking error the
    environment caused: from a θ₀ that already reproduces the task next to
    a stiff ball it presses the reference into the ball (V 7.7 → 19.1 on
    the generic UR5e). A step longer than Δ goes where the trials did not:
    the prediction is not trusted there (from the paper's θ₀ = [5, 3] at
    Q = 1, R = 100 it called the step that lowers V from 38.1 to 33.6 one
    to 43.9), and False is returned.

    Args:
        predict: ``(θ batch (P, n_θ), environment) ↦ V (P,)``.
        environment: The environment learned from the trials.
        theta: The incumbent θ, (n_θ,).
        step: The free-space step, (n_θ,).
        radius: The trust radius Δ (θ units).
    """
    if np.linalg.norm(step) > radius:
        return False
    before, after = predict(np.vstack([theta, theta + step]), environment)
    return not after < before


def directions(n: int, count: int) -> np.ndarray:
    """Unit vectors spread over the sphere in ``n`` dimensions, shape (k, n).

    ``count`` evenly spaced angles for n = 2; the ± axes for n = 1 and,
    with ``count`` fixed pseudo-random directions, for n ≥ 3.
    """
    if n == 2:
        angles = 2 * np.pi * np.arange(count) / count
        return np.column_stack([np.cos(angles), np.sin(angles)])
    axes = np.vstack([np.eye(n), -np.eye(n)])
    if n == 1:
        return axes
    spread = np.random.default_rng(0).normal(size=(count, n))
    return np.vstack([axes, spread / np.linalg.norm(spread, axis=1, keepdims=True)])
