"""The hard real-time run behind ``controller.step``: one compiled call per tick, nothing else.

:class:`CompiledRun` holds what a run needs between ticks, all of it made in
``controller.start``: the compiled updates (with and without the regression
filters) bound to preallocated buffers, the reference sampled over the whole
trial, and two state buffers used in turn, so that a tick writes the next
state beside the last one and a refused tick (a flag the compiled code
returns) leaves the last one as it was. Each tick's window sample of eq. (33) is
copied into a preallocated buffer; at each excitation check (every
``excitation_check_period``) the buffer's (r, r) product ``AᵀA`` enters the
window as one block and one Cholesky factor checks it, and once at ``T_e``
the eigen-factors of the implicit step are taken. No tick samples, allocates
or checks more than its own inputs; BLAS runs on one thread for the whole run.
"""

from __future__ import annotations

from typing import Protocol

import casadi as ca
import numpy as np
from numpy import ndarray

from ..arrays import checked_number, checked_vector, show
from ..errors import InputError
from ..symbolic.evaluate import Kernel
from ..threads import PinnedBlas
from .excitation import (
    TIME_TOLERANCE,
    CompositeLearning,
    Excitation,
    block_sums,
    cholesky_factor,
    excited,
)
from .gains import ControllerGains
from .layouts import pack_parameters, pack_state, parameter_layout, record_layout, state_layout

PERIOD_RANGE = (0.05, 20.0)
"""The measured periods a step takes, as multiples of ``1 / rate``; others are refused.

A period of 0 or less is a stale time stamp; one far longer than the rate's
(a clock in milliseconds read as seconds, a loop that stalled) is no tick of
this run. A late tick, such as 2 ms after a lost packet at 1 kHz, is
integrated over its real length.
"""


class Compiled(Protocol):
    """What a run uses of its controller (an ``AdaptiveImpedanceController``)."""

    n: int
    m: int
    r: int
    dt: float
    learning: CompositeLearning
    adaptation: np.ndarray
    gains: ControllerGains

    @property
    def excitation(self) -> Excitation | None:
        """The frozen excitation data, or None."""

    def compiled_functions(self) -> dict:
        """The compiled update (per regime) and hold functions."""

    def resume_compiled(self, state: np.ndarray, record: np.ndarray, t: float, ticks: int) -> None:
        """Take over the state compiled ticks left."""


def warm_up_excitation(r: int) -> None:
    """Load and call once what the excitation check of a run uses (SciPy's LAPACK, BLAS).

    The first call in a process imports SciPy's LAPACK (0.2-0.4 s); later ones cost microseconds.
    """
    cholesky_factor()
    excited(np.eye(max(int(r), 1)), 0.5)


class CompiledRun:
    """The ticks of one run of ``controller.step``.

    Args:
        controller: The controller, just reset at the run's start.
        table: The reference at ``t₀ + k / rate``, (K, m), or None (every step streams ``x_r``).
        t0: Time of the first tick [s].
        tau0: The torque the robot holds at the start [N·m], (n,) (the first
            command moves from it within the torque-rate limit).
    """

    def __init__(self, controller: Compiled, table: np.ndarray | None, t0: float, tau0: np.ndarray):
        c = self.c = controller
        n, m, r = c.n, c.m, c.r
        functions = c.compiled_functions()
        self.table = table
        self.t0 = t0
        self.t_last = t0
        self.k = 0
        self.regression = c.excitation is None
        full = state_layout(n, m, r, True)
        self.lean_size = state_layout(n, m, r, False).size
        self.sizes = {True: full.size, False: self.lean_size}
        self.slices = full.slices
        self.record_slices = record_layout(n, m, r).slices
        self.params = pack_parameters(c)
        self.param_slices = parameter_layout(n, m, r).slices
        self.states = [np.zeros(full.size), np.zeros(full.size)]
        packed = pack_state(c, self.regression)
        self.states[0][: packed.size] = packed  # the command held now is the controller's tau
        ticks = int(np.ceil(c.learning.check_period / c.dt))  # a block's, with room for jitter
        self.rows = np.zeros((2 * ticks + 2, n * r + n))  # the window samples of the open block
        self.sample = np.zeros(n * r + n)  # the regression output of the last tick
        self.buffered = 0
        warm_up_excitation(r)  # SciPy's LAPACK loaded before the pin, so that the pin covers it
        self.blas = PinnedBlas()  # one BLAS thread for the run (released by hand_back)
        block_sums(self.rows, n, r)  # first calls of BLAS and LAPACK here, not at a tick
        excited(np.eye(r), 0.5)
        self.records = [np.zeros(record_layout(n, m, r).size) for _ in range(2)]
        self.taus = [tau0.copy(), tau0.copy()]
        self.time, self.period = np.zeros(1), np.zeros(1)
        self.q, self.dq, self.f, self.x_r = np.zeros(n), np.zeros(n), np.zeros(m), np.zeros(m)
        self.ok = np.zeros(1)
        self.p = 0  # which state buffer holds the last tick's state
        self.kernels = {
            reg: [self._bind(functions[reg], reg, p) for p in (0, 1)] for reg in (False, True)
        }
        self.calls = {reg: [k.evaluate for k in pair] for reg, pair in self.kernels.items()}
        for regression in (False, True):  # page the compiled code in: each writes buffer 1,
            self.calls[regression][0]()  # which the first step overwrites
        self.nominal = c.dt
        self.last_row = 0 if table is None else len(table) - 1
        self.hold_q, self.hold_dq = np.zeros(n), np.zeros(n)
        self.hold_tau, self.hold_applied = np.zeros(n), np.zeros(n)
        self.holds = [self._bind_hold(functions["hold"], p) for p in (0, 1)]
        self.shape_n, self.shape_m = (n,), (m,)
        self.min_period, self.max_period = (c.dt * k for k in PERIOD_RANGE)

    def _bind(self, function: ca.Function, regression: bool, p: int) -> Kernel:
        """The update kernel reading state buffer ``p`` and writing the other one."""
        kernel = Kernel(function)
        size = self.sizes[regression]
        inputs = (self.time, self.period, self.q, self.dq, self.f, self.x_r)
        for i, a in enumerate((*inputs, self.states[p][:size], self.params)):
            kernel.bind_input(i, a)
        kernel.bind_output(0, self.states[1 - p][:size])
        kernel.bind_output(1, self.taus[1 - p])
        kernel.bind_output(2, self.records[1 - p])
        kernel.bind_output(3, self.ok)
        if regression:
            kernel.bind_output(4, self.sample)
        return kernel

    def _bind_hold(self, function: ca.Function, p: int) -> Kernel:
        """The hold kernel reading the lean part of state buffer ``p``."""
        kernel = Kernel(function)
        for i, a in enumerate((self.hold_q, self.hold_dq, self.states[p][: self.lean_size])):
            kernel.bind_input(i, a)
        kernel.bind_input(3, self.params)
        kernel.bind_output(0, self.hold_tau)
        kernel.bind_output(1, self.hold_applied)
        return kernel

    @property
    def ticked(self) -> bool:
        """Whether a step has run."""
        return self.k > 0

    @property
    def state(self) -> np.ndarray:
        """The state after the last tick (a view)."""
        return self.states[self.p]

    @property
    def record(self) -> np.ndarray:
        """The record of the last tick (a view)."""
        return self.records[self.p]

    @property
    def tau(self) -> np.ndarray:
        """The last command (a view)."""
        return self.taus[self.p]

    def step(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        f: np.ndarray,
        x_r: np.ndarray | None,
        dt: float | None,
    ) -> np.ndarray:
        """One tick; the command (a copy). See ``AdaptiveImpedanceController.step``."""
        k = self.k
        if k == 0:
            period, t = 0.0, self.t0  # the first tick has nothing to propagate
        elif dt is None:
            period = self.nominal
            t = self.t0 + k * period
        else:
            if type(dt) is not float:  # a NumPy number, an int, or no number at all
                dt = checked_number(dt, "dt (measured period) [s]")
            if not self.min_period <= dt <= self.max_period:  # also False for NaN
                raise InputError(self._period_problem(dt))
            period, t = dt, self.t_last + dt
        shape_n = self.shape_n  # the inputs: copied at once when arrays of their shapes
        if type(q) is ndarray and q.shape == shape_n:
            self.q[:] = q
        else:
            self._take(self.q, q, shape_n, "q (joint positions)")
        if type(dq) is ndarray and dq.shape == shape_n:
            self.dq[:] = dq
        else:
            self._take(self.dq, dq, shape_n, "dq (joint velocities)")
        if type(f) is ndarray and f.shape == self.shape_m:
            self.f[:] = f
        else:
            self._take(self.f, f, self.shape_m, "f_ext (measured force)")
        if x_r is not None:
            self._take(self.x_r, x_r, self.shape_m, "x_r (reference)")
        elif self.table is None:
            raise InputError(
                "this run has no reference: give one to controller.start, or x_r to every step"
            )
        else:
            self.x_r[:] = self.table[k if k < self.last_row else self.last_row]
        self.time[0] = t
        self.period[0] = period
        p = self.p
        self.calls[self.regression][p]()
        if self.ok[0] != 1.0:
            raise InputError(self._input_problem(t))
        self.p = p = 1 - p
        self.k = k + 1
        self.t_last = t
        if self.regression and period > 0:  # the window sample, into the block's rows
            self.rows[self.buffered] = self.sample
            self.buffered += 1
            if self.buffered == len(self.rows) or t >= self.c.learning.next_check - TIME_TOLERANCE:
                self._check(t)
        return self.taus[p].copy()

    def ran(
        self,
        state: np.ndarray,
        command: np.ndarray,
        record: np.ndarray,
        samples: np.ndarray,
        t: float,
        ticks: int,
    ) -> None:
        """Book ``ticks`` steps compiled code ran with this run's update, as :meth:`step` would.

        A loop in C (the MuJoCo engine's) calls the same update tick after
        tick, from :attr:`state` and ``params``, up to the next excitation
        check at most; this books them: the state, command and record of the
        last, the window samples into the block, and the check if it is due.

        Args:
            state: The state after the last of them (full size, as :attr:`state`).
            command: Its command [N·m], (n,).
            record: Its record.
            samples: The window samples of those that propagated (not a run's
                first tick), in order, (k, n r + n); ignored after ``T_e``.
            t: The time of the last [s].
            ticks: How many.
        """
        p = 1 - self.p
        size = self.sizes[self.regression]
        self.states[p][:size] = state[:size]
        self.taus[p][:] = command
        self.records[p][:] = record
        self.p, self.k, self.t_last = p, self.k + ticks, t
        if self.regression and len(samples):
            self.rows[self.buffered : self.buffered + len(samples)] = samples
            self.buffered += len(samples)
            if self.buffered == len(self.rows) or t >= self.c.learning.next_check - TIME_TOLERANCE:
                self._check(t)

    @staticmethod
    def _take(buffer: np.ndarray, value: np.ndarray, shape: tuple[int], name: str) -> None:
        """Copy an input into its buffer: at once for an array of the right shape, else checked."""
        if type(value) is not ndarray or value.shape != shape:
            value = checked_vector(value, shape[0], name, finite=False)
        buffer[:] = value

    def _check(self, t: float) -> None:
        """The buffered samples into the block; at a check time the check; at ``T_e`` the freeze."""
        learning = self.c.learning
        learning.add_rows(self.rows[: self.buffered])
        self.buffered = 0
        if learning.check(t):  # excited: the lean update from the next tick on
            gain = self.c.gains.K2 * self.c.adaptation
            names = ("implicit_left", "implicit_right", "implicit_lambda", "implicit_b")
            for name, value in zip(names, learning.implicit_factors(gain), strict=True):
                self.params[self.param_slices[name]] = value.ravel(order="F")
            self.regression = False

    def _period_problem(self, dt: float) -> str:
        rate = 1.0 / self.c.dt
        low, high = self.min_period, self.max_period
        what = "a stale time stamp" if not dt > 0 else "no tick of this run"
        return (
            f"the measured period dt = {show(dt)} s is {what}: at {rate:g} Hz a step takes "
            f"{low:g} to {high:g} s (seconds, not milliseconds); the tick was not run"
        )

    def _input_problem(self, t: float) -> str:
        """Why the compiled tick refused its inputs: the first of them that is not finite."""
        n, m = len(self.q), len(self.x_r)
        checked_number(t, "t [s]")
        checked_vector(self.q, n, "q (joint positions)")
        checked_vector(self.dq, n, "dq (joint velocities)")
        checked_vector(self.x_r, m, "x_r (reference)")
        return f"the tick at t = {t:.6g} s was refused: its inputs are not finite"

    def hold(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The safe command at ``(q, q̇)``, or at the last good ones (not finite, wrong shape).

        Returns a copy.
        """
        state = self.states[self.p]
        S = self.slices
        q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
        shaped = q.shape == self.hold_q.shape and dq.shape == self.hold_dq.shape
        if not (shaped and np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            q, dq = state[S["q_last"]], state[S["dq_last"]]
        self.hold_q[:] = q
        self.hold_dq[:] = dq
        self.holds[self.p]()
        state[S["command"]] = self.hold_tau  # the next command moves on from this one
        state[S["tau"]] = self.hold_applied
        self.taus[self.p][:] = self.hold_tau
        return self.hold_tau.copy()

    def hand_back(self) -> None:
        """Give the state of the last tick back to the controller (its reference tick goes on)."""
        self.blas.release()  # whether or not a step ran
        if not self.ticked:
            return
        c = self.c
        if self.buffered:  # the open block's samples stay with the controller's window
            c.learning.add_rows(self.rows[: self.buffered])
            self.buffered = 0
        state = self.states[self.p]
        size = self.sizes[self.regression]
        c.resume_compiled(state[:size].copy(), self.records[self.p].copy(), self.t_last, 0)
