"""The compiled engine: whole stretches of a trial in one call of generated C.

The closed-loop step of :mod:`ilc_pin.sim.compiled_step` runs tick after
tick in C; Python keeps what is not a fixed-size algebra, once per stretch:

* before excitation, stretches end at the excitation checks (every
  ``excitation_check_period``); their window samples are pushed into the
  controller's window as a block and ``λ_min(Q)`` is checked (eq. 31–33);
* after excitation (and in every later trial, which keeps ``Q_e, r_e``) the
  lean step without the regression filters runs the rest of the trial in one
  call;
* the state checks run vectorised on each stretch's record, and a failed
  trial is cut at the first bad tick with the reference's message.

The first tick of a trial (nothing to propagate yet) runs the controller's
reference tick. The sensor's noise is drawn up front from the same generator,
in the same order, so a compiled trial reproduces the reference trial
(tested to 1e-9).
"""

from __future__ import annotations

import numpy as np

from ..control.excitation import TIME_TOLERANCE
from ..control.layouts import pack_parameters, pack_state, record_layout
from ..environments.sensor import ForceSensor
from .checks import conclude_trial, first_problem
from .compiled_step import CompiledLoop, compiled_loop
from .rollout import Rollout
from .trial import Trial, assemble_rollout, interaction


class CompiledEngine:
    """Runs a :class:`~ilc_pin.sim.trial.Trial` on the compiled closed loop."""

    name = "compiled"

    def unsupported(self, trial: Trial) -> str:
        """Why this trial has no compiled form, or ``""``.

        The compiled step needs an environment with a CasADi form (the
        built-in fields; not a user callable) and the plain :class:`~.ForceSensor`.
        """
        if not trial.environment.supports_symbolic:
            return f"the environment {type(trial.environment).__name__} has no CasADi form"
        if type(trial.sensor) is not ForceSensor:
            return f"the force sensor {type(trial.sensor).__name__} is not the plain ForceSensor"
        return ""

    def run(self, trial: Trial) -> Rollout:
        """The trial's :class:`~.Rollout`, equal to the reference engine's to 1e-9."""
        arm, controller, sensor = trial.arm, trial.controller, trial.sensor
        loop = compiled_loop(controller, arm, trial.environment, trial.substeps, trial.backend)
        m = arm.task_dim
        sensor.reset()
        steps = trial.steps
        times = controller.dt * np.arange(steps + 1)
        x_r = trial.reference_samples
        start = controller.export_state()
        q, dq = trial.q0.copy(), trial.dq0.copy()
        controller.reset(q, dq, 0.0, keep_estimate=trial.keep_estimate)

        # tick 0: nothing to propagate; the reference tick
        contact = interaction(
            arm.task_position_and_jacobian, trial.environment.force, controller.origin
        )
        x, xdot, f, J = contact(q, dq, 0.0)
        f_measured = sensor.measure(f)
        controller.tick(0.0, q, dq, f_measured, x_r[0])
        tau = controller.tau_held  # the joint torque: the command, + g(q) if the robot adds it
        lean = loop.layouts[False]
        rows = np.zeros((steps + 1, lean.record.size))
        rows[0] = lean.record.pack(
            dict(
                q=q, dq=dq, x=x, xdot=xdot, f=f, f_measured=f_measured, tau=tau, J=J,
                eps=controller.eps, s=controller.s, psi=controller.psi,
                saturated=float(controller.saturated), rate_limited=float(controller.rate_limited),
                sensor_fault=float(controller.sensor_fault),
                projected=float(controller.projected),
            )
        )  # fmt: skip
        status, reason, last = "ok", "", 0
        problem = first_problem(
            q[None], dq[None], tau[None], J[None], trial.limits,
            trial.manipulability_threshold, trial.joint_names,
        )  # fmt: skip
        if problem is not None:
            status, reason = "failed", f"t = 0.000 s: {problem[1]}"
        else:
            noise = np.zeros((steps, m))
            if sensor.noise_std > 0:  # the reference's draws, in its order
                noise = sensor.noise_std * sensor.rng.standard_normal((steps, m))
            ticks = np.zeros((steps + 1, lean.tick.size))
            ticks[:, 0] = times
            ticks[:, 1 : 1 + m] = x_r
            ticks[1:, 1 + m :] = noise
            status, reason, last = _run_stretches(loop, trial, ticks, rows)
        rows = rows[: last + 1]
        R = {k: rows[:, sl] for k, sl in lean.record.slices.items()}
        record: dict[str, np.ndarray] = {
            k: R[k] for k in ("x", "xdot", "f_measured", "q", "dq", "tau", "eps", "s", "psi")
        }
        record.update(t=times[: last + 1], x_r=x_r[: last + 1], f_ext=R["f"])
        record.update(
            saturated=R["saturated"][:, 0] > 0.5, sensor_fault=R["sensor_fault"][:, 0] > 0.5
        )
        status, reason, excitation = conclude_trial(controller, start, status, reason, record)
        # the engine's name once; the virtual machine (no C compiler) is said where it ran
        engine = "compiled" if loop.backend == "compiled" else "compiled (CasADi VM)"
        return assemble_rollout(trial, record, status, reason, excitation, engine)


def _run_stretches(
    loop: CompiledLoop, trial: Trial, ticks: np.ndarray, rows: np.ndarray
) -> tuple[str, str, int]:
    """Ticks 1 … K−1 in stretches; returns ``(status, reason, last tick recorded)``."""
    arm, controller, environment = trial.arm, trial.controller, trial.environment
    n, m, r = controller.n, controller.m, controller.r
    steps = len(ticks) - 1
    regression = controller.excitation is None
    lean = loop.layouts[False]
    P = loop.layouts[regression].params.pack(
        dict(
            controller=pack_parameters(controller),
            environment=environment.parameter_vector(),
            pi=arm.inertial_parameters(),
            armature=np.asarray(arm.model.armature, dtype=float),
            friction=trial.friction,
            bias=np.broadcast_to(trial.sensor.bias, (m,)),
            h=controller.dt / trial.substeps,
        )
    )
    z = np.concatenate([rows[0, : 2 * n], pack_state(controller, regression)])
    learning = controller.learning
    rows_per_check = int(np.ceil(learning.check_period / controller.dt)) + 1
    regression_rows = np.zeros((min(rows_per_check, steps), n * r + n))
    S = lean.record.slices
    times = ticks[:, 0]
    k = 1
    while k <= steps:
        if regression and controller.excitation is not None:  # excited at the last check
            regression = False
            P[lean.params.slices["controller"]] = pack_parameters(controller)
            z = z[: lean.state.size].copy()
        count = steps - k + 1
        if regression:  # up to the tick of the next excitation check
            due = int(np.searchsorted(times, learning.next_check - TIME_TOLERANCE))
            count = min(max(due, k) - k + 1, count, len(regression_rows))
        record = rows[k : k + count]
        loop.run(regression, z, ticks[k : k + count], P, record, regression_rows[:count])
        J = record[:, S["J"]].reshape(-1, n, m).transpose(0, 2, 1)
        problem = first_problem(
            record[:, S["q"]], record[:, S["dq"]], record[:, S["tau"]], J, trial.limits,
            trial.manipulability_threshold, trial.joint_names,
        )  # fmt: skip
        if problem is not None:
            bad, why = problem
            return "failed", f"t = {ticks[k + bad, 0]:.3f} s: {why}", k + bad
        if regression:  # the stretch's window samples, into the block; the check if due
            learning.add_rows(regression_rows[:count])
            learning.check(times[k + count - 1])
        k += count
    last = {key: rows[steps, sl] for key, sl in S.items()}
    last["dx"] = last["xdot"]  # the controller's record names ẋ so
    controller_record = record_layout(n, m, r).pack(last)
    projected = int(np.sum(rows[1:, S["projected"]]))
    controller.resume_compiled(z[2 * n :], controller_record, ticks[steps, 0], projected)
    return "ok", "", steps
