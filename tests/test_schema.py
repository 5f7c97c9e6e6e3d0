"""The typed scenario schema, and the environment registry that makes a new type one file."""

from __future__ import annotations

import copy
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ilc_pin import Environment, register_environment, simulate
from ilc_pin.app.outputs import write_outputs
from ilc_pin.arrays import Point
from ilc_pin.control.gains import ControllerGains
from ilc_pin.environments import Ball, Shape
from ilc_pin.errors import ConfigError
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import (
    BezierSection,
    LearningSection,
    QuinticBlendSection,
    Scenario,
    load_scenario,
)
from ilc_pin.experiment.setup import build


@register_environment("attractor")
class Attractor(Environment):
    """A spring to a point, inside a ball: ``f = −K (p − c)`` for ``|p − c| < r``.

    Written here, in one place, as a user would: the registry, the schema, the
    compiled engine, the figures and the viewer all take it from this class.
    """

    supports_symbolic = True
    draws_field = True

    def __init__(self, center: Point, radius: float, stiffness: float):
        self.center = np.asarray(center, dtype=float)
        self.dim = len(self.center)
        self.radius, self.stiffness = float(radius), float(stiffness)

    def position_force(self, p: np.ndarray, pdot: np.ndarray, t: float) -> np.ndarray:
        d = p - self.center
        inside = np.linalg.norm(d, axis=-1, keepdims=True) < self.radius
        return np.where(inside, -self.stiffness * d, 0.0)

    def parameter_vector(self) -> np.ndarray:
        return np.concatenate([[self.stiffness, self.radius], self.center])

    def symbolic_position_force(self, p: ca.SX, pdot: ca.SX, params: ca.SX) -> ca.SX:
        d = p - params[2:]
        return ca.if_else(ca.dot(d, d) < params[1] ** 2, -params[0] * d, ca.SX.zeros(self.dim))

    def shapes(self) -> list[Shape]:
        return [Ball(self.center, self.radius, "attractor")]


def paper(**changes) -> dict:
    data = load_scenario("paper-s1-ks100")
    for section, table in changes.items():
        data[section] = table
    return data


def test_a_key_of_another_environment_type_is_refused_with_the_valid_keys() -> None:
    wall = {"type": "wall", "point": [0.05, 0.0], "normal": [-1.0, 0.0], "stiffness": 1e3}
    Scenario.from_dict(paper(environment=wall))  # valid as it is
    with pytest.raises(ConfigError) as error:
        Scenario.from_dict(paper(environment={**wall, "radius": 0.3}))
    message = str(error.value)
    assert "unknown key 'radius'" in message and "type 'wall'" in message
    assert "damping, normal, point, stiffness" in message and "\n" not in message


def test_a_missing_key_names_the_type_and_the_kind() -> None:
    field = {"type": "divergent_field", "center": [-0.1, 0.25], "radius": 0.3}
    with pytest.raises(ConfigError, match=r"\[environment\] needs 'stiffness' for type "):
        Scenario.from_dict(paper(environment=field))


def test_unknown_types_are_refused_with_a_hint() -> None:
    with pytest.raises(ConfigError, match=r"unknown type 'divergent'; did you mean"):
        Scenario.from_dict(paper(environment={"type": "divergent"}))
    with pytest.raises(ConfigError, match=r"\[reference\] unknown type 'bezir'; did you mean"):
        Scenario.from_dict(paper(reference={"type": "bezir", "theta0": [0.0, 0.0]}))


def test_the_reference_is_a_tagged_union() -> None:
    quintic = {"type": "quintic_blend", "base": [0.05, 0.0], "direction": [0.05, 0.0]}
    scenario = Scenario.from_dict(paper(reference={**quintic, "theta0": [1.0]}))
    assert isinstance(scenario.reference, QuinticBlendSection)
    with pytest.raises(ConfigError, match="unknown key 'degree'.*type 'quintic_blend'"):
        Scenario.from_dict(paper(reference={**quintic, "theta0": [1.0], "degree": 2}))
    assert isinstance(Scenario.load("paper-s1-ks100").reference, BezierSection)


def test_defaults_live_in_the_section_records() -> None:
    data = paper()
    for optional in ("controller", "cost", "learning", "environment"):
        data.pop(optional)
    scenario = Scenario.from_dict(data)
    assert scenario.controller == ControllerGains()
    assert scenario.learning == LearningSection()
    assert scenario.environment.type == "none" and scenario.sensor is None
    assert (scenario.cost.Q, scenario.cost.R) == (1.0, 1.0)
    assert scenario.data == data  # what is saved is what was read, defaults not written in


def test_values_of_the_wrong_kind_are_refused_per_key() -> None:
    for section, key, value, fragment in [
        ("arm", "q0", "up", "q0 must be a list of finite numbers"),
        ("learning", "trials", 2.5, "trials must be an integer"),
        ("learning", "predict", "yes", "predict must be true or false"),
        ("impedance", "M_D", [[1.0, 0.0]], "M_D must be a finite number, a list"),
        ("arm", "task", "xz", "task must be one of 'xy', 'xyz', 'pose', got 'xz'"),
    ]:
        data = paper()
        data[section] = {**data.get(section, {}), key: value}
        with pytest.raises(ConfigError, match=fragment.replace("(", r"\(")):
            Scenario.from_dict(data)


def test_a_new_environment_type_in_one_file_runs_draws_and_compiles(tmp_path: Path) -> None:
    attractor = {"type": "attractor", "center": [0.05, 0.25], "radius": 0.3, "stiffness": 20.0}
    data = paper(environment=attractor)
    data["learning"] = {"trials": 2, "plant": "ideal"}
    scenario = Scenario.from_dict(data)
    setup = build(scenario)
    assert isinstance(setup.environment, Attractor)
    with pytest.raises(ConfigError, match="valid keys for type 'attractor'"):
        Scenario.from_dict(paper(environment={**attractor, "normal": [1.0, 0.0]}))
    written = write_outputs(run(scenario, tmp_path / "run"))
    assert {p.name for p in written} >= {"trajectories.png", "viewer.html"}
    # the compiled engine takes its CasADi form: the same trial as the reference engine
    arm_setup = build(Scenario.from_dict({**copy.deepcopy(data), "learning": {}}))
    reference = arm_setup.reference.at(np.array([0.3, 0.2]))
    trials = [
        simulate(
            arm_setup.true_arm,
            arm_setup.controller(),
            arm_setup.environment,
            reference,
            1.0,
            arm_setup.q0,
            engine=engine,
            record_lyapunov=False,
        )  # fmt: skip
        for engine in ("python", "compiled")
    ]
    assert trials[1].meta["engine"].startswith("compiled")
    assert np.abs(trials[0].f_ext).max() > 0.5  # it does push
    assert np.abs(trials[0].q - trials[1].q).max() < 1e-9
