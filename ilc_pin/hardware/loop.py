"""One trial on a robot: read, step the controller, write, at the control rate by the wall clock.

:func:`run_trial` is the hardware counterpart of :func:`~ilc_pin.sim.engines.simulate`:
it hands back the same :class:`~ilc_pin.sim.rollout.Rollout`, so the learner
and the results folder take a trial on a robot like a simulated one.

**Pacing.** A robot that paces the loop itself (``robot.paced``, as libfranka
does) blocks in :meth:`~.Robot.read` until its next cycle; the tick begins
when the read returns and must have written its torque one period later.
Otherwise the loop paces itself by ``time.perf_counter``: tick ``k`` is
released at ``T₀ + k / rate``; the loop sleeps until :data:`SPIN` before the
release (``time.sleep`` wakes up to ~0.1 ms late on Linux) and spins on the
clock for the rest, then reads, steps and writes; the write is due at the
next release. A robot not paced by the loop keeps its own clock: tick 0
waits (up to a period) for the robot's next sample, and a read at a later
release that returns the sample already stepped on is repeated for up to
:data:`POLL` of a period; the tick begins when the new sample appears, so
the schedule keeps the robot's phase. A tick that writes late is a deadline
miss; the next tick is released at the next slot of the schedule (the slots
missed are not caught up, which would send torques computed for times
already past). The garbage collector is off during the trial (the record is
preallocated, so there is little to collect), and the loop's thread runs
under ``SCHED_FIFO`` when the system grants it
(:func:`~ilc_pin.threads.realtime_thread`): on a 2-core machine busy with
other work, preemption otherwise costs 1-2 % of the ticks. A robot simulated
in a process on the same cores runs its plant above the loop (see
:mod:`ilc_pin.hardware.engine`), so the loop cannot take its plant's core.

**Faults.** On an :class:`~ilc_pin.errors.InputError` of the controller's
step (a non-finite measurement, a stale or irregular period), an error of the
robot (:class:`~ilc_pin.errors.IlcPinError` such as a torque-rate fault, or
an ``OSError`` of its transport), or :data:`MAX_STALE` reads in a row whose
time stamp did not advance, the loop holds the robot with
:meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.hold` for
:data:`HOLD_TIME` (or until the robot refuses), then stops it; the trial
comes back ``failed`` with a reason naming the tick. Any other exception (a
bug, Ctrl-C) holds and stops the robot too, then propagates. The robot is
stopped however the trial ends.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..arrays import checked_number
from ..control.controller import AdaptiveImpedanceController
from ..control.state import ControllerState
from ..errors import IlcPinError, InputError
from ..model.arm import Arm
from ..sim.checks import LEFT_LIMITS, conclude_trial, limit_band
from ..sim.rollout import Rollout, Trajectory, excitation_fields
from ..sim.trial import trial_size
from ..threads import realtime_thread
from ..trajectory import checked_samples, vectorised
from .robot import Measurement, Robot

SPIN = 3e-4
"""How long before a tick's release the loop stops sleeping and spins on the clock [s]."""
POLL = 0.5
"""How long an unpaced robot is read again for a sample not yet new at the release [periods]."""
HOLD_TIME = 0.1
"""How long a fault holds the robot with the controller's safe torque before stopping it [s]."""
PRIORITY = 80
"""The ``SCHED_FIFO`` priority the loop asks for during a trial (root or CAP_SYS_NICE)."""
MAX_STALE = 10
"""Reads in a row whose time stamp did not advance before the trial fails."""


def run_trial(
    robot: Robot,
    controller: AdaptiveImpedanceController,
    reference: Trajectory,
    duration: float,
    *,
    arm: Arm | None = None,
    task: Trajectory | None = None,
    keep_estimate: bool = True,
    hold_time: float = HOLD_TIME,
    max_stale: int = MAX_STALE,
    priority: int | None = PRIORITY,
    engine: str = "robot",
) -> Rollout:
    """One trial of ``controller`` on ``robot``, paced in real time; its record.

    Each tick reads a measurement, takes its task force (``force``, or
    ``wrench`` mapped by ``arm.wrench_to_task`` in ``robot.wrench_frame``;
    zero for a robot with no sensor), steps the controller with the measured
    period and the reference of the tick (``x_r(k / rate)``), and writes the
    torque. A read whose time stamp did not advance is not stepped: the last
    torque is written again. A joint measured past its limits (by the grace
    of :func:`~ilc_pin.sim.checks.limit_band`, as a simulated trial) fails the
    trial: the robot is held and stopped.

    Args:
        robot: The robot; it is started here and always stopped.
        controller: The controller, at the robot's rate; its estimate carries
            over from the last trial unless ``keep_estimate`` is False, and a
            trial that does not count leaves it as it was.
        reference: ``x_r(t)`` of the target impedance, (m,), t [s] from the
            trial's start.
        duration: Trial length [s]: ``round(duration · rate) + 1`` ticks.
        arm: The arm model, to map a measured wrench to task force (needed
            when ``robot.wrench_frame`` is set).
        task: ``x_t(t)``, (m,), recorded for the cost (None: zeros).
        keep_estimate: Carry the controller's estimate over from the last trial.
        hold_time: How long a fault holds the robot before stopping it [s].
        max_stale: Reads in a row with a time stamp that did not advance
            before the trial fails.
        priority: The ``SCHED_FIFO`` priority (1-99) to run the trial at when
            the system grants it; None: the scheduler is left alone.
        engine: Recorded as the rollout's ``meta["engine"]``.

    Returns:
        The trial's :class:`~ilc_pin.sim.rollout.Rollout`. ``t`` is the ticks' times k /
        rate, as in a simulated trial, so that its samples line up with the learner's model
        of the trial (the controller steps on the robot's measured periods; a sample that
        did not advance is recorded again at its tick). ``f_ext`` is the measured force (the
        true one is not known on a robot); ``lyapunov`` is NaN; ``meta`` holds
        ``deadline_misses``, ``late_reads`` (a time stamp that did not advance, or a sample
        older than one period by the loop's clock), ``loop_time_max``, ``loop_time_p999``
        [s] (from a tick's release to its write), ``time_stamp_lag_max`` [s] (the largest
        gap between a sample's time stamp and its tick's time) and ``fifo`` (whether
        ``SCHED_FIFO`` was granted). A failed trial ends with the failing tick's row when it
        had a measurement: the measurement, the first hold torque written (NaN if none) and
        the controller's state of the tick before.

    Raises:
        InputError: A duration, reference or task that does not fit the
            controller, a robot at another rate, a wrench without ``arm``, or a
            robot that adds gravity to a controller that commands it; before
            the robot starts.
        IlcPinError: The robot could not start (it is stopped).
    """
    dt = controller.dt
    steps = trial_size(float(duration), dt, 1, "control ticks")
    times = dt * np.arange(steps + 1)
    x_r = checked_samples(reference, times, controller.m, "the reference x_r(t)")
    if task is not None:
        checked_samples(task, times, controller.m, "the task x_t(t)")
    _check_robot(robot, controller, arm)
    if priority is not None:
        priority = int(checked_number(priority, "priority", low=1, high=99, integer=True))
    record = TickRecord(steps + 1, controller.n, controller.m, controller.r)
    loop = Loop(robot, controller, arm, record, x_r, max_stale)
    start = controller.export_state()
    reason = ""
    controller.prepare()  # compiled or loaded before the robot runs (seconds, the first time)
    fifo = False
    try:
        first = robot.start()
        with realtime_thread(priority) as fifo:
            try:
                reason = loop.run(first, keep_estimate)
            except (IlcPinError, OSError) as e:  # a refused tick, or the robot's fault
                reason = str(e).rstrip(".") or type(e).__name__
            except BaseException:  # a bug or Ctrl-C: the robot is held and stopped all the same
                loop.hold(hold_time)
                raise
            if reason:
                held = loop.hold(hold_time)
                reason = (
                    f"tick {loop.k} (t = {loop.k * dt:.3f} s): {reason}; the robot was "
                    f"{'held and ' if held else ''}stopped"
                )
    finally:
        robot.stop()
    rollout = loop.rollout(start, "failed" if reason else "ok", reason, task, engine)
    rollout.meta["fifo"] = fifo
    return rollout


def _check_robot(robot: Robot, controller: AdaptiveImpedanceController, arm: Arm | None) -> None:
    """Refuse a robot the controller cannot run on, before it starts (see :func:`run_trial`)."""
    if not isinstance(robot, Robot):
        raise InputError(f"robot must be an ilc_pin.hardware.Robot; got {type(robot).__name__}")
    rate = controller.gains.rate
    if abs(float(robot.rate) - rate) > 1e-9 * rate:
        raise InputError(
            f"the robot runs at {robot.rate:g} Hz and the controller at {rate:g} Hz; set "
            f"[controller] rate = {robot.rate:g}"
        )
    if robot.wrench_frame is not None and arm is None:
        raise InputError(
            f"the robot measures a wrench in frame {robot.wrench_frame!r}: pass arm= to map it "
            "to task force"
        )
    if robot.adds_gravity and controller.gains.gravity != "robot":
        raise InputError(
            "the robot adds its own gravity compensation to every torque: run the controller "
            "with [controller] gravity = 'robot'"
        )


class TickRecord:
    """The per-tick record of a trial on a robot, preallocated for all its ticks.

    Args:
        ticks: Most ticks of the trial.
        n: Joints.
        m: Task dimension.
        r: Base parameters of the estimate.
    """

    def __init__(self, ticks: int, n: int, m: int, r: int):
        self.rows = 0
        self.stamps = np.full(ticks, np.nan)
        self.loop_time = np.full(ticks, np.nan)
        shapes = {"x": m, "xdot": m, "x_r": m, "f_measured": m, "eps": m, "q": n, "dq": n,
                  "tau": n, "s": n, "psi": r}  # fmt: skip
        self.arrays = {k: np.full((ticks, w), np.nan) for k, w in shapes.items()}
        self.saturated = np.zeros(ticks, dtype=bool)
        self.sensor_fault = np.zeros(ticks, dtype=bool)

    def add(
        self,
        k: int,
        t: float,
        sample: Measurement,
        force: np.ndarray,
        x_r: np.ndarray,
        tau: np.ndarray,
        controller: AdaptiveImpedanceController,
    ) -> None:
        """Tick ``k``: time stamp [s], measurement, force (m,), reference (m,), torque written (n,).

        The time stamp is the sample's, from tick 0's. The controller's columns
        (``x``, ``eps``, ``psi``, the flags...) are its state now.
        """
        a = self.arrays
        self.stamps[k] = t
        a["q"][k], a["dq"][k], a["f_measured"][k], a["x_r"][k] = sample.q, sample.dq, force, x_r
        a["tau"][k], a["x"][k], a["xdot"][k] = tau, controller.x, controller.xdot
        a["eps"][k], a["s"][k], a["psi"][k] = controller.eps, controller.s, controller.psi
        self.saturated[k], self.sensor_fault[k] = controller.saturated, controller.sensor_fault
        self.rows = k + 1


@dataclass
class Loop:
    """The running trial of :func:`run_trial`: its tick, counters and last good measurement.

    Attributes:
        k: The tick running (or that failed).
        deadline_misses: Ticks that wrote after their deadline.
        late_reads: Measurements whose time stamp did not advance, or older
            than one period by the loop's clock.
        t0: Tick 0's time stamp on the robot's clock [s].
        sample: Tick ``k``'s measurement (None before it is read).
        good: The last measurement the controller stepped on (None before).
        tau: The last torque the controller gave [N·m], (n,).
        band: The joint limits widened by their grace: where the trial fails.
    """

    robot: Robot
    controller: AdaptiveImpedanceController
    arm: Arm | None
    record: TickRecord
    x_r: np.ndarray
    max_stale: int
    k: int = 0
    deadline_misses: int = 0
    late_reads: int = 0
    t0: float = 0.0
    sample: Measurement | None = None
    good: Measurement | None = None
    tau: np.ndarray = field(default_factory=lambda: np.zeros(0))
    band: tuple[np.ndarray, np.ndarray] = field(init=False)

    def __post_init__(self) -> None:
        self.band = limit_band(*self.controller.joint_limits)  # where a trial fails

    def run(self, first: Measurement, keep_estimate: bool) -> str:
        """Every tick after the robot's start; ``""`` at the end, else why the loop stopped.

        The controller starts at the robot's first measurement, and tick 0
        reads the robot again: the start's cost (~1 ms) falls before the first
        tick, whose sample is then the latest.

        Raises:
            IlcPinError: The controller refused a tick, or the robot failed.
            OSError: The robot's transport failed.
        """
        robot, controller, record, dt = self.robot, self.controller, self.record, self.controller.dt
        self.tau = np.full(controller.n, np.nan)
        controller.start(first.q, first.dq, None, keep_estimate=keep_estimate)  # x_r streamed
        clock = time.perf_counter
        last, stale, period, release, offset = first, 0, None, 0.0, 0.0
        for k in range(len(self.x_r)):
            self.k, self.sample = k, None
            if k and not robot.paced:
                _wait(release)
            self.sample = sample = robot.read()
            if robot.paced:
                release = clock()
            elif not k:  # begin with the robot's next sample: the loop then runs in its phase
                sample, release = self._poll(sample, first.t, clock(), 1.0)
            elif not sample.t > last.t:
                sample, release = self._poll(sample, last.t, release, POLL)
            self.sample = sample
            if not k:
                self.t0, offset = sample.t, release - sample.t  # the robot's clock to the loop's
            else:
                stale = 0 if sample.t > last.t else stale + 1  # a NaN time stamp is stale too
                self.late_reads += bool(stale) or clock() - offset - sample.t > dt
                if stale >= self.max_stale:
                    return f"the robot's time stamp did not advance for {stale} reads"
                period = sample.t - last.t if sample.period is None else sample.period
            if stale:  # nothing new to step on: the last torque again
                robot.write(self.tau)
                force = record.arrays["f_measured"][k - 1]
            elif left := self._left_limits(sample.q):  # as a simulated trial stops there
                return left
            else:
                force = self.force(sample)
                self.tau = controller.step(sample.q, sample.dq, force, x_r=self.x_r[k], dt=period)
                self.good = last = sample
                robot.write(self.tau)
            record.add(k, sample.t - self.t0, sample, force, self.x_r[k], self.tau, controller)
            release = self._written(k, release, clock())
        return ""

    def _left_limits(self, q: np.ndarray) -> str:
        """Why ``q`` is past the joint limits of a simulated trial (:func:`.limit_band`); or ""."""
        lower, upper = self.band
        q = np.asarray(q)
        if q.shape != lower.shape or not np.all(np.isfinite(q)):
            return ""  # the controller's step refuses it, in its own words
        if np.all(q >= lower) and np.all(q <= upper):
            return ""
        j = int(np.flatnonzero((q < lower) | (q > upper))[0])
        lo, hi = self.controller.joint_limits[0][j], self.controller.joint_limits[1][j]
        name = self.controller.joint_names[j]
        return f"joint {name!r} {LEFT_LIMITS}: q = {q[j]:.6g} not in [{lo:.6g}, {hi:.6g}]"

    def _poll(
        self, sample: Measurement, last: float, release: float, periods: float
    ) -> tuple[Measurement, float]:
        """Read again until the time stamp passes ``last`` [s], for ``periods`` after ``release``.

        Returns:
            The measurement, and the tick's release [s]: when the new sample
            came (the schedule follows the robot's clock), or ``release`` if none did.
        """
        give_up = release + periods * self.controller.dt
        now = time.perf_counter()
        while not sample.t > last and now < give_up:
            sample = self.robot.read()
            now = time.perf_counter()
        return sample, now if sample.t > last else release

    def force(self, sample: Measurement) -> np.ndarray:
        """A measurement's task force [N], (m,): its ``force``, its ``wrench`` mapped, or 0.

        The wrench is in the robot's ``wrench_frame``, mapped by ``arm.wrench_to_task``.
        """
        if sample.force is not None:
            return sample.force
        frame = self.robot.wrench_frame
        if sample.wrench is not None and frame is not None and self.arm is not None:
            return self.arm.wrench_to_task(sample.q, sample.wrench, frame)
        return np.zeros(self.controller.m)

    def _written(self, k: int, release: float, written: float) -> float:
        """Count tick ``k``'s write at ``written`` [s] against its deadline; the next release."""
        dt = self.controller.dt
        deadline = release + dt
        self.record.loop_time[k] = written - release
        if written <= deadline:
            return deadline
        self.deadline_misses += 1
        return deadline + dt * math.ceil((written - deadline) / dt)  # the next slot, in phase

    def hold(self, seconds: float) -> bool:
        """Hold the robot with the controller's safe torque for ``seconds``; whether it took one.

        Each hold tick holds at the robot's measurement (at the last good one
        when it is not finite, or the read failed) and reads the next; the
        first refusal of the robot ends the hold. A failing tick that had a
        measurement gets its row, with the first hold torque (NaN if none).
        """
        controller, robot = self.controller, self.robot
        sample, held = self.sample, 0
        release = time.perf_counter()
        tau = first = np.full(controller.n, np.nan)
        for _ in range(max(1, round(seconds * controller.gains.rate))):
            try:
                if held:
                    if not robot.paced:
                        _wait(release)
                    sample = robot.read()
                usable = sample is not None and _finite(sample, controller.n)
                at = sample if usable else self.good or sample
                if at is None:
                    break
                tau = controller.hold(at.q, at.dq)
                robot.write(tau)
            except (IlcPinError, OSError):
                break
            first = np.array(tau) if not held else first
            held += 1
            release += controller.dt
        if self.sample is not None and self.record.rows == self.k:
            nan = np.full(controller.m, np.nan)
            row = self.sample
            if np.shape(row.q) != (controller.n,) or np.shape(row.dq) != (controller.n,):
                unknown = np.full(controller.n, np.nan)  # another arm's measurement: not kept
                row = Measurement(row.t, unknown, unknown)
            self.record.add(self.k, row.t - self.t0, row, nan, self.x_r[self.k],
                            first, controller)  # fmt: skip
        return held > 0

    def rollout(
        self, start: ControllerState, status: str, reason: str, task: Trajectory | None, engine: str
    ) -> Rollout:
        """The trial's :class:`~ilc_pin.sim.rollout.Rollout` (see :func:`run_trial`).

        Args:
            start: ``controller.export_state()`` from before the trial.
            status: ``"ok"`` or ``"failed"``.
            reason: Why it failed.
            task: ``x_t(t)``, or None.
            engine: The rollout's ``meta["engine"]``.
        """
        controller, record, arm = self.controller, self.record, self.arm
        K, m = record.rows, controller.m
        t = controller.dt * np.arange(K)
        lag = np.abs(record.stamps[:K] - t)
        faults = record.sensor_fault[:K].copy()
        flags = {"t": t, "sensor_fault": faults, "saturated": record.saturated[:K]}
        status, reason, excitation = conclude_trial(controller, start, status, reason, flags)
        loop_time = record.loop_time[:K][np.isfinite(record.loop_time[:K])]
        meta: dict = {"arm": arm.name, "ee_frame": arm.ee_frame, "task": arm.task} if arm else {}
        meta.update(
            dt=controller.dt,
            projected=controller.projected,
            engine=engine,
            deadline_misses=self.deadline_misses,
            late_reads=self.late_reads,
            loop_time_max=float(loop_time.max(initial=0.0)),
            loop_time_p999=float(np.quantile(loop_time, 0.999)) if loop_time.size else 0.0,
            time_stamp_lag_max=float(lag[np.isfinite(lag)].max(initial=0.0)),
        )
        x_t = np.zeros((K, m)) if task is None else vectorised(task)(t)
        arrays = {k: v[:K].copy() for k, v in record.arrays.items()}
        return Rollout(
            t=t,
            x_t=np.asarray(x_t, dtype=float).reshape(K, m),
            f_ext=arrays["f_measured"].copy(),
            saturated=record.saturated[:K].copy(),
            sensor_fault=faults,
            lyapunov=np.full((K, 2), np.nan),
            plant="arm",
            status=status,
            reason=reason,
            **excitation_fields(excitation),
            meta=meta,
            **arrays,
        )


def _finite(sample: Measurement, n: int | None = None) -> bool:
    """Whether a measurement's joint positions and velocities are all finite (and ``n`` each)."""
    q, dq = np.asarray(sample.q), np.asarray(sample.dq)
    if n is not None and (q.shape != (n,) or dq.shape != (n,)):
        return False
    return bool(np.isfinite(q).all() and np.isfinite(dq).all())


def _wait(release: float) -> None:
    """Return at ``release`` [s] of ``time.perf_counter``: sleep until :data:`SPIN` before, spin."""
    remaining = release - SPIN - time.perf_counter()
    if remaining > 0:
        time.sleep(remaining)
    while time.perf_counter() < release:
        pass
