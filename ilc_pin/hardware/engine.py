"""The ``realtime`` engine: a trial of the arm plant run as on a robot, by the wall clock.

Registered as ``simulate(..., engine="realtime")`` and ``[plant] engine =
"realtime"`` (``ilc-pin run --realtime``): the trial's true arm, environment,
sensor and friction become a :class:`~ilc_pin.hardware.simulated.SimulatedRobot`
that advances in real time in its own process, and the controller runs it
through :func:`~ilc_pin.hardware.loop.run_trial`, exactly as it would run a
real arm. A trial therefore takes its duration in wall time, and trials run
one after another (:attr:`RealtimeEngine.wall_clock`: a run starts no
processes for them). Where the system grants ``SCHED_FIFO``, the plant's
process runs above the loop (as a robot's clock is above its user's loop),
so that on two cores the loop's spinning cannot starve the plant.
"""

from __future__ import annotations

from ..sim.engines import register_engine
from ..sim.rollout import Rollout
from ..sim.trial import Trial
from .loop import run_trial
from .simulated import SimulatedRobot


class RealtimeEngine:
    """Runs a :class:`~ilc_pin.sim.trial.Trial` on the stand-in robot, in real time.

    The robot enforces the controller's own limits, as a robot's firmware
    would: the torque-rate limit of its gains (a violation fails the trial),
    and gravity added by the robot when the controller leaves it to the robot
    (``gravity = "robot"``).
    """

    name = "realtime"
    wall_clock = True
    """Trials take their duration in wall time: one at a time, never on parallel processes."""

    def unsupported(self, trial: Trial) -> str:
        """Nothing: the stand-in robot integrates any arm plant."""
        return ""

    def run(self, trial: Trial) -> Rollout:
        """The trial's :class:`~ilc_pin.sim.rollout.Rollout`, ``meta["engine"]`` ``"realtime"``."""
        gains = trial.controller.gains
        limit = None if gains.torque_rate_limit is None else gains.rate_limits(trial.arm.nv)
        robot = SimulatedRobot(
            trial.arm,
            trial.q0,
            trial.environment,
            dq0=trial.dq0,
            origin=trial.controller.origin,
            friction=trial.friction,
            substeps=trial.substeps,
            rate=gains.rate,
            sensor=trial.sensor,
            torque_rate_limit=limit,
            adds_gravity=gains.gravity == "robot",
        )
        rollout = run_trial(
            robot,
            trial.controller,
            trial.reference,
            trial.duration,
            arm=trial.arm,
            task=trial.task,
            keep_estimate=trial.keep_estimate,
            engine=self.name,
        )
        rollout.meta["substeps"] = trial.substeps
        return rollout


register_engine(RealtimeEngine())
