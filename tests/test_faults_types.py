"""Values of the wrong type to the library's entry points: one-line errors, never raw ones.

Before, these ended in a TypeError, an AttributeError or Pinocchio's multi-line
C++ signature mismatch. Each is now an ``InputError`` (or a ``ModelError`` for
the arm's own data) naming the argument.
"""

from __future__ import annotations

import numpy as np
import pytest

import ilc_pin
from ilc_pin import (
    AdaptiveImpedanceController,
    Arm,
    DivergentField,
    ForceSensor,
    Scenario,
    SoftBody,
    TargetImpedance,
    Wall,
    build,
    load_results,
    regressors,
    run,
)
from ilc_pin.sim.rollout import Rollout

BAD = [None, 123, ["a"], b"x", {"a": 1}, float("nan")]


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.from_robot("two_link_planar", "ee", "xy")


CALLS = {
    "Arm.from_urdf(path)": lambda arm, v: Arm.from_urdf(v),
    "Arm.from_robot(name)": lambda arm, v: Arm.from_robot(v),
    "Arm.load": lambda arm, v: Arm.load(v),
    "ee_frame": lambda arm, v: Arm.from_robot("two_link_planar", v if v is not None else 1, "xy"),
    "task": lambda arm, v: Arm.from_robot("two_link_planar", "ee", v),
    "lock": lambda arm, v: Arm.from_robot("two_link_planar", "ee", "xy", lock=v),
    "lock_configuration": lambda arm, v: Arm.from_robot(
        "two_link_planar", "ee", "xy", lock_configuration=v if v is not None else 1
    ),
    "package_dirs": lambda arm, v: Arm.from_robot("two_link_planar", "ee", "xy", package_dirs=v),
    "arm.mass_matrix(q)": lambda arm, v: arm.mass_matrix(v if not isinstance(v, float) else [v]),
    "arm.task_position(q)": lambda arm, v: arm.task_position(
        v if not isinstance(v, float) else [v]
    ),
    "arm.with_parameters": lambda arm, v: arm.with_parameters(v),
    "arm.estimated_parameters": lambda arm, v: arm.estimated_parameters(v),
    "TargetImpedance.create": lambda arm, v: TargetImpedance.create(v, 1.0, 1.0, 2),
    "Wall(point)": lambda arm, v: Wall(v, [0.0, 1.0], 100.0),
    "Wall(stiffness)": lambda arm, v: Wall([0.0, 0.0], [0.0, 1.0], v),
    "SoftBody": lambda arm, v: SoftBody(v, [0.1, 0.1], 100.0),
    "DivergentField": lambda arm, v: DivergentField(v, 0.1, 100.0),
    "ForceSensor(noise)": lambda arm, v: ForceSensor(v),
    "ForceSensor(seed)": lambda arm, v: ForceSensor(0.0, 0.0, v if v is not None else -1),
    "regressors(cache_dir)": lambda arm, v: regressors(arm, cache_dir=v if v is not None else 1),
    "load_results": lambda arm, v: load_results(v),
    "Rollout.load": lambda arm, v: Rollout.load(v),
    "run(folder)": lambda arm, v: run(Scenario.load("paper-s1-ks100"), v),
    "run(scenario)": lambda arm, v: run(v, "unused-folder"),
    "build": lambda arm, v: build(v),
    "controller(arm)": lambda arm, v: AdaptiveImpedanceController(v, None, None),
}


NUMBERS = {"arm.estimated_parameters", "Wall(stiffness)", "ForceSensor(noise)", "ForceSensor(seed)"}
VALID = {  # values that are right for these arguments
    **{call: (123,) for call in NUMBERS},
    "package_dirs": (["a"], {"a": 1}),  # folder names (a dict iterates over its keys)
}
CASES = [
    pytest.param(call, value, id=f"{call}-{value!r}")
    for call in CALLS
    for value in BAD
    if not any(value is v or value == v for v in VALID.get(call, ()))
]


@pytest.mark.parametrize(("call", "value"), CASES)
def test_a_value_of_the_wrong_type_is_one_line(arm: Arm, call: str, value, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written, and nothing is
    with pytest.raises(ilc_pin.IlcPinError) as error:
        CALLS[call](arm, value)
    assert "\n" not in str(error.value)
    assert list(tmp_path.iterdir()) == []


def test_nan_joint_values_pass_to_the_dynamics_as_nan(arm: Arm) -> None:
    """A NaN state gives NaN (a diverging plant must fail its trial, not crash it)."""
    assert np.isnan(arm.mass_matrix([0.0, np.nan])[0, 0])  # M₁₁(q) depends on q₂
    with pytest.raises(ilc_pin.InputError, match=r"q of 'two_link_planar' must have shape \(2,\)"):
        arm.mass_matrix([0.0, 0.0, 0.0])
