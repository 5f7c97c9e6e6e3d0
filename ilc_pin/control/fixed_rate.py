"""The compiled loop behind ``controller.step``: one call of the compiled update per tick.

:class:`FixedRateRun` holds what a fixed-rate run needs between ticks: the
reference sampled ahead in blocks, the compiled update (with or without the
regression filters) bound to its buffers, the controller state vector, and,
before excitation, the window samples of the ticks since the last excitation
check, which go into the window as one block (see
:meth:`~ilc_pin.control.excitation.CompositeLearning.blocks`). It talks to
the controller through its public methods only: it reads the constants and
the state from it and hands each tick's record back.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from ..arrays import show
from ..errors import InputError
from ..symbolic.evaluate import Kernel
from ..symbolic.regressors import Regressors
from ..trajectory import vectorised
from .excitation import CompositeLearning, Excitation
from .law import Damping, update_function
from .layouts import pack_parameters, pack_state, record_layout, state_layout


class Stepped(Protocol):
    """What a fixed-rate run uses of its controller."""

    n: int
    m: int
    r: int
    dt: float
    t: float
    learning: CompositeLearning
    reg: Regressors
    damping: Damping

    @property
    def excitation(self) -> Excitation | None:
        """The frozen excitation data, or None."""

    def take_record(self, record: np.ndarray, tau: np.ndarray, t: float, projected: int) -> None:
        """Take a compiled tick's record."""

    def resume_compiled(self, state: np.ndarray, record: np.ndarray, t: float, ticks: int) -> None:
        """Take the state compiled ticks left."""


class FixedRateRun:
    """Ticks ``t₀ + k / rate`` of one run of the compiled update.

    Args:
        controller: The controller (after its ``reset``).
        reference: ``x_r(t)`` (a trajectory or any callable; sampled ahead).
        t0: Time of the first tick [s].
    """

    block = 1000  # reference samples computed at a time

    def __init__(self, controller: Stepped, reference: Callable[[float], np.ndarray], t0: float):
        self.c = controller
        n, m, r = controller.n, controller.m, controller.r
        self.reference = vectorised(reference)
        self.t0 = t0
        self.k = 0
        self.started = False
        self._samples = np.zeros((0, m))
        self._first = 0
        self.t, self.q, self.dq = np.zeros(1), np.zeros(n), np.zeros(n)
        self.f, self.x_r = np.zeros(m), np.zeros(m)
        self.tau = np.zeros(n)
        self.record = np.zeros(record_layout(n, m, r).size)
        self._projected = record_layout(n, m, r).slices["projected"].start
        self.regression_row = np.zeros(n * r + n)
        self.params = np.zeros(0)
        self.state = np.zeros(0)
        self.regression = True
        self.lean_size = state_layout(n, m, r, False).size
        self._kernels: dict[bool, tuple[Kernel, np.ndarray, np.ndarray]] = {}
        self.stride, self.whole = controller.learning.blocks(controller.dt)
        self.rows = np.zeros((self.stride, n * r + n))
        self.times = np.zeros(self.stride)
        self.buffered = 0
        self.upcoming()  # a reference that is no x_r(t) is refused by start, not the first step

    def upcoming(self) -> tuple[float, np.ndarray]:
        """Time and reference of the next tick, checked; nothing is counted.

        Raises:
            InputError: A reference that does not give (m,) numbers per time,
                or not finite at this tick.
        """
        k, m = self.k, self.c.m
        if not self._first <= k < self._first + len(self._samples):
            times = self.t0 + self.c.dt * np.arange(k, k + self.block)
            try:
                samples = np.asarray(self.reference(times), dtype=float)
            except (TypeError, ValueError) as e:
                raise InputError(f"the reference x_r(t) must give ({m},) numbers: {e}") from None
            if samples.ndim < 1 or len(samples) != self.block or samples[0].size != m:
                shape = samples.shape[1:] if samples.ndim and len(samples) == self.block else ()
                raise InputError(f"the reference x_r(t) must give shape ({m},); got {shape}")
            self._first, self._samples = k, samples.reshape(self.block, m)
        t, x_r = self.t0 + k * self.c.dt, self._samples[k - self._first]
        if not np.all(np.isfinite(x_r)):
            raise InputError(
                f"the reference x_r(t) is not finite at t = {t:.6g} s: {show(x_r)}; "
                "the tick was not run (give a finite reference)"
            )
        return t, x_r

    def next_tick(self) -> tuple[float, np.ndarray]:
        """Time and reference of the next tick (:meth:`upcoming`); counts it."""
        t, x_r = self.upcoming()
        self.k += 1
        return t, x_r

    def begin(self) -> None:
        """Take the constants and the state the first (reference) tick left."""
        self.regression = self.c.excitation is None
        self.params = pack_parameters(self.c)
        self.state = pack_state(self.c, self.regression)
        self._kernels.clear()
        self.started = True

    def _kernel(self) -> tuple[Kernel, np.ndarray, np.ndarray]:
        """The update kernel of the current regime with its state buffers (in, out), bound."""
        regression = self.regression
        if regression not in self._kernels:
            c = self.c
            kernel = Kernel(update_function(c.reg, c.n, c.m, regression, c.damping))
            size = state_layout(self.c.n, self.c.m, self.c.r, regression).size
            state_in, state_out = np.zeros(size), np.zeros(size)
            for i, a in enumerate((self.t, self.q, self.dq, self.f, self.x_r, state_in)):
                kernel.bind_input(i, a)
            kernel.bind_input(6, self.params)
            kernel.bind_output(0, state_out)
            kernel.bind_output(1, self.tau)
            kernel.bind_output(2, self.record)
            if regression:
                kernel.bind_output(3, self.regression_row)
            self._kernels[regression] = (kernel, state_in, state_out)
        return self._kernels[regression]

    def step(self, q: np.ndarray, dq: np.ndarray, f: np.ndarray) -> np.ndarray:
        """One compiled tick; the controller takes its record. Returns the torque (a copy)."""
        c = self.c
        t, x_r = self.next_tick()
        if self.regression and c.excitation is not None:  # reached at the last check
            self.params[:] = pack_parameters(c)
            self.state = self.state[: self.lean_size].copy()
            self.regression = False
        kernel, state_in, state_out = self._kernel()
        state_in[:] = self.state
        self.t[0] = t
        self.q[:] = q
        self.dq[:] = dq
        self.f[:] = f
        self.x_r[:] = x_r
        kernel()
        self.state = state_out
        tau = self.tau.copy()
        record = self.record.copy()  # the controller's attributes are views of it
        c.take_record(record, tau, t, int(record[self._projected]))
        if self.regression:
            self.rows[self.buffered] = self.regression_row
            self.times[self.buffered] = t
            self.buffered += 1
            if self.buffered == self.stride:
                c.learning.record_rows(self.times, self.rows, c.dt, self.whole)
                self.buffered = 0
        return tau

    def hand_back(self) -> None:
        """Give the state of the last compiled tick back to the controller's reference tick."""
        if not self.started or self.k <= 1:
            return  # only the reference tick ran
        if self.buffered:
            count, self.buffered = self.buffered, 0
            self.c.learning.record_rows(self.times[:count], self.rows[:count], self.c.dt, False)
        self.c.resume_compiled(self.state, self.record, self.c.t, 0)
