"""MuJoCo as a second, independent plant: the model, the contacts, the trials against Pinocchio's.

Every derived quantity is checked two ways where there are two: MuJoCo's own
URDF parser against the model built from Pinocchio's tree; the force sensor
against ``mj_contactForce``; the penetration from the contact's distance and
from the tool's position; trials against the compiled and reference engines.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

mujoco = pytest.importorskip("mujoco")

from conftest import TEST_URDF, load_arm  # noqa: E402

from ilc_pin.environments import ForceSensor, NoEnvironment, SoftBody, Wall  # noqa: E402
from ilc_pin.errors import InputError  # noqa: E402
from ilc_pin.experiment.scenario import Scenario  # noqa: E402
from ilc_pin.experiment.setup import Setup, build  # noqa: E402
from ilc_pin.model.arm import Arm  # noqa: E402
from ilc_pin.model.loading import find_robot  # noqa: E402
from ilc_pin.sim.engines import AUTO_ORDER, ENGINES, simulate  # noqa: E402
from ilc_pin.sim.mujoco_engine import (  # noqa: E402
    DEEP_PENETRATION,
    Tool,
    plant_for,
    replay_torques,
)
from ilc_pin.sim.mujoco_model import IMPEDANCE, TOOL_RADIUS, build_plant  # noqa: E402
from ilc_pin.sim.rollout import Rollout  # noqa: E402
from ilc_pin.sim.trial import Trial  # noqa: E402

Q0_PAPER = np.array([np.pi / 3, -2 * np.pi / 3])


@pytest.fixture(scope="module")
def paper() -> Setup:
    return build(Scenario.load("paper-s1-ks100"))


@pytest.fixture(scope="module")
def panda() -> Setup:
    return build(Scenario.load("panda-wall"))


def trial_on(
    setup: Setup, engine: str, theta: np.ndarray, environment=None, duration: float | None = None
) -> Rollout:
    return simulate(
        setup.true_arm, setup.controller(),
        setup.environment if environment is None else environment,
        setup.reference.at(theta), duration or setup.task.duration, setup.q0, task=setup.task,
        record_lyapunov=False, friction=setup.friction, engine=engine,
    )  # fmt: skip


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(a**2, axis=1))))


def test_the_engine_is_registered_but_never_chosen_by_auto() -> None:
    assert "mujoco" in ENGINES and "mujoco" not in AUTO_ORDER
    assert ENGINES["mujoco"].name == "mujoco"


# -- the model: two parsers of the same URDF ------------------------------------------------


def urdf_for_mujoco(path: Path) -> str:
    """The URDF without visuals and collisions, with MuJoCo's compiler options (no fusing)."""
    root = ET.parse(path).getroot()
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
    options = ET.SubElement(root, "mujoco")
    ET.SubElement(
        options, "compiler", fusestatic="false", balanceinertia="false", discardvisual="true"
    )
    return ET.tostring(root, encoding="unicode")


def composite_inertias(model, data, group_of: list[int | None]) -> dict[int, tuple]:
    """Mass, centre of mass and inertia about it (world frame) of each group of bodies."""
    groups: dict[int, tuple] = {}
    for j in sorted({g for g in group_of if g is not None}):
        bodies = [b for b, g in enumerate(group_of) if g == j]
        masses = model.body_mass[bodies]
        mass = masses.sum()
        com = (masses[:, None] * data.xipos[bodies]).sum(0) / mass
        inertia = np.zeros((3, 3))
        for b, m_b in zip(bodies, masses, strict=True):
            R = data.ximat[b].reshape(3, 3)
            r = data.xipos[b] - com
            inertia += R @ np.diag(model.body_inertia[b]) @ R.T
            inertia += m_b * (r @ r * np.eye(3) - np.outer(r, r))
        groups[j] = (mass, com, inertia)
    return groups


def joint_groups(model, joint_names: list[str]) -> list[int | None]:
    """For each body, the index of the nearest arm joint moving it (None: the base)."""
    groups: list[int | None] = []
    for b in range(model.nbody):
        group, body = None, b
        while body > 0 and group is None:
            first = model.body_jntadr[body]
            for jnt in range(first, first + model.body_jntnum[body]):
                if model.joint(jnt).name in joint_names:
                    group = joint_names.index(model.joint(jnt).name)
            body = model.body_parentid[body]
        groups.append(group)
    return groups


@pytest.mark.parametrize(
    "robot, ee_frame, task",
    [("two_link_planar", "ee", "xy"), ("panda", "panda_hand", "xyz")],
)
def test_mujoco_urdf_import_gives_the_bodies_of_the_built_model(
    robot: str, ee_frame: str, task: str
) -> None:
    arm = Arm.from_robot(robot, ee_frame, task)
    path, _ = find_robot(robot)
    theirs = mujoco.MjModel.from_xml_string(urdf_for_mujoco(path))
    m = arm.task_dim
    ours = build_plant(arm, NoEnvironment(m), np.zeros(m), 1e-3, np.zeros(arm.nv)).model
    rng = np.random.default_rng(3)
    q = arm.random_configuration(rng)
    data = {}
    for name, model in (("theirs", theirs), ("ours", ours)):
        d = mujoco.MjData(model)
        for i, joint in enumerate(arm.joint_names):
            d.qpos[model.jnt_qposadr[model.joint(joint).id]] = q[i]
        mujoco.mj_kinematics(model, d)  # a Panda's fingers stay at 0, where the arm locks them
        data[name] = composite_inertias(model, d, joint_groups(model, arm.joint_names))
    assert set(data["theirs"]) == set(data["ours"]) == set(range(arm.nv))
    for j in range(arm.nv):
        (m1, c1, I1), (m2, c2, I2) = data["theirs"][j], data["ours"][j]
        assert m2 == pytest.approx(m1, rel=1e-9), j
        np.testing.assert_allclose(c2, c1, atol=1e-9, err_msg=f"COM of body {j}")
        np.testing.assert_allclose(I2, I1, atol=1e-9, err_msg=f"inertia of body {j}")
    # the same bodies as Pinocchio's own model, the third view: masses and the tool point
    np.testing.assert_allclose(
        [data["ours"][j][0] for j in range(arm.nv)],
        [arm.model.inertias[j + 1].mass for j in range(arm.nv)],
        rtol=1e-12,
    )
    d = mujoco.MjData(ours)
    d.qpos[:] = q
    mujoco.mj_kinematics(ours, d)
    tool = d.site_xpos[ours.site("tool").id]
    np.testing.assert_allclose(tool[:m], arm.task_position(q), atol=1e-12)


def test_mujoco_urdf_import_of_a_prismatic_and_unaligned_arm() -> None:
    path = TEST_URDF / "prismatic_rpy.urdf"
    arm = Arm.from_urdf(path, "tool", "xyz")
    theirs = mujoco.MjModel.from_xml_string(urdf_for_mujoco(path))
    ours = build_plant(arm, NoEnvironment(3), np.zeros(3), 1e-3, np.zeros(arm.nv)).model
    q = arm.random_configuration(np.random.default_rng(5))
    groups = []
    for model in (theirs, ours):
        d = mujoco.MjData(model)
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        groups.append(composite_inertias(model, d, joint_groups(model, arm.joint_names)))
    for j in range(arm.nv):
        for theirs_value, ours_value in zip(groups[0][j], groups[1][j], strict=True):
            np.testing.assert_allclose(ours_value, theirs_value, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("arm_name", ["two_link", "panda", "prismatic_rpy", "massless link"])
def test_mujoco_forward_dynamics_is_pinocchios_aba(arm_name: str) -> None:
    """qacc of MuJoCo and Pinocchio's ABA, under torque, friction, armature and gravity.

    A link without mass (which Pinocchio allows and MuJoCo refuses) gets a
    negligible one.
    """
    arm = copy.copy(load_arm("two_link" if arm_name == "massless link" else arm_name))
    arm.model = arm.model.copy()
    if arm_name == "massless link":
        arm.model.inertias[1] = pin.Inertia.Zero()
    rng = np.random.default_rng(11)
    arm.model.armature[:] = rng.uniform(0.0, 0.2, arm.nv)
    arm.data = arm.model.createData()
    friction = rng.uniform(0.0, 2.0, arm.nv)
    plant = build_plant(arm, NoEnvironment(min(arm.task_dim, 3)), np.zeros(arm.task_dim), 1e-3,
                        friction)  # fmt: skip
    data = mujoco.MjData(plant.model)
    for _ in range(5):
        q, v = arm.random_configuration(rng), rng.normal(size=arm.nv)
        tau = rng.normal(scale=5.0, size=arm.nv)
        data.qpos[:], data.qvel[:], data.qfrc_applied[:] = q, v, tau
        mujoco.mj_forward(plant.model, data)
        expected = arm.forward_dynamics(q, v, tau - friction * v)
        np.testing.assert_allclose(data.qacc, expected, rtol=1e-9, atol=1e-9)
        placement = arm.frame_placement(q)
        np.testing.assert_allclose(data.site_xpos[plant.site], placement.translation, atol=1e-12)
        np.testing.assert_allclose(
            data.site_xmat[plant.site].reshape(3, 3), placement.rotation, atol=1e-12
        )


# -- contacts: the sensor, the penetration ---------------------------------------------------


def pressed(arm: Arm, q0: np.ndarray, depth: float) -> np.ndarray:
    """A configuration ``depth`` along +x from the end effector at ``q0`` (Newton steps)."""
    target = arm.task_position(q0)[:3] + np.array([depth, 0.0, 0.0])
    q = q0.copy()
    for _ in range(20):
        x, J = arm.task_position_and_jacobian(q)
        q = q + np.linalg.pinv(J[:3]) @ (target - x[:3])
    return q


@pytest.mark.parametrize("task", ["xyz", "pose"])
def test_the_sensed_force_is_the_contact_force(panda: Setup, task: str) -> None:
    arm = Arm.from_robot("panda", "panda_hand", task)
    wall = Wall([0.05, 0.0, 0.0], [-1.0, 0.0, 0.0], stiffness=2000.0, damping=10.0)
    origin = arm.task_position(panda.q0)
    plant = build_plant(arm, wall, origin, 1e-3, np.zeros(arm.nv), panda.q0)
    data = mujoco.MjData(plant.model)
    data.qpos[:] = pressed(arm, panda.q0, 0.06)  # 1 cm into the wall
    mujoco.mj_forward(plant.model, data)
    tool = Tool(plant, data, task, origin)
    sensed = tool.sensed()
    assert data.ncon == 1
    contact = data.contact[0]
    wrench = np.zeros(6)
    mujoco.mj_contactForce(plant.model, data, 0, wrench)
    on_second = contact.frame.reshape(3, 3).T @ wrench[:3]  # the force on the second geom
    tool_geom = plant.model.geom("tool").id
    on_tool = on_second if contact.geom[1] == tool_geom else -on_second
    np.testing.assert_allclose(sensed[:3], on_tool, atol=1e-9)
    assert sensed[0] < -15.0 and abs(sensed[1]) < 1e-9  # pushes back, along the normal
    depth = -contact.dist
    assert depth == pytest.approx(0.01, abs=1e-6)
    assert -sensed[0] == pytest.approx(2000.0 * depth, rel=1e-2)  # K · depth (not at rest)
    if task == "pose":  # a frictionless sphere: no torque about its centre
        np.testing.assert_allclose(sensed[3:], 0.0, atol=1e-9)


def press(environment, F: float, seconds: float = 3.0) -> tuple[float, float, np.ndarray]:
    """The 2-link arm pushing with F along +x (gravity compensated) until at rest.

    Returns the depth from the contact's distance, from the tool's position,
    and the sensed force.
    """
    arm = Arm.from_robot("two_link_planar", "ee", "xy", gravity=(0.0, -9.81, 0.0))
    origin = arm.task_position(Q0_PAPER)
    plant = build_plant(arm, environment, origin, 1e-3, np.full(2, 2.0), Q0_PAPER)
    data = mujoco.MjData(plant.model)
    data.qpos[:] = Q0_PAPER
    tool = Tool(plant, data, "xy", origin)
    for _ in range(int(seconds / 1e-3)):
        mujoco.mj_forward(plant.model, data)
        x, xdot, J = tool.state()
        push = np.array([F, 0.0]) - 60.0 * xdot
        data.qfrc_applied[:] = arm.gravity_torque(data.qpos.copy()) + J.T @ push
        mujoco.mj_step(plant.model, data)
    mujoco.mj_forward(plant.model, data)
    x, xdot, _ = tool.state()
    assert np.abs(xdot).max() < 1e-6  # at rest
    return float(-data.contact.dist[0]), float(x[0] - 0.05), tool.sensed()


@pytest.mark.parametrize(
    "environment",
    [
        Wall([0.05, 0.0], [-1.0, 0.0], stiffness=2000.0, damping=10.0),
        SoftBody([0.05, -0.5], [0.4, 0.5], stiffness=500.0, damping=5.0),
    ],
    ids=["wall", "soft body"],
)
def test_a_static_press_penetrates_f_over_k(environment) -> None:
    F = 20.0
    from_contact, from_position, sensed = press(environment, F)
    expected = F / environment.stiffness
    assert from_contact == pytest.approx(expected, rel=1e-3)
    assert from_position == pytest.approx(expected, rel=1e-3)  # the sphere's radius cancels
    np.testing.assert_allclose(sensed, [-F, 0.0], atol=1e-3 * F)


def test_the_contact_constants_are_mujocos_direct_form() -> None:
    wall = Wall([0.05, 0.0], [-1.0, 0.0], stiffness=2000.0, damping=10.0)
    arm = Arm.from_robot("two_link_planar", "ee", "xy", gravity=(0.0, -9.81, 0.0))
    plant = build_plant(arm, wall, arm.task_position(Q0_PAPER), 1e-3, np.zeros(2), Q0_PAPER)
    model = plant.model
    mobility = model.body_invweight0[plant.tool_body, 0]
    J = arm.task_jacobian(Q0_PAPER)  # Pinocchio's: the tool's mobility at the start, planar
    assert mobility == pytest.approx(
        np.trace(J @ np.linalg.solve(arm.mass_matrix(Q0_PAPER), J.T)) / 3, rel=1e-9
    )
    S, B = -model.geom_solref[plant.contact]
    assert S == pytest.approx(2000.0 * (1 - IMPEDANCE) * mobility, rel=1e-12)
    assert B == pytest.approx(10.0 * (1 - IMPEDANCE) * mobility, rel=1e-12)
    # the plane is moved into the wall by the sphere's radius
    assert model.geom_pos[plant.contact][0] == pytest.approx(0.45 + 0.05 + TOOL_RADIUS)
    # and the same arm, stiffness and step: the same compiled model, built once
    again = build_plant(arm, wall, arm.task_position(Q0_PAPER), 1e-3, np.zeros(2), Q0_PAPER)
    assert again is plant


# -- trials against the Pinocchio plant ------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "panda"])
def test_free_space_under_the_same_torques_agrees(name: str, request) -> None:
    setup: Setup = request.getfixturevalue(name)
    free = NoEnvironment(min(setup.arm.task_dim, 3))
    reference = "compiled" if name == "paper" else "python"  # no closed loop to compile for Panda
    theta = setup.neutral_theta()
    pinocchio = trial_on(setup, reference, theta, free)
    assert pinocchio.status == "ok", pinocchio.reason
    q, _, p = replay_torques(
        setup.true_arm, pinocchio.tau, 1.0 / setup.gains.rate, setup.q0, friction=setup.friction
    )
    dims = min(setup.arm.task_dim, 3)
    open_loop = rms(p[:, :dims] - (pinocchio.x + setup.origin)[:, :dims])
    assert open_loop < 1e-3  # measured 2e-10 (2-link) and 9e-8 m (Panda) over 4 s
    closed = trial_on(setup, "mujoco", theta, free)
    assert closed.status == "ok", closed.reason
    assert rms(closed.x - pinocchio.x) < 1e-6  # measured 4e-14 and 4e-16 m
    assert closed.meta["engine"] == "mujoco" and closed.meta["mujoco"] == mujoco.__version__


@pytest.mark.parametrize("theta", [[0.3, 0.4], None], ids=["theta=[0.3,0.4]", "neutral"])
def test_scenario_1_has_the_same_v_on_mujoco(paper: Setup, theta) -> None:
    theta = paper.neutral_theta() if theta is None else np.array(theta)
    compiled, mj = (trial_on(paper, e, theta) for e in ("compiled", "mujoco"))
    assert compiled.status == mj.status == "ok", (compiled.reason, mj.reason)
    V1, V2 = compiled.cost(paper.cost).total, mj.cost(paper.cost).total
    assert V2 == pytest.approx(V1, rel=1e-2)  # measured 4e-5 and 8e-5 (the field held per step)
    peak = np.abs(compiled.f_ext).max()
    assert peak > 1.0 and np.abs(mj.f_ext).max() == pytest.approx(peak, rel=1e-2)
    np.testing.assert_array_equal(mj.f_measured, mj.f_ext)  # a perfect sensor


def test_the_panda_presses_the_mujoco_wall_like_the_penalty_wall(panda: Setup) -> None:
    penalty, contact = (trial_on(panda, e, panda.theta0) for e in ("python", "mujoco"))
    assert penalty.status == contact.status == "ok", (penalty.reason, contact.reason)
    f1, f2 = np.abs(penalty.f_ext[:, 0]).max(), np.abs(contact.f_ext[:, 0]).max()
    assert f2 > 1.0
    assert f2 == pytest.approx(f1, rel=0.2)  # measured 1e-6
    V1, V2 = penalty.cost(panda.cost).total, contact.cost(panda.cost).total
    assert V2 == pytest.approx(V1, rel=0.05)  # measured 2e-7


def test_a_user_callable_field_is_applied_at_the_tool(paper: Setup) -> None:
    """The field is held over each MuJoCo step (the Pinocchio plant takes it at every RK4
    stage): the difference is first order in the step, halved by two substeps."""

    def field(x, xdot, t):
        return np.array([4.0, -3.0]) - 300.0 * x - 2.0 * xdot

    theta, differences = np.array([0.3, 0.4]), []
    for substeps in (1, 2):
        python, mj = (
            simulate(
                paper.true_arm,
                paper.controller(),
                field,
                paper.reference.at(theta),
                1.0,
                paper.q0,
                record_lyapunov=False,
                engine=engine,
                substeps=substeps,
            )  # fmt: skip
            for engine in ("python", "mujoco")
        )
        assert python.status == mj.status == "ok", (python.reason, mj.reason)
        assert np.abs(python.f_ext).max() > 1.0
        differences.append(rms(mj.f_ext - python.f_ext) / rms(python.f_ext))
        assert rms(mj.x - python.x) < 1e-4
    assert differences[0] < 2e-2  # measured 1.1e-2
    assert differences[1] / differences[0] == pytest.approx(0.5, abs=0.05)


# -- trials that go wrong --------------------------------------------------------------------


def wall_trial(paper: Setup, stiffness: float = 2000.0, push: float = 0.1) -> Trial:
    wall = Wall([0.05, 0.0], [-1.0, 0.0], stiffness=stiffness, damping=10.0)
    return Trial(
        paper.true_arm, paper.controller(), wall, lambda t: np.array([push, 0.0]), 1.0,
        paper.q0, np.zeros(2),
    )  # fmt: skip


def test_an_unstable_contact_fails_the_trial_with_a_reason(paper: Setup) -> None:
    trial = wall_trial(paper)
    trial.environment.stiffness = 1e14  # past the trial's own check: RK4 blows up at contact
    rollout = ENGINES["mujoco"].run(trial)
    assert rollout.status == "failed"
    assert "MuJoCo warned BADQACC" in rollout.reason, rollout.reason
    assert rollout.t[-1] < 1.0


def test_a_contact_that_gives_way_fails_the_trial(paper: Setup) -> None:
    trial = wall_trial(paper, push=0.3)
    plant = plant_for(trial)
    solref = plant.model.geom_solref[plant.contact].copy()
    plant.model.geom_solref[plant.contact] = solref / 1000  # MuJoCo's wall 1000 × softer
    try:
        rollout = ENGINES["mujoco"].run(trial)
    finally:
        plant.model.geom_solref[plant.contact] = solref
    assert rollout.status == "failed"
    assert "deep in the contact" in rollout.reason, rollout.reason
    assert f"{DEEP_PENETRATION * 100:g} cm" in rollout.reason
    assert ENGINES["mujoco"].run(wall_trial(paper, push=0.3)).status == "ok"  # restored


def test_what_mujoco_cannot_model_is_refused_before_anything_runs(paper: Setup) -> None:
    thin = SoftBody([0.05, -0.5], [0.058, 0.5], stiffness=500.0)
    with pytest.raises(InputError, match="thin"):
        trial_on(paper, "mujoco", paper.neutral_theta(), thin)


# -- the loop in C against the loop in Python ------------------------------------------------


def twin(trial: Trial, setup: Setup) -> Trial:
    """The trial for the reference loop (``backend="vm"``), with a controller of its own."""
    return replace(trial, controller=setup.controller(), backend="vm")


def both_loops(trial: Trial, reference: Trial) -> tuple[Rollout, Rollout]:
    """The trial on the C loop, and its twin on the reference loop."""
    compiled, python = ENGINES["mujoco"].run(trial), ENGINES["mujoco"].run(reference)
    assert compiled.meta["mujoco_loop"] == "compiled" and python.meta["mujoco_loop"] == "python"
    return compiled, python


def assert_same_trial(compiled: Rollout, python: Rollout, cost) -> None:
    assert (compiled.status, compiled.reason) == (python.status, python.reason)
    assert len(compiled.t) == len(python.t)
    V1, V2 = compiled.cost(cost).total, python.cost(cost).total
    assert V1 == pytest.approx(V2, rel=1e-9, abs=1e-12)
    for key in ("q", "dq", "tau", "x", "xdot", "f_ext", "f_measured", "eps", "s", "psi"):
        a, b = getattr(compiled, key), getattr(python, key)
        assert np.allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(b).max())), key
    np.testing.assert_array_equal(compiled.saturated, python.saturated)


def test_the_c_loop_runs_a_field_trial_as_the_python_loop(paper: Setup) -> None:
    """Scenario 1's field applied by the engine, through the excitation checks to T_e."""
    trial = Trial(
        paper.true_arm, paper.controller(), paper.environment,
        paper.reference.at(np.array([0.3, 0.4])), paper.task.duration, paper.q0, np.zeros(2),
        task=paper.task,
    )  # fmt: skip
    compiled, python = both_loops(trial, twin(trial, paper))
    assert compiled.status == "ok" and np.abs(compiled.f_ext).max() > 1.0
    assert np.isfinite(compiled.T_e) and compiled.T_e == python.T_e  # T_e reached, the same
    np.testing.assert_allclose(compiled.Q_e, python.Q_e, rtol=1e-9)
    assert_same_trial(compiled, python, paper.cost)


def test_the_c_loop_reads_a_noisy_biased_sensor_on_a_wall_as_the_python_loop(
    paper: Setup,
) -> None:
    trial = replace(wall_trial(paper), sensor=ForceSensor(noise_std=0.2, bias=[0.1, -0.05], seed=3))
    compiled, python = both_loops(trial, twin(trial, paper))
    assert compiled.status == "ok" and np.abs(compiled.f_ext[:, 0]).max() > 1.0  # pressed
    assert np.abs(compiled.f_measured - compiled.f_ext).max() > 0.1  # the noise is there
    assert_same_trial(compiled, python, paper.cost)


@pytest.mark.parametrize("way", ["unstable", "gives way"])
def test_the_c_loop_fails_a_trial_where_and_why_the_python_loop_does(
    paper: Setup, way: str
) -> None:
    trial = wall_trial(paper, push=0.3 if way == "gives way" else 0.1)
    reference = twin(trial, paper)  # the environment shared
    plant = plant_for(trial)
    solref = plant.model.geom_solref[plant.contact].copy()
    if way == "unstable":
        trial.environment.stiffness = 1e14
    else:
        plant.model.geom_solref[plant.contact] = solref / 1000
    try:
        compiled, python = both_loops(trial, reference)
    finally:
        plant.model.geom_solref[plant.contact] = solref
    assert compiled.status == "failed" and compiled.t[-1] < 1.0
    assert_same_trial(compiled, python, paper.cost)
