"""Arm.wrench_to_task: a sensor's wrench in any frame as the task force, checked against physics.

Two independent checks of the same map, on the shipped two-link arm, the Panda
and a UR5, in every task they can do:

* virtual work: ``fᵀ ẋ`` with ``ẋ`` by central differences of ``x = φ(q)``
  along a random ``q̇`` equals the power of the wrench on the end-effector
  body's twist (Pinocchio's frame velocity, the wrench moved by Pinocchio's
  ``SE3.act``), less what the task cannot see (the moment about the end
  effector for ``xy`` and ``xyz``, and the world z force for ``xy``);
* joint torques: ``Jᵀ f = J_sᵀ w`` with ``J_s`` Pinocchio's Jacobian of the
  sensor frame, for a sensor on the end-effector body.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ilc_pin import Arm
from ilc_pin.errors import FrameNotFound, InputError
from ilc_pin.model import task as task_space

ROOT = Path(__file__).resolve().parent.parent
ARMS = {
    # robot: (tasks, a frame on the end-effector body, a frame on an earlier body)
    "two_link_planar": (("xy",), "link2", "link1"),
    "panda": (("xy", "xyz", "pose"), "panda_link8", "panda_link5"),
    "ur5": (("xy", "xyz", "pose"), "wrist_3_link", "forearm_link"),
}
CASES = [(robot, task) for robot, (tasks, _, _) in ARMS.items() for task in tasks]
H = 1e-6  # central differences: error ~ H² and ~ 1e-16 / H of the coordinates


@functools.cache
def arm(robot: str, task: str) -> Arm:
    if robot == "two_link_planar":
        return Arm.from_urdf(ROOT / "urdf" / "two_link_planar.urdf", ee_frame="ee", task=task)
    if robot == "panda":
        return Arm.from_robot("panda", ee_frame="panda_hand", task=task)
    return Arm.from_robot(robot, task=task)


def placement(a: Arm, q: np.ndarray, frame: str) -> pin.SE3:
    model, data = a.model, a.model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId(frame, pin.BODY)].copy()


def world_wrench(a: Arm, q: np.ndarray, w: np.ndarray, frame: str, reference: str) -> pin.Force:
    """The wrench about the world origin, in world axes, by Pinocchio's transforms."""
    oMs = placement(a, q, frame)
    if reference == "world":
        oMs = pin.SE3(np.eye(3), oMs.translation)
    return oMs.act(pin.Force(w))


def at_ee_point(a: Arm, q: np.ndarray) -> pin.SE3:
    """The end-effector frame's origin with world axes."""
    return pin.SE3(np.eye(3), placement(a, q, a.ee_frame).translation)


def ee_twist(a: Arm, q: np.ndarray, v: np.ndarray) -> pin.Motion:
    """The end-effector body's twist about the world origin, in world axes (Pinocchio)."""
    data = a.model.createData()
    pin.forwardKinematics(a.model, data, q, v)
    return pin.getFrameVelocity(a.model, data, a.ee_frame_id, pin.WORLD)


def task_velocity_fd(a: Arm, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return (a.task_position(q + H * v) - a.task_position(q - H * v)) / (2 * H)


def power(wrench: pin.Force, twist: pin.Motion) -> float:
    return float(wrench.vector @ twist.vector)  # (linear, angular) · (v, ω) about one point


def unseen_power(a: Arm, q: np.ndarray, wrench: pin.Force, twist: pin.Motion) -> float:
    """The power of what the task drops: the moment about the end effector (and z force, xy)."""
    at_ee = at_ee_point(a, q)
    w_e, v_e = at_ee.actInv(wrench), at_ee.actInv(twist)
    dropped = 0.0 if a.task == "pose" else float(w_e.angular @ v_e.angular)
    if a.task == "xy":
        dropped += w_e.linear[2] * v_e.linear[2]
    return dropped


def seen_wrench(a: Arm, q: np.ndarray, frame: str, rng: np.random.Generator) -> np.ndarray:
    """A random wrench in ``frame`` whose work the task sees: a force through the end effector."""
    force = rng.normal(size=3) * 20
    if a.task == "xy":
        force[2] = 0.0
    world = at_ee_point(a, q).act(pin.Force(force, np.zeros(3)))
    return np.array(placement(a, q, frame).actInv(world).vector)


def sensor_frames(robot: str) -> list[str]:
    return list(ARMS[robot][1:])


def test_a_frame_on_the_end_effector_body_is_one() -> None:
    for robot, (tasks, same, earlier) in ARMS.items():
        a = arm(robot, tasks[0])
        ee_joint = a.model.frames[a.ee_frame_id].parentJoint
        assert a.model.frames[a.model.getFrameId(same, pin.BODY)].parentJoint == ee_joint
        assert a.model.frames[a.model.getFrameId(earlier, pin.BODY)].parentJoint < ee_joint


@pytest.mark.parametrize("robot, task", CASES)
@pytest.mark.parametrize("reference", ["local", "world"])
def test_virtual_work_by_finite_differences(robot: str, task: str, reference: str) -> None:
    """fᵀ ẋ = the wrench's power on the end effector, less what the task does not see."""
    a = arm(robot, task)
    rng = np.random.default_rng(len(robot) + 10 * len(task))
    for frame in sensor_frames(robot):
        for _ in range(5):
            q, v = a.random_configuration(rng), rng.normal(size=a.nv)
            w = np.concatenate([rng.normal(size=3) * 20, rng.normal(size=3) * 3])
            f = a.wrench_to_task(q, w, frame, reference)
            wrench, twist = world_wrench(a, q, w, frame, reference), ee_twist(a, q, v)
            expected = power(wrench, twist) - unseen_power(a, q, wrench, twist)
            scale = np.linalg.norm(w) * np.linalg.norm(v)
            assert f.shape == (a.task_dim,)
            assert f @ task_velocity_fd(a, q, v) == pytest.approx(expected, abs=1e-6 * scale)


@pytest.mark.parametrize("robot, task", CASES)
def test_the_work_of_a_wrench_the_task_sees_is_all_there(robot: str, task: str) -> None:
    """A force through the end effector (and a full wrench for pose): fᵀ ẋ = its whole power."""
    a = arm(robot, task)
    rng = np.random.default_rng(7 + len(robot))
    for frame in sensor_frames(robot):
        for _ in range(5):
            q, v = a.random_configuration(rng), rng.normal(size=a.nv)
            w = seen_wrench(a, q, frame, rng) if task != "pose" else rng.normal(size=6) * 10
            twist = ee_twist(a, q, v)
            expected = power(world_wrench(a, q, w, frame, "local"), twist)
            scale = np.linalg.norm(w) * np.linalg.norm(v)
            f = a.wrench_to_task(q, w, frame)
            assert f @ task_velocity_fd(a, q, v) == pytest.approx(expected, abs=1e-6 * scale)


@pytest.mark.parametrize("robot", ARMS)
def test_on_the_end_effector_body_the_power_is_on_the_sensor_frames_own_twist(robot: str) -> None:
    """For a sensor on the end-effector body: fᵀ ẋ = wᵀ V_s, V_s its LOCAL frame velocity."""
    tasks, frame, _ = ARMS[robot]
    a = arm(robot, tasks[-1])
    rng = np.random.default_rng(3)
    data = a.model.createData()
    for _ in range(5):
        q, v = a.random_configuration(rng), rng.normal(size=a.nv)
        w = seen_wrench(a, q, frame, rng) if a.task != "pose" else rng.normal(size=6) * 10
        pin.forwardKinematics(a.model, data, q, v)
        V_s = pin.getFrameVelocity(a.model, data, a.model.getFrameId(frame, pin.BODY), pin.LOCAL)
        f = a.wrench_to_task(q, w, frame)
        scale = np.linalg.norm(w) * np.linalg.norm(v)
        assert f @ task_velocity_fd(a, q, v) == pytest.approx(w @ V_s.vector, abs=1e-6 * scale)


def sensor_jacobian(a: Arm, q: np.ndarray, frame: str, reference: str) -> np.ndarray:
    data = a.model.createData()
    frame_id = a.model.getFrameId(frame, pin.BODY)
    axes = pin.LOCAL if reference == "local" else pin.LOCAL_WORLD_ALIGNED
    return pin.computeFrameJacobian(a.model, data, q, frame_id, axes)


@pytest.mark.parametrize("robot, task", CASES)
@pytest.mark.parametrize("reference", ["local", "world"])
def test_joint_torques_of_a_wrench_on_the_end_effector_body(
    robot: str, task: str, reference: str
) -> None:
    """Jᵀ f = J_sᵀ w: exactly for pose; for xy, xyz for the wrench the task sees."""
    a = arm(robot, task)
    frame = ARMS[robot][1]
    rng = np.random.default_rng(11)
    for _ in range(5):
        q = a.random_configuration(rng)
        if task == "pose":
            w = rng.normal(size=6) * 10
        else:  # a force through the end effector; in world axes, about the frame's origin
            w = seen_wrench(a, q, frame, rng)
            if reference == "world":
                R = placement(a, q, frame).rotation
                w = np.concatenate([R @ w[:3], R @ w[3:]])
        tau = sensor_jacobian(a, q, frame, reference).T @ w
        f = a.wrench_to_task(q, w, frame, reference)
        np.testing.assert_allclose(a.task_jacobian(q).T @ f, tau, atol=1e-10 * np.abs(w).sum())


@pytest.mark.parametrize("robot", ["panda", "ur5"])
def test_a_sensor_before_the_wrist_loads_the_joints_after_it_too(robot: str) -> None:
    """An earlier sensor's wrench, moved to the end effector: Jᵀ f = J_eᵀ w_e for every joint.

    The joints up to the sensor feel what ``J_sᵀ w`` gives; those after it,
    which ``J_s`` does not move, are loaded as well.
    """
    a = arm(robot, "pose")
    frame = ARMS[robot][2]
    rng = np.random.default_rng(5)
    last = a.model.frames[a.model.getFrameId(frame, pin.BODY)].parentJoint
    for _ in range(5):
        q, w = a.random_configuration(rng), rng.normal(size=6) * 10
        w_e = placement(a, q, a.ee_frame).actInv(world_wrench(a, q, w, frame, "local"))
        tau = sensor_jacobian(a, q, a.ee_frame, "local").T @ w_e.vector
        f = a.wrench_to_task(q, w, frame)
        np.testing.assert_allclose(a.task_jacobian(q).T @ f, tau, atol=1e-10 * np.abs(w).sum())
        proximal = (sensor_jacobian(a, q, frame, "local").T @ w)[:last]
        np.testing.assert_allclose(tau[:last], proximal, atol=1e-10 * np.abs(w).sum())
        assert np.abs(tau[last:]).max() > 1e-3


@pytest.mark.parametrize("robot, task", CASES)
def test_a_pure_force_at_the_end_effector_along_world_x_is_itself(robot: str, task: str) -> None:
    a = arm(robot, task)
    rng = np.random.default_rng(2)
    q = a.random_configuration(rng)
    expected = np.zeros(a.task_dim)
    expected[0] = 12.5
    at_ee = at_ee_point(a, q)
    pushed = at_ee.act(pin.Force(np.array([12.5, 0.0, 0.0]), np.zeros(3)))
    for frame in [a.ee_frame, *sensor_frames(robot)]:
        w = np.array(placement(a, q, frame).actInv(pushed).vector)
        np.testing.assert_allclose(a.wrench_to_task(q, w, frame), expected, atol=1e-12)
    world = [12.5, 0, 0, 0, 0, 0]
    np.testing.assert_allclose(a.wrench_to_task(q, world, a.ee_frame, "world"), expected)


def test_xy_keeps_world_x_and_y_and_drops_z_and_the_moments() -> None:
    a = arm("panda", "xy")
    q = a.random_configuration(np.random.default_rng(4))
    world = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    np.testing.assert_allclose(a.wrench_to_task(q, world, a.ee_frame, "world"), [1.0, 2.0])


def test_the_pose_moment_is_conjugate_to_log_rates() -> None:
    """Jlog₃(R)ᵀ f_rot = Rᵀ m: the moment's power on ω is f_rotᵀ ṙ, from 0 to 179.9°."""
    rng = np.random.default_rng(9)
    for angle in (0.0, 1e-9, 1.0, np.pi - 1e-3):
        axis = rng.normal(size=3)
        R = pin.exp3(angle * axis / np.linalg.norm(axis))
        moment = rng.normal(size=3)
        f = task_space.force("pose", R, np.zeros(3), moment)
        assert np.all(np.isfinite(f))
        np.testing.assert_allclose(pin.Jlog3(R).T @ f[3:], R.T @ moment, atol=1e-9)


def test_a_reading_that_is_not_finite_gives_nan_a_sensor_fault() -> None:
    a = arm("ur5", "pose")
    q = a.random_configuration(np.random.default_rng(0))
    for bad in (np.nan, np.inf):
        f = a.wrench_to_task(q, [0, 0, bad, 0, 0, 0], "tool0")
        assert f.shape == (6,) and np.all(np.isnan(f))


@pytest.mark.parametrize(
    "q, wrench, frame, reference, match",
    [
        ([0.1, 0.2, 0.3], [0] * 6, "link2", "local", r"q of 'two_link_planar' must have shape"),
        ([0.1, 0.2], [1, 2, 3, 4, 5], "link2", "local", r"wrench \[f_x.*shape \(6,\)"),
        ([0.1, 0.2], "push", "link2", "local", r"wrench \[f_x.*must be 6 numbers"),
        ([0.1, 0.2], np.zeros((2, 3)), "link2", "local", r"wrench.*shape \(6,\)"),
        ([0.1, 0.2], [0] * 6, 3, "local", r"frame must be a frame name"),
        ([0.1, 0.2], [0] * 6, "link2", "body", r"reference must be 'local'.*'world'"),
        ([0.1, 0.2], [0] * 6, "link2", None, r"reference must be 'local'"),
    ],
)
def test_bad_inputs_are_refused_in_one_line(
    q: object, wrench: object, frame: object, reference: object, match: str
) -> None:
    a = arm("two_link_planar", "xy")
    with pytest.raises(InputError, match=match) as error:
        a.wrench_to_task(q, wrench, frame, reference)  # type: ignore[arg-type]
    assert "\n" not in str(error.value)


def test_an_unknown_frame_lists_the_valid_ones() -> None:
    a = arm("two_link_planar", "xy")
    with pytest.raises(FrameNotFound, match=r"'tool0' not found.*valid frames: .*link2.*ee") as e:
        a.wrench_to_task([0.1, 0.2], [0] * 6, "tool0")
    assert "\n" not in str(e.value)


def test_a_joint_frame_sharing_no_name_is_found_too() -> None:
    """A fixed joint's frame (not a link) is looked up the slow way, with the same answer."""
    a = arm("panda", "pose")
    rng = np.random.default_rng(1)
    q, w = a.random_configuration(rng), rng.normal(size=6)
    np.testing.assert_allclose(
        a.wrench_to_task(q, w, "panda_hand_joint"), a.wrench_to_task(q, w, "panda_hand")
    )
