"""Batches of ideal trials from rest: eq. (6) by RK4, compiled for learned environments.

The learner's predictions and its free-space model run here. In a
:class:`~ilc_pin.learning.surrogate.LearnedEnvironment` (or in free space)
the batch is integrated in C, ``prediction.c`` next to this file: the same
nearest samples and local linear fit as the NumPy model, found by a k-d tree
and a per-trial cache of nearby samples, so that a query costs about 0.1 µs
instead of 130 µs. In any other environment, or without a C compiler (with
a warning), by :func:`~ilc_pin.sim.ideal.integrate_ideal` in NumPy.

``prediction.c`` is compiled once per cache with the C compiler the
symbolic code uses. It is kept and trusted like every other library of the
cache (:mod:`ilc_pin.symbolic.cache`). Its name carries the hash of its
source, so a changed source is compiled anew.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import subprocess
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..control.impedance import TargetImpedance
from ..cost import Cost
from ..environments.base import Environment
from ..environments.free import NoEnvironment
from ..errors import BuildError, InputError
from ..sim.ideal import divergence_bound, inside, integrate_ideal
from ..symbolic.cache import (
    built_file,
    c_compiler,
    cache_folder,
    compiler_summary,
    default_cache_dir,
    load_or_compile,
)
from .surrogate import LearnedEnvironment

SOURCE = Path(__file__).with_name("prediction.c")
MAX_TASK = 6
"""Task coordinates the kernel handles (``MAX_TASK`` in the C source)."""

Impedances = TargetImpedance | Sequence[TargetImpedance]
"""The target impedance of every trial of a batch, or one per trial (a learned impedance)."""

PREDICTION_PERIODS = (8e-3, 4e-3, 2e-3, 1e-3)
"""The sampling periods a prediction may take [s], longest first (:func:`prediction_period`)."""

STEP_ACCURACY = 0.6
"""Largest ``ρ h`` of a predicted trial's RK4 step, ``ρ`` the fastest rate of its dynamics."""

_doubles = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
_ints = np.ctypeslib.ndpointer(dtype=np.int32, flags="C_CONTIGUOUS")


def predicted_costs(
    impedance: Impedances,
    environment: Environment,
    reference: Callable[[np.ndarray], np.ndarray],
    task: Callable[[np.ndarray], np.ndarray],
    cost: Cost,
    duration: float,
    batch: int,
    dt: float,
) -> np.ndarray:
    """V (eq. 7) of a batch of trials of the target impedance in ``environment``.

    In a :class:`~ilc_pin.learning.surrogate.LearnedEnvironment` (the
    learner's predictions) the batch runs in compiled code, in any other
    environment in NumPy (:func:`ideal_batch`). Both integrate eq. (6) from
    rest with one RK4 step per sample.

    Args:
        impedance: The target model (eq. 6), of every trial or one per trial.
        environment: The environment, e.g. a learned one.
        reference: Vectorised batch reference: times (N,) → (N, P, m).
        task: Vectorised task trajectory: times (N,) → (N, m).
        cost: The cost.
        duration: Trial length [s].
        batch: P, the number of trials.
        dt: Sampling period [s].

    Returns:
        V of each trial, shape (P,); +inf where the prediction diverged (its
        state became non-finite or left the region of
        :func:`~ilc_pin.sim.ideal.integrate_ideal`) or its V is not finite.

    Raises:
        InputError: A reference that is not finite.
    """
    args = (impedance, environment, reference, task, cost, duration, batch, dt)
    return predicted_trials(*args)[:, 0]


def predicted_trials(
    impedance: Impedances,
    environment: Environment,
    reference: Callable[[np.ndarray], np.ndarray],
    task: Callable[[np.ndarray], np.ndarray],
    cost: Cost,
    duration: float,
    batch: int,
    dt: float,
) -> np.ndarray:
    """V and the peak force of a batch of predicted trials: :func:`predicted_costs`, and more.

    Takes the arguments of :func:`predicted_costs`.

    Returns:
        ``[V, peak |f|]`` of each trial [–, N], shape (P, 2); both +inf where
        the prediction diverged or its V is not finite.
    """
    steps = int(round(duration / dt))
    times = dt * np.arange(steps + 1)
    references = np.asarray(reference(times), dtype=float)
    if not np.all(np.isfinite(references)):
        raise InputError("the references of a prediction must be finite")
    x_t = task(times)
    bound = divergence_bound(references, x_t)  # one region for the batch
    x, f, kept = ideal_batch(impedance, environment, reference, steps, dt, 1, bound)
    with np.errstate(over="ignore", invalid="ignore"):
        tracking, force = cost.evaluate_batch(times, x, x_t, f)
        total = tracking + force
        peak = np.linalg.norm(f, axis=2).max(axis=0)
    good = kept & np.isfinite(total) & np.isfinite(peak)  # never a NaN to choose
    return np.where(good[:, None], np.column_stack([total, peak]), np.inf)


def prediction_period(impedance: Impedances, environment: Environment) -> float:
    """The longest of :data:`PREDICTION_PERIODS` that resolves the predicted dynamics.

    Eq. (6) in a field of stiffness ``K`` (a learned environment's
    :attr:`~ilc_pin.learning.surrogate.LearnedEnvironment.stiffness`, 0 in free
    space) has no rate faster than ``ρ = |C_D| / m + √((|G_D| + K) / m)``,
    ``m`` the smallest eigenvalue of ``M_D`` (norms: the largest singular
    value), for every impedance of the batch. The period keeps
    ``ρ h ≤`` :data:`STEP_ACCURACY`, where RK4 loses less than 10⁻⁴ of an
    oscillation's amplitude per step; the shortest if none does. The paper's
    cases and a generic arm's field get 8 ms, the Panda's 2 kN/m wall 4 ms,
    a field that the samples show at 10⁵ N/m under M_D = 0.1 kg 1 ms. On
    the ten paper case/start pairs the learner takes the same trials at 4 ms
    and 8 ms.
    """
    stiffness = environment.stiffness if isinstance(environment, LearnedEnvironment) else 0.0
    rate = 0.0
    for z in [impedance] if isinstance(impedance, TargetImpedance) else impedance:
        mass = float(np.linalg.eigvalsh(z.M_D)[0])
        damping, spring = (float(np.linalg.norm(a, 2)) for a in (z.C_D, z.G_D))
        rate = max(rate, damping / mass + np.sqrt((spring + stiffness) / mass))
    fits = [h for h in PREDICTION_PERIODS if rate * h <= STEP_ACCURACY]
    return fits[0] if fits else PREDICTION_PERIODS[-1]


def ideal_batch(
    impedance: Impedances,
    environment: Environment,
    reference: Callable[[np.ndarray], np.ndarray],
    steps: int,
    dt: float,
    substeps: int,
    bound: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P ideal trials of ``steps`` samples from rest at 0, ``substeps`` RK4 steps per sample.

    Args:
        impedance: The target impedance (eq. 6), of every trial or one per trial.
        environment: The force field; a learned one, or free space, runs compiled.
        reference: Vectorised batch reference: times (N,) → (N, P, m).
        steps: Samples after the first.
        dt: Sampling period [s].
        substeps: RK4 steps per sample.
        bound: A trial is kept only while its state is finite with ``max_i |x_i| ≤ bound``.

    Returns:
        ``(x, f, kept)``: positions and forces at the samples (steps + 1, P, m),
        and which trials stayed inside (P,); the samples of the others are 0
        from their exit on.
    """
    h = dt / substeps
    if isinstance(environment, (LearnedEnvironment, NoEnvironment)):
        references = np.asarray(reference(0.5 * h * np.arange(2 * steps * substeps + 1)))
        try:
            x, f, kept = compiled_batch(impedance, environment, references, h, bound)
            return x[::substeps], f[::substeps], kept
        except BuildError as error:
            warnings.warn(f"ideal trials run in NumPy, slowly: {error}", stacklevel=2)
    return _numpy_batch(impedance, environment, reference, steps, dt, substeps, bound)


def _numpy_batch(
    impedance: Impedances,
    environment: Environment,
    reference: Callable[[np.ndarray], np.ndarray],
    steps: int,
    dt: float,
    substeps: int,
    bound: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`ideal_batch` by :func:`~ilc_pin.sim.ideal.integrate_ideal`.

    ``integrate_ideal`` takes one impedance: the trials of each run apart.
    It stops a whole batch at the first trial to leave; the trials still
    inside then run again without it.
    """
    trials = len(np.asarray(reference(np.zeros(1)))[0])
    impedances = per_trial(impedance, trials)
    groups: dict[int, list[int]] = {}
    for row, z in enumerate(impedances):
        groups.setdefault(id(z), []).append(row)
    x_all = np.zeros((steps + 1, trials, impedances[0].dim))
    f_all = np.zeros_like(x_all)
    kept_all = np.zeros(trials, dtype=bool)
    for alive in map(np.array, groups.values()):
        one = impedances[alive[0]]
        while alive.size:

            def reference_kept(times: np.ndarray, alive: np.ndarray = alive) -> np.ndarray:
                return reference(times)[:, alive]

            with np.errstate(over="ignore", invalid="ignore"):  # a diverging trial is dropped
                t, x, v, _, f = integrate_ideal(
                    one, environment, reference_kept, steps * dt,
                    np.zeros((alive.size, one.dim)), dt=dt, substeps=substeps, bound=bound,
                )  # fmt: skip
            kept = inside(x[-1], v[-1], bound)
            if len(t) == steps + 1 and kept.all():
                x_all[:, alive], f_all[:, alive], kept_all[alive] = x, f, True
                break
            assert not kept.all(), "integrate_ideal stops early only on a state it cannot keep"
            alive = alive[kept]  # drop the trials that left, run the others again
    return x_all, f_all, kept_all


def compiled_batch(
    impedance: Impedances,
    environment: LearnedEnvironment | NoEnvironment,
    reference: np.ndarray,
    h: float,
    bound: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P trials of eq. (6) from rest at 0, one RK4 step of ``h`` per sample, in C.

    Args:
        impedance: The target impedance, of dimension m ≤ :data:`MAX_TASK`, of every
            trial or one per trial.
        environment: A learned environment (on the first ``dim`` coordinates), or free space.
        reference: ``x_r`` at every half step, shape (2 K − 1, P, m) for K samples.
        h: Step and sampling period [s].
        bound: A trial is kept only while its state is finite with ``max_i |x_i| ≤ bound``.

    Returns:
        ``(x, f, kept)``: positions and forces (K, P, m), and whether each trial
        stayed inside (P,) (the samples of one that did not are 0 after its exit).

    Raises:
        BuildError: The kernel could not be compiled or loaded, or refused the sizes.
    """
    reference = np.ascontiguousarray(reference, dtype=float)
    half_steps, P, m = reference.shape
    steps = (half_steps - 1) // 2
    if isinstance(environment, LearnedEnvironment):
        points, forces = environment.p, environment.f
        d, k, ridge = environment.dim, environment.neighbours, environment.ridge
        stiffness = environment.stiffness
    else:
        points = forces = np.zeros((0, 1))
        d, k, ridge, stiffness = 1, 1, 0.0, 0.0
    x = np.zeros((steps + 1, P, m))
    f = np.zeros((steps + 1, P, m))
    kept = np.zeros(P, dtype=np.int32)
    kernel = _kernel()
    impedances = per_trial(impedance, P)
    if impedances and impedances[0].dim != m:
        raise InputError(f"target impedances of dimension {impedances[0].dim} for a task of {m}")
    arrays = [
        *(np.ascontiguousarray([getattr(z, name) for z in impedances], dtype=float)
          for name in ("F_prime", "C_D", "G_D")),  # (P, m, m)
        reference, len(points), d,
        np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(forces, dtype=float),
        k, ridge, stiffness, bound, x, f, kept,
    ]  # fmt: skip

    def trials(first: int, last: int) -> int:  # the kernel releases the GIL while it runs
        return kernel(P, first, last, m, steps, h, *arrays)

    bounds = np.linspace(0, P, min(P, 2 * _THREADS) + 1).astype(int)
    if _THREADS == 1 or P < 2 * _THREADS:
        statuses = [trials(0, P)]
    else:
        statuses = list(_pool().map(trials, bounds[:-1], bounds[1:]))
    status = min(statuses)
    if status != 0:
        raise BuildError(
            f"the prediction kernel refused m = {m}, d = {d}, {len(points)} samples, k = {k}"
            if status == -1
            else "the prediction kernel ran out of memory"
        )
    return x, f, kept.astype(bool)


def per_trial(impedance: Impedances, trials: int) -> list[TargetImpedance]:
    """The target impedance of each of ``trials`` trials.

    Raises:
        InputError: Another number of impedances than trials, or one of another dimension.
    """
    if isinstance(impedance, TargetImpedance):
        return [impedance] * trials
    impedances = list(impedance)
    if len(impedances) != trials:
        raise InputError(f"{len(impedances)} target impedances for a batch of {trials} trials")
    if len({z.dim for z in impedances}) > 1:
        raise InputError("the target impedances of a batch must all have one dimension")
    return impedances


_THREADS = min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1)
"""Threads a batch of predictions is split over: the cores this process may use, at most 4.

Each takes disjoint trials of the batch, in chunks (two per thread) so that
a thread on a core another process holds takes fewer of them.
"""


@functools.cache
def _pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(_THREADS, thread_name_prefix="ilc-pin-prediction")


def _kernel() -> ctypes._CFuncPtr:  # type: ignore[name-defined]
    """The compiled ``ilc_pin_predict`` of the current cache root."""
    return _load(str(default_cache_dir()))


@functools.cache
def _load(root: str) -> ctypes._CFuncPtr:  # type: ignore[name-defined]
    source = SOURCE.read_bytes()
    folder = cache_folder("prediction-kernel", root)
    so = folder / f"prediction_{hashlib.sha256(source).hexdigest()[:16]}.so"

    def compile_kernel() -> None:
        with built_file(so) as tmp:
            command = [c_compiler(), "-O2", "-shared", "-fPIC", "-o", str(tmp), str(SOURCE), "-lm"]
            result = subprocess.run(command, capture_output=True, text=True)
            if result.returncode != 0:
                why = compiler_summary(result.stderr)
                raise BuildError(f"compiling {SOURCE.name} failed: {why}")

    library, _ = load_or_compile(so, lambda copy: ctypes.CDLL(str(copy)), compile_kernel)
    function = library.ilc_pin_predict
    function.restype = ctypes.c_int
    function.argtypes = [
        ctypes.c_int, ctypes.c_int, ctypes.c_int,  # P, and the trials first .. last - 1
        ctypes.c_int, ctypes.c_int, ctypes.c_double,  # m, steps, h
        _doubles, _doubles, _doubles, _doubles,  # F', C_D, G_D, reference
        ctypes.c_int, ctypes.c_int, _doubles, _doubles,  # S, d, points, forces
        ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_double,  # k, ridge, K, bound
        _doubles, _doubles, _ints,  # x, f, kept
    ]  # fmt: skip
    return function
