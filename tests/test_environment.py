"""Environments (divergent field, wall, soft body, user callables) and the force sensor."""

from __future__ import annotations

import numpy as np
import pytest

from ilc_pin.environment import (
    CallableEnvironment,
    DivergentField,
    ForceSensor,
    NoEnvironment,
    SoftBody,
    Wall,
    as_environment,
)
from ilc_pin.errors import IlcPinError

ZERO2, ZERO3 = np.zeros(2), np.zeros(3)


def divergent(p: np.ndarray, center: np.ndarray, r0: float, ks: float) -> np.ndarray:
    """Eq. 45 written out: K_s (r₀ − r) n̂ inside the ball, 0 outside."""
    r = np.sqrt(np.sum((p - center) ** 2))
    if r > r0 or r == 0:
        return np.zeros_like(p)
    return ks * (r0 - r) * (p - center) / r


# --------------------------------------------------------- divergent field


@pytest.mark.parametrize("center", [[-0.1, 0.25], [0.2, -0.1, 0.4]])
def test_divergent_field_formula(center: list[float]) -> None:
    c, r0, ks = np.array(center), 0.3, 100.0
    field = DivergentField(c, r0, ks)
    rng = np.random.default_rng(3)
    points = c + rng.uniform(-0.5, 0.5, size=(400, len(c)))
    inside = 0
    for p in points:
        f = field.force(p, np.zeros_like(p), 0.0)
        assert f == pytest.approx(divergent(p, c, r0, ks), abs=1e-12)
        d = p - c
        r = np.linalg.norm(d)
        if r > r0:
            assert np.all(f == 0)
        else:
            inside += 1
            assert f @ d > 0  # radial, outward
            assert f - (f @ d) / (d @ d) * d == pytest.approx(np.zeros_like(p), abs=1e-12)
    assert 20 < inside < 380  # both regions sampled
    assert np.all(field.force(c, np.zeros_like(c), 0.0) == 0)  # centre: undefined n̂, taken 0


def test_divergent_field_magnitude_is_linear_to_boundary() -> None:
    c = np.array([0.2, -0.1, 0.4])
    field = DivergentField(c, 0.3, 500.0)
    u = np.array([1.0, 2.0, -2.0]) / 3.0
    for s in np.linspace(0.05, 1.0, 20):
        p = c + s * 0.3 * u
        assert np.linalg.norm(field.force(p, ZERO3, 0.0)) == pytest.approx(500 * 0.3 * (1 - s))
    assert np.all(field.force(c + 0.3 * u * (1 + 1e-9), ZERO3, 0.0) == 0)


def test_divergent_field_paper_numbers() -> None:
    field = DivergentField([-0.1, 0.25], 0.3, 100.0)
    r = np.hypot(0.1, 0.25)
    assert r == pytest.approx(0.269, abs=5e-4)  # x(0) = 0 is inside the field
    f = field.force(ZERO2, ZERO2, 0.0)
    assert np.linalg.norm(f) == pytest.approx(100 * (0.3 - r))
    assert np.linalg.norm(f) == pytest.approx(3.074, abs=1e-3)
    assert f / np.linalg.norm(f) == pytest.approx(np.array([0.1, -0.25]) / r)


def test_bad_divergent_field() -> None:
    for args in [([0.0], 0.3, 1.0), ([0.0, 0.0], 0.0, 1.0), ([0.0, 0.0], 0.3, -1.0)]:
        with pytest.raises(IlcPinError):
            DivergentField(*args)


# ------------------------------------------------------ padding to the task


def test_planar_field_in_pose_task() -> None:
    field = DivergentField([-0.1, 0.25], 0.3, 100.0)
    x = np.array([0.0, 0.0, 0.7, 0.3, -0.2, 1.1])  # position xy, then z and orientation
    f = field.force(x, np.ones(6), 0.0)
    assert f.shape == (6,)
    assert f[:2] == pytest.approx(divergent(ZERO2, field.center, 0.3, 100.0))
    assert np.all(f[2:] == 0)


def test_spatial_field_on_planar_task_raises() -> None:
    field = DivergentField([0.0, 0.0, 0.0], 0.3, 100.0)
    with pytest.raises(IlcPinError, match="3 dimensions"):
        field.force(ZERO2, ZERO2, 0.0)


# -------------------------------------------------------------------- wall


def test_wall() -> None:
    K, D = 2000.0, 30.0
    n = np.array([3.0, 4.0]) / 5.0
    wall = Wall([0.1, 0.2], [3.0, 4.0], K, D)  # normal normalised by the wall
    p0 = np.array([0.1, 0.2])
    assert np.all(wall.force(p0 + 0.01 * n, ZERO2, 0.0) == 0)  # free space
    assert np.all(wall.force(p0 + 0.01 * n, -5 * n, 0.0) == 0)  # even moving towards it
    p = p0 - 0.02 * n + 0.5 * np.array([-4.0, 3.0]) / 5  # 2 cm deep, moved along the surface
    assert wall.force(p, ZERO2, 0.0) == pytest.approx(K * 0.02 * n)
    assert wall.force(p, -0.4 * n, 0.0) == pytest.approx((K * 0.02 + D * 0.4) * n)  # pushing in
    assert wall.force(p, 0.4 * n, 0.0) == pytest.approx((K * 0.02 - D * 0.4) * n)
    for speed in [1.0, 1.34, 5.0, 100.0]:  # K d − D v < 0 from v = 4/3: never pulls
        f = wall.force(p, speed * n, 0.0)
        assert f @ n >= 0
        assert f == pytest.approx(max(0.0, K * 0.02 - D * speed) * n)


# --------------------------------------------------------------- soft body


def test_soft_body() -> None:
    K, D = 800.0, 5.0
    body = SoftBody([0.0, 0.0, 0.0], [1.0, 2.0, 3.0], K, D)
    for p in [[-0.1, 1.0, 1.0], [0.5, 2.5, 1.0], [0.5, 1.0, 3.0], [1.0, 1.0, 1.0]]:
        assert np.all(body.force(np.array(p), ZERO3, 0.0) == 0)  # outside or on the surface
    # (point, outward normal of the nearest face, depth)
    cases = [
        ([0.1, 1.0, 1.5], [-1, 0, 0], 0.1),
        ([0.5, 1.95, 1.5], [0, 1, 0], 0.05),
        ([0.5, 1.0, 2.7], [0, 0, 1], 0.3),
        ([0.6, 0.8, 0.2], [0, 0, -1], 0.2),
        ([0.93, 1.0, 1.5], [1, 0, 0], 0.07),
    ]
    for p, normal, depth in cases:
        p, normal = np.array(p), np.array(normal, dtype=float)
        assert body.force(p, ZERO3, 0.0) == pytest.approx(K * depth * normal)
        inward = body.force(p, -0.3 * normal, 0.0)
        assert inward == pytest.approx((K * depth + D * 0.3) * normal)
        assert body.force(p, 1e3 * normal, 0.0) == pytest.approx(ZERO3)  # never pulls
        sideways = np.cross(normal, [1.0, 1.0, 1.0])
        assert body.force(p, sideways, 0.0) == pytest.approx(K * depth * normal)


# ------------------------------------------------------- user callables


def test_callable_environment() -> None:
    env = as_environment(lambda x, xdot, t: -50 * x - 2 * xdot + t, 3)
    assert isinstance(env, CallableEnvironment)
    x, v = np.array([0.1, -0.2, 0.3]), np.array([1.0, 0.0, -1.0])
    assert env.force(x, v, 0.5) == pytest.approx([-5 - 2 + 0.5, 10 + 0.5, -15 + 2 + 0.5])
    with pytest.raises(IlcPinError, match=r"\(x, xdot, t\)"):
        CallableEnvironment(lambda x: x, 3)
    with pytest.raises(IlcPinError, match=r"\(x, xdot, t\)"):
        as_environment(lambda x, xdot, t, extra: x, 3)
    bad = as_environment(lambda x, xdot, t: np.zeros(2), 3)  # fine until called
    with pytest.raises(IlcPinError, match="shape"):
        bad.force(x, v, 0.0)


def test_as_environment_passthrough_and_none() -> None:
    free = as_environment(None, 3)
    assert isinstance(free, NoEnvironment) and free.dim == 3
    assert np.all(free.force(np.ones(3), np.ones(3), 0.0) == 0)
    wall = Wall([0.0, 0.0], [0.0, 1.0], 1.0)
    assert as_environment(wall, 2) is wall
    with pytest.raises(IlcPinError):
        as_environment(42, 2)


# ---------------------------------------------------------------- sensor


def test_sensor_bias() -> None:
    f = np.array([1.0, -2.0, 0.5])
    assert ForceSensor(bias=0.25).measure(f) == pytest.approx(f + 0.25)
    assert ForceSensor(bias=[0.1, 0.2, -0.3]).measure(f) == pytest.approx([1.1, -1.8, 0.2])


def test_sensor_noise_seeded_and_reset() -> None:
    f = np.array([1.0, -2.0, 0.5])
    sensor = ForceSensor(noise_std=0.3, bias=0.1, seed=11)
    first = np.array([sensor.measure(f) for _ in range(5)])
    sensor.reset()
    again = np.array([sensor.measure(f) for _ in range(5)])
    assert np.array_equal(first, again)
    twin = ForceSensor(noise_std=0.3, bias=0.1, seed=11)
    assert np.array_equal(np.array([twin.measure(f) for _ in range(5)]), first)
    other = ForceSensor(noise_std=0.3, bias=0.1, seed=12)
    assert not np.allclose(np.array([other.measure(f) for _ in range(5)]), first)


def test_sensor_noise_statistics() -> None:
    f = np.array([1.0, -2.0, 0.5])
    sensor = ForceSensor(noise_std=0.3, bias=[0.1, 0.0, -0.2], seed=5)
    draws = np.array([sensor.measure(f) for _ in range(20000)])
    # standard error of the std is σ/√(2N) ≈ 0.0015, of the mean σ/√N ≈ 0.002
    assert draws.std(axis=0) == pytest.approx([0.3] * 3, abs=0.01)
    assert draws.mean(axis=0) == pytest.approx(f + [0.1, 0.0, -0.2], abs=0.01)
    with pytest.raises(IlcPinError):
        ForceSensor(noise_std=-1.0)


def test_builtin_callable_without_signature_is_accepted() -> None:
    """Built-in callables may have no Python signature: accepted, and checked on use."""
    env = as_environment(print, 2)  # inspect.signature(print) raises ValueError
    with pytest.raises(IlcPinError, match=r"returned shape \(\), expected \(2,\)"):
        env.force(np.array([1.0, -2.0]), np.zeros(2), 0.0)
