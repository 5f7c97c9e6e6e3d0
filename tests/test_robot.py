"""Arm loading, errors users act on, parameters, kinematics and operational-space dynamics."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import load_arm, random_states, relative_error

import ilc_pin
from ilc_pin.model.loading import example_robot_index


def write(tmp_path: Path, text: str, name: str = "arm.urdf") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip())
    return path


# ------------------------------------------------------------------- loading


def test_two_link_parameters_are_table_1() -> None:
    """π of the shipped arm: Table 1 masses, COM at mid-link, I about COM shifted to the joint."""
    arm = load_arm("two_link")
    pi = arm.inertial_parameters().reshape(2, 10)
    for body, (m, length, I_c) in enumerate([(8.20, 0.50, 4.33e-2), (8.50, 0.40, 2.50e-2)]):
        assert pi[body, 0] == pytest.approx(m)
        assert pi[body, 1:4] == pytest.approx([m * length / 2, 0, 0])
        assert pi[body, 9] == pytest.approx(I_c + m * (length / 2) ** 2)  # parallel axis, about z
    assert arm.effort_limit == pytest.approx([150, 150])
    assert arm.gravity == pytest.approx([0, -9.81, 0])
    # end effector at l1 + l2 along x when stretched, q(0) of the paper
    assert arm.task_position([0, 0]) == pytest.approx([0.9, 0])
    q0 = np.array([np.pi / 3, -2 * np.pi / 3])
    expected = [
        0.5 * np.cos(q0[0]) + 0.4 * np.cos(q0.sum()),
        0.5 * np.sin(q0[0]) + 0.4 * np.sin(q0.sum()),
    ]
    assert arm.task_position(q0) == pytest.approx(expected)


def test_panda_fingers_are_locked_and_default_frame_is_last() -> None:
    arm = ilc_pin.Arm.from_robot("panda")
    assert arm.nv == 7 and arm.ee_frame == "panda_hand_tcp"
    assert set(arm.locked_joints) == {"panda_finger_joint1", "panda_finger_joint2"}
    assert arm.package_dirs and (arm.package_dirs[0] / "example-robot-data").is_dir()
    assert "panda" in example_robot_index() and "ur5" in example_robot_index()


def _flange_with_two_frames(tmp_path: Path, first: str, second: str) -> Path:
    """The two-link arm whose last link carries two fixed frames at the same depth."""
    shipped = Path(__file__).resolve().parent.parent / "urdf" / "two_link_planar.urdf"
    extra = "".join(
        f'<link name="{name}"/><joint name="{name}_fix" type="fixed"><parent link="link2"/>'
        f'<child link="{name}"/><origin xyz="{x} {y} 0"/></joint>'
        for name, x, y in ((first, 0.4, -0.1), (second, 0.5, 0.0))
    )
    text = shipped.read_text()
    text = text.replace('name="ee"', 'name="plate"').replace('link="ee"', 'link="plate"')
    return write(tmp_path, text.replace("</robot>", extra + "</robot>"))


def test_a_tie_at_the_chains_end_is_broken_by_a_tool_name_or_said() -> None:
    """An Elfin's link6 carries elfin_dummy_gripper (off the flange) before elfin_end_link, the
    vendor's end effector, at the same depth: the first was picked in silence."""
    import tempfile
    import warnings

    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        urdf = _flange_with_two_frames(tmp, "dummy_gripper", "arm_end_link")
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an end named so is a tool point: no doubt to say
            assert ilc_pin.Arm.from_urdf(urdf, task="xy").ee_frame == "arm_end_link"
        urdf = _flange_with_two_frames(tmp, "bracket_a", "bracket_b")
        said = r"3 frames at the same depth \((\w+), \w+, \w+\); the end effector is the first, '\1"
        with pytest.warns(UserWarning, match=said) as heard:
            arm = ilc_pin.Arm.from_urdf(urdf, task="xy")
        assert f"the first, {arm.ee_frame!r}: give the tool point with --ee-frame" in str(
            heard[0].message
        )
        assert {"plate", "bracket_a", "bracket_b"} <= set(re.findall(r"\w+", str(heard[0].message)))


def test_user_can_lock_more_joints() -> None:
    arm = ilc_pin.Arm.from_robot(
        "panda",
        "panda_hand",
        "xyz",
        lock=["panda_joint7"],
        lock_configuration={"panda_joint7": 0.5},
    )
    assert arm.nv == 6 and arm.locked_joints["panda_joint7"] == 0.5
    full = load_arm("panda")
    q6 = np.array([0.1, -0.3, 0.2, -1.5, 0.1, 1.2])
    assert arm.task_position(q6) == pytest.approx(full.task_position(np.append(q6, 0.5)))


def test_continuous_joints_become_unlimited_revolute() -> None:
    path = example_robot_index()["double_pendulum_continuous"]
    arm = ilc_pin.Arm.from_urdf(path, task="xy")
    assert arm.nv == 2 and arm.joint_kinds == ["revolute", "revolute"]
    assert len(arm.converted_continuous) == 2
    assert np.all(arm.upper_limit > 1e9)


def test_prismatic_arm_loads_with_rpy_offsets() -> None:
    arm = load_arm("prismatic_rpy")
    assert arm.joint_kinds == ["revolute", "prismatic", "revolute", "revolute"]
    # the fixed payload link is merged into its parent body: 4 bodies, 40 parameters
    assert arm.inertial_parameters().shape == (40,)
    assert arm.inertial_parameters()[20] == pytest.approx(1.2 + 0.4)


# -------------------------------------------------------------------- errors


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ilc_pin.URDFError, match="no such URDF file"):
        ilc_pin.Arm.from_urdf(tmp_path / "nope.urdf")


def test_malformed_xml_reports_line(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        <robot name="broken">
          <link name="a"/>
          <link name="b">
          <joint name="j" type="revolute">
        </robot>
        """,
    )
    with pytest.raises(ilc_pin.URDFError) as info:
        ilc_pin.Arm.from_urdf(path)
    assert info.value.line == 5
    assert f"{path}:5" in str(info.value) and "malformed XML" in str(info.value)


def test_not_a_robot(tmp_path: Path) -> None:
    path = write(tmp_path, "<sdf version='1.6'><model name='x'/></sdf>\n")
    with pytest.raises(ilc_pin.URDFError, match="needs <robot>"):
        ilc_pin.Arm.from_urdf(path)


def test_unknown_frame_lists_valid_ones() -> None:
    with pytest.raises(ilc_pin.FrameNotFound) as info:
        ilc_pin.Arm.from_robot("two_link_planar", "tool0", "xy")
    assert "ee" in info.value.available and "link2" in str(info.value)


def test_unknown_robot_lists_names() -> None:
    with pytest.raises(ilc_pin.RobotNotFound) as info:
        ilc_pin.Arm.from_robot("pandaa")
    assert "panda" in info.value.available and "two_link_planar" in info.value.available
    assert "did you mean 'panda'" in str(info.value)


def test_unknown_joint_to_lock() -> None:
    with pytest.raises(ilc_pin.JointNotFound, match="valid joints: joint1, joint2"):
        ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy", lock=["elbow"])


def test_task_dimension_larger_than_dof() -> None:
    with pytest.raises(ilc_pin.TaskError, match="has 3 dimensions but the chain .* only 2 joints"):
        ilc_pin.Arm.from_robot("two_link_planar", "ee", "xyz")
    with pytest.raises(ilc_pin.TaskError, match="unknown task 'xz'"):
        ilc_pin.Arm.from_robot("two_link_planar", "ee", "xz")


def test_unsupported_joint_on_chain(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        <robot name="planar_base">
          <link name="world"/>
          <link name="slider"><inertial><mass value="1"/>
            <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
          <link name="tip"><inertial><mass value="1"/>
            <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
          <joint name="base_planar" type="planar">
            <parent link="world"/><child link="slider"/><axis xyz="0 0 1"/>
          </joint>
          <joint name="wrist" type="revolute">
            <parent link="slider"/><child link="tip"/><axis xyz="0 0 1"/>
            <limit lower="-1" upper="1" effort="1" velocity="1"/>
          </joint>
        </robot>
        """,
    )
    with pytest.raises(ilc_pin.UnsupportedJoint, match="'base_planar'.*lock=\\['base_planar'\\]"):
        ilc_pin.Arm.from_urdf(path, "tip", "xy")


# --------------------------------------------------------------- parameters


def test_with_parameters_round_trip_and_validation() -> None:
    arm = load_arm("panda")
    pi_hat = arm.estimated_parameters(scale=0.5, spread=0.2, seed=1)
    ratio = (pi_hat / arm.inertial_parameters()).reshape(arm.n_bodies, 10)[:, 0]
    assert np.all((ratio > 0.4 - 1e-12) & (ratio < 0.6 + 1e-12)) and np.ptp(ratio) > 0
    estimate = arm.with_parameters(pi_hat)
    assert np.allclose(estimate.inertial_parameters(), pi_hat)
    assert not np.allclose(estimate.mass_matrix(np.zeros(7)), arm.mass_matrix(np.zeros(7)))
    bad = arm.inertial_parameters()
    bad[0] = -1.0
    with pytest.raises(ilc_pin.ParameterError, match="mass must be positive"):
        arm.with_parameters(bad)
    with pytest.raises(ilc_pin.ParameterError, match="expected 70 inertial parameters"):
        arm.with_parameters(np.ones(5))
    skewed = arm.inertial_parameters()
    skewed[4] = 100.0  # I_xx far above I_yy + I_zz breaks the triangle inequality
    with pytest.raises(ilc_pin.ParameterError, match="triangle inequality"):
        arm.with_parameters(skewed)


# ---------------------------------------------------------------- kinematics


def test_task_jacobian_by_finite_differences(arm: ilc_pin.Arm) -> None:
    h = 1e-6
    for q, v, _, _ in random_states(arm, count=10):
        J = arm.task_jacobian(q)
        fd = (arm.task_position(q + h * v) - arm.task_position(q - h * v)) / (2 * h)
        assert relative_error(J @ v, fd) < 1e-6
        assert relative_error(arm.task_velocity(q, v), J @ v) < 1e-12


def test_task_jacobian_dot_by_finite_differences(arm: ilc_pin.Arm) -> None:
    h = 1e-6
    for q, v, _, _ in random_states(arm, count=10):
        fd = (arm.task_jacobian(q + h * v) - arm.task_jacobian(q - h * v)) / (2 * h)
        assert relative_error(arm.task_jacobian_dot(q, v), fd) < 1e-6


def test_position_and_jacobian_in_one_pass(arm: ilc_pin.Arm) -> None:
    for q, _, _, _ in random_states(arm, count=5):
        x, J = arm.task_position_and_jacobian(q)
        assert np.array_equal(x, arm.task_position(q))
        assert np.array_equal(J, arm.task_jacobian(q))


def test_pose_task_is_position_and_log3() -> None:
    arm = load_arm("ur5")
    q = np.array([0.3, -1.0, 1.2, -0.5, 0.8, 0.1])
    oMf = arm.frame_placement(q)
    x = arm.task_position(q)
    assert x[:3] == pytest.approx(oMf.translation)
    assert pin.exp3(x[3:]) == pytest.approx(oMf.rotation)


# ---------------------------------------------------- operational space


def test_operational_space_square_matches_paper_formulas(two_link: ilc_pin.Arm) -> None:
    """M_x = J⁻ᵀ M J⁻¹, C_x = J⁻ᵀ(C − M J⁻¹ J̇)J⁻¹, G_x = J⁻ᵀ G (eq. 4) for square J."""
    for q, v, _, _ in random_states(two_link):
        if abs(np.sin(q[1])) < 0.2:
            continue
        ops = two_link.operational_space(q, v)
        Ji = np.linalg.inv(ops.J)
        M, C = two_link.mass_matrix(q), two_link.coriolis_matrix(q, v)
        dJ = two_link.task_jacobian_dot(q, v)
        assert ops.damping == 0
        assert relative_error(ops.M_x, Ji.T @ M @ Ji) < 1e-9
        assert relative_error(ops.C_x, Ji.T @ (C - M @ Ji @ dJ) @ Ji) < 1e-9
        assert relative_error(ops.G_x, Ji.T @ two_link.gravity_torque(q)) < 1e-9


@pytest.mark.parametrize("key", ["two_link", "ur5", "panda"])
def test_operational_space_dynamics_agree_with_forward_dynamics(key: str) -> None:
    """Λ ẍ + C_x ẋ + G_x = J̄ᵀ τ with ẍ from Pinocchio's ABA (no null-space motion)."""
    arm = load_arm(key)
    rng = np.random.default_rng(11)
    checked = 0
    for q, _, _, _ in random_states(arm):
        ops0 = arm.operational_space(q, np.zeros(arm.nv))
        if ops0.sigma_min < 1e-3:  # near a singularity ẋ → q̇ is ill-conditioned
            continue
        xdot = rng.normal(size=arm.task_dim)
        v = ops0.J_bar @ xdot  # velocity without null-space component, so C_x ẋ is exact
        ops = arm.operational_space(q, v)
        tau = rng.normal(size=arm.nv) * 5
        a = arm.forward_dynamics(q, v, tau)
        xddot = ops.J @ a + arm.task_jacobian_dot(q, v) @ v
        lhs = ops.M_x @ xddot + ops.C_x @ (ops.J @ v) + ops.G_x
        rhs = ops.J_bar.T @ tau
        assert relative_error(lhs, rhs) < 1e-7
        # the dynamically consistent pseudo-inverse and its projector
        assert np.allclose(ops.J @ ops.J_bar, np.eye(arm.task_dim), atol=1e-9)
        assert np.allclose(ops.J @ ops.N, 0, atol=1e-9)
        checked += 1
    assert checked >= 10


def test_operational_space_property_2(two_link: ilc_pin.Arm) -> None:
    """Ṁ_x − 2 C_x is skew (paper Property 2), Ṁ_x by finite differences along the motion."""
    h = 1e-6
    q, v = np.array([0.4, 1.1]), np.array([0.7, -0.9])
    ops = two_link.operational_space(q, v)
    Mx_dot = (
        two_link.operational_space(q + h * v, v).M_x - two_link.operational_space(q - h * v, v).M_x
    ) / (2 * h)
    S = Mx_dot - 2 * ops.C_x
    assert np.abs(S + S.T).max() < 1e-6 * np.abs(Mx_dot).max()


def test_singular_configuration_is_damped_not_nan(two_link: ilc_pin.Arm) -> None:
    ops = two_link.operational_space(np.array([0.3, 0.0]), np.array([0.1, 0.2]))
    assert ops.damping > 0 and ops.sigma_min < 1e-6
    for array in (ops.M_x, ops.C_x, ops.G_x, ops.J_bar, ops.N):
        assert np.all(np.isfinite(array))


@pytest.mark.parametrize("effort", [[1.0, 2.0, 3.0, 4.0, 5.0], "x", [[1.0, 2.0]], [1.0, -2.0]])
def test_effort_limits_of_the_wrong_size_or_sign_are_one_line(effort) -> None:
    with pytest.raises(ilc_pin.ParameterError) as error:
        ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy", effort_limit=effort)
    assert "\n" not in str(error.value) and "effort" in str(error.value)
    assert ilc_pin.Arm.from_robot(
        "two_link_planar", "ee", "xy", effort_limit=[3.0, 2.0]
    ).effort_limit.tolist() == [3.0, 2.0]
