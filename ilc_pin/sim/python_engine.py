"""The reference engine: the controller's Python tick around Pinocchio's ABA, tick by tick.

Slow and plain, and therefore the reference that every other engine is
tested against (to 1e-9). It runs any environment (a user callable too) and
any force sensor.
"""

from __future__ import annotations

import numpy as np

from ..integrators import rk4_step
from .checks import conclude_trial, first_problem
from .rollout import Rollout
from .trial import TickRecord, Trial, assemble_rollout, interaction, plant_acceleration


class PythonEngine:
    """Runs a :class:`~ilc_pin.sim.trial.Trial` in NumPy and Pinocchio, one tick at a time."""

    name = "python"

    def unsupported(self, trial: Trial) -> str:
        """Nothing: the reference runs every trial."""
        return ""

    def run(self, trial: Trial) -> Rollout:
        """The trial's :class:`~.Rollout`."""
        arm, controller, sensor = trial.arm, trial.controller, trial.sensor
        q, dq = trial.q0.copy(), trial.dq0.copy()
        sensor.reset()
        dt = controller.dt
        h = dt / trial.substeps
        steps = trial.steps
        start = controller.export_state()
        controller.reset(q, dq, 0.0, keep_estimate=trial.keep_estimate)
        contact = interaction(
            arm.task_position_and_jacobian, trial.environment.force, controller.origin
        )
        rows = TickRecord()
        status, reason = "ok", ""
        for k in range(steps + 1):
            t = k * dt
            x, xdot, f, J = contact(q, dq, t)
            f_measured = sensor.measure(f)
            x_r = trial.reference_samples[k]
            if np.all(np.isfinite(q)) and np.all(np.isfinite(dq)):
                controller.tick(t, q, dq, f_measured, x_r)
                tau = controller.tau_held  # the command, + g(q) where the robot adds it
            else:  # the controller refuses a non-finite state: the trial fails at this tick
                tau = np.full(len(q), np.nan)
            rows.add(controller, t, x, xdot, x_r, f, f_measured, q, dq, tau)
            problem = first_problem(
                q[None], dq[None], tau[None], J[None], trial.limits,
                trial.manipulability_threshold, trial.joint_names,
            )  # fmt: skip
            if problem is not None:
                status, reason = "failed", f"t = {t:.3f} s: {problem[1]}"
                break
            if k == steps:
                break
            accel = plant_acceleration(arm.forward_dynamics, contact, tau, trial.friction)
            for i in range(trial.substeps):  # τ held over the control period
                q, dq = rk4_step(accel, q, dq, t + i * h, h)
        record = rows.arrays()
        status, reason, excitation = conclude_trial(controller, start, status, reason, record)
        return assemble_rollout(trial, record, status, reason, excitation, self.name)
