"""Calling CasADi functions on NumPy arrays without copies or conversions.

``Function.__call__`` converts every argument to a ``DM`` and back, which
costs tens of microseconds; a function buffer reads and writes NumPy memory
directly. :class:`Evaluator` copies its results out (safe to keep);
:class:`CompilingEvaluator` starts in CasADi's virtual machine and compiles
only when it is called often; :class:`Kernel` binds arrays to the inputs and
outputs once, for hot loops.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from ..errors import IlcPinError


class Evaluator:
    """Calls a CasADi function on NumPy arrays through preallocated buffers.

    ``Function.__call__`` converts every argument to a ``DM`` and back, which
    costs tens of microseconds; a function buffer reads and writes NumPy
    memory directly. Results are copies, safe to keep: a vector for a
    column output, a (rows, cols) matrix otherwise, and a tuple of those for
    a function with several outputs.

    Args:
        f: A function with dense inputs and dense outputs.
    """

    def __init__(self, f: ca.Function):
        self.name = f.name()
        self._inputs = [np.zeros(f.numel_in(i)) for i in range(f.n_in())]
        self._outputs: list[np.ndarray] = []
        self._vector: list[bool] = []
        for i in range(f.n_out()):
            rows, cols = f.size_out(i)
            self._outputs.append(np.zeros((cols, rows)))  # CasADi stores column-major
            self._vector.append(cols == 1)
        self._buffer, self._evaluate = f.buffer()
        for i, a in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        for i, out in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(out))  # type: ignore[call-arg, arg-type]

    def __call__(self, *args: np.ndarray) -> Any:
        """Evaluate at NumPy arguments (flattened column-major, as CasADi reads them)."""
        if len(args) != len(self._inputs):
            raise IlcPinError(f"{self.name} takes {len(self._inputs)} arguments, got {len(args)}")
        for i, (a, target) in enumerate(zip(args, self._inputs, strict=True)):
            if type(a) is np.ndarray and a.shape == target.shape:
                target[:] = a  # the common case, without conversions
                continue
            a = np.asarray(a, dtype=float).ravel(order="F")
            if a.shape != target.shape:
                raise IlcPinError(
                    f"{self.name}: argument {i} must have {target.size} entries, got {a.size}"
                )
            target[:] = a
        self._evaluate()
        results = [
            out[0].copy() if vector else out.T.copy()
            for out, vector in zip(self._outputs, self._vector, strict=True)
        ]
        return results[0] if len(results) == 1 else tuple(results)


class CompilingEvaluator:
    """An :class:`Evaluator` of a symbolic function that switches to its compiled form when used.

    The first ``after`` calls evaluate ``symbolic`` in CasADi's virtual
    machine; the next one asks ``compiled()`` for the compiled function (a
    build the first time) and uses it from then on. A caller that needs a
    function a few times never waits for a compiler; one in a loop pays the
    virtual machine for ``after`` calls. The two give the same numbers.

    Args:
        symbolic: The ``SX`` function.
        compiled: Its compiled form (called once, when needed).
        after: Calls in the virtual machine before compiling.
    """

    def __init__(self, symbolic: ca.Function, compiled: Callable[[], ca.Function], after: int):
        self._evaluator = Evaluator(symbolic)
        self._compiled: Callable[[], ca.Function] | None = compiled
        self._left = int(after)

    def __call__(self, *args: np.ndarray) -> Any:
        """Evaluate at NumPy arguments, as :meth:`Evaluator.__call__`."""
        if self._compiled is not None:
            if self._left <= 0:
                self._evaluator, self._compiled = Evaluator(self._compiled()), None
            self._left -= 1
        return self._evaluator(*args)


class Kernel:
    """A CasADi function evaluated in place, on NumPy arrays bound to its inputs and outputs.

    For the hot loops: no argument is copied or converted, so a call costs the
    function itself plus about a microsecond. Bound arrays must be C-contiguous
    float64 with the function's number of entries (a matrix argument is read
    column-major, so an array of shape (cols, rows) maps onto it directly).

    Args:
        f: A function with dense inputs and outputs.
    """

    def __init__(self, f: ca.Function):
        self.function = f
        self._buffer, self._evaluate = f.buffer()
        self._bound: dict[tuple[str, int], np.ndarray] = {}

    def bind_input(self, i: int, array: np.ndarray) -> None:
        """Read input ``i`` from ``array`` at every call."""
        self._check(array, self.function.numel_in(i), f"input {i}")
        self._bound["in", i] = array
        self._buffer.set_arg(i, memoryview(array))  # type: ignore[call-arg, arg-type]

    def bind_output(self, i: int, array: np.ndarray) -> None:
        """Write output ``i`` into ``array`` at every call."""
        self._check(array, self.function.numel_out(i), f"output {i}")
        self._bound["out", i] = array
        self._buffer.set_res(i, memoryview(array))  # type: ignore[call-arg, arg-type]

    def __call__(self) -> None:
        """Evaluate: read the bound inputs, write the bound outputs."""
        self._evaluate()

    @property
    def evaluate(self) -> Callable[[], None]:
        """The evaluation itself, to call without this object's frame (a hot loop's ~0.1 µs)."""
        return self._evaluate

    def _check(self, array: np.ndarray, size: int, what: str) -> None:
        if array.dtype != np.float64 or not array.flags.c_contiguous or array.size != size:
            raise IlcPinError(
                f"{self.function.name()} {what} needs a contiguous float64 array of {size} "
                f"entries, got {array.dtype} of shape {array.shape}"
            )
