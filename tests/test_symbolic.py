"""The CasADi regressors against Pinocchio's numerics, finite differences and closed forms."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from conftest import load_arm, random_states, relative_error, two_link_closed_form

import ilc_pin
from ilc_pin.symbolic.regressors import BaseParameters, regressors
from ilc_pin.symbolic.spatial import log3

TOL = 1e-9


def test_slotine_li_equals_pinocchio_dynamics(arm: ilc_pin.Arm) -> None:
    """Y(q, v, v_r, a_r) π = M a_r + C(q, v) v_r + G with Pinocchio's crba, C and G."""
    reg = regressors(arm)
    pi = arm.inertial_parameters()
    assert reg.n_params == pi.size == 10 * arm.n_bodies
    for q, v, vr, ar in random_states(arm):
        expected = arm.mass_matrix(q) @ ar + arm.coriolis_matrix(q, v) @ vr + arm.gravity_torque(q)
        assert relative_error(reg.slotine_li(q, v, vr, ar) @ pi, expected) < TOL
        # with v_r = v, a_r = a it is plain inverse dynamics
        assert (
            relative_error(reg.slotine_li(q, v, v, ar) @ pi, arm.inverse_dynamics(q, v, ar)) < TOL
        )


def test_slotine_li_matches_pinocchio_torque_regressor(arm: ilc_pin.Arm) -> None:
    """With v_r = v the regressor matrix itself equals pin.computeJointTorqueRegressor."""
    reg = regressors(arm)
    for q, v, _, a in random_states(arm, count=5):
        expected = pin.computeJointTorqueRegressor(arm.model, arm.data, q, v, a)
        assert relative_error(reg.slotine_li(q, v, v, a), expected) < TOL


def test_momentum_and_filtered_bias(arm: ilc_pin.Arm) -> None:
    """Y_p π = M v and Y_b π = −Cᵀ v + G (docs/method.md §6)."""
    reg = regressors(arm)
    pi = arm.inertial_parameters()
    for q, v, _, _ in random_states(arm):
        M, C, G = arm.mass_matrix(q), arm.coriolis_matrix(q, v), arm.gravity_torque(q)
        assert relative_error(reg.momentum(q, v) @ pi, M @ v) < TOL
        assert relative_error(reg.filtered_bias(q, v) @ pi, -C.T @ v + G) < TOL


def test_filtered_form_reproduces_inverse_dynamics(arm: ilc_pin.Arm) -> None:
    """d/dt(Y_p π) + Y_b π = M q̈ + C q̇ + G along a trajectory (ṗ by finite differences)."""
    reg = regressors(arm)
    pi = arm.inertial_parameters()
    h = 1e-6
    for q, v, _, a in random_states(arm, count=5):
        # p(t) = M(q(t)) q̇(t) along q(t) = q + v t + ½ a t², q̇(t) = v + a t
        p_plus = reg.momentum(q + v * h + 0.5 * a * h**2, v + a * h) @ pi
        p_minus = reg.momentum(q - v * h + 0.5 * a * h**2, v - a * h) @ pi
        p_dot = (p_plus - p_minus) / (2 * h)
        lhs = p_dot + reg.filtered_bias(q, v) @ pi
        assert relative_error(lhs, arm.inverse_dynamics(q, v, a)) < 1e-6


def test_coriolis_matrix_is_christoffel_and_skew(arm: ilc_pin.Arm) -> None:
    """C from our regressor equals Pinocchio's; it is bilinear-symmetric and Ṁ − 2C is skew."""
    reg = regressors(arm)
    pi = arm.inertial_parameters()
    n = arm.nv
    zero = np.zeros(n)
    h = 1e-6
    for q, v, w, _ in random_states(arm, count=10):
        G = reg.slotine_li(q, v, zero, zero) @ pi
        C_ours = np.column_stack([reg.slotine_li(q, v, e, zero) @ pi - G for e in np.eye(n)])
        assert relative_error(C_ours, arm.coriolis_matrix(q, v)) < TOL
        # C(q, v) w = C(q, w) v: Christoffel symbols are symmetric in their last two indices
        assert relative_error(C_ours @ w, arm.coriolis_matrix(q, w) @ v) < TOL
        M_dot = (arm.mass_matrix(q + h * v) - arm.mass_matrix(q - h * v)) / (2 * h)
        S = M_dot - 2 * C_ours
        assert np.abs(S + S.T).max() < 1e-6 * max(1.0, np.abs(M_dot).max())
        assert relative_error(C_ours + C_ours.T, M_dot) < 1e-6


def test_two_link_matches_closed_form(two_link: ilc_pin.Arm) -> None:
    """The paper's arm: M, C, G of the textbook two-link planar arm (Table 1, gravity −y)."""
    reg = regressors(two_link)
    pi = two_link.inertial_parameters()
    zero = np.zeros(2)
    for q, v, w, a in random_states(two_link):
        M, C, G = two_link_closed_form(q, v)
        assert relative_error(two_link.mass_matrix(q), M) < TOL
        assert relative_error(two_link.coriolis_matrix(q, v), C) < TOL
        assert relative_error(two_link.gravity_torque(q), G) < TOL
        assert relative_error(reg.slotine_li(q, v, w, a) @ pi, M @ a + C @ w + G) < TOL
        assert relative_error(reg.momentum(q, v) @ pi, M @ v) < TOL
        assert relative_error(reg.slotine_li(q, zero, zero, zero) @ pi, G) < TOL


@pytest.mark.parametrize("key", ["two_link", "ur5"])
def test_task_regressor_equals_operational_space(key: str) -> None:
    """Y_x(q, v, a, b) π = M_x a + C_x b + G_x (paper Property 3, eq. 25), square J."""
    arm = load_arm(key)
    reg = regressors(arm)
    pi = arm.inertial_parameters()
    rng = np.random.default_rng(3)
    checked = 0
    for q, v, _, _ in random_states(arm):
        ops = arm.operational_space(q, v)
        if ops.damping > 0:  # near-singular states are not what this checks
            continue
        a, b = rng.normal(size=(2, arm.task_dim))
        expected = ops.M_x @ a + ops.C_x @ b + ops.G_x
        assert relative_error(reg.task(q, v, a, b) @ pi, expected) < 1e-8
        checked += 1
    assert checked >= 15


def test_task_regressor_two_link_closed_form(two_link: ilc_pin.Arm) -> None:
    """Y_x π against M_x, C_x, G_x formed from the closed-form J, M, C, G of the 2-link arm."""
    l1, l2 = 0.5, 0.4
    reg = regressors(two_link)
    pi = two_link.inertial_parameters()
    rng = np.random.default_rng(4)
    for q, v, _, _ in random_states(two_link):
        if abs(np.sin(q[1])) < 0.2:
            continue
        s1, c1 = np.sin(q[0]), np.cos(q[0])
        s12, c12 = np.sin(q.sum()), np.cos(q.sum())
        J = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
        w1, w12 = v[0], v.sum()
        dJ = np.array(
            [
                [-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12],
                [-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12],
            ]
        )
        assert relative_error(two_link.task_jacobian(q), J) < TOL
        assert relative_error(two_link.task_jacobian_dot(q, v), dJ) < TOL
        Ji = np.linalg.inv(J)
        M, C, G = (
            two_link.mass_matrix(q),
            two_link.coriolis_matrix(q, v),
            two_link.gravity_torque(q),
        )
        Mx = Ji.T @ M @ Ji
        Cx = Ji.T @ (C - M @ Ji @ dJ) @ Ji
        Gx = Ji.T @ G
        a, b = rng.normal(size=(2, 2))
        assert relative_error(reg.task(q, v, a, b) @ pi, Mx @ a + Cx @ b + Gx) < 1e-8


def test_task_regressor_refuses_redundant_arm() -> None:
    reg = regressors(load_arm("panda"))
    with pytest.raises(ilc_pin.TaskError, match="square Jacobian"):
        reg.task(np.zeros(7), np.zeros(7), np.zeros(3), np.zeros(3))


def test_symbolic_kinematics_equal_pinocchio(arm: ilc_pin.Arm) -> None:
    """x(q), J(q), J̇(q, q̇) from the CasADi tree walk equal Pinocchio's."""
    reg = regressors(arm)
    for q, v, _, _ in random_states(arm):
        assert relative_error(reg.task_position(q), arm.task_position(q)) < TOL
        assert relative_error(reg.task_jacobian(q), arm.task_jacobian(q)) < TOL
        assert relative_error(reg.task_jacobian_dot(q, v), arm.task_jacobian_dot(q, v)) < TOL


def test_two_link_base_parameter_count() -> None:
    """Planar 2R arm: 4 base parameters without gravity in the plane, 6 with it.

    Kinetic energy involves ZZ₁ + m₂ l₁² (with ZZ₂), and link 2's first moments
    MX₂, MY₂ through the coupling term l₁ (MX₂ cos q₂ − MY₂ sin q₂): 4
    combinations. Gravity in the plane adds link 1's first moments
    MX₁ + m₂ l₁ and MY₁ through the potential energy: 6. Gravity along the
    joint axes (Pinocchio's default −z) does no work in planar motion: 4.
    """
    vertical = regressors(load_arm("two_link"))
    horizontal = regressors(ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy"))
    assert vertical.n_base == 6
    assert horizontal.n_base == 4


def test_base_regressor_reproduces_full_regressor(arm: ilc_pin.Arm) -> None:
    """Y π = Y_b Ψ_b at fresh random states; Y_b has full column rank."""
    reg = regressors(arm)
    pi = arm.inertial_parameters()
    psi = reg.base.project(pi)
    assert psi.shape == (reg.n_base,)
    stacked = []
    for q, v, vr, ar in random_states(arm, count=40, seed=99):
        Yb = reg.slotine_li_base(q, v, vr, ar)
        assert relative_error(Yb @ psi, reg.slotine_li(q, v, vr, ar) @ pi) < TOL
        assert relative_error(reg.momentum_base(q, v) @ psi, reg.momentum(q, v) @ pi) < TOL
        assert (
            relative_error(reg.filtered_bias_base(q, v) @ psi, reg.filtered_bias(q, v) @ pi) < TOL
        )
        stacked.append(Yb)
    s = np.linalg.svd(np.vstack(stacked), compute_uv=False)
    assert s[-1] / s[0] > 1e-8


def test_base_parameters_of_a_known_rank_deficient_matrix() -> None:
    """Pivoted QR finds the column dependencies of a matrix built with known ones."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(50, 4))
    # columns: a0, a1, 2 a0 − a1, a2, 0, a3
    stacked = np.column_stack(
        [A[:, 0], A[:, 1], 2 * A[:, 0] - A[:, 1], A[:, 2], 0 * A[:, 0], A[:, 3]]
    )
    base = BaseParameters.from_samples(stacked)
    assert base.count == 4
    pi = rng.normal(size=6)
    assert np.allclose(stacked[:, base.independent] @ base.project(pi), stacked @ pi)


def test_cache_reload_and_backends_agree(tmp_path) -> None:
    """A second load comes from the disk cache; VM and compiled code give the same numbers."""
    arm = load_arm("prismatic_rpy")
    first = regressors(arm, backend="vm", cache_dir=tmp_path)
    again = regressors(arm, backend="vm", cache_dir=tmp_path)
    compiled = regressors(arm, backend="compiled", cache_dir=tmp_path)
    assert not first.from_cache and again.from_cache and compiled.backend == "compiled"
    assert np.array_equal(first.base.matrix, again.base.matrix)
    for q, v, vr, ar in random_states(arm, count=5):
        Y = first.slotine_li(q, v, vr, ar)
        assert np.array_equal(Y, again.slotine_li(q, v, vr, ar))
        assert np.allclose(Y, compiled.slotine_li(q, v, vr, ar), rtol=1e-12, atol=1e-12)
    # an estimated copy of the arm has the same structure, so it shares the cache
    estimate = arm.with_parameters(arm.estimated_parameters(scale=0.5))
    assert regressors(estimate, backend="vm", cache_dir=tmp_path).from_cache


def test_evaluator_rejects_wrong_sizes(two_link: ilc_pin.Arm) -> None:
    reg = regressors(two_link)
    with pytest.raises(ilc_pin.IlcPinError, match="argument 0 must have 2 entries"):
        reg.momentum(np.zeros(3), np.zeros(2))


def test_symbolic_log3_matches_pinocchio_and_is_smooth_at_identity() -> None:
    R = ca.SX.sym("R", 3, 3)
    f = ca.Function("log3", [R], [log3(R), ca.jacobian(log3(R), R)])
    rng = np.random.default_rng(5)
    for scale in (1e-9, 1e-4, 0.3, 2.5):
        w = rng.normal(size=3)
        w *= scale / np.linalg.norm(w)
        value, jac = f(pin.exp3(w))
        assert np.allclose(np.array(value).ravel(), pin.log3(pin.exp3(w)), atol=1e-12)
        assert np.all(np.isfinite(np.array(jac)))
    value, jac = f(np.eye(3))
    assert np.allclose(np.array(value), 0) and np.all(np.isfinite(np.array(jac)))
