"""One BLAS thread for the control loop's matrix products, and a real-time thread for its loop.

NumPy's OpenBLAS spreads a product over every core. In a control loop that
costs more than it gains: the matrices are small (a 12-joint chain has
r = 78 base parameters), and when another process holds a core, the BLAS
threads wait for it. The 78 × 78 product of an excitation check then took
7.3 ms instead of 0.29 ms. So the loops ilc-pin runs pin BLAS to one
thread while they run (:func:`one_blas_thread`, with ``threadpoolctl``):
each trial, and each excitation check of the controller, however it is
called. NumPy work outside them keeps its threads.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import os
import threading
from collections.abc import Iterator

from threadpoolctl import ThreadpoolController

_state = threading.local()


@functools.cache
def _pools() -> ThreadpoolController:
    return ThreadpoolController()


def libraries_loaded() -> None:
    """Say that a library with a BLAS of its own was loaded (SciPy's): the next limit covers it.

    The pools are found once, when first limited; one loaded later would
    otherwise keep all its threads inside :func:`one_blas_thread`.
    """
    _pools.cache_clear()


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS on one thread inside the block; nested blocks cost nothing more (about 0.2 µs).

    Setting the limit costs about 8 µs, so it belongs around a loop or an
    occasional step (an excitation check), not around every tick.
    """
    if getattr(_state, "limited", False):
        yield
        return
    _state.limited = True
    try:
        with _pools().limit(limits=1, user_api="blas"):
            yield
    finally:
        _state.limited = False


class PinnedBlas:
    """BLAS on one thread from creation until :meth:`release`: for a run that spans many calls.

    A real-time run (``controller.start`` to its end) pins BLAS once, so that
    its excitation work (:func:`one_blas_thread` blocks, nested inside) pays
    nothing per call. While pinned, every BLAS call of the process runs on
    one thread.
    """

    def __init__(self) -> None:
        self._limiter = None
        if not getattr(_state, "limited", False):
            self._limiter = _pools().limit(limits=1, user_api="blas")
            _state.limited = True

    def release(self) -> None:
        """Give BLAS its threads back (once; later calls do nothing)."""
        if self._limiter is not None:
            self._limiter.restore_original_limits()
            self._limiter = None
            _state.limited = False


@contextlib.contextmanager
def realtime_thread(priority: int | None) -> Iterator[bool]:
    """The block with the garbage collector off and, when granted, ``SCHED_FIFO`` at ``priority``.

    Yields whether the scheduler was granted (root or ``CAP_SYS_NICE`` on
    Linux); without it the thread runs as before. Both are undone after the block.
    """
    collecting = gc.isenabled()
    gc.disable()
    before = None
    if priority is not None and hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            before = (policy, param)
    try:
        yield before is not None
    finally:
        if before is not None:
            os.sched_setscheduler(0, *before)
        if collecting:
            gc.enable()
