"""Target impedance: the Ξ/Ω factorisation, its errors, the corrected filter and the ideal plant."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.environments import DivergentField, NoEnvironment
from ilc_pin.errors import IlcPinError, UnstableGains
from ilc_pin.sim.ideal import simulate_ideal


def roots(c: float, g: float) -> tuple[float, float]:
    """Larger and smaller root of s² − c s + g = 0, by the quadratic formula."""
    d = np.sqrt(c * c - 4 * g)
    return (c + d) / 2, (c - d) / 2


def check_factors(imp: TargetImpedance) -> None:
    assert imp.Xi + imp.Omega == pytest.approx(imp.C_prime, abs=1e-10)
    assert imp.Xi @ imp.Omega == pytest.approx(imp.G_prime, abs=1e-10)
    assert np.linalg.eigvals(imp.Xi).real.min() > 0
    assert np.linalg.eigvals(imp.Omega).real.min() > 0


# ------------------------------------------------------------ factorisation


def test_paper_simulation_gains() -> None:
    imp = TargetImpedance.create(0.1, 0.5, 0.6, dim=2, xi="larger")
    assert imp.C_prime == pytest.approx(5 * np.eye(2))
    assert imp.G_prime == pytest.approx(6 * np.eye(2))
    assert imp.Xi == pytest.approx(3 * np.eye(2))
    assert imp.Omega == pytest.approx(2 * np.eye(2))
    check_factors(imp)


def test_paper_experiment_gains() -> None:
    imp = TargetImpedance.create(1.0, 11.0, 30.0, dim=2, xi="smaller")
    assert imp.Xi == pytest.approx(5 * np.eye(2))
    assert imp.Omega == pytest.approx(6 * np.eye(2))
    check_factors(imp)


def test_diagonal_and_matrix_gains() -> None:
    M, C, G = np.array([0.1, 1.0, 2.0]), np.array([0.5, 11.0, 10.0]), np.array([0.6, 30.0, 8.0])
    for gains in [(M, C, G), (np.diag(M), np.diag(C), np.diag(G))]:
        imp = TargetImpedance.create(*gains, dim=3, xi="larger")
        big = [roots(c / m, g / m)[0] for m, c, g in zip(M, C, G, strict=True)]
        assert np.diag(imp.Xi) == pytest.approx(big)  # 3, 6, 4 by hand
        assert big == pytest.approx([3, 6, 4])
        check_factors(imp)


def test_rotated_diagonal_gains_3d() -> None:
    R = Rotation.from_euler("xyz", [0.4, -1.1, 0.7]).as_matrix()
    m, c, g = np.array([0.5, 1.0, 2.0]), np.array([3.0, 7.0, 10.0]), np.array([2.0, 12.0, 8.0])
    for xi in ("larger", "smaller"):
        imp = TargetImpedance.create(
            R @ np.diag(m) @ R.T, R @ np.diag(c) @ R.T, R @ np.diag(g) @ R.T, dim=3, xi=xi
        )
        pick = 0 if xi == "larger" else 1
        xi_axes = [roots(ci / mi, gi / mi)[pick] for mi, ci, gi in zip(m, c, g, strict=True)]
        assert imp.Xi == pytest.approx(R @ np.diag(xi_axes) @ R.T, abs=1e-10)
        assert imp.C_prime == pytest.approx(R @ np.diag(c / m) @ R.T, abs=1e-12)
        check_factors(imp)


# ------------------------------------------------------------------ errors


def test_complex_roots_name_the_axis() -> None:
    # axis 1: C_D² = 1 < 4 M_D G_D = 24
    with pytest.raises(UnstableGains, match="axis 1"):
        TargetImpedance.create(1.0, [5.0, 1.0], [6.0, 6.0], dim=2)


def test_non_commuting_gains() -> None:
    C = np.array([[3.0, 1.0], [1.0, 3.0]])
    G = np.diag([1.0, 2.0])
    assert not np.allclose(C @ G, G @ C)
    with pytest.raises(UnstableGains):
        TargetImpedance.create(1.0, C, G, dim=2)


def test_wrong_shape_and_bad_inertia() -> None:
    with pytest.raises(IlcPinError, match="C_D"):
        TargetImpedance.create(1.0, np.ones(3), 1.0, dim=2)
    with pytest.raises(IlcPinError):
        TargetImpedance.create(np.ones((3, 2)), 5.0, 6.0, dim=2)
    with pytest.raises(IlcPinError, match="positive definite"):
        TargetImpedance.create([1.0, -1.0], 5.0, 6.0, dim=2)
    with pytest.raises(IlcPinError):
        TargetImpedance.create(np.zeros((2, 2)), 5.0, 6.0, dim=2)


# ------------------------------------------- filter (docs/method.md §2)

W = np.array([[1.3, 2.1, 0.7], [0.9, 1.7, 2.9]])  # frequencies per axis
PHASE = np.array([[0.2, 1.0, -0.5], [0.6, -1.2, 0.3]])


def sines(t: np.ndarray, amp: float, shift: float, order: int = 0) -> np.ndarray:
    """Σ amp sin(w t + φ + shift) per axis and its `order`-th derivative, shape (2, len(t))."""
    t = np.atleast_1d(t)
    arg = W[:, :, None] * t + PHASE[:, :, None] + shift + order * np.pi / 2
    return (amp * W[:, :, None] ** order * np.sin(arg)).sum(axis=1)


@pytest.mark.parametrize("in_filter", ["Omega", "Xi"])
def test_filter_identity(in_filter: str) -> None:
    R = Rotation.from_euler("z", 0.8).as_matrix()[:2, :2]
    imp = TargetImpedance.create(
        0.5, R @ np.diag([3.0, 7.0]) @ R.T, R @ np.diag([2.0, 12.0]) @ R.T, 2
    )
    Xi, Om, Cp, Gp, Fp = imp.Xi, imp.Omega, imp.C_prime, imp.G_prime, imp.F_prime
    assert not np.allclose(Xi, Om)
    A = Om if in_filter == "Omega" else Xi

    def rhs(t: float, xa: np.ndarray) -> np.ndarray:
        return -A @ xa + Gp @ sines(t, 0.3, 1.0)[:, 0] + Fp @ sines(t, 2.0, 2.0)[:, 0]

    t = np.linspace(0.0, 4.0, 4001)
    sol = solve_ivp(rhs, (0, 4), [0.1, -0.2], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-12)
    xa = sol.y
    x, xd, xdd = (sines(t, 0.5, 0.0, k) for k in range(3))
    xr, f = sines(t, 0.3, 1.0), sines(t, 2.0, 2.0)
    e = xdd + Cp @ xd + Gp @ (x - xr) - Fp @ f
    eps = xd + Xi @ x - xa
    eps_dot = np.gradient(eps, t, axis=1, edge_order=2)
    gap = (eps_dot + Om @ eps - e)[:, 1:-1]
    if in_filter == "Omega":
        assert np.abs(gap).max() < 1e-5 * np.abs(e).max()
    else:  # the paper's printed eq. 16 is off by exactly (Ξ − Ω) x_a
        assert np.abs(gap).max() > 0.1 * np.abs(e).max()
        assert gap == pytest.approx(((Xi - Om) @ xa)[:, 1:-1], abs=1e-5 * np.abs(e).max())


# -------------------------------------------------------------- ideal plant


def test_ideal_step_response_closed_form() -> None:
    imp = TargetImpedance.create([0.1, 1.0], [0.5, 11.0], [0.6, 30.0], dim=2)
    c = np.array([0.2, -0.15])
    ro = simulate_ideal(imp, NoEnvironment(2), lambda t: c, 3.0, np.zeros(2))
    assert ro.status == "ok"
    for axis, (a, b) in enumerate([(3.0, 2.0), (6.0, 5.0)]):
        expected = c[axis] * (1 - (b * np.exp(-a * ro.t) - a * np.exp(-b * ro.t)) / (b - a))
        assert ro.x[:, axis] == pytest.approx(expected, abs=1e-8)
    assert np.all(ro.f_ext == 0)


@pytest.mark.parametrize("stiffness", [10.0, 100.0, 500.0])
def test_ideal_rollout_obeys_eq_6_in_divergent_field(stiffness: float) -> None:
    M, C, G = 0.1, 0.5, 0.6
    imp = TargetImpedance.create(M, C, G, dim=2)
    field = DivergentField([-0.1, 0.25], 0.3, stiffness)
    task = lambda t: t**2 / 16 * np.array([0.0, 0.5])  # noqa: E731
    dt = 5e-4  # the residual below is the O(dt²) error of the central difference
    ro = simulate_ideal(imp, field, task, 4.0, np.zeros(2), dt=dt)
    r = np.linalg.norm(ro.x - field.center, axis=1)
    assert r[0] < 0.3 and r.max() > 0.3  # starts inside the field, leaves it
    xdd = (ro.xdot[2:] - ro.xdot[:-2]) / (2 * dt)
    resid = M * xdd + C * ro.xdot[1:-1] + G * (ro.x[1:-1] - ro.x_r[1:-1]) - ro.f_ext[1:-1]
    inside = r <= 0.3
    crossing = np.flatnonzero(inside[1:] != inside[:-1])
    keep = np.ones(len(resid), dtype=bool)
    for k in crossing:
        keep[max(k - 3, 0) : k + 3] = False
    scale = np.abs(ro.f_ext).max()
    assert np.abs(resid[keep]).max() < 1e-3 * scale


def test_rotated_gains_with_a_tied_combination_factorise() -> None:
    """c₂ − c₁ = 0.618 (g₁ − g₂) ties the first trial combination; still factorised."""
    angle = 0.5
    R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    a = 0.6180339887
    c, g = np.array([5.0, 5.0 + 2 * a]), np.array([6.0, 4.0])
    imp = TargetImpedance.create(1.0, R @ np.diag(c) @ R.T, R @ np.diag(g) @ R.T, dim=2)
    assert np.allclose(imp.Xi + imp.Omega, imp.C_prime)
    assert np.allclose(imp.Xi @ imp.Omega, imp.G_prime)
