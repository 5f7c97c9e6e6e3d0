"""The compiled ideal plant against the NumPy one: the same trials, the same stops."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import ilc_pin.sim.ideal as ideal
from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.environments import DivergentField, NoEnvironment, SoftBody, Wall
from ilc_pin.sim import ideal_compiled
from ilc_pin.sim.ideal import simulate_ideal
from ilc_pin.trajectory import Bezier

PAPER = TargetImpedance.create(0.1, 0.5, 0.6, 2)  # eq. (44)


def _numpy(monkeypatch: pytest.MonkeyPatch, *args, **kwargs):
    with monkeypatch.context() as patch:
        patch.setattr(ideal, "_compiled", lambda environment, m: None)
        return simulate_ideal(*args, **kwargs)


def _reference(theta: list[float]):
    """The paper's Bézier reference (eq. 42) to [0, 0.5(, 0)] through the control point θ."""
    m = len(theta)
    end = np.zeros(m)
    end[1] = 0.5
    return Bezier(np.zeros(m), end, 2, 4.0).at(np.array(theta))


def _task(m: int):
    return _reference([0.0, 0.25, 0.0][:m])


ENVIRONMENTS = {
    "divergent-field": (DivergentField([-0.1, 0.25], 0.3, 100.0), [0.6, 0.4]),
    "free": (NoEnvironment(2), [0.6, 0.4]),
    "wall": (Wall([0.0, 0.2], [0.0, -1.0], 2000.0, 5.0), [0.3, 0.8]),
    "soft-body-3d": (SoftBody([-0.1, 0.1, -0.1], [0.1, 0.3, 0.1], 500.0, 2.0), [0.2, 0.6, 0.1]),
}


@pytest.mark.parametrize("name", ENVIRONMENTS)
def test_compiled_ideal_trials_are_the_numpy_trials(name: str, monkeypatch) -> None:
    """Eq. (6) in C and in NumPy, through two codes of the field: the same paths and forces."""
    environment, theta = ENVIRONMENTS[name]
    m = len(theta)
    impedance = PAPER if m == 2 else TargetImpedance.create(0.1, 0.5, 0.6, 3)
    args = (impedance, environment, _reference(theta), 2.5, np.zeros(m))
    fast = simulate_ideal(*args, task=_task(m))
    assert ideal_compiled.compiled_ideal(environment, m) is not None  # it did run compiled
    slow = _numpy(monkeypatch, *args, task=_task(m))
    assert fast.status == slow.status == "ok" and len(fast.t) == len(slow.t) == 2501
    scale = max(1.0, float(np.abs(slow.f_ext).max()))
    assert np.abs(fast.x - slow.x).max() < 1e-12
    assert np.abs(fast.xdot - slow.xdot).max() < 1e-10
    assert np.abs(fast.f_ext - slow.f_ext).max() < 1e-10 * scale
    assert np.array_equal(fast.x_r, slow.x_r) and np.array_equal(fast.x_t, slow.x_t)
    if name != "free":  # the field does act on this path
        assert np.abs(slow.f_ext).max() > 0.1


def test_a_diverging_compiled_trial_stops_where_the_numpy_one_does(monkeypatch) -> None:
    """A field that pushes the state out: the same last sample and the same reason."""
    pushing = DivergentField([0.0, 0.0], 1e3, 1e3)  # K_s (r₀ − r) n̂ with r₀ ≫ r: repulsive
    args = (PAPER, pushing, _reference([0.6, 0.4]), 4.0, np.zeros(2))
    fast = simulate_ideal(*args, bound=5.0)
    slow = _numpy(monkeypatch, *args, bound=5.0)
    assert fast.status == slow.status == "failed"
    assert len(fast.t) == len(slow.t) < 4001 and fast.reason == slow.reason
    assert np.max(np.abs(fast.x[-1])) > 5.0 >= np.max(np.abs(fast.x[-2]))
    assert np.allclose(fast.x, slow.x, rtol=1e-9, atol=1e-12)


def test_an_environment_without_a_casadi_form_runs_in_numpy() -> None:
    """A callable field: no compiled trial, and the trial still obeys eq. (6)'s statics."""

    def spring(x, xdot, t):
        return -50.0 * np.asarray(x)

    rollout = simulate_ideal(PAPER, spring, lambda t: np.array([0.1, 0.0]), 6.0, np.zeros(2))
    # at rest: G_D (x − x_r) = −50 x, so x = G_D x_r / (G_D + 50)
    assert rollout.x[-1] == pytest.approx([0.6 * 0.1 / 50.6, 0.0], abs=1e-6)


def test_without_a_compiler_ideal_trials_run_in_numpy_with_a_warning(
    tmp_path: Path, monkeypatch
) -> None:
    """A library that cannot be built costs speed, not results, and is not tried again."""
    environment, theta = ENVIRONMENTS["divergent-field"]
    args = (PAPER, environment, _reference(theta), 1.0, np.zeros(2))
    fast = simulate_ideal(*args)
    monkeypatch.setenv("ILC_PIN_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr("shutil.which", lambda name: None)
    monkeypatch.setattr(ideal_compiled, "_BUILT", {})
    with pytest.warns(UserWarning, match="ideal trials run in NumPy, slowly: no C compiler"):
        slow = simulate_ideal(*args)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the failed build is not retried, nor warned again
        again = simulate_ideal(*args)
    assert np.allclose(slow.x, fast.x, atol=1e-12) and np.array_equal(again.x, slow.x)


def test_a_tampered_ideal_library_is_rebuilt_not_loaded(tmp_path: Path, monkeypatch) -> None:
    """The compiled ideal plant is a cache file like the others: a changed byte means a rebuild."""
    environment, theta = ENVIRONMENTS["divergent-field"]
    args = (PAPER, environment, _reference(theta), 1.0, np.zeros(2))
    monkeypatch.setenv("ILC_PIN_CACHE", str(tmp_path))
    monkeypatch.setattr(ideal_compiled, "_BUILT", {})
    first = simulate_ideal(*args)
    (library,) = tmp_path.rglob("ideal_*.so")
    data = bytearray(library.read_bytes())
    data[len(data) // 2] ^= 0xFF
    library.write_bytes(bytes(data))
    monkeypatch.setattr(ideal_compiled, "_BUILT", {})  # a new process would start empty
    with pytest.warns(UserWarning, match="does not match its hash"):
        again = simulate_ideal(*args)
    assert np.array_equal(again.x, first.x)
