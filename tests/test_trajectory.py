"""References and task trajectories against the paper's closed forms (eq. 8-9, 42-43)."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest

from ilc_pin.cost import Cost
from ilc_pin.errors import IlcPinError
from ilc_pin.trajectory import Bezier, PointToPoint, QuinticBlend

T = np.linspace(0.0, 4.0, 41)


def test_bezier_degree_two_is_eq_42() -> None:
    """x_r = (t/2 − t²/8) θ + t²/16 · [0, 0.5] for N = 2, start 0, end [0, 0.5], 4 s."""
    ref = Bezier([0, 0], [0, 0.5], 2, 4.0)
    theta = np.array([5.0, 3.0])
    expected = (T / 2 - T**2 / 8)[:, None] * theta + (T**2 / 16)[:, None] * [0, 0.5]
    assert np.allclose(ref.sample(T, theta), expected, atol=1e-14)
    task = PointToPoint([0, 0], [0, 0.5], 4.0)  # eq. (43)
    assert np.allclose(task.sample(T), (T**2 / 16)[:, None] * [0, 0.5])
    assert np.allclose(ref.fit(task), 0.0, atol=1e-12)  # θ = 0 gives the task


@pytest.mark.parametrize("degree", [2, 3, 5])
def test_bezier_of_any_degree_and_dimension(degree: int) -> None:
    rng = np.random.default_rng(degree)
    start, end = rng.normal(size=(2, 3))
    ref = Bezier(start, end, degree, 2.0)
    theta = rng.normal(size=ref.n_params)
    assert ref.n_params == 3 * (degree - 1)
    x = ref.sample(np.array([0.0, 2.0]), theta)
    assert np.allclose(x[0], start) and np.allclose(x[1], end)  # fixed end points (eq. 8)
    points = np.vstack([start, theta.reshape(degree - 1, 3), end])
    t = 0.7
    rho = t / 2.0
    manual = sum(
        points[i] * comb(degree, i) * rho**i * (1 - rho) ** (degree - i) for i in range(degree + 1)
    )
    assert np.allclose(ref(t, theta), manual)
    batch = rng.normal(size=(4, ref.n_params))
    assert np.allclose(ref.sample(T[:5] / 2, batch)[:, 2], ref.sample(T[:5] / 2, batch[2]))


def test_quintic_blend_of_the_experiment() -> None:
    ref = QuinticBlend([0.60, 0.0], [0.05, 0.0], 5.0)
    t = np.linspace(0, 5, 11)
    s = t / 5
    p = 6 * s**5 - 15 * s**4 + 10 * s**3
    assert np.allclose(ref.sample(t, np.array([1.0])), np.c_[0.60 + 0.05 * p, 0 * p])
    assert ref.blend(np.array([0.0, 5.0])) == pytest.approx([0.0, 1.0])


def test_point_to_point_profiles_and_errors() -> None:
    linear = PointToPoint([0.55, 0], [0.60, 0], 5.0, "linear")
    assert linear(2.5) == pytest.approx([0.575, 0])
    quintic = PointToPoint([0, 0], [1, 1], 1.0, "quintic")
    assert quintic(0.5) == pytest.approx([0.5, 0.5])
    with pytest.raises(IlcPinError, match="unknown profile"):
        PointToPoint([0], [1], 1.0, "cubic")
    with pytest.raises(IlcPinError, match="degree >= 2"):
        Bezier([0], [1], 1, 1.0)
    with pytest.raises(IlcPinError, match="2 parameters"):
        Bezier([0, 0], [1, 1], 2, 1.0).sample(T, np.zeros(3))


def test_cost_is_eq_7() -> None:
    """V = ∫ eᵀQe + fᵀRf dt, with matrix weights, against a closed-form integral."""
    t = np.linspace(0, 2, 2001)
    x = np.c_[t, 2 * t]  # e = [t, 2t] with x_t = 0
    f = np.c_[np.ones_like(t), 0 * t]
    parts = Cost(Q=np.diag([1.0, 3.0]), R=2.0).evaluate(t, x, np.zeros_like(x), f)
    # ∫₀² t² + 3·4t² dt = 13 · 8/3; ∫₀² 2 dt = 4
    assert parts.tracking == pytest.approx(13 * 8 / 3, rel=1e-6)
    assert parts.force == pytest.approx(4.0)
    assert parts.total == pytest.approx(parts.tracking + parts.force)
