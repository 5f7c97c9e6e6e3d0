"""URDFs as users bring them: odd, sloppy or broken files, each loaded or refused in one line."""

from __future__ import annotations

import codecs
import copy
import errno
import os
import re
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import TEST_URDF
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ilc_pin
from ilc_pin.app.cli import main
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.model.loading import (
    build_model,
    first_error,
    is_urdf_path,
    shipped_urdf,
    urdfdom_errors,
)
from ilc_pin.model.posture import check_start, default_start, reach, singular_manipulability
from ilc_pin.model.urdf import UrdfFacts

INERTIAL = (
    '<inertial><origin xyz="0 0 {c}"/><mass value="{m}"/>'
    '<inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{j}"/></inertial>'
)


def arm_urdf(
    *,
    limit: str = 'lower="-2" upper="2" effort="15" velocity="2"',  # 2.2× j2's gravity load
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


def test_every_body_that_breaks_the_triangle_inequality_is_named_in_one_line(tmp_path) -> None:
    """An xarm5's URDF had three such links, and each was said by a run of its own."""
    text = arm_urdf().replace('iyy="0.02"', 'iyy="0.2"')  # l1's and l2's
    message = refusal(tmp_path, text, ilc_pin.ParameterError)
    assert "the body moved by joint 'j1'" in message and "link 'l1'" in message
    assert "so are the bodies moved by joint 'j2' (link 'l2')" in message
    assert message.endswith("fix the <inertial> of the links they carry")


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


def prismatic_tips(*joints: tuple[str, float]) -> str:
    """Prismatic joints ``(name, travel [m])`` on ``l3``, each carrying a 50 g link of its own."""
    body = INERTIAL.format(c=0, m=0.05, i=1e-5, j=1e-5)
    return "".join(
        f'<link name="{name}_link">{body}</link>'
        f'<joint name="{name}" type="prismatic"><parent link="l3"/><child link="{name}_link"/>'
        f'<origin xyz="0 0 0.25"/><axis xyz="0 {1 if k % 2 == 0 else -1} 0"/>'
        f'<limit lower="0" upper="{travel}" effort="20" velocity="0.2"/></joint>'
        for k, (name, travel) in enumerate(joints)
    )


@pytest.mark.parametrize(
    ("tips", "nv", "ee_frame"),
    [
        ((("joint7", 0.038), ("joint8", 0.038)), 3, "wrist_end"),  # the Piper's fingers
        ((("slide", 0.03),), 3, "wrist_end"),  # one short jaw against a fixed one
        ((("left", 0.2), ("right", 0.2)), 3, "wrist_end"),  # a wide pair: still twins
        ((("z_stroke", 0.3),), 4, "z_stroke_link"),  # a SCARA's stroke is an arm joint
    ],
)
def test_jaws_are_left_off_the_chain_whatever_they_are_named(
    tmp_path: Path, tips: tuple[tuple[str, float], ...], nv: int, ee_frame: str
) -> None:
    """A prismatic joint at the tip is a jaw if it is short or one of a pair, not by its name.

    No frame is named like a tool point, as on the Piper, so only the joints tell.
    """
    text = arm_urdf(extra=prismatic_tips(*tips)).replace('"tool"', '"wrist_end"')
    arm = ilc_pin.Arm.from_urdf(write(tmp_path, text))
    assert (arm.nv, arm.ee_frame) == (nv, ee_frame)
    jaws = {name for name, _ in tips} if nv == 3 else set()
    assert set(arm.locked_joints) == jaws
    if jaws:  # the jaws' mass moves with l3: the tool carries it, closed (locked at 0)
        q = np.array([0.2, -0.3, 0.4])
        bare = ilc_pin.Arm.from_urdf(write(tmp_path, arm_urdf(), "bare.urdf"), "tool")
        added = arm.gravity_torque(q) - bare.gravity_torque(q)
        lever = np.linalg.norm(np.cross([0, 1, 0], [0, 0, 0.25]))  # about j3, 25 cm out
        expected = 0.05 * len(jaws) * 9.81 * lever * np.sin(0.1)  # j2 + j3 = 0.1 rad
        assert abs(added[2]) == pytest.approx(expected, rel=1e-9)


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


def test_effort_limits_that_cannot_be_ratings_warn_naming_the_joints(tmp_path: Path) -> None:
    """1000 N·m on every joint of a 5 kg arm, and one round number everywhere: both said.

    j2's largest gravity torque is 9.81 · (2 kg · 0.15 m + 1 kg · 0.4 m) = 6.87 N·m,
    with the arm horizontal (q2 = π/2, q3 = 0, inside the ±2 rad limits); the
    warning's figure is the largest of a sample, so at most that and close to it.
    """

    def load(effort: str, **options) -> list[str]:
        limit = f'lower="-2" upper="2" effort="{effort}" velocity="2"'
        path = write(tmp_path, arm_urdf(limit=limit))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ilc_pin.Arm.from_urdf(path, **options)
        return [str(w.message) for w in caught if "placeholders" in str(w.message)]

    (message,) = load("1000")
    assert "j1 1e+03, j2 1e+03, j3 1e+03 N·m exceed 50×" in message, message
    need = float(message.split("joint range (")[1].split(" N·m")[0])
    exact = 9.81 * (2 * 0.15 + 1 * 0.4)
    assert 0.97 * exact < need <= exact * (1 + 1e-3)
    assert "every joint (j1, j2, j3) has the same round limit 1000" in message
    (message,) = load("100")  # 15× the load, under 50×, but one round number everywhere
    assert "exceed" not in message and "same round limit 100 " in message
    (message,) = load("30")  # 4.4× the load, one round number: an iiwa stack's 300 N·m kind
    assert "same round limit 30 " in message
    assert load("10") == []  # one round number, but 1.5× the load: it may be a rating
    assert load("150") == []  # 22× the load but two significant digits (a UR's 150 N·m)
    assert load("1000", effort_limit=[30, 40, 50]) == []  # the user's own: trusted


def test_effort_limits_below_the_gravity_load_warn_naming_each_joint(tmp_path: Path) -> None:
    """j2 holds up to 6.87 N·m (see above), j3 9.81 · 1 kg · 0.1 m = 0.981 N·m; j1 turns about z.

    A Doosan M1013's URDF gives 30 N·m to a shoulder that holds 166 N·m: every
    trial then runs the limits, not the impedance.
    """
    limit = 'lower="-2" upper="2" effort="{}" velocity="2"'
    text = arm_urdf(limit=limit.format("0.5"))
    path = write(tmp_path, text)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ilc_pin.Arm.from_urdf(path)
    (message,) = [str(w.message) for w in caught if "cannot hold the arm up" in str(w.message)]
    weak = dict(re.findall(r"(j\d) 0\.5 < ([\d.]+)", message))
    assert set(weak) == {"j2", "j3"}, message  # j1 feels no gravity; 0.5 holds neither other
    for joint, exact in (("j2", 9.81 * (2 * 0.15 + 1 * 0.4)), ("j3", 9.81 * 1 * 0.1)):
        assert 0.97 * exact < float(weak[joint]) <= exact * (1 + 1e-3), (joint, message)
    assert "set [arm] effort_limit to the motors' real ratings" in message
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ilc_pin.Arm.from_urdf(path, effort_limit=[30, 40, 50])  # the user's own: trusted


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


# ------------------------------------------------------- hostile URDF files


def into_j3(element: str, **edits) -> str:
    """The test arm with ``element`` added inside joint ``j3``."""
    text = arm_urdf(**edits)
    at = text.index("</joint>", text.index('<joint name="j3"'))
    return text[:at] + element + text[at:]


def line_with(text: str, needle: str, occurrence: int = 1) -> int:
    """The line of the ``occurrence``-th ``needle`` in ``text``."""
    at = -1
    for _ in range(occurrence):
        at = text.index(needle, at + 1)
    return text.count("\n", 0, at) + 1


LIMIT = 'lower="{lo}" upper="{hi}" effort="{e}" velocity="{v}"'
FIXED_X = '<link name="x"/><joint name="j4" type="fixed">{ends}</joint>'
NO_J3_LIMIT = arm_urdf().replace(
    '<axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="15" velocity="2"/></joint>\n'
    '  <joint name="tool_joint"',
    '<axis xyz="0 1 0"/></joint>\n  <joint name="tool_joint"',
)
HOSTILE = {
    # limits
    "limit not a number": (
        arm_urdf(limit=LIMIT.format(lo=-2, hi="two", e=50, v=2)),
        ["the upper limit of joint 'j1' is 'two', not a finite number", "such as 0.5"],
    ),
    "limit NaN": (arm_urdf(limit=LIMIT.format(lo="nan", hi=2, e=50, v=2)), ["'nan', not a finite"]),
    "limit 1e400": (arm_urdf(limit=LIMIT.format(lo=-2, hi="1e400", e=50, v=2)), ["'1e400'"]),
    "limit 1_0": (arm_urdf(limit=LIMIT.format(lo=-2, hi="1_0", e=50, v=2)), ["'1_0'"]),
    "negative effort": (
        arm_urdf(limit=LIMIT.format(lo=-2, hi=2, e=-5, v=2)),
        ["joint 'j1' has a negative effort limit (-5): it must be >= 0"],
    ),
    "negative velocity": (
        arm_urdf(limit=LIMIT.format(lo=-2, hi=2, e=5, v=-1)),
        ["joint 'j1' has a negative velocity limit (-1)"],
    ),
    "revolute without limit": (
        NO_J3_LIMIT,
        ["joint 'j3' is revolute but has no <limit>", 'type="continuous"'],
    ),
    # the tree
    "parent is child": (
        arm_urdf(extra=FIXED_X.format(ends='<parent link="x"/><child link="x"/>')),
        ["joint 'j4' has link 'x' as both parent and child"],
    ),
    "missing parent link": (
        arm_urdf(extra=FIXED_X.format(ends='<parent link="l33"/><child link="x"/>')),
        ["joint 'j4' has parent link 'l33', which is not a <link>; did you mean 'l3'?"],
    ),
    "no parent element": (
        arm_urdf(extra=FIXED_X.format(ends='<child link="x"/>')),
        ["joint 'j4' has no <parent link=", "name the parent link"],
    ),
    "duplicate link": (
        arm_urdf(extra='<link name="l2"/>'),
        ["two links are named 'l2' (lines 2 and 13)", "rename one"],
    ),
    "duplicate joint": (
        arm_urdf(extra=FIXED_X.format(ends='<parent link="l3"/><child link="x"/>')).replace(
            'name="j4"', 'name="j2"'
        ),
        ["two joints are named 'j2'"],
    ),
    "several roots": (
        arm_urdf(extra='<link name="stray"/>'),
        ["several links have no parent joint ('base', then 'stray')", "connect 'stray'"],
    ),
    "no links": ('<robot name="r"><joint name="j" type="fixed"/></robot>', ["has no <link>"]),
    # axes and origins
    "axis NaN": (arm_urdf(axis="0 nan 0"), ["the axis of joint 'j2' is '0 nan 0'", "3 finite"]),
    "axis of 2 numbers": (arm_urdf(axis="0 1"), ["the axis of joint 'j2' is '0 1'"]),
    "axis of 4 numbers": (arm_urdf(axis="0 1 0 0"), ["the axis of joint 'j2' is '0 1 0 0'"]),
    "axis of words": (arm_urdf(axis="y"), ["the axis of joint 'j2' is 'y'"]),
    "axis 1e-300": (arm_urdf(axis="1e-300 0 0"), ["joint 'j2' has axis '1e-300 0 0'", "not all 0"]),
    "axis without xyz": (
        arm_urdf().replace('<axis xyz="0 1 0"/>', "<axis/>", 1),
        ["joint 'j2' has an <axis> without xyz, which URDF readers take as a zero axis"],
    ),
    "origin of 2 numbers": (
        arm_urdf().replace('<origin xyz="0 0 0.3"/>', '<origin xyz="0 0.3"/>', 1),
        ["the origin xyz of joint 'j2' is '0 0.3': it must be 3 finite numbers"],
    ),
    "origin rpy of words": (
        arm_urdf().replace('<origin xyz="0 0 0.3"/>', '<origin xyz="0 0 0.3" rpy="0 a 0"/>', 1),
        ["the origin rpy of joint 'j2' is '0 a 0'"],
    ),
    "inertial origin NaN": (
        arm_urdf().replace('<origin xyz="0 0 0.15"/>', '<origin xyz="0 0 nan"/>', 1),
        ["the origin xyz of the <inertial> of link 'l1' is '0 0 nan'"],
    ),
    # masses and inertias
    "mass 1e400": (arm_urdf(mass="1e400"), ["the mass of link 'l2' is '1e400', not a finite"]),
    "mass empty": (arm_urdf(mass=""), ["the mass of link 'l2' is ''"]),
    "mass inf": (arm_urdf(mass="inf"), ["the mass of link 'l2' is 'inf'"]),
    "inertia of words": (
        arm_urdf().replace('ixx="0.02"', 'ixx="much"', 1),
        ["ixx of link 'l1' is 'much', not a finite number"],
    ),
    "inertia NaN": (arm_urdf().replace('iyz="0"', 'iyz="NaN"', 1), ["iyz of link 'l1' is 'NaN'"]),
    "inertia inf": (arm_urdf().replace('izz="0.004"', 'izz="-inf"', 1), ["izz of link 'l1'"]),
    "inertia entry missing": (
        arm_urdf().replace(' izz="0.004"', "", 1),
        ["the <inertia> of link 'l1' has no izz"],
    ),
    "inertial without mass": (
        arm_urdf().replace('<mass value="2"/>', "", 1),
        ["the <inertial> of link 'l1' has no <mass value="],
    ),
    "inertial without inertia": (
        arm_urdf().replace(
            '<inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.004"/>', ""
        ),
        ["the <inertial> of link 'l1' has no <inertia>"],
    ),
    # types and names
    "unknown joint type": (
        arm_urdf().replace('name="j3" type="revolute"', 'name="j3" type="weird"'),
        ["joint 'j3' has type 'weird'; valid types: revolute, continuous, prismatic, fixed"],
    ),
    "joint without type": (
        arm_urdf().replace('name="j3" type="revolute"', 'name="j3"'),
        ["joint 'j3' has no type; valid types"],
    ),
    "link without name": (arm_urdf(extra="<link/>"), ["a <link> has no name"]),
    "joint without name": (
        arm_urdf(extra=FIXED_X.format(ends='<parent link="l3"/><child link="x"/>')).replace(
            ' name="j4"', ""
        ),
        ["a <joint> has no name"],
    ),
    # what urdfdom checks in a joint
    "mimic multiplier": (
        into_j3('<mimic joint="j2" multiplier="twice"/>'),
        ["multiplier in the <mimic> of joint 'j3' is 'twice'"],
    ),
    "mimic without joint": (into_j3("<mimic/>"), ["the <mimic> of joint 'j3' needs joint="]),
    "dynamics NaN": (into_j3('<dynamics damping="nan"/>'), ["damping in the <dynamics> of"]),
    "negative friction": (into_j3('<dynamics friction="-1"/>'), ["negative friction (-1)"]),
    "empty dynamics": (into_j3("<dynamics/>"), ["needs damping or friction"]),
    "safety controller": (
        into_j3('<safety_controller k_velocity="fast"/>'),
        ["k_velocity in the <safety_controller> of joint 'j3' is 'fast'"],
    ),
}


@pytest.mark.parametrize("case", HOSTILE)
def test_each_hostile_urdf_is_one_line_naming_file_line_and_element(
    tmp_path: Path, case: str
) -> None:
    text, fragments = HOSTILE[case]
    message = refusal(tmp_path, text, ilc_pin.URDFError)
    for fragment in fragments:
        assert fragment in message, message
    if case != "no links":  # the whole file is wrong there
        assert message.startswith(f"{tmp_path / 'arm.urdf'}:"), message
        assert str(message.split(":")[1]).isdigit(), message  # the line of the element


def test_the_line_is_that_of_the_element_whatever_the_attribute_order(tmp_path: Path) -> None:
    text = arm_urdf(axis="0 0 0").replace(
        '<joint name="j2" type="revolute">', '<joint type="revolute"\n    name="j2">'
    )
    with pytest.raises(ilc_pin.URDFError) as info:
        ilc_pin.Arm.from_urdf(write(tmp_path, text))
    assert info.value.line == line_with(text, '<axis xyz="0 0 0"/>')
    text = arm_urdf(extra='<link name="l2"/>')
    with pytest.raises(ilc_pin.URDFError) as info:
        ilc_pin.Arm.from_urdf(write(tmp_path, text))
    assert info.value.line == line_with(text, '<link name="l2"', occurrence=2)  # the second


def test_an_unphysical_inertia_names_the_link_and_only_if_it_moves_and_matters(
    tmp_path: Path,
) -> None:
    """Not positive semi-definite, or the triangle inequality broken: the link is named.

    A link fixed to the base does not move with the arm, and a placeholder of
    1e-9 kg·m² fixed to the tip (as Sawyer's right_hand) changes nothing: both load.
    """
    cases = {
        'ixy="0.5"': "its inertia tensor is not positive semi-definite",
        'izz="0.1"': "break the triangle inequality (the largest, 0.1, exceeds",
    }
    for edit, expected in cases.items():
        key = edit.split("=")[0]
        text = re.sub(rf'{key}="[^"]*"', edit, arm_urdf(), count=1)  # link l1's
        message = refusal(tmp_path, text, ilc_pin.ParameterError)  # l1 is the body: refused
        assert "joint 'j1'" in message and "link 'l1'" in message and expected in message
        line = line_with(text, '<joint name="j1"')
        assert f"arm.urdf:{line}:" in message
    fixed_to_base = (
        '<link name="stand"><inertial><mass value="5"/><inertia ixx="1" ixy="0" ixz="0" '
        'iyy="1" iyz="0" izz="9"/></inertial></link><joint name="stand_joint" type="fixed">'
        '<parent link="base"/><child link="stand"/></joint>'
    )
    placeholder = (
        '<link name="sensor"><inertial><mass value="0.01"/><inertia ixx="0" ixy="0" ixz="0" '
        'iyy="0" iyz="0" izz="1e-9"/></inertial></link><joint name="sensor_joint" '
        'type="fixed"><parent link="l3"/><child link="sensor"/></joint>'
    )
    for extra in (fixed_to_base, placeholder):
        assert ilc_pin.Arm.from_urdf(write(tmp_path, arm_urdf(extra=extra)), "tool").nv == 3


def test_zero_mass_loads_unless_the_mass_matrix_becomes_singular(tmp_path: Path) -> None:
    """A massless link in the middle is carried by the links after it; at the tip it is not."""
    assert ilc_pin.Arm.from_urdf(write(tmp_path, arm_urdf(mass="0")), "tool").nv == 3
    massless_tip = arm_urdf().replace(
        '<mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.002"/>',
        '<mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>',
    )
    message = refusal(tmp_path, massless_tip, ilc_pin.ParameterError, ee_frame="tool")
    assert "joint 'j3' moves no inertia" in message and "lock=['j3']" in message
    line = line_with(massless_tip, '<joint name="j3"')
    assert f"arm.urdf:{line}:" in message
    prismatic = arm_urdf(mass="0").replace(
        'name="j3" type="revolute"', 'name="j3" type="prismatic"'
    )
    prismatic = prismatic.replace('<mass value="1"/>', '<mass value="0"/>')
    assert "joint 'j3' moves no inertia" in refusal(tmp_path, prismatic, ilc_pin.ParameterError)
    coaxial = arm_urdf(mass="0").replace(
        'ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.004"',
        'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"',
        2,
    )
    coaxial = coaxial.replace(
        '<origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit',
        '<origin xyz="0 0 0"/><axis xyz="0 1 0"/><limit',
        2,
    )
    message = refusal(tmp_path, coaxial, ilc_pin.ParameterError, ee_frame="tool")
    assert "joints 'j2' and 'j3' move the same inertia" in message and "singular" in message


def test_joint_types_the_chain_cannot_drive_are_refused_off_the_chain_locked(
    tmp_path: Path,
) -> None:
    for kind, dof in (("planar", 3), ("floating", 6)):
        text = arm_urdf().replace('name="j3" type="revolute"', f'name="j3" type="{kind}"')
        message = refusal(tmp_path, text, ilc_pin.UnsupportedJoint, ee_frame="tool")
        assert f"joint 'j3' on the chain to the end effector is a {kind} joint ({dof} DoF)" in (
            message
        )
        assert "lock=['j3']" in message and message.startswith(f"{tmp_path / 'arm.urdf'}:")
    ball = (
        '<link name="ball"><inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" '
        'iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link><joint name="ball_joint" '
        'type="floating"><parent link="base"/><child link="ball"/></joint>'
    )
    arm = ilc_pin.Arm.from_urdf(write(tmp_path, arm_urdf(extra=ball)), "tool")
    assert arm.nv == 3 and "ball_joint" in arm.locked_joints


def test_a_mimic_joint_on_the_chain_names_the_file_and_can_be_locked(tmp_path: Path) -> None:
    path = write(tmp_path, into_j3('<mimic joint="j2" multiplier="-1"/>'))
    with pytest.raises(ilc_pin.URDFError) as info:
        ilc_pin.Arm.from_urdf(path, "tool")
    message = str(info.value)
    assert message.startswith(f"{path}:") and "\n" not in message
    assert "joint 'j3' on the chain to 'tool' mimics joint 'j2'" in message
    assert "lock=['j3']" in message
    arm = ilc_pin.Arm.from_urdf(path, "tool", "xy", lock=["j3"])
    assert arm.nv == 2 and arm.locked_joints == {"j3": 0.0}


def test_a_file_that_cannot_be_read_is_one_line(tmp_path: Path, monkeypatch) -> None:
    cases = {
        tmp_path / ("x" * 300 + ".urdf"): "the path is too long for the file system",
        tmp_path: "is a directory, not a URDF file",
        tmp_path / "missing" / "arm.urdf": "no such URDF file",
        write(tmp_path, arm_urdf()) / "arm.urdf": "a part of the path is a file, not a folder",
    }
    for path, expected in cases.items():
        with pytest.raises(ilc_pin.URDFError) as info:
            ilc_pin.Arm.from_urdf(path)
        assert expected in str(info.value) and "\n" not in str(info.value)
        assert str(info.value).startswith(str(path))
    assert not is_urdf_path("x" * 300)  # a robot name then, never an OSError
    path = tmp_path / "arm.urdf"

    def denied(path: Path, limit: int) -> bytes:
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr("ilc_pin.model.loading.read_regular", denied)
    with pytest.raises(ilc_pin.URDFError, match="no permission to read the file"):
        ilc_pin.Arm.from_urdf(path)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root reads any file")
def test_a_file_without_read_permission_is_one_line(tmp_path: Path) -> None:
    path = write(tmp_path, arm_urdf())
    path.chmod(0)
    try:
        with pytest.raises(ilc_pin.URDFError, match="no permission to read the file"):
            ilc_pin.Arm.from_urdf(path)
    finally:
        path.chmod(0o644)


def test_encodings_byte_order_marks_and_bytes_that_are_not_text(tmp_path: Path) -> None:
    text = arm_urdf().replace("test_arm", "bras_é")
    readable = {
        "bom.urdf": codecs.BOM_UTF8 + text.encode(),
        "utf16.urdf": text.encode("utf-16"),  # with its byte-order mark
        "latin1.urdf": ('<?xml version="1.0" encoding="ISO-8859-1"?>\n' + text).encode("latin-1"),
        "tabs.urdf": arm_urdf(axis="0\t1\t0").encode(),  # XML reads a tab there as a space
    }
    for name, data in readable.items():
        (tmp_path / name).write_bytes(data)
        arm = ilc_pin.Arm.from_urdf(tmp_path / name, "tool")
        assert arm.nv == 3 and arm.name in ("bras_é", "test_arm")
    refused = {
        "latin1.urdf": (text.encode("latin-1"), "arm.urdf:1: not UTF-8 text (byte 0xe9"),
        "unknown.urdf": (b'<?xml version="1.0" encoding="klingon"?><robot/>', "'klingon'"),
        "nul.urdf": (arm_urdf().replace("test_arm", "te\0st").encode(), "malformed XML"),
        "empty.urdf": (b"", "the file is empty"),
        "blank.urdf": (b" \n\t\n", "the file is empty"),
        "words.urdf": (b"this is not XML", "malformed XML at column 1: syntax error"),
        "sdf.urdf": (b"<sdf/>", "root element is <sdf>, a URDF needs <robot>"),
    }
    for name, (data, expected) in refused.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ilc_pin.URDFError) as info:
            ilc_pin.Arm.from_urdf(tmp_path / name)
        message = str(info.value).replace(name, "arm.urdf")
        assert expected in message and "\n" not in message, message


def test_entities_are_refused_before_anything_is_expanded_or_read(tmp_path: Path) -> None:
    """A billion laughs, an external entity (XXE), a parameter entity: one line, at once."""
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP-SECRET")
    laughs = "".join(f'<!ENTITY lol{k} "{f"&lol{k - 1};" * 10}">' for k in range(2, 12))
    attacks = {
        "laughs": f'<!DOCTYPE robot [<!ENTITY lol1 "lol">{laughs}]>'
        + arm_urdf().replace('name="test_arm"', 'name="&lol11;"'),
        "xxe": f'<!DOCTYPE robot [<!ENTITY x SYSTEM "file://{secret}">]>'
        + arm_urdf().replace('<link name="tool"/>', '<link name="tool">&x;</link>'),
        "parameter": f'<!DOCTYPE robot [<!ENTITY % p SYSTEM "file://{secret}"> %p;]>' + arm_urdf(),
        "internal": '<!DOCTYPE robot [<!ENTITY axis "0 1 0">]>' + arm_urdf(axis="&axis;"),
    }
    for name, text in attacks.items():
        start = time.perf_counter()
        message = refusal(tmp_path, text, ilc_pin.URDFError)
        assert time.perf_counter() - start < 1.0, name
        assert "arm.urdf:1: the <!DOCTYPE robot [...]> declares entities" in message, message
        assert "TOP-SECRET" not in message and "remove the [...] part" in message
    plain = '<?xml version="1.0"?>\n<!DOCTYPE robot SYSTEM "robot.dtd">\n' + arm_urdf()
    assert ilc_pin.Arm.from_urdf(write(tmp_path, plain), "tool").nv == 3  # never fetched


def test_urdfdom_output_is_summarised_and_never_reaches_the_terminal(tmp_path: Path, capfd) -> None:
    """What only urdfdom checks: one line with its message. What it skips: a one-line warning."""
    bad_material = arm_urdf().replace(
        '<link name="base"/>', '<material name="paint"><color rgba="red"/></material>\n'
        '  <link name="base"/>'
    )  # fmt: skip
    message = refusal(tmp_path, bad_material, ilc_pin.URDFError)
    assert "Pinocchio could not build a model: Material [paint]" in message
    assert f"arm.urdf:{line_with(bad_material, '<material')}:" in message
    bad_visual = arm_urdf().replace(
        '<link name="tool"/>',
        '<link name="tool"><visual><geometry><box size="a b"/></geometry></visual></link>',
    )
    with pytest.warns(UserWarning) as caught:
        arm = ilc_pin.Arm.from_urdf(write(tmp_path, bad_visual), "tool")
    assert arm.nv == 3 and "<visual" not in arm.urdf_text
    (warning,) = [str(w.message) for w in caught]
    assert "the <visual> of link 'tool' could not be read" in warning and "\n" not in warning
    # the safety net: an error urdfdom only prints (it would carry on with a massless link)
    facts = UrdfFacts(arm_urdf().replace('<mass value="2"/>', '<mass value="2 kg"/>', 1))
    facts.link_lines["l1"] = 2
    with pytest.raises(ilc_pin.URDFError) as info:
        build_model(facts, "arm.urdf")
    assert str(info.value).startswith("arm.urdf:2: Pinocchio could not build a model: ")
    assert "mass [2 kg] is not a float" in str(info.value)
    assert capfd.readouterr().err == ""


def test_urdfdom_errors_sort_what_matters_from_skipped_geometry() -> None:
    lines = [
        "Error:   radius [x] is not a valid float",
        "         at line 127 in link.cpp",
        "Error:   Could not parse visual element for Link [tool]",
        "Error:   Inertial: mass [2 kg] is not a float",
        "Error:   Could not parse inertial element for Link [l1]",
        "Warning: something else",
    ]
    fatal, skipped = urdfdom_errors(lines)
    assert fatal == [
        "Inertial: mass [2 kg] is not a float",
        "Could not parse inertial element for Link [l1]",
    ]
    assert skipped == {"tool": ({"visual"}, "radius [x] is not a valid float")}
    assert first_error(lines) == "radius [x] is not a valid float"


def test_mesh_uris_that_cannot_be_resolved_only_warn_in_the_viewer(tmp_path: Path, capfd) -> None:
    from ilc_pin.app.viewer import ArmGeometry

    text = arm_urdf().replace(
        '<link name="tool"/>',
        '<link name="tool"><visual><geometry><mesh filename="package://nowhere/tool.stl"/>'
        '</geometry></visual><collision><geometry><mesh filename="package://nowhere/c.stl"/>'
        "</geometry></collision></link>",
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        arm = ilc_pin.Arm.from_urdf(write(tmp_path, text), "tool")
    assert arm.nv == 3
    with pytest.warns(UserWarning, match="nowhere/tool.stl could not be found") as caught:
        geometry = ArmGeometry(arm)
    assert geometry.visual.ngeoms > 0  # the skeleton
    assert all("\n" not in str(w.message) for w in caught)
    assert capfd.readouterr().err == ""


ATTRIBUTE_VALUES = [
    "", " ", "nan", "-inf", "1e400", "1e308", "-1e308", "1e-320", "0", "-0", "-1", "heavy",
    "0 0", "0 0 0", "1 2 3 4", "nan 0 0", "0x10", "1_0", "+", ".", "1e", "١", "é", "&", "<x>",
    "a" * 300, "revolute", "fixed", "floating", "planar", "continuous", "prismatic", "link1",
    "link2", "base_link", "ee", "joint1", "joint2", "l1", "l3", "tool", "j1_revolute",
]  # fmt: skip
ATTRIBUTE_NAMES = [
    "name", "type", "link", "xyz", "rpy", "value", "ixx", "ixy", "izz", "lower", "upper",
    "effort", "velocity", "joint", "multiplier", "damping", "size", "rgba", "filename",
]  # fmt: skip
ELEMENTS = [
    "<mimic joint='joint1'/>", "<limit lower='0' upper='1'/>", "<axis/>", "<dynamics/>",
    "<inertial><mass value='1'/></inertial>", "<origin/>", "<parent link='ee'/>",
    "<child link='base_link'/>", "<link name='x'/>", "<calibration rising='a'/>",
    "<joint name='jx' type='fixed'><parent link='ee'/><child link='x'/></joint>",
    "<visual><geometry><mesh filename='package://no/m.stl'/></geometry></visual>",
]  # fmt: skip
MUTATION = st.tuples(
    st.sampled_from(["set", "set", "set", "unset", "delete", "duplicate", "add", "retag"]),
    st.integers(0, 10**4),
    st.integers(0, 10**4),
    st.integers(0, 10**4),
)


def mutated(text: str, mutations: list[tuple[str, int, int, int]]) -> str:
    """``text`` with attributes set or removed, elements deleted, duplicated, added, renamed."""
    root = ET.fromstring(text)
    for kind, a, b, c in mutations:
        elements = list(root.iter())
        element = elements[a % len(elements)]
        parent = next((p for p in root.iter() if element in list(p)), None)
        if kind == "set":
            names = list(element.attrib) if b % 3 and element.attrib else ATTRIBUTE_NAMES
            element.set(names[b % len(names)], ATTRIBUTE_VALUES[c % len(ATTRIBUTE_VALUES)])
        elif kind == "unset" and element.attrib:
            del element.attrib[list(element.attrib)[b % len(element.attrib)]]
        elif kind == "delete" and parent is not None:
            parent.remove(element)
        elif kind == "duplicate" and parent is not None:
            parent.insert(list(parent).index(element), copy.deepcopy(element))
        elif kind == "add":
            element.append(ET.fromstring(ELEMENTS[b % len(ELEMENTS)]))
        elif kind == "retag" and parent is not None:
            element.tag = ["link", "joint", "inertial", "limit", "axis", "origin", "mimic"][b % 7]
    return ET.tostring(root, encoding="unicode")


FUZZED_SOURCES = [
    (shipped_urdf("two_link_planar").read_text(), "ee"),
    ((TEST_URDF / "prismatic_rpy.urdf").read_text(), "tool"),
]


@settings(
    derandomize=True,
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    source=st.sampled_from(range(len(FUZZED_SOURCES))),
    mutations=st.lists(MUTATION, min_size=1, max_size=4),
    default_frame=st.booleans(),
)
def test_fuzzed_urdfs_load_or_raise_one_line(
    tmp_path: Path, capfd, source: int, mutations: list, default_frame: bool
) -> None:
    """Garbage, NaN, inf, huge or empty attribute values; elements deleted, duplicated, added.

    The arm loads, or a ModelError of one line is raised; nothing reaches
    stderr. 50 000 such examples and 15 000 byte-level edits explored by hand
    found one crash, now fixed: a merged body too large for an eigenvalue solver.
    """
    text, ee_frame = FUZZED_SOURCES[source]
    path = write(tmp_path, mutated(text, mutations), "fuzzed.urdf")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            arm = ilc_pin.Arm.from_urdf(path, None if default_frame else ee_frame, "xy")
        except ilc_pin.ModelError as e:
            assert "\n" not in str(e) and str(e).strip(), str(e)
        else:
            assert arm.nv >= 2 and np.all(np.isfinite(arm.mass_matrix(np.zeros(arm.nv))))
    assert capfd.readouterr().err == ""


def test_the_cli_prints_one_line_and_exits_2_for_hostile_files(tmp_path: Path, capfd) -> None:
    files = {
        "weird.urdf": HOSTILE["unknown joint type"][0],
        "loop.urdf": arm_urdf(extra=FIXED_X.format(ends='<parent link="l1"/><child link="l3"/>')),
        "mass.urdf": arm_urdf(mass="heavy"),
        "planar.urdf": arm_urdf().replace('name="j3" type="revolute"', 'name="j3" type="planar"'),
        "mimic.urdf": into_j3('<mimic joint="j2"/>'),
        "laughs.urdf": '<!DOCTYPE r [<!ENTITY a "aaaa">]>' + arm_urdf(),
        "material.urdf": arm_urdf(extra='<material name="m"><color rgba="x"/></material>'),
        "empty.urdf": "",
        "x" * 300 + ".urdf": None,
    }
    for name, text in files.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        assert main(["info", str(path), "--ee-frame", "tool", "--task", "xy"]) == 2, name
        out, err = capfd.readouterr()
        assert out == "" and err.startswith("ilc-pin: error: ") and err.count("\n") == 1, err
        assert "internal error" not in err and str(path) in err
