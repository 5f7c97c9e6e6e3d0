"""The pose task's orientation chart: no jump at the Franka ready pose, nor on a half turn.

The absolute rotation vector ``log₃(R)`` jumps by 2π where the frame is a half
turn from the world's axes, which is where a Franka's tool points straight
down. A scenario centres the chart between the start orientation and the end
of the task (:func:`ilc_pin.model.task.chart_centre`); here the centred
chart is checked against finite differences, CasADi against Pinocchio, the
wrench against the Jacobian, MuJoCo's reading against Pinocchio's, and a
half turn against the rotation it asks for.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest

from ilc_pin import Arm
from ilc_pin.errors import ConfigError, InputError
from ilc_pin.experiment.feasibility import ReachCheck
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import Setup, build
from ilc_pin.model.task import TURN_MARGIN, chart_centre
from ilc_pin.symbolic.aba import build_plant_functions
from ilc_pin.symbolic.regressors import regressors

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
"""The Franka's ready pose: its hand points straight down, a half turn about world x."""
HALF_TURN = [0.0, 0.0, 0.0, 0.0, 0.0, np.pi]
"""A task that turns the tool by 180° about the world's vertical, in place."""


@functools.cache
def panda() -> Arm:
    return Arm.from_robot("panda", "panda_hand", "pose")


def pose_scenario(end: list[float]) -> Scenario:
    """panda-wall as a pose task from the ready pose, to ``end``, in free space."""
    data = Scenario.load("panda-wall").data
    return Scenario.from_dict(
        {
            **data,
            "arm": {**data["arm"], "task": "pose", "q0": READY.tolist()},
            "environment": {"type": "none"},
            "task_trajectory": {**data["task_trajectory"], "start": [0.0] * 6, "end": end},
            "reference": {**data["reference"], "theta0": [0.0] * 6},
        }
    )


@functools.cache
def half_turn() -> Setup:
    return build(pose_scenario(HALF_TURN))


def numeric_jacobian(arm: Arm, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    columns = [
        (arm.task_position(q + h * e) - arm.task_position(q - h * e)) / (2 * h)
        for e in np.eye(arm.nv)
    ]
    return np.column_stack(columns)


def test_the_ready_pose_is_a_half_turn_where_the_absolute_chart_jumps() -> None:
    """log₃(R) flips between ±π x̂ for joint moves of 1e-4 rad; the centred chart moves 1e-4."""
    absolute = panda()
    R0 = absolute.frame_placement(READY).rotation
    assert np.linalg.norm(pin.log3(R0)) == pytest.approx(np.pi, abs=1e-3)  # a half turn
    centred = absolute.with_orientation_centre(R0)
    jumps = {}
    for label, arm in (("absolute", absolute), ("centred", centred)):
        x0 = arm.task_position(READY)
        moves = [arm.task_position(READY + d * e) - x0 for e in np.eye(7) for d in (-1e-4, 1e-4)]
        jumps[label] = max(float(np.abs(m[3:]).max()) for m in moves)
    assert jumps["absolute"] > 6.0  # 2π: the rotation vector turned inside out
    assert jumps["centred"] < 2e-4  # the tool turned by at most the joint's 1e-4 rad
    np.testing.assert_allclose(centred.task_position(READY)[3:], 0.0, atol=1e-12)


@pytest.mark.parametrize("turn", [0.0, np.pi / 2, np.pi])
def test_the_centred_jacobians_are_the_derivatives_of_the_coordinates(turn: float) -> None:
    """J against central differences of x, J̇ against those of J along q̇, near the ready pose."""
    base = panda()
    R0 = base.frame_placement(READY).rotation
    arm = base.with_orientation_centre(chart_centre(R0, np.zeros(3), [0.0, 0.0, turn]))
    rng = np.random.default_rng(3)
    for _ in range(3):
        q, v = READY + 0.2 * rng.normal(size=7), rng.normal(size=7)
        J = arm.task_jacobian(q)
        np.testing.assert_allclose(J, numeric_jacobian(arm, q), atol=1e-8)
        h = 1e-6
        dJ = (arm.task_jacobian(q + h * v) - arm.task_jacobian(q - h * v)) / (2 * h)
        np.testing.assert_allclose(arm.task_jacobian_dot(q, v), dJ, atol=1e-7)


def test_casadi_and_pinocchio_agree_in_a_centred_chart() -> None:
    """x, J, J̇ of the regressors' kinematics and of the plant's, at a half turn from the world."""
    base = panda()
    R0 = base.frame_placement(READY).rotation
    arm = base.with_orientation_centre(chart_centre(R0, np.zeros(3), HALF_TURN[3:]))
    assert arm.model_hash() != base.model_hash()  # its own cache: the chart is in the code
    reg = regressors(arm, backend="vm")
    plant_task = build_plant_functions(
        arm.model, arm.ee_frame_id, arm.task, arm.orientation_centre
    )["plant_task"]
    rng = np.random.default_rng(4)
    for _ in range(4):
        q, v = READY + 0.5 * rng.normal(size=7), rng.normal(size=7)
        x, J = arm.task_position(q), arm.task_jacobian(q)
        np.testing.assert_allclose(reg.task_position(q), x, atol=1e-12)
        np.testing.assert_allclose(reg.task_jacobian(q), J, atol=1e-12)
        np.testing.assert_allclose(
            reg.task_jacobian_dot(q, v), arm.task_jacobian_dot(q, v), atol=1e-11
        )
        x_plant, J_plant = plant_task(q)
        np.testing.assert_allclose(np.array(x_plant).ravel(), x, atol=1e-12)
        np.testing.assert_allclose(np.array(J_plant), J, atol=1e-12)


def test_a_wrench_is_the_joint_torque_it_loads_in_a_centred_chart() -> None:
    """Jᵀ f = J_eᵀ w for any wrench on the hand, whatever the chart's centre."""
    rng = np.random.default_rng(5)
    arm = panda().with_orientation_centre(pin.exp3(rng.normal(size=3)))
    model, data = arm.model, arm.model.createData()
    for _ in range(5):
        q, w = READY + 0.3 * rng.normal(size=7), 10 * rng.normal(size=6)
        f = arm.wrench_to_task(q, w, arm.ee_frame, "local")
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J_e = pin.getFrameJacobian(model, data, arm.ee_frame_id, pin.LOCAL)
        np.testing.assert_allclose(
            arm.task_jacobian(q).T @ f, J_e.T @ w, atol=1e-10 * np.abs(w).sum()
        )


def test_a_half_turn_task_asks_for_the_rotation_it_names() -> None:
    """From the ready pose a task point u = [0, 0, a] is exp₃(a ẑ) R₀; the chart stays ≤ 90° out."""
    setup = half_turn()
    arm, R0 = setup.arm, panda().frame_placement(READY).rotation
    np.testing.assert_allclose(setup.origin[3:], [0.0, 0.0, -np.pi / 2], atol=1e-12)
    turns = []
    for t in np.linspace(0.0, setup.task.duration, 9):
        u = setup.task.sample(np.array([t]))[0, 3:]
        chart = u + setup.origin[3:]
        assert np.linalg.norm(chart) <= np.pi / 2 + 1e-12
        asked = pin.exp3(chart) @ arm.orientation_centre
        np.testing.assert_allclose(asked, pin.exp3(u) @ R0, atol=1e-12)
        turns.append(u[2])
    assert turns[0] == 0.0 and turns[-1] == pytest.approx(np.pi) and np.all(np.diff(turns) >= 0)


def test_a_turn_beyond_one_chart_is_refused_in_one_line() -> None:
    limit = 2 * (np.pi - TURN_MARGIN)
    build(pose_scenario([0.0] * 5 + [0.99 * limit]))  # 328°: one chart holds it
    with pytest.raises(
        ConfigError, match=r"turns the end effector by 335° .* at most 331°"
    ) as info:
        build(pose_scenario([0.0] * 5 + [1.01 * limit]))
    assert "\n" not in str(info.value)
    with pytest.raises(InputError, match="rotation matrix"):
        panda().with_orientation_centre(2 * np.eye(3))


@pytest.mark.parametrize(
    ("end", "verdict"),
    [
        (HALF_TURN, ""),  # the absolute chart refused this, blaming the reach (by 1.93 m)
        ([0.08, 0, 0, 0, 0, 0], ""),
        ([0, 0, 0, 0, 2.5, 0], "asks for an orientation the arm cannot take"),
        ([1.5, 0, 0, 0, 0, 0], "near a singularity"),  # stretched out on the way out of reach
    ],
)
def test_the_reach_check_tells_orientation_from_reach(end: list[float], verdict: str) -> None:
    """Tilting the hand 143° about world y breaks a joint limit, with the position reached."""
    setup = half_turn() if end == HALF_TURN else build(pose_scenario(end))
    why = ReachCheck(setup)(setup.theta0)
    assert (why == "") if not verdict else (verdict in why), why
    if "orientation" in verdict:
        assert "arm's reach" not in why and "°" in why and " m;" not in why


def test_mujocos_tool_reads_and_pushes_in_the_same_chart() -> None:
    """MuJoCo's x and J are Pinocchio's in the centred chart, and a task force loads Jᵀ f."""
    mujoco = pytest.importorskip("mujoco")
    from ilc_pin.environments import NoEnvironment
    from ilc_pin.sim.mujoco_engine import Tool
    from ilc_pin.sim.mujoco_model import build_plant

    setup = half_turn()
    arm = setup.arm
    plant = build_plant(arm, NoEnvironment(6), setup.origin, 1e-3, np.zeros(7), READY)
    data = mujoco.MjData(plant.model)
    tool = Tool(plant, data, "pose", setup.origin, arm.orientation_centre)
    rng = np.random.default_rng(6)
    for _ in range(3):
        q, v, f = READY + 0.3 * rng.normal(size=7), rng.normal(size=7), rng.normal(size=6)
        data.qpos[:], data.qvel[:], data.qfrc_applied[:] = q, v, 0.0
        mujoco.mj_forward(plant.model, data)
        x, xdot, J = tool.state()
        np.testing.assert_allclose(x, arm.task_position(q) - setup.origin, atol=1e-9)
        np.testing.assert_allclose(J, arm.task_jacobian(q), atol=1e-9)
        np.testing.assert_allclose(xdot, J @ v, atol=1e-12)
        tool.apply(f)
        np.testing.assert_allclose(data.qfrc_applied, J.T @ f, atol=1e-9)


def test_a_controller_started_at_the_jump_of_its_chart_is_warned_of() -> None:
    """The absolute chart at the ready pose: a warning that says how to centre it; centred, none."""
    import warnings

    from ilc_pin.control.inputs import checked_setup

    setup = half_turn()
    absolute = panda()
    with pytest.warns(UserWarning, match=r"turned 180° .*\.with_orientation_centre"):
        checked_setup(absolute, setup.impedance, setup.gains, absolute.task_position(READY))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        checked_setup(setup.arm, setup.impedance, setup.gains, setup.origin)
