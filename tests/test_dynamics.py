"""The plant's CasADi ABA against pin.aba, pin.rnea and the closed-form two-link dynamics."""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from conftest import load_arm, relative_error, two_link_closed_form

import ilc_pin
from ilc_pin.symbolic.aba import articulated_body_dynamics, build_plant_functions
from ilc_pin.symbolic.spatial import SymbolicArm

TOL = 1e-9
DYNAMICS_ARMS = ["two_link", "ur5_xyz", "panda", "prismatic_rpy"]
TASK_ARMS = [*DYNAMICS_ARMS, "ur5"]  # conftest's UR5 has the pose task


@cache
def plant(key: str) -> tuple[ilc_pin.Arm, dict[str, ca.Function]]:
    """An arm and its plant functions, built once per test session."""
    if key == "ur5_xyz":
        arm = ilc_pin.Arm.from_robot("ur5", "tool0", "xyz")
    else:
        arm = load_arm(key)
    return arm, build_plant_functions(arm.model, arm.ee_frame_id, arm.task)


def states(arm: ilc_pin.Arm, count: int = 25, seed: int = 11):
    """``count`` random (q, v, tau): q within the limits, v and tau standard normal."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = arm.random_configuration(rng)
        v, tau = rng.normal(size=(2, arm.nv))
        yield q, v, tau


def ddq(f: ca.Function, *args: np.ndarray) -> np.ndarray:
    return np.array(f(*args)).ravel()


def with_armature(arm: ilc_pin.Arm, armature: np.ndarray) -> tuple[pin.Model, pin.Data]:
    """A copy of the arm's model with joint armatures set, and its data."""
    model = arm.model.copy()
    model.armature = armature
    return model, model.createData()


@pytest.mark.parametrize("key", DYNAMICS_ARMS)
def test_aba_equals_pinocchio_aba_and_inverts_rnea(key: str) -> None:
    arm, functions = plant(key)
    f = functions["plant_dynamics"]
    pi, zero = arm.inertial_parameters(), np.zeros(arm.nv)
    for q, v, tau in states(arm):
        a = ddq(f, q, v, tau, pi, zero)
        assert relative_error(a, arm.forward_dynamics(q, v, tau)) < TOL
        # the independent check: RNEA of the acceleration gives back the torque
        assert relative_error(arm.inverse_dynamics(q, v, a), tau) < TOL


@pytest.mark.parametrize("key", DYNAMICS_ARMS)
def test_aba_with_armature(key: str) -> None:
    """The armature enters D_i as in pin.aba, and (M + diag r) q̈ = τ − h by crba/rnea."""
    arm, functions = plant(key)
    f = functions["plant_dynamics"]
    pi = arm.inertial_parameters()
    armature = np.random.default_rng(2).uniform(0.05, 0.5, arm.nv)
    model, data = with_armature(arm, armature)
    for q, v, tau in states(arm):
        a = ddq(f, q, v, tau, pi, armature)
        assert relative_error(a, pin.aba(model, data, q, v, tau)) < TOL
        M = arm.mass_matrix(q) + np.diag(armature)
        h = arm.inverse_dynamics(q, v, np.zeros(arm.nv))
        assert relative_error(M @ a, tau - h) < TOL


def test_two_link_matches_closed_form() -> None:
    """q̈ = (M + diag r)⁻¹ (τ − C q̇ − G) with the textbook M, C, G, with and without armature."""
    arm, functions = plant("two_link")
    f = functions["plant_dynamics"]
    pi = arm.inertial_parameters()
    for armature in (np.zeros(2), np.array([0.3, 0.1])):
        for q, v, tau in states(arm):
            M, C, G = two_link_closed_form(q, v)
            expected = np.linalg.solve(M + np.diag(armature), tau - C @ v - G)
            assert relative_error(ddq(f, q, v, tau, pi, armature), expected) < TOL


@pytest.mark.parametrize("key", DYNAMICS_ARMS)
def test_new_parameters_need_no_rebuild(key: str) -> None:
    """The same function, fed other π, gives pin.aba of the arm carrying those π."""
    arm, functions = plant(key)
    f = functions["plant_dynamics"]
    zero = np.zeros(arm.nv)
    heavier = arm.inertial_parameters() * 1.1
    perturbed = arm.estimated_parameters(scale=0.8, spread=0.3, seed=4)
    for pi in (heavier, perturbed):
        truth = arm.with_parameters(pi)
        for q, v, tau in states(truth, count=20):
            assert (
                relative_error(ddq(f, q, v, tau, pi, zero), truth.forward_dynamics(q, v, tau)) < TOL
            )
    # and the originals still come out of it
    q, v, tau = next(states(arm))
    original = ddq(f, q, v, tau, arm.inertial_parameters(), zero)
    assert relative_error(original, arm.forward_dynamics(q, v, tau)) < TOL


@pytest.mark.parametrize("key", TASK_ARMS)
def test_plant_task_equals_pinocchio(key: str) -> None:
    arm, functions = plant(key)
    f = functions["plant_task"]
    for q, _, _ in states(arm):
        x, J = f(q)
        x_pin, J_pin = arm.task_position_and_jacobian(q)
        assert np.array(J).shape == (arm.task_dim, arm.nv)
        assert relative_error(np.array(x).ravel(), x_pin) < TOL
        assert relative_error(np.array(J), J_pin) < TOL


def test_two_link_task_closed_form() -> None:
    l1, l2 = 0.5, 0.4
    arm, functions = plant("two_link")
    for q, _, _ in states(arm):
        x, J = functions["plant_task"](q)
        s1, c1, s12, c12 = np.sin(q[0]), np.cos(q[0]), np.sin(q.sum()), np.cos(q.sum())
        assert relative_error(np.array(x).ravel(), [l1 * c1 + l2 * c12, l1 * s1 + l2 * s12]) < TOL
        expected_J = [[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]]
        assert relative_error(np.array(J), np.array(expected_J)) < TOL


def test_graph_grows_linearly_with_bodies() -> None:
    """The ABA's expression graph is O(n): a chain of 2k bodies costs about twice k."""
    rng = np.random.default_rng(0)
    nodes = []
    for n in (8, 16):
        model = pin.Model()
        parent = 0
        for i in range(n):
            placement = pin.SE3(pin.exp3(rng.normal(size=3)), 0.2 * rng.normal(size=3))
            joint = (pin.JointModelRX(), pin.JointModelPY(), pin.JointModelRZ())[i % 3]
            parent = model.addJoint(parent, joint, placement, f"j{i}")
            model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
        model.addFrame(pin.Frame("ee", parent, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
        f = build_plant_functions(model, model.getFrameId("ee"), "xyz")["plant_dynamics"]
        pi = np.concatenate([model.inertias[j].toDynamicParameters() for j in range(1, n + 1)])
        q, v, tau = rng.normal(size=(3, n))
        armature = rng.uniform(0.0, 0.2, n)
        model.armature = armature
        expected = pin.aba(model, model.createData(), q, v, tau)
        assert relative_error(ddq(f, q, v, tau, pi, armature), expected) < TOL
        nodes.append(f.n_nodes())
    assert nodes[1] < 2.3 * nodes[0]


def test_wrong_input_sizes_are_named() -> None:
    arm, _ = plant("two_link")
    sym = SymbolicArm(arm.model, arm.ee_frame_id, arm.task)
    q = ca.SX.sym("q", 2)
    with pytest.raises(ilc_pin.IlcPinError, match="pi must have 20 entries, got 10"):
        articulated_body_dynamics(sym, q, q, q, ca.SX.sym("pi", 10), q)
