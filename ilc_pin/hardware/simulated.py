"""A stand-in robot: the simulated true arm, run by the wall clock in its own process.

:class:`SimulatedRobot` implements :class:`~ilc_pin.hardware.robot.Robot`
the way hardware does: the plant (the true arm, the environment, friction,
RK4 at ``substeps`` steps per period, as :mod:`ilc_pin.sim.trial` integrates
it) advances at ``rate`` Hz by the wall clock in a spawned process
(:mod:`ilc_pin.hardware.plant_process`), whether or not the controller keeps
up. Measurements and torques go through shared memory: :meth:`SimulatedRobot.read` hands
out the latest sample at once (``paced = False``: the caller paces its loop
by the clock), :meth:`SimulatedRobot.write` sets the torque the plant holds from its next
period on (zero-order hold; a period without a new write keeps the last
torque and counts a missed command).

Like libfranka, :meth:`SimulatedRobot.write` checks each command: a torque beyond the arm's
effort limit, a non-finite one, or (with ``torque_rate_limit``) a change
faster than the limit since the previous command stops the robot. The plant
then stops integrating: the brakes hold the joints where they are. The
offending write and every call after it raise :class:`~ilc_pin.errors.HardwareFault`
with the same one-line reason.
"""

from __future__ import annotations

import math
import multiprocessing
import pickle
import time
import weakref
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory
from types import TracebackType
from typing import Any

import numpy as np

from ..arrays import checked_number, checked_vector, floats, show
from ..environments.base import Environment
from ..environments.free import NoEnvironment
from ..environments.sensor import ForceSensor
from ..errors import HardwareFault, IlcPinError, InputError
from ..model.arm import Arm
from ..sim.trial import check_arm_contact, friction_vector
from .plant_process import (
    ENDED,
    FAILED,
    HALT,
    READY,
    RUNNING,
    STOP,
    PlantSpec,
    block_dtype,
    run_plant,
)
from .robot import Measurement

JOIN_TIMEOUT = 5.0
"""Seconds :meth:`SimulatedRobot.stop` waits for the plant process before it kills it [s]."""


@dataclass(frozen=True)
class PlantTiming:
    """How the plant process kept time, so that its lateness is told from the controller's.

    Attributes:
        periods: Periods the plant integrated.
        late: Periods whose sample the plant published after their tick (its own misses).
        missed_commands: Periods that began on time with no torque written since the
            previous one (the controller's misses).
        mean_cost: Mean wall time of one period in the plant process [s].
        max_cost: The longest one [s].
        lead: How long before its tick each period starts [s].
    """

    periods: int
    late: int
    missed_commands: int
    mean_cost: float
    max_cost: float
    lead: float


class _Run:
    """One plant process and its shared block; :meth:`close` ends both, once."""

    def __init__(self, spec: PlantSpec, start: tuple[float, np.ndarray, np.ndarray]):
        n, m = spec.arm.nv, spec.arm.task_dim
        dtype, payload = block_dtype(n, m), pickle.dumps(spec)
        self.shm = SharedMemory(create=True, size=dtype.itemsize + len(payload))
        spec_bytes = np.ndarray(len(payload), np.uint8, self.shm.buf, dtype.itemsize)
        spec_bytes[:] = np.frombuffer(payload, np.uint8)  # read by the plant (see run_plant)
        del spec_bytes  # no view of the buffer may outlive it
        self.block: Any = np.ndarray((), dtype, buffer=self.shm.buf)
        self.block[()] = np.zeros((), dtype)
        context = multiprocessing.get_context("spawn")  # no fork of a process holding threads
        self.lock = context.Lock()
        shape = (n, m, len(payload))
        self.process = context.Process(
            target=run_plant, args=(self.shm.name, shape, start, self.lock), daemon=True
        )
        try:
            self.process.start()
        except BaseException:
            self.block = None
            self.shm.close()
            self.shm.unlink()
            raise
        self.published = False  # True once the plant's tick 0 is out

    def close(self) -> None:
        """Ask the plant to stop, join it (kill it if it hangs), free the shared memory."""
        if self.block is None:
            return
        self.block["request"] = max(int(self.block["request"]), STOP)
        self.process.join(JOIN_TIMEOUT)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.block = None
        self.shm.close()
        self.shm.unlink()


class SimulatedRobot:
    """The true arm as a robot: real time, its own process, shared memory, libfranka's checks.

    Args:
        arm: The plant: the true arm (its inertial parameters and effort limits).
        q0: Joint positions at the first :meth:`start` [rad or m], (n,).
        environment: Force field on the end effector in task coordinates
            relative to ``origin`` (default: free space).
        dq0: Joint velocities at the first :meth:`start` [rad/s or m/s], (n,) (default 0).
        origin: Task origin [m], (m,) (default: the end effector at ``q0``).
        friction: Viscous joint friction [N·m·s/rad], one number or (n,).
        substeps: RK4 steps of the plant per period.
        rate: Control rate [Hz].
        sensor: Force sensor (noise, bias, seed; default a perfect one).
        noise_std: Gaussian noise of the force per axis [N], a perfect-sensor
            shorthand for ``sensor=ForceSensor(noise_std)``; not with ``sensor``.
        delay: Hand out every measurement one period late: the time stamp is the
            current tick's, ``q, q̇, force`` are of the period before.
        adds_gravity: Add ``g(q)`` of ``gravity_model`` to every commanded torque,
            as libfranka does (the controller then runs with ``gravity = "robot"``).
        gravity_model: The nominal model of that compensation (default ``arm``).
        torque_rate_limit: Largest ``|τ_k − τ_{k−1}| · rate`` [N·m/s], one number
            or (n,); None: unchecked. The first command after :meth:`start` has
            no predecessor and is not checked.
        startup_timeout: Seconds :meth:`start` waits for the plant process [s].

    Attributes:
        rate, adds_gravity: As given.
        paced: False: :meth:`SimulatedRobot.read` returns the latest sample at once.
        wrench_frame: None: the force is reported in task coordinates.
        fault: The :class:`~ilc_pin.errors.HardwareFault` the robot stopped on, or None.

    Raises:
        InputError: A value of the wrong shape, not finite or out of range, in one line.
        UnstableGains: An environment too stiff for the RK4 step ``1 / rate / substeps``.
    """

    paced = False
    wrench_frame: str | None = None

    def __init__(
        self,
        arm: Arm,
        q0: np.ndarray,
        environment: Environment | None = None,
        *,
        dq0: np.ndarray | None = None,
        origin: np.ndarray | None = None,
        friction: float | np.ndarray = 0.0,
        substeps: int = 1,
        rate: float = 1000.0,
        sensor: ForceSensor | None = None,
        noise_std: float = 0.0,
        delay: bool = False,
        adds_gravity: bool = False,
        gravity_model: Arm | None = None,
        torque_rate_limit: float | np.ndarray | None = None,
        startup_timeout: float = 60.0,
    ):
        if not isinstance(arm, Arm):
            raise InputError(f"SimulatedRobot needs an Arm; got {show(arm)}")
        n, m = arm.nv, arm.task_dim
        q0 = checked_vector(q0, n, "q0 (initial joint positions)")
        environment = NoEnvironment(min(m, 3)) if environment is None else environment
        if not isinstance(environment, Environment):
            raise InputError(f"environment must be an Environment; got {show(environment)}")
        if sensor is not None and noise_std:
            raise InputError("give the noise in the sensor or as noise_std, not both")
        self.rate = checked_number(rate, "rate [Hz]", low=0.0, low_open=True)
        substeps = int(checked_number(substeps, "substeps", low=1, integer=True))
        self.adds_gravity = bool(adds_gravity)
        if gravity_model is not None and (
            not isinstance(gravity_model, Arm) or gravity_model.nv != n
        ):
            raise InputError(f"gravity_model must be an Arm with {n} joints; got {gravity_model}")
        check_arm_contact(arm, q0, environment, 1.0 / self.rate, substeps, "substeps")
        self.spec = PlantSpec(
            arm=arm,
            environment=environment,
            origin=arm.task_position(q0) if origin is None else checked_vector(origin, m, "origin"),
            friction=friction_vector(friction, n),
            substeps=substeps,
            rate=self.rate,
            sensor=ForceSensor(noise_std) if sensor is None else sensor,
            delay=bool(delay),
            gravity_model=(gravity_model or arm) if self.adds_gravity else None,
        )
        self.torque_rate_limit = _rate_limit(torque_rate_limit, n)
        self.startup_timeout = checked_number(startup_timeout, "startup_timeout [s]", low=0.0)
        dq0 = np.zeros(n) if dq0 is None else checked_vector(dq0, n, "dq0")
        self.fault: HardwareFault | None = None
        self._resume: tuple[float, np.ndarray, np.ndarray, float | None] = (0.0, q0, dq0, None)
        """Where the next start begins: t, q, q̇, and when the last run stopped (None: none)."""
        self._run: _Run | None = None
        self._close: weakref.finalize | None = None
        self._last_tau: np.ndarray | None = None
        self._timing = PlantTiming(0, 0, 0, 0.0, 0.0, 0.0)

    @classmethod
    def from_setup(cls, setup: Any, **options: Any) -> SimulatedRobot:
        """The plant of a scenario's :class:`~ilc_pin.experiment.setup.Setup` as a robot.

        Takes its true arm, environment, ``q0``, task origin, friction,
        substeps, control rate and sensor; ``options`` are the other keyword
        arguments of :class:`SimulatedRobot` (or override these).
        """
        values: dict[str, Any] = {
            "environment": setup.environment,
            "origin": setup.origin,
            "friction": setup.friction,
            "substeps": setup.substeps,
            "rate": setup.gains.rate,
            "sensor": setup.sensor,
        }
        values.update(options)
        return cls(setup.true_arm, setup.q0, **values)

    # ------------------------------------------------------------- the Robot protocol

    def start(self) -> Measurement:
        """Start the plant process (or resume it where it stopped); the first measurement.

        A resumed plant starts at rest where it stopped, its clock advanced by
        the wall time it was stopped.

        Raises:
            HardwareFault: The robot is in a fault, or its process did not start.
        """
        if self.fault is not None:
            raise self.fault
        if self._run is not None:
            return self.read()
        t, q, dq, stopped = self._resume
        if stopped is not None:  # robot time went on while it was stopped
            t += max(1, math.ceil((time.monotonic() - stopped) * self.rate)) / self.rate
        self._last_tau = None
        run = self._run = _Run(self.spec, (t, q, dq))
        self._close = weakref.finalize(self, run.close)
        try:
            self._wait_for(run)
        except BaseException:
            self.stop()
            raise
        run.published = True
        first = self.read()
        run.block["clock0"] = time.monotonic()  # tick 0: the plant's clock starts now
        return first

    def read(self) -> Measurement:
        """The latest measurement: plant time, ``q``, ``q̇`` (n,) and task force (m,).

        Raises:
            HardwareFault: The robot stopped in a fault (this or an earlier one).
        """
        run = self._live()
        with run.lock:
            b = run.block
            t, q, dq, force = float(b["t"]), b["q"].copy(), b["dq"].copy(), b["force"].copy()
        return Measurement(t=t, q=q, dq=dq, force=force)

    def write(self, tau: np.ndarray) -> None:
        """Command joint torques [N·m], (n,), held from the plant's next period on.

        Raises:
            HardwareFault: A torque that is not finite, beyond the arm's effort
                limit, or changing faster than ``torque_rate_limit``: the robot
                stops and this and every later call raise the same reason.
        """
        run = self._live()
        tau = np.asarray(tau, dtype=float)
        n = self.spec.arm.nv
        if tau.shape != (n,):
            raise InputError(f"tau must have shape ({n},); got shape {tau.shape}")
        reason = self._refusal(tau)
        if reason:
            run.block["request"] = HALT
            raise self._fail(reason)
        with run.lock:
            run.block["tau"] = tau
            run.block["seq"] += 1
        self._last_tau = tau

    def stop(self) -> None:
        """End the plant process (joined) and free its shared memory; :meth:`start` resumes.

        Safe to call at any time, more than once, and after a fault.
        """
        run, close = self._run, self._close
        if run is None or close is None:
            return
        self._timing = self._timing_of(run)
        b = run.block
        if run.published:  # the brakes hold the arm where the plant left it
            self._resume = (float(b["true_t"]), b["true_q"].copy(), np.zeros(len(b["true_dq"])),
                            time.monotonic())  # fmt: skip
        self._run = self._close = None
        close()

    # ------------------------------------------------------------- beyond the protocol

    def timing(self) -> PlantTiming:
        """How the plant has kept time in this run (or the last one, once stopped)."""
        return self._timing if self._run is None else self._timing_of(self._run)

    def __enter__(self) -> SimulatedRobot:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()

    def _wait_for(self, run: _Run) -> None:
        """Wait for the plant's first sample.

        Raises:
            HardwareFault: The plant process failed, or did not start in ``startup_timeout``.
        """
        deadline = time.monotonic() + self.startup_timeout
        while run.block["status"] != READY:
            if run.block["status"] == FAILED:
                raise self._fail("the plant process failed to start")
            if run.block["status"] == ENDED or not run.process.is_alive():
                raise self._fail(
                    "the plant process failed to start (a script that starts a SimulatedRobot "
                    'needs an `if __name__ == "__main__":` guard: the process is spawned)'
                )
            if time.monotonic() > deadline:
                raise self._fail(f"the plant process did not start in {self.startup_timeout:g} s")
            time.sleep(1e-3)

    def _live(self) -> _Run:
        """The running plant, or the fault it stopped on."""
        if self.fault is not None:
            raise self.fault
        run = self._run
        if run is None:
            raise IlcPinError("the SimulatedRobot is not started: call start() first")
        if run.block["status"] not in (READY, RUNNING) or not run.process.is_alive():
            raise self._fail("the plant process stopped")
        return run

    def _refusal(self, tau: np.ndarray) -> str:
        """Why the robot refuses ``tau`` [N·m] (n,), or ''."""
        arm, t = self.spec.arm, self._robot_time()
        names, limit = arm.joint_names, arm.effort_limit
        if not np.all(np.isfinite(tau)):
            j = int(np.flatnonzero(~np.isfinite(tau))[0])
            return f"torque {tau[j]} on joint {names[j]} at t = {t:.3f} s is not finite"
        over = np.abs(tau) - limit
        if np.any(over > 0):
            j = int(np.argmax(over))
            return (
                f"torque {tau[j]:.4g} N·m on joint {names[j]} exceeds its effort limit "
                f"{limit[j]:.4g} N·m at t = {t:.3f} s (the robot stopped)"
            )
        if self.torque_rate_limit is None or self._last_tau is None:
            return ""
        rate = np.abs(tau - self._last_tau) * self.rate
        over = rate - self.torque_rate_limit * (1 + RATE_TOLERANCE)
        if np.any(over > 0):
            j = int(np.argmax(over))
            return (
                f"torque rate {rate[j]:.4g} N·m/s on joint {names[j]} exceeds the limit "
                f"{self.torque_rate_limit[j]:.4g} N·m/s at t = {t:.3f} s (the robot stopped, "
                "like libfranka's communication_constraints_violation)"
            )
        return ""

    def _robot_time(self) -> float:
        """The plant's time of its latest sample [s]."""
        return float(self._run.block["t"]) if self._run is not None else self._resume[0]

    def _fail(self, reason: str) -> HardwareFault:
        """Enter the fault ``reason`` (with the plant's own, if it failed); the exception."""
        run = self._run
        if run is not None and run.block["status"] == FAILED:
            message = run.block["message"].item().decode(errors="replace")
            reason = f"{reason} at t = {self._robot_time():.3f} s: {message}"
        self.fault = HardwareFault(reason)
        return self.fault

    @staticmethod
    def _timing_of(run: _Run) -> PlantTiming:
        b = run.block
        periods = int(b["periods"])
        return PlantTiming(
            periods=periods,
            late=int(b["late"]),
            missed_commands=int(b["missed"]),
            mean_cost=float(b["cost_sum"]) / max(periods, 1),
            max_cost=float(b["cost_max"]),
            lead=float(b["lead"]),
        )


RATE_TOLERANCE = 1e-9
"""Relative rounding a torque change may exceed the rate limit by: a command that moves by
exactly ``limit / rate`` (as the controller's own limit gives) rounds to either side of it."""


def _rate_limit(limit: Any, n: int) -> np.ndarray | None:
    """``torque_rate_limit`` as (n,) numbers > 0 [N·m/s], or None."""
    if limit is None:
        return None
    array = floats(limit, f"torque_rate_limit must be one number or {n} numbers [N·m/s]")
    if array.shape not in ((), (n,)) or not np.all(array > 0) or not np.all(np.isfinite(array)):
        raise InputError(
            f"torque_rate_limit must be one number or {n} numbers, all finite and > 0 "
            f"[N·m/s]; got {show(limit)}"
        )
    return np.broadcast_to(array, (n,)).copy()
