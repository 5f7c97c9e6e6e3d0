"""The hard real-time API of the controller: prepare, start, step and hold.

Everything a run needs is compiled, sampled and allocated in :meth:`~RealTimeStepping.start`
(:meth:`~RealTimeStepping.prepare` compiles); a :meth:`~RealTimeStepping.step` is then
one compiled call of :class:`~ilc_pin.control.realtime.CompiledRun` and a
bounded amount of glue, fit for a robot's 1 kHz loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np

from ..arrays import checked_duration, checked_number, checked_vector
from ..errors import IlcPinError, InputError
from ..trajectory import checked_samples
from .inputs import checked_start
from .law import hold_function, update_function
from .realtime import CompiledRun, warm_up_excitation


class RealTimeStepping:
    """:meth:`start`, :meth:`step`, :meth:`hold` of an :class:`~.AdaptiveImpedanceController`."""

    _run: CompiledRun | None
    _functions: dict | None
    _tau: np.ndarray
    _tau_held: np.ndarray
    n: int
    m: int
    r: int
    dt: float
    reg: Any
    damping: Any
    robot_gravity: bool
    effort_limit: np.ndarray
    q_last: np.ndarray

    def prepare(self) -> None:
        """Compile (or load from the cache) everything :meth:`step` and :meth:`hold` run.

        The compiled updates with and without the regression filters and the
        hold, for this arm's structure: a first use builds them (seconds to
        a minute, once per arm; the cache keeps them), later ones load them.
        :meth:`start` calls it; call it yourself to pay for it earlier, as
        :func:`~ilc_pin.hardware.run_trial` does before the robot starts. It
        also loads what a first start would (SciPy's LAPACK for the excitation
        check, 0.2-0.4 s in a fresh process): start then takes milliseconds.
        """
        self.compiled_functions()
        warm_up_excitation(self.r)

    @property
    def compiled_run(self) -> CompiledRun | None:
        """The run :meth:`start` began (None before), for a loop that steps its update in C."""
        return self._run

    def compiled_functions(self) -> dict:
        """The compiled update per regime (``False``: lean, ``True``: regression) and ``"hold"``."""
        if self._functions is None:
            reg, n, m, gravity = self.reg, self.n, self.m, self.robot_gravity
            self._functions = {
                regression: update_function(reg, n, m, regression, self.damping, gravity)
                for regression in (False, True)
            }
            self._functions["hold"] = hold_function(reg, n, m, gravity)
        return self._functions

    def start(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        reference: Callable[[float], np.ndarray] | None = None,
        t: float = 0.0,
        duration: float | None = None,
        tau: np.ndarray | None = None,
        **reset: bool | np.ndarray | None,
    ) -> None:
        """Begin a run of :meth:`step` at ``(q, q̇)``: all is compiled, sampled and allocated here.

        Args:
            q: Joint positions, shape (n,).
            dq: Joint velocities, shape (n,).
            reference: ``x_r(t)`` of the target impedance, sampled now at
                ``t + k / rate`` over ``duration`` (a step past the end takes
                the last sample); None: every step streams ``x_r``.
            t: Time of the first step [s].
            duration: How long to sample the reference [s]; default its own
                ``duration`` (a :class:`~ilc_pin.trajectory.Reference`'s).
            tau: The torque the robot holds now [N·m], (n,); default zeros.
                The first command moves from it within the torque-rate limit.
            reset: Keyword arguments of the controller's
                :meth:`~.AdaptiveImpedanceController.reset` (``keep_estimate``...).

        Raises:
            InputError: Bad ``q``, ``dq``, ``t``, ``tau`` (see
                :meth:`~.AdaptiveImpedanceController.reset`), an unknown keyword,
                or a reference that is not a finite function of time giving
                (m,), or without a duration.
        """
        t = checked_number(t, "t [s]")
        table = (
            None
            if reference is None
            else self._sampled(checked_start(reference, reset), t, duration)
        )
        tau0 = np.zeros(self.n) if tau is None else checked_vector(tau, self.n, "tau (held torque)")
        self.prepare()
        controller = cast(Any, self)  # an AdaptiveImpedanceController
        controller.reset(q, dq, t, **reset)
        self._tau = np.clip(tau0, -self.effort_limit, self.effort_limit)
        self._tau_held = self._tau + controller.gravity_torque(self.q_last)
        self._run = CompiledRun(controller, table, t, self._tau)

    def _sampled(
        self, reference: Callable[[float], np.ndarray], t0: float, duration: float | None
    ) -> np.ndarray:
        """The reference at every tick of the run, (K + 1, m), checked finite."""
        if duration is None:
            duration = getattr(reference, "duration", None)
            if duration is None:
                raise InputError(
                    "start samples the reference over the run: give duration= [s], or stream "
                    "x_r to every step instead"
                )
        ticks = int(round(checked_duration(duration) / self.dt))
        times = t0 + self.dt * np.arange(ticks + 1)
        return checked_samples(reference, times, self.m, "the reference x_r(t)")

    def step(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        f_ext: np.ndarray,
        x_r: np.ndarray | None = None,
        dt: float | None = None,
    ) -> np.ndarray:
        """One tick of the run begun by :meth:`start`: the torque until the next tick.

        The same law as the reference tick
        (:meth:`~.AdaptiveImpedanceController.tick`), in one compiled call (see
        :mod:`ilc_pin.control.realtime`), for a robot's 1 kHz loop: nothing
        is compiled, sampled or allocated here. Between steps the readable
        state (``psi``, ``eps``, ``s``, ``x``...) is that of the last step.

        Args:
            q: Joint positions [rad], shape (n,).
            dq: Joint velocities [rad/s], shape (n,).
            f_ext: The force the environment exerts on the end effector, in
                task coordinates, shape (m,), along the world (base) axes
                whatever the task origin: ``(f_x, f_y)`` [N] for ``"xy"``,
                ``(f_x, f_y, f_z)`` [N] for ``"xyz"``, and for ``"pose"``
                those three followed by the moment conjugate to the
                orientation coordinates ``log₃(R)`` [N·m].
                ``Arm.wrench_to_task(q, wrench, frame)`` maps a force/torque
                sensor's wrench, in its own frame, to this.
            x_r: This tick's reference, (m,) (a topic, a teleoperator, a
                planner); default the reference given to :meth:`start`,
                sampled there at ``1 / rate`` and read by tick count: step
                ``k`` takes the sample at ``k / rate``, whatever ``dt`` says.
            dt: The measured period since the last step [s] (libfranka's
                ``duration``): the filters and the adaptation integrate over
                it, so a late tick counts its real length. Without it, step
                assumes exactly ``1 / rate`` has passed since the last call,
                however long it really was. The first step of a run
                propagates nothing and ignores it.

        Returns:
            Joint torques after the torque-rate and effort limits (without
            ``g(q)`` in ``"robot"`` gravity mode) [N·m], shape (n,).

        Raises:
            InputError: ``q``, ``dq``, ``x_r`` not finite or not of their shapes,
                ``f_ext`` not (m,), or ``dt`` outside ``PERIOD_RANGE`` of the
                rate (a stale time stamp is 0); the run is left as it was, so
                the next valid step goes on from there. A NaN force is a
                sensor fault, not an error (see ``sensor_fault``).
        """
        run = self._run
        if run is None:
            raise IlcPinError("call controller.start(q, dq, reference) before controller.step")
        return run.step(q, dq, f_ext, x_r, dt)

    def hold(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The safe command for when measurements stop or go bad: damping (and gravity).

        ``τ = −k_N M̂(q) q̇``, plus the estimate's gravity ``ĝ(q)`` in
        ``"command"`` mode (in ``"robot"`` mode the robot adds its own), within
        the torque-rate and effort limits of the last command; ``k_N`` is the
        null-space damping rate (joint velocities decay at ``k_N`` 1/s, at
        any link inertia). With ``q`` or ``q̇`` not finite, the last finite
        state a step took is used. Each call is one command: call it every
        period until the robot stops (the rate limit ramps the torque).

        Args:
            q: Joint positions [rad], shape (n,).
            dq: Joint velocities [rad/s], shape (n,).

        Returns:
            Joint torques [N·m], shape (n,).

        Raises:
            IlcPinError: Before :meth:`start`.
        """
        run = self._run
        if run is None:
            raise IlcPinError("call controller.start(q, dq, reference) before controller.hold")
        return run.hold(q, dq)
