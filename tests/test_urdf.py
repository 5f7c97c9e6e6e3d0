"""URDFs as users bring them: odd, sloppy or broken files, each loaded or refused in one line."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import ilc_pin
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.model.posture import check_start, default_start, reach, singular_manipulability

INERTIAL = (
    '<inertial><origin xyz="0 0 {c}"/><mass value="{m}"/>'
    '<inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{j}"/></inertial>'
)


def arm_urdf(
    *,
    limit: str = 'lower="-2" upper="2" effort="50" velocity="2"',
    mass: str = "2",
    axis: str = "0 1 0",
    extra: str = "",
    tip_inertial: bool = True,
    j3_name: str = "j3",
) -> str:
    """A 3-joint arm (yaw, pitch, pitch) with a fixed tool, and ``extra`` elements appended."""
    links = "".join(
        f'<link name="l{k}">{INERTIAL.format(c=0.15, m=mass if k == 2 else 2, i=0.02, j=0.004)}'
        "</link>"
        for k in (1, 2)
    )
    tip = INERTIAL.format(c=0.1, m=1, i=0.01, j=0.002) if tip_inertial else ""
    return f"""<robot name="test_arm">
  <link name="base"/>{links}
  <link name="l3">{tip}</link>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit {limit}/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.3"/><axis xyz="{axis}"/><limit {limit}/></joint>
  <joint name="{j3_name}" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit {limit}/></joint>
  <joint name="tool_joint" type="fixed"><parent link="l3"/><child link="tool"/>
    <origin xyz="0 0 0.2"/></joint>
  {extra}
</robot>
"""


def write(tmp_path: Path, text: str, name: str = "arm.urdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def refusal(tmp_path: Path, text: str, error=ilc_pin.ModelError, **options) -> str:
    """The one-line message loading ``text`` is refused with."""
    with pytest.raises(error) as info:
        ilc_pin.Arm.from_urdf(write(tmp_path, text), **options)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_the_plain_arm_loads_with_its_tool(tmp_path: Path) -> None:
    arm = ilc_pin.Arm.from_urdf(write(tmp_path, arm_urdf()))
    assert arm.ee_frame == "tool" and arm.nv == 3
    q = np.array([0.0, 0.0, 0.0])
    assert np.allclose(arm.frame_placement(q).translation, [0, 0, 0.9])


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        ({"limit": 'lower="2" upper="-2" effort="50" velocity="2"'}, "lower limit 2 above"),
        ({"mass": "-1"}, "link 'l2' has a negative mass"),
        ({"mass": "nan"}, "the mass of link 'l2' is 'nan', not a finite number"),
        ({"mass": "heavy"}, "not a finite number"),
        ({"axis": "0 0 0"}, "joint 'j2' has axis '0 0 0'"),
        ({"limit": 'lower="-2" upper="inf" effort="50" velocity="2"'}, "not a finite number"),
        ({"extra": '<joint name="j4" type="fixed"><parent link="l1"/><child link="l3"/>'
                   "</joint>"}, "link 'l3' is the child of joints"),
        ({"extra": '<joint name="j4" type="fixed"><parent link="l3"/><child link="x"/></joint>'},
         "child link 'x', which is not a <link>"),
    ],
)  # fmt: skip
def test_a_broken_file_is_refused_with_the_element_named(
    tmp_path: Path, edit: dict, expected: str
) -> None:
    message = refusal(tmp_path, arm_urdf(**edit))
    assert expected in message
    assert "arm.urdf:" in message  # the file, and the line where it could be found


def test_a_cycle_is_a_kinematic_loop(tmp_path: Path) -> None:
    text = arm_urdf().replace(
        '<parent link="base"/><child link="l1"/>', '<parent link="l3"/><child link="l1"/>'
    )
    assert "kinematic loop" in refusal(tmp_path, text)


def test_non_physical_inertia_is_refused_naming_the_joint(tmp_path: Path) -> None:
    """ixx = iyy = 0.02, izz = 0.1 breaks the triangle inequality izz ≤ ixx + iyy."""
    text = arm_urdf().replace('izz="0.002"', 'izz="0.1"')
    message = refusal(tmp_path, text, ilc_pin.ParameterError)
    assert "'j3'" in message and "<inertial>" in message


def test_a_joint_that_moves_nothing_is_refused_and_can_be_locked(tmp_path: Path) -> None:
    text = arm_urdf(tip_inertial=False)
    message = refusal(tmp_path, text, ilc_pin.ParameterError, ee_frame="tool")
    assert "joint 'j3' moves no inertia" in message and "lock=['j3']" in message
    arm = ilc_pin.Arm.from_urdf(tmp_path / "arm.urdf", "tool", "xy", lock=["j3"])
    assert arm.nv == 2 and arm.locked_joints == {"j3": 0.0}


def test_a_name_shared_by_a_link_and_a_joint_means_the_link(tmp_path: Path) -> None:
    """SO-100, Gen3 lite, Sawyer, Baxter: joint and link of one name. The frame is the link's."""
    arm = ilc_pin.Arm.from_urdf(write(tmp_path, arm_urdf(j3_name="l3")), "l3", "xyz")
    q = np.array([0.3, -0.4, 0.5])
    model = pin.buildModelFromUrdf(str(tmp_path / "arm.urdf"))
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    link = model.getFrameId("l3", pin.FrameType.BODY)
    assert np.allclose(arm.frame_placement(q).translation, data.oMf[link].translation)
    reduced = ilc_pin.Arm.from_urdf(tmp_path / "arm.urdf", "l3", "xy", lock=["j1"])
    assert reduced.nv == 2 and reduced.ee_frame == "l3"
    pin.framesForwardKinematics(model, data, np.array([0.0, *q[1:]]))  # j1 locked at 0
    assert np.allclose(reduced.frame_placement(q[1:]).translation, data.oMf[link].translation)


def test_a_mimic_joint_on_the_chain_is_refused_off_it_locked(tmp_path: Path) -> None:
    fingers = """
  <link name="f1">{f}</link><link name="f2">{f}</link>
  <joint name="finger1" type="prismatic"><parent link="l3"/><child link="f1"/>
    <axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="20" velocity="0.2"/></joint>
  <joint name="finger2" type="prismatic"><parent link="l3"/><child link="f2"/>
    <axis xyz="0 -1 0"/><limit lower="0" upper="0.04" effort="20" velocity="0.2"/>
    <mimic joint="finger1"/></joint>
""".format(f=INERTIAL.format(c=0, m=0.05, i=1e-5, j=1e-5))
    path = write(tmp_path, arm_urdf(extra=fingers))
    arm = ilc_pin.Arm.from_urdf(path, "tool")
    assert arm.nv == 3 and set(arm.locked_joints) == {"finger1", "finger2"}
    with pytest.raises(ilc_pin.URDFError) as info:
        ilc_pin.Arm.from_urdf(path, "f2")
    assert "'finger2'" in str(info.value) and "mimics" in str(info.value)


def test_missing_effort_is_estimated_with_a_warning_and_overridable(tmp_path: Path) -> None:
    """Koch-style limits without effort (urdfdom refuses those): estimated, and said."""
    path = write(tmp_path, arm_urdf(limit='lower="-2" upper="2"'))
    with pytest.warns(UserWarning, match=r"no effort limit for 3 joint\(s\)"):
        arm = ilc_pin.Arm.from_urdf(path)
    assert set(arm.estimated_effort) == {"j1", "j2", "j3"}
    # it can hold itself anywhere: above the largest gravity torque at j2 (5·9.81·~0.5 N·m)
    rng = np.random.default_rng(0)
    worst = max(abs(arm.gravity_torque(arm.random_configuration(rng))[1]) for _ in range(50))
    assert arm.effort_limit[1] > worst
    # the base yaw feels no gravity, but turns the shoulder: rated no weaker than it
    assert arm.effort_limit[0] == arm.effort_limit[1] >= arm.effort_limit[2]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        given = ilc_pin.Arm.from_urdf(path, effort_limit=[30, 40, 50])
    assert given.effort_limit.tolist() == [30, 40, 50] and not given.estimated_effort


def test_continuous_and_unicode_and_not_utf8(tmp_path: Path) -> None:
    text = arm_urdf().replace(
        'type="revolute"><parent link="base"', 'type="continuous"><parent link="base"'
    )
    arm = ilc_pin.Arm.from_urdf(write(tmp_path, text.replace("test_arm", "bras_é")))
    assert arm.joint_kinds[0] == "revolute" and arm.upper_limit[0] > 1e3
    (tmp_path / "latin1.urdf").write_bytes(
        arm_urdf().replace("test_arm", "bras_\xe9").encode("latin-1")
    )
    with pytest.raises(ilc_pin.URDFError, match="not UTF-8"):
        ilc_pin.Arm.from_urdf(tmp_path / "latin1.urdf")
    (tmp_path / "empty.urdf").write_text("")
    with pytest.raises(ilc_pin.URDFError):
        ilc_pin.Arm.from_urdf(tmp_path / "empty.urdf")


def test_start_configurations_are_checked_in_one_line(tmp_path: Path) -> None:
    arm = ilc_pin.Arm.from_urdf(write(tmp_path, arm_urdf()), "tool", "xyz")
    good = default_start(arm)
    check_start(arm, good, "q0")
    J = arm.task_jacobian(good)
    assert np.sqrt(np.linalg.det(J @ J.T)) > 1e-3
    cases = {
        "must have 3 entries": [0.0, 0.1],
        "must be finite": [0.0, np.nan, 0.1],
        "joint 'j2' starts at 2.5, outside its limits": [0.0, 2.5, 0.1],
        "singular configuration": [0.0, 0.0, 0.0],  # stretched straight up
    }
    for expected, q0 in cases.items():
        with pytest.raises(ilc_pin.ConfigError) as info:
            check_start(arm, np.array(q0), "q0")
        assert expected in str(info.value) and "\n" not in str(info.value)
    weak = ilc_pin.Arm.from_urdf(tmp_path / "arm.urdf", "tool", "xyz", effort_limit=[50, 1, 50])
    with pytest.raises(ilc_pin.ConfigError, match="above its effort limit"):
        check_start(weak, np.array([0.0, 1.2, 0.3]), "q0")


def test_scenario_paths_are_relative_to_the_scenario_file(tmp_path: Path) -> None:
    (tmp_path / "robots").mkdir()
    write(tmp_path / "robots", arm_urdf())
    scenario_file = tmp_path / "task.toml"
    scenario_file.write_text(
        '[arm]\nurdf = "robots/arm.urdf"\nee_frame = "tool"\ntask = "xyz"\n'
        "[impedance]\nM_D = 1.0\nC_D = 40.0\nG_D = 300.0\n"
        '[environment]\ntype = "none"\n'
        "[task_trajectory]\nstart = [0, 0, 0]\nend = [0.05, 0, 0]\nduration = 1.0\n"
        '[reference]\ntype = "bezier"\ndegree = 2\ntheta0 = [0, 0, 0]\n'
        "[cost]\nQ = 1.0\nR = 1.0\n"
    )
    scenario = Scenario.load(scenario_file)
    assert Path(scenario.data["arm"]["urdf"]) == (tmp_path / "robots" / "arm.urdf").resolve()


def test_reach_and_the_singular_threshold_scale_with_the_arm(tmp_path: Path) -> None:
    """The test arm: links of 0.3 m and 0.3 m after the shoulder, a 0.2 m tool: 0.8 m."""
    arm = ilc_pin.Arm.from_urdf(write(tmp_path, arm_urdf()), "tool", "xyz")
    assert reach(arm) == pytest.approx(0.8)
    assert singular_manipulability(arm) == pytest.approx(1e-4 * 0.8**3)
    planar = ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy")
    assert reach(planar) == pytest.approx(0.5 + 0.4)  # the paper's l₁ + l₂
    assert singular_manipulability(planar) == pytest.approx(1e-4 * 0.9**2)
