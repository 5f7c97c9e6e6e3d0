"""The compiled batch of predicted trials (learning.prediction) against NumPy and physics."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.cost import Cost
from ilc_pin.environments.free import NoEnvironment
from ilc_pin.errors import BuildError, InputError
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import ideal_rollout, predicted_costs_of
from ilc_pin.learning import prediction
from ilc_pin.learning.prediction import (
    PREDICTION_PERIODS,
    STEP_ACCURACY,
    _numpy_batch,
    compiled_batch,
    ideal_batch,
    prediction_period,
)
from ilc_pin.learning.surrogate import LearnedEnvironment
from ilc_pin.sim.ideal import divergence_bound
from ilc_pin.trajectory import Bezier


@pytest.fixture(scope="module")
def paper_model():
    """Scenario 1 (K_s = 100) on the ideal plant, and a model learned from five trials.

    The first trial is the paper's θ₀ = [5, 3], whose path runs 2.5 m out: the
    samples are far from uniform, as in a real run.
    """
    setup = build(Scenario.load("paper-s1-ks100").with_overrides(**{"learning.plant": "ideal"}))
    seen = [
        ideal_rollout(setup, setup.environment, np.array(theta), 1e-3)
        for theta in ([5.0, 3.0], [0.0, 0.3], [0.1, 0.3], [0.0, 0.4], [0.1, 0.4])
    ]
    return setup, LearnedEnvironment.from_rollouts(seen)


def batch_of(setup, thetas: np.ndarray, dt: float = 4e-3):
    steps = int(round(setup.task.duration / dt))
    times = dt * np.arange(steps + 1)

    def reference(t: np.ndarray) -> np.ndarray:
        return setup.reference.sample(t, thetas)

    return reference, steps, divergence_bound(reference(times), setup.task.sample(times))


def test_compiled_predictions_are_the_numpy_integration_of_the_same_model(paper_model) -> None:
    """Two implementations of eq. (6) in the learned field (k-d tree + cache in C, cKDTree in
    NumPy) give the same paths and forces, to rounding, over 40 candidates around the data."""
    setup, model = paper_model
    thetas = np.array([0.05, 0.35]) + 0.25 * np.random.default_rng(3).normal(size=(40, 2))
    reference, steps, bound = batch_of(setup, thetas)
    x, f, kept = ideal_batch(setup.impedance, model, reference, steps, 4e-3, 1, bound)
    x_np, f_np, kept_np = _numpy_batch(setup.impedance, model, reference, steps, 4e-3, 1, bound)
    assert kept.all() and kept_np.all()
    assert np.abs(x - x_np).max() < 1e-11
    assert np.abs(f - f_np).max() < 1e-9 * max(1.0, np.abs(f_np).max())
    assert np.abs(f).max() > 0.1  # the paths met the field


@pytest.mark.parametrize(("spread", "speed"), [(6.0, 3.0), (0.3, 0.2)])
def test_the_nearest_samples_are_exact_at_any_speed(spread: float, speed: float) -> None:
    """The kernel reuses the last query's neighbours, or its cache of them, only while exact.

    The model of f = sin(3 p₁) cos(2 p₂) on scattered samples is queried along
    paths that travel several metres per second (the cache must be refreshed
    often), and along slow ones (the last neighbours are reused for many
    steps): the compiled force equals the NumPy model at every sample, so no
    stale neighbour set was used.
    """
    rng = np.random.default_rng(0)
    p = rng.uniform(-2, 2, size=(3000, 2))
    f = np.column_stack([np.sin(3 * p[:, 0]) * np.cos(2 * p[:, 1]), p[:, 0] * p[:, 1]])
    model = LearnedEnvironment(p, f)
    impedance = TargetImpedance.create(1.0, 40.0, 200.0, 2)  # stiff: the path follows x_r
    thetas = rng.uniform(-spread, spread, size=(12, 2))
    reference = Bezier([0, 0], [spread / 4, -spread / 4], 2, 2.0)

    def sample(t: np.ndarray) -> np.ndarray:
        return reference.sample(t, thetas)

    x, forces, kept = ideal_batch(impedance, model, sample, 500, 4e-3, 1, 1e3)
    assert kept.all()
    top = np.linalg.norm(np.diff(x, axis=0), axis=2).max() / 4e-3  # m/s
    assert speed < top < 10 * speed
    expected = model.force(x, 0 * x, 0.0)  # NumPy: its own cKDTree search per point
    assert np.abs(forces - expected).max() < 1e-10


def test_free_space_compiled_is_the_numpy_ideal_plant(paper_model) -> None:
    """No environment: the C batch, with substeps, equals integrate_ideal with NoEnvironment."""
    setup, _ = paper_model
    thetas = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [5.0, 3.0]])
    reference, steps, bound = batch_of(setup, thetas, dt=1e-3)
    free = NoEnvironment(2)
    x, f, kept = ideal_batch(setup.impedance, free, reference, steps, 1e-3, 4, bound)
    x_np, _, kept_np = _numpy_batch(setup.impedance, free, reference, steps, 1e-3, 4, bound)
    assert kept.all() and kept_np.all() and not f.any()
    assert np.abs(x - x_np).max() < 1e-12


def test_each_trial_of_a_batch_can_have_its_own_impedance(paper_model) -> None:
    """Three impedances on four trials in one compiled call: each trial is its own impedance's
    trial run alone, bit for bit, and NumPy (which runs each impedance apart) agrees; a softer
    stiffness lets the same reference pull the path less far."""
    setup, model = paper_model
    soft = TargetImpedance.create(0.1, 0.3, 0.2, 2)
    stiff = TargetImpedance.create(0.1, 0.9, 2.0, 2)
    impedances = [soft, setup.impedance, stiff, soft]
    thetas = np.array([[0.1, 0.3], [0.0, 0.4], [0.1, 0.3], [0.0, 0.4]])
    reference, steps, bound = batch_of(setup, thetas)
    x, f, kept = ideal_batch(impedances, model, reference, steps, 4e-3, 1, bound)
    assert kept.all()
    for row, impedance in enumerate(impedances):
        alone, forces, _ = ideal_batch(
            impedance, model, lambda t, row=row: reference(t)[:, [row]], steps, 4e-3, 1, bound
        )
        assert np.array_equal(x[:, row], alone[:, 0]) and np.array_equal(f[:, row], forces[:, 0])
    x_np, f_np, kept_np = _numpy_batch(impedances, model, reference, steps, 4e-3, 1, bound)
    assert kept_np.all() and np.abs(x - x_np).max() < 1e-11
    # the same reference: the softer spring follows it about half as closely as the stiffer
    # one, as it does in the true field
    target = reference(4e-3 * np.arange(steps + 1))[:, [0, 2]]
    x_true, _, _ = _numpy_batch(
        [soft, stiff], setup.environment, lambda t: reference(t)[:, [0, 2]], steps, 4e-3, 1, bound
    )
    lag, lag_true = (
        [float(np.abs(path[:, k] - target[:, k]).mean()) for k in (0, 1)]
        for path in (x[:, [0, 2]], x_true)
    )
    assert lag[0] > 1.5 * lag[1], lag
    assert lag[0] / lag[1] == pytest.approx(lag_true[0] / lag_true[1], rel=0.05)
    with pytest.raises(InputError, match="3 target impedances for a batch of 4"):
        ideal_batch(impedances[:3], model, reference, steps, 4e-3, 1, bound)


def test_a_trial_that_leaves_the_region_is_not_kept_and_spares_the_others(paper_model) -> None:
    """θ = 10⁵ leaves any bound: it alone is dropped, and the others are as if run alone."""
    setup, model = paper_model
    thetas = np.array([[0.1, 0.3], [1e5, 0.0], [0.0, 0.4]])
    reference, steps, _ = batch_of(setup, thetas)
    x, _, kept = ideal_batch(setup.impedance, model, reference, steps, 4e-3, 1, 900.0)
    assert kept.tolist() == [True, False, True]
    alone, _, _ = ideal_batch(
        setup.impedance, model, lambda t: setup.reference.sample(t, thetas[[2]]), steps,
        4e-3, 1, 900.0,
    )  # fmt: skip
    assert np.array_equal(x[:, 2], alone[:, 0])
    # predicted_costs bounds a batch by its own references, so there θ = 10⁵ runs (to a huge V)
    values = predicted_costs_of(setup)(thetas, model)
    assert np.all(np.isfinite(values)) and values[1] > 1e6 * max(values[0], values[2])


def test_without_a_compiler_predictions_run_in_numpy_with_a_warning(
    paper_model, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A kernel that cannot be built costs speed, not results."""
    setup, model = paper_model
    thetas = np.array([[0.1, 0.3], [0.0, 0.4]])
    fast = predicted_costs_of(setup)(thetas, model)

    def no_compiler():
        raise BuildError("no C compiler found")

    monkeypatch.setattr(prediction, "_kernel", no_compiler)
    with pytest.warns(UserWarning, match="NumPy, slowly: no C compiler"):
        slow = predicted_costs_of(setup)(thetas, model)
    assert np.allclose(slow, fast, rtol=1e-10)


def test_a_tampered_kernel_is_rebuilt_not_loaded(paper_model, tmp_path, monkeypatch) -> None:
    """The kernel is a cache file like the regressors: a changed byte means a rebuild."""
    setup, model = paper_model
    monkeypatch.setenv("ILC_PIN_CACHE", str(tmp_path))
    thetas = np.array([[0.1, 0.3]])
    first = predicted_costs_of(setup)(thetas, model)
    (library,) = tmp_path.rglob("prediction_*.so")
    data = bytearray(library.read_bytes())
    data[len(data) // 2] ^= 0xFF
    library.write_bytes(bytes(data))
    prediction._load.cache_clear()
    with pytest.warns(UserWarning, match="does not match its hash"):
        again = predicted_costs_of(setup)(thetas, model)
    assert again[0] == first[0]
    prediction._load.cache_clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rebuilt one is trusted
        assert predicted_costs_of(setup)(thetas, model)[0] == first[0]


def test_sizes_the_kernel_cannot_take_are_refused_in_one_line() -> None:
    """Seven task coordinates exceed the kernel's arrays: a BuildError, not a crash."""
    impedance = TargetImpedance.create(1.0, 10.0, 20.0, 7)
    with pytest.raises(BuildError, match="refused m = 7"):
        compiled_batch(impedance, NoEnvironment(3), np.zeros((3, 1, 7)), 1e-3, 10.0)


def test_the_cost_of_a_compiled_prediction_is_the_cost_of_its_paths(paper_model) -> None:
    """V from predicted_costs is eq. (7) of the returned paths, by the trapezoid rule."""
    setup, model = paper_model
    thetas = np.array([[0.1, 0.3], [0.0, 0.4]])
    dt = prediction_period(setup.impedance, model)
    reference, steps, bound = batch_of(setup, thetas, dt)
    x, f, _ = ideal_batch(setup.impedance, model, reference, steps, dt, 1, bound)
    t = dt * np.arange(steps + 1)
    cost: Cost = setup.cost
    Q, R = cost.matrices(2)
    for j, value in enumerate(predicted_costs_of(setup)(thetas, model)):
        e, g = x[:, j] - setup.task.sample(t), f[:, j]
        integrand = np.einsum("ki,ij,kj->k", e, Q, e) + np.einsum("ki,ij,kj->k", g, R, g)
        assert value == pytest.approx(np.trapezoid(integrand, t), rel=1e-12)


def test_the_prediction_step_resolves_the_stiffest_field_the_samples_show(paper_model) -> None:
    """8 ms in the paper's field at K_s = 100; a shorter step where the samples show a stiffer one.

    The step is the longest that keeps ρ h within STEP_ACCURACY (ρ the
    fastest rate of eq. 6 in the field). In a field 100× as stiff, a spring of
    that stiffness integrated at the chosen step follows a 16× finer
    integration to 1 %, and at 8 ms it does not.
    """
    setup, model = paper_model
    assert 50.0 < model.stiffness < 110.0  # the field is K_s = 100 N/m: its samples show that
    assert prediction_period(setup.impedance, model) == PREDICTION_PERIODS[0]
    stiff = LearnedEnvironment(model.p, 1000.0 * model.f)
    h = prediction_period(setup.impedance, stiff)
    rate = 0.5 / 0.1 + np.sqrt((0.6 + stiff.stiffness) / 0.1)  # |C_D| / m + √((|G_D| + K) / m)
    assert h < PREDICTION_PERIODS[0]
    assert rate * h <= STEP_ACCURACY or h == PREDICTION_PERIODS[-1]
    assert h == PREDICTION_PERIODS[0] or rate * 2 * h > STEP_ACCURACY  # the longest that does

    # eq. (6) with the stiff field as a spring, critically damped: its own step
    stiffness = 0.6 + stiff.stiffness
    spring = TargetImpedance.create(0.1, 2.0 * np.sqrt(0.1 * stiffness), stiffness, 2)
    h = prediction_period(spring, NoEnvironment(2))
    thetas = np.array([[0.1, 0.3]])

    def path(dt: float) -> np.ndarray:  # the spring's positions every 8 ms
        reference, steps, _ = batch_of(setup, thetas, dt)
        x, _, kept = ideal_batch(spring, NoEnvironment(2), reference, steps, dt, 1, 1e3)
        every = int(round(PREDICTION_PERIODS[0] / dt))
        return x[::every, 0] if kept[0] else np.full((501, 2), np.inf)

    fine = path(h / 16)
    scale = np.abs(fine).max()
    assert np.abs(path(h) - fine).max() < 0.01 * scale
    assert not np.all(np.isfinite(path(PREDICTION_PERIODS[0])))  # diverged: not kept
