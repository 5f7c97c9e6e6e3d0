"""The stand-in robot's plant, in its own process: the arm integrated by the wall clock.

:class:`~ilc_pin.hardware.simulated.SimulatedRobot` starts :func:`run_plant`
in a spawned process and talks to it through one block of shared memory
laid out by :func:`block_dtype` (one NumPy structured scalar), under one
lock: the controller's side writes the torque and a command counter, the
plant's side publishes the latest measurement, its true state and its
timing counters.

Timing (all on ``time.monotonic``, one clock for both processes). Tick 0 is
when the controller's side, having the first sample, writes ``clock0``: the
moment ``start()`` returns. Period ``k`` (plant time
``t₀ + (k−1)/rate → t₀ + k/rate``) is computed when the plant wakes,
``lead`` seconds before tick ``k``: it takes the last torque written (zero-order
hold; a missed command if none was written since the previous period),
integrates the true arm with RK4 as :mod:`ilc_pin.sim.trial` does, and
publishes sample ``k``, normally before tick ``k``. So a controller that reads
at tick ``k`` gets sample ``k``, and has until tick ``k + 1`` minus ``lead``
to write its torque, as a robot wants its command before its next cycle.
``lead`` is set from the plant's own cost with its wake-up, measured on a
few periods before tick 0, and is at most half a period. A sample published
after its tick is a late period of the plant.
"""

from __future__ import annotations

import multiprocessing
import pickle
import time
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np

from ..environments.base import Environment
from ..environments.sensor import ForceSensor
from ..errors import InputError
from ..integrators import rk4_step
from ..model.arm import Arm
from ..sim.trial import interaction, plant_acceleration
from ..threads import one_blas_thread, realtime_thread

RUN, STOP, HALT = 0, 1, 2
"""What the controller's side asks of the plant (``request``): run, stop, stop on a fault."""
STARTING, READY, RUNNING, FAILED, ENDED = 0, 1, 2, 3, 4
"""Where the plant is (``status``): READY has published tick 0's sample and waits for ``clock0``."""
GO_POLL = 5e-5
"""How often a READY plant looks for its ``clock0`` [s]."""
MESSAGE_BYTES = 400
"""Room for the one-line reason the plant failed."""
WARMUP_PERIODS = 20
"""Periods integrated (and thrown away) before tick 0, to measure the plant's cost."""
LOCK_TIMEOUT = 1.0
"""Seconds the plant waits for the lock before it takes the controller's side for dead [s]."""


def block_dtype(n: int, m: int) -> np.dtype:
    """The layout of the shared block for ``n`` joints and ``m`` task coordinates."""
    return np.dtype(
        [
            ("request", np.int64),
            ("status", np.int64),
            ("seq", np.int64),  # commands written so far
            ("tau", np.float64, (n,)),
            ("t", np.float64),  # the published sample: the robot's time stamp [s]
            ("q", np.float64, (n,)),
            ("dq", np.float64, (n,)),
            ("force", np.float64, (m,)),
            ("true_t", np.float64),  # the plant's true state, for a resume
            ("true_q", np.float64, (n,)),
            ("true_dq", np.float64, (n,)),
            ("periods", np.int64),
            ("late", np.int64),
            ("missed", np.int64),
            ("cost_sum", np.float64),
            ("cost_max", np.float64),
            ("lead", np.float64),
            ("clock0", np.float64),  # the wall time of tick 0, set by the controller's side
            ("message", f"S{MESSAGE_BYTES}"),
        ]
    )


@dataclass(frozen=True)
class PlantSpec:
    """What the plant process integrates (pickled to it once).

    Attributes:
        arm: The true arm.
        environment: Force field on the end effector, in task coordinates from ``origin``.
        origin: Task origin [m], (m,).
        friction: Viscous joint friction [N·m·s/rad], (n,).
        substeps: RK4 steps per period.
        rate: Periods per second [Hz].
        sensor: The force sensor between the environment and the measurement.
        delay: Hand out each sample one period late (the content of the
            previous period under the current time stamp).
        gravity_model: The arm whose ``g(q)`` the robot adds to each torque, or None.
    """

    arm: Arm
    environment: Environment
    origin: np.ndarray
    friction: np.ndarray
    substeps: int
    rate: float
    sensor: ForceSensor
    delay: bool
    gravity_model: Arm | None


class PeriodPlant:
    """The true arm under a held torque, one control period at a time."""

    def __init__(self, spec: PlantSpec):
        self.spec = spec
        self.dt = 1.0 / spec.rate
        self.contact = interaction(
            spec.arm.task_position_and_jacobian, spec.environment.force, spec.origin
        )

    def step(
        self, q: np.ndarray, dq: np.ndarray, t: float, tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The state one period after ``(q, q̇)`` (n,) at ``t`` [s] under ``tau`` [N·m] (n,)."""
        if self.spec.gravity_model is not None:  # the robot's own compensation, held too
            tau = tau + self.spec.gravity_model.gravity_torque(q)
        accel = plant_acceleration(
            self.spec.arm.forward_dynamics, self.contact, tau, self.spec.friction
        )
        h = self.dt / self.spec.substeps
        for i in range(self.spec.substeps):
            q, dq = rk4_step(accel, q, dq, t + i * h, h)
        return q, dq

    def measured_force(self, q: np.ndarray, dq: np.ndarray, t: float) -> np.ndarray:
        """The sensor's reading of the environment's task force [N] at ``(q, q̇)`` (n,), ``t``."""
        return self.spec.sensor.measure(self.contact(q, dq, t)[2])

    def lead(self, q: np.ndarray, dq: np.ndarray, t: float) -> float:
        """How long before its tick a period starts [s]: 1.5 times its longest of a few.

        Each trial period, like a real one, sleeps to a deadline first, so the
        lateness of the wake-up counts with the cost of the period itself. Only
        the period's own work (its least over the trial periods) decides
        whether the plant can run in real time: a loaded machine delays some
        periods, which the plant counts as late, but does not make it impossible.

        Raises:
            InputError: The plant's period takes more than half a period: it
                cannot run in real time.
        """
        costs, works = [], []
        for _ in range(WARMUP_PERIODS):
            deadline = time.monotonic() + 0.5 * self.dt
            time.sleep(0.5 * self.dt)
            woke = time.monotonic()
            self.measured_force(*self.step(q, dq, t, np.zeros(len(q))), t)
            done = time.monotonic()
            costs.append(done - deadline)
            works.append(done - woke)
        work = min(works)  # its own cost: a loaded machine only makes some periods longer
        if work > 0.5 * self.dt:
            raise InputError(
                f"the plant of {self.spec.arm.name} takes {work * 1e3:.3g} ms per period of "
                f"{self.dt * 1e3:.3g} ms (substeps = {self.spec.substeps}): it cannot run in "
                "real time; lower the substeps or the rate"
            )
        return min(0.5 * self.dt, 1.5 * max(costs))


def locked(lock: Any) -> bool:
    """Take ``lock``; False if it stays held for :data:`LOCK_TIMEOUT` (its holder is dead)."""
    return bool(lock.acquire(timeout=LOCK_TIMEOUT))


def run_plant(
    name: str, shape: tuple[int, int, int], start: tuple[float, np.ndarray, np.ndarray], lock: Any
) -> None:
    """The plant process: integrate by the wall clock until asked to stop, or failed.

    The :class:`PlantSpec` comes pickled in the shared memory after the block,
    not through the spawn pipe: Python writes a large payload there before it
    notices that a child died at its start (a script without a
    ``__main__`` guard), and would wait forever.

    Args:
        name: The shared memory: the block (:func:`block_dtype`), then the pickled spec.
        shape: Joints ``n``, task coordinates ``m`` and the pickle's size [bytes].
        start: PeriodPlant time [s], joint positions (n,) and velocities (n,) of tick 0.
        lock: The lock of the block.
    """
    shm = SharedMemory(name=name)
    n, m, size = shape
    dtype = block_dtype(n, m)
    block = np.ndarray((), dtype, buffer=shm.buf)
    try:
        spec = pickle.loads(np.ndarray(size, np.uint8, shm.buf, dtype.itemsize).tobytes())
        with realtime_thread(PLANT_PRIORITY), one_blas_thread():  # to wake on time
            run_periods(PeriodPlant(spec), start, block, lock)
        block["status"] = ENDED
    except Exception as error:  # the reason goes back to the controller's side, in one line
        reason = " ".join(f"{type(error).__name__}: {error}".split())
        block["message"] = reason.encode()[: MESSAGE_BYTES - 1]
        block["status"] = FAILED
    finally:
        del block  # no view of the buffer may outlive it
        shm.close()


PLANT_PRIORITY = 81
"""The ``SCHED_FIFO`` priority of the plant process, when granted: above the control loop's
(``ilc_pin.hardware.loop.PRIORITY``), as a robot's own clock is above its user's loop. The
plant sleeps most of each period (0.2 ms of work in 1 ms on the Panda), so it leaves its core
to others; its priority only makes it wake on time."""


def run_periods(
    plant: PeriodPlant, start: tuple[float, np.ndarray, np.ndarray], block: np.ndarray, lock: Any
) -> None:
    """Publish tick 0, then one period per tick until the request is no longer to run."""
    t0, q, dq = start
    sample = (q, dq, plant.measured_force(q, dq, t0))
    lead = plant.lead(q, dq, t0)
    parent = multiprocessing.parent_process()
    if not publish(block, lock, t0, sample, sample):
        return
    block["lead"], block["status"] = lead, READY
    while block["clock0"] == 0.0:  # tick 0 is when the controller's side says go
        if block["request"] != RUN or (parent and not parent.is_alive()):
            return
        time.sleep(GO_POLL)
    clock0, block["status"] = float(block["clock0"]), RUNNING
    seen, k = int(block["seq"]), 0
    while True:
        k += 1
        tick = clock0 + k * plant.dt
        time.sleep(max(0.0, tick - lead - time.monotonic()))
        if block["request"] != RUN or (k % 100 == 0 and parent and not parent.is_alive()):
            return
        woke = time.monotonic()
        if not locked(lock):
            return
        tau, seq = block["tau"].copy(), int(block["seq"])
        lock.release()
        block["missed"] += seq == seen and woke <= tick  # a late plant is not the controller's
        seen = seq
        t = t0 + (k - 1) * plant.dt
        q, dq = plant.step(q, dq, t, tau)
        current = (q, dq, plant.measured_force(q, dq, t + plant.dt))
        if not publish(block, lock, t + plant.dt, sample if plant.spec.delay else current, current):
            return
        sample = current
        done = time.monotonic()
        block["periods"] += 1
        block["late"] += done > tick
        block["cost_sum"] += done - woke
        block["cost_max"] = max(block["cost_max"], done - woke)


def publish(
    block: np.ndarray,
    lock: Any,
    t: float,
    sample: tuple[np.ndarray, np.ndarray, np.ndarray],
    true: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> bool:
    """Hand out ``sample`` (q, q̇, force) stamped ``t`` [s], and the true state; False: no lock."""
    if not locked(lock):
        return False
    block["t"], block["true_t"] = t, t
    block["q"], block["dq"], block["force"] = sample
    block["true_q"], block["true_dq"] = true[0], true[1]
    lock.release()
    return True
