"""One ``simulate`` for every engine: a registry of engines and the dispatch over it.

An engine runs a :class:`~ilc_pin.sim.trial.Trial` and returns its
:class:`~ilc_pin.sim.rollout.Rollout`. The built-in ones are

* ``"compiled"``: the closed loop in generated C (:mod:`ilc_pin.sim.compiled_engine`);
* ``"python"``: the reference, tick by tick in NumPy and Pinocchio
  (:mod:`ilc_pin.sim.python_engine`);
* ``"mujoco"``, when MuJoCo is installed (``pip install 'ilc-pin[mujoco]'``):
  the same trial on MuJoCo, a second plant with real contacts
  (:mod:`ilc_pin.sim.mujoco_engine`); never chosen by ``"auto"``.

``engine="auto"`` takes the first engine of :data:`AUTO_ORDER` that supports
the trial (a user callable environment or a sensor of one's own has no
compiled form, so it runs in Python, with the same numbers). Another engine
registers with :func:`register_engine`.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from typing import Protocol

import numpy as np

from ..control.controller import AdaptiveImpedanceController
from ..environments.base import Environment
from ..environments.coerce import as_environment
from ..environments.sensor import ForceSensor
from ..errors import InputError
from ..model.arm import Arm
from ..model.posture import singular_manipulability
from ..threads import one_blas_thread
from .compiled_engine import CompiledEngine
from .python_engine import PythonEngine
from .rollout import Rollout, Trajectory
from .trial import Trial, friction_vector


class Engine(Protocol):
    """What an engine offers: a name, whether it can run a trial, and running it."""

    name: str

    def unsupported(self, trial: Trial) -> str:
        """Why this engine cannot run ``trial``, or ``""``."""

    def run(self, trial: Trial) -> Rollout:
        """Run ``trial``."""


ENGINES: dict[str, Engine] = {"compiled": CompiledEngine(), "python": PythonEngine()}
"""Engines by name."""
if importlib.util.find_spec("mujoco") is not None:  # imported on first use, not with ilc_pin
    from .mujoco_engine import MujocoEngine

    ENGINES["mujoco"] = MujocoEngine()

AUTO_ORDER = ["compiled", "python"]
"""The engines ``engine="auto"`` tries, in order."""


def register_engine(engine: Engine, auto: bool = False) -> None:
    """Make ``engine`` available as ``simulate(..., engine=engine.name)``.

    Args:
        engine: The engine.
        auto: Also try it first for ``engine="auto"``.

    Raises:
        InputError: Something without a ``name`` string, ``unsupported`` and ``run``.
    """
    name = getattr(engine, "name", None)
    if not (isinstance(name, str) and name and name != "auto") or not all(
        callable(getattr(engine, k, None)) for k in ("unsupported", "run")
    ):
        raise InputError(
            f"an engine needs a name (a string, not 'auto') and the methods unsupported(trial) "
            f"and run(trial); got {engine!r}"
        )
    ENGINES[engine.name] = engine
    if auto and engine.name not in AUTO_ORDER:
        AUTO_ORDER.insert(0, engine.name)


def wall_clock(name: str) -> bool:
    """Whether the engine ``name`` runs trials by the wall clock: then one at a time, here.

    Such an engine says so with a true ``wall_clock`` attribute (the
    ``realtime`` engine of :mod:`ilc_pin.hardware.engine`); trials running
    side by side on processes would take each other's cores and deadlines.
    """
    return bool(getattr(ENGINES.get(name), "wall_clock", False))


def simulate(
    arm: Arm,
    controller: AdaptiveImpedanceController,
    environment: Environment | Callable | None,
    reference: Trajectory,
    duration: float,
    q0: np.ndarray,
    dq0: np.ndarray | None = None,
    *,
    task: Trajectory | None = None,
    sensor: ForceSensor | None = None,
    substeps: int = 1,
    keep_estimate: bool = True,
    manipulability_threshold: float | None = None,
    record_lyapunov: bool = True,
    friction: np.ndarray | float = 0.0,
    engine: str = "auto",
    backend: str = "auto",
) -> Rollout:
    """One trial of the true arm under the adaptive impedance controller.

    A trial that produces NaN, leaves the joint limits or meets a singularity
    stops early and comes back ``failed`` with its record up to that point;
    the controller's estimate is restored to its value at the start of the
    trial, so nothing of a failed trial leaks into the next one.

    Args:
        arm: The plant: the true arm (its inertial parameters are the truth).
        controller: The controller (its own estimate, carried over between
            trials unless ``keep_estimate`` is False).
        environment: Force field on the end effector, in task coordinates
            relative to ``controller.origin``: an Environment, a callable
            ``f(x, xdot, t)``, or None for free space.
        reference: ``x_r(t)`` for the target impedance.
        duration: Trial length [s].
        q0: Initial joint positions, shape (n,).
        dq0: Initial joint velocities (default zero).
        task: ``x_t(t)``, recorded for the cost (default: zeros).
        sensor: Force sensor between the environment and the controller
            (default: perfect).
        substeps: RK4 steps of the plant per control period. One is enough
            at 1 kHz: on the paper's cases V moves by < 2·10⁻⁷ (relative)
            from 1 to 16 substeps, on the soft-body experiment by < 10⁻⁵.
        keep_estimate: Carry the controller's estimate over from the last trial.
        manipulability_threshold: ``√det(J Jᵀ)`` below which the trial fails
            as singular; default :func:`~ilc_pin.model.posture.singular_manipulability`.
        record_lyapunov: Record ``L`` (costs one mass matrix per sample).
        friction: Viscous joint friction of the plant, ``τ_f = −b ⊙ q̇``
            [N·m·s/rad], scalar or (n,); the controller does not model it.
        engine: A name of :data:`ENGINES`, or ``"auto"``.
        backend: For the compiled engine: ``"auto"``, ``"compiled"`` (C) or
            ``"vm"`` (CasADi's virtual machine).

    Returns:
        The trial's :class:`~.Rollout`.

    Raises:
        InputError: A value of the wrong shape, not finite or out of range
            (see :class:`~ilc_pin.sim.trial.Trial`), an unknown engine, or one
            that cannot run this trial; before anything runs.
    """
    if not isinstance(arm, Arm):
        raise InputError(f"arm must be an ilc_pin.Arm; got {type(arm).__name__}")
    if manipulability_threshold is None:
        manipulability_threshold = singular_manipulability(arm)
    trial = Trial(
        arm, controller, as_environment(environment, arm.task_dim), reference, duration, q0,
        np.zeros(arm.nv) if dq0 is None else dq0, task, sensor or ForceSensor(), substeps,
        keep_estimate, manipulability_threshold, record_lyapunov,
        friction_vector(friction, arm.nv), backend,
    )  # fmt: skip
    with one_blas_thread():  # small products: threads only wait (see ilc_pin.threads)
        return engine_for(trial, engine).run(trial)


def engine_for(trial: Trial, name: str = "auto") -> Engine:
    """The engine that runs ``trial``: ``name``, or the first of :data:`AUTO_ORDER` that can.

    Raises:
        InputError: An unknown name, or an engine that cannot run the trial (with why).
    """
    if name == "auto":
        return next(ENGINES[k] for k in AUTO_ORDER if not ENGINES[k].unsupported(trial))
    if not isinstance(name, str) or name not in ENGINES:
        raise InputError(f"unknown engine {name!r}; use 'auto' or one of {', '.join(ENGINES)}")
    why = ENGINES[name].unsupported(trial)
    if why:
        raise InputError(f"the {name} engine cannot run this trial: {why}")
    return ENGINES[name]
