"""Environments (divergent field, wall, soft body, user callables) and the force sensor."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import relative_error

from ilc_pin.environments import (
    CallableEnvironment,
    DivergentField,
    Environment,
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


# -------------------------------------------------------- symbolic forms


def symbolic_function(env: Environment, m: int) -> ca.Function:
    """``(x, xdot, params) -> f`` of an environment for an m-dimensional task."""
    x, xdot = ca.SX.sym("x", m), ca.SX.sym("xdot", m)
    params = ca.SX.sym("params", env.parameter_vector().size)
    return ca.Function("env", [x, xdot, params], [env.symbolic_force(x, xdot, params)])


def symbolic_cases() -> list[tuple[Environment, np.ndarray, np.ndarray]]:
    """(environment, box low, box high) with the box around the field's active region."""
    return [
        (NoEnvironment(2), -np.ones(2), np.ones(2)),
        (NoEnvironment(3), -np.ones(3), np.ones(3)),
        (DivergentField([-0.1, 0.25], 0.3, 100.0), [-0.5, -0.15], [0.3, 0.65]),
        (DivergentField([0.2, -0.1, 0.4], 0.3, 500.0), [-0.2, -0.5, 0.0], [0.6, 0.3, 0.8]),
        (Wall([0.1, 0.2], [3.0, 4.0], 2000.0, 30.0), [-0.1, 0.0], [0.3, 0.4]),
        (Wall([0.0, 0.1, 0.3], [1.0, -2.0, 2.0], 1500.0, 20.0), [-0.2, -0.1, 0.1], [0.2, 0.3, 0.5]),
        (SoftBody([0.0, 0.0], [1.0, 2.0], 800.0, 5.0), [-0.25, -0.25], [1.25, 2.25]),
        (
            SoftBody([0.0, 0.0, 0.0], [1.0, 2.0, 3.0], 800.0, 5.0),
            -0.25 * np.ones(3),
            [1.25, 2.25, 3.25],
        ),
    ]


def special_points(env: Environment) -> list[np.ndarray]:
    """Points where a convention decides: exact centre, surfaces, ties between faces."""
    if isinstance(env, DivergentField):
        c, u = env.center, np.eye(env.dim)[0]
        return [c.copy(), c + env.radius * u, c + 0.5 * env.radius * u]
    if isinstance(env, Wall):
        return [env.point.copy(), env.point - 0.125 * env.normal]
    if isinstance(env, SoftBody):
        lo, hi = env.lower, env.upper
        mixed = lo + 0.25
        mixed[0] = hi[0] - 0.25  # as deep below the upper x face as below the lower y face
        # corners (outside), ties among lower faces, among upper faces, lower and upper x
        return [lo.copy(), hi.copy(), lo + 0.25, hi - 0.25, (lo + hi) / 2, mixed]
    return [np.zeros(env.dim)]


@pytest.mark.parametrize("case", range(len(symbolic_cases())))
def test_symbolic_force_equals_numeric(case: int) -> None:
    """200 random points and the special ones, one by one and as a batch, for m = dim and 6."""
    env, low, high = symbolic_cases()[case]
    assert env.supports_symbolic
    rng = np.random.default_rng(case)
    points = np.vstack([special_points(env), rng.uniform(low, high, size=(200, env.dim))])
    params = env.parameter_vector()
    inside = 0
    for m in sorted({env.dim, 6}):
        f = symbolic_function(env, m)
        x = rng.normal(size=(len(points), m))  # positions first, the rest arbitrary
        x[:, : env.dim] = points
        xdot = 3.0 * rng.normal(size=x.shape)  # fast enough that damping sometimes wins
        for xi, vi in zip(x, xdot, strict=True):
            expected = env.force(xi, vi, 0.0)
            got = np.array(f(xi, vi, params)).ravel()
            assert relative_error(got, expected) < 1e-12
            assert np.all(got[env.dim :] == 0)
            inside += bool(np.any(expected != 0))
        batch = np.array(f.map(len(x))(x.T, xdot.T, np.tile(params[:, None], len(x)))).T
        assert relative_error(batch, env.force(x, xdot, 0.0)) < 1e-12
    if not isinstance(env, NoEnvironment):
        assert 20 < inside < 2 * len(points) - 20  # both regions sampled


def test_soft_body_ties_pick_the_first_face_like_argmin() -> None:
    body = SoftBody([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 100.0)
    f = symbolic_function(body, 3)
    for p, normal in [
        ([0.25, 0.25, 0.25], [-1, 0, 0]),  # x-lower, y-lower, z-lower tie
        ([0.75, 0.25, 0.25], [0, -1, 0]),  # y-lower ties with x-upper and z-lower: y-lower first
        ([0.75, 0.75, 0.75], [1, 0, 0]),  # the upper faces tie
        ([0.5, 0.5, 0.5], [-1, 0, 0]),  # all six tie
    ]:
        got = np.array(f(p, ZERO3, body.parameter_vector())).ravel()
        depth = min(min(p), 1 - max(p))
        assert got == pytest.approx(100.0 * depth * np.array(normal, dtype=float), abs=1e-15)
        assert got == pytest.approx(body.force(np.array(p), ZERO3, 0.0), abs=1e-15)


def test_symbolic_function_serves_a_parameter_sweep() -> None:
    """One function per structure: other stiffness, radius, centre give the other field's force."""
    built = DivergentField([0.0, 0.0], 0.3, 100.0)
    f = symbolic_function(built, 2)
    rng = np.random.default_rng(8)
    for stiffness, radius, center in [(10.0, 0.2, [0.1, 0.0]), (500.0, 0.5, [-0.2, 0.3])]:
        other = DivergentField(center, radius, stiffness)
        assert other.symbolic_key == built.symbolic_key == "DivergentField-2d"
        for p in rng.uniform(-0.6, 0.6, size=(50, 2)):
            got = np.array(f(p, ZERO2, other.parameter_vector())).ravel()
            assert relative_error(got, other.force(p, ZERO2, 0.0)) < 1e-12
    keys = {env.symbolic_key for env, _, _ in symbolic_cases()}
    assert len(keys) == len(symbolic_cases())  # class and dimension tell them apart


def test_symbolic_force_errors() -> None:
    user = as_environment(lambda x, xdot, t: -x, 2)
    assert not user.supports_symbolic
    x = ca.SX.sym("x", 2)
    with pytest.raises(IlcPinError, match="CallableEnvironment has no symbolic"):
        user.symbolic_force(x, x, ca.SX.sym("p", 0))
    with pytest.raises(IlcPinError, match="no symbolic"):
        user.parameter_vector()
    with pytest.raises(IlcPinError, match="no symbolic"):
        _ = user.symbolic_key
    field = DivergentField([0.0, 0.0, 0.0], 0.3, 100.0)
    with pytest.raises(IlcPinError, match="3 dimensions"):
        field.symbolic_force(x, x, ca.SX.sym("p", 5))
    y = ca.SX.sym("y", 3)
    with pytest.raises(IlcPinError, match="takes 5 parameters"):
        field.symbolic_force(y, y, ca.SX.sym("p", 4))
