"""BLAS on one thread inside the control loop (ilc_pin.threads), and only there."""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_info

import ilc_pin.control.excitation as excitation
from ilc_pin.threads import one_blas_thread


def blas_threads() -> list[int]:
    return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]


def test_one_blas_thread_inside_and_the_caller_threads_restored_after() -> None:
    before = blas_threads()
    assert before, "NumPy's BLAS is loaded, so there is a pool to limit"
    with one_blas_thread():
        assert blas_threads() == [1] * len(before)
        with one_blas_thread():  # nested: still one, and leaving it keeps the outer limit
            assert blas_threads() == [1] * len(before)
        assert blas_threads() == [1] * len(before)
    assert blas_threads() == before


def test_an_excitation_check_runs_on_one_thread(monkeypatch) -> None:
    """The Cholesky of the check (eq. 31) is called inside the limit, whatever the caller."""
    seen: list[list[int]] = []
    cholesky = excitation.cholesky_factor()

    def probe(a: np.ndarray, **options) -> tuple:
        seen.append(blas_threads())
        return cholesky(a, **options)

    monkeypatch.setattr(excitation, "cholesky_factor", lambda: probe)
    Q = np.diag([2.0, 3.0, 4.0])
    assert excitation.excited(Q, 1.0) and not excitation.excited(Q, 2.5)
    assert len(seen) == 2 and all(threads and set(threads) == {1} for threads in seen)


def test_a_run_pins_every_blas_to_one_thread_and_gives_them_back() -> None:
    """While controller.start's run is on, SciPy's LAPACK too; after it, even unstepped."""
    from ilc_pin.experiment.scenario import Scenario
    from ilc_pin.experiment.setup import build

    s = build(Scenario.load("paper-s1-ks100"))
    before = blas_threads()
    for steps in (1, 0):
        c = s.controller()
        c.start(s.q0, np.zeros(2), s.reference.at(s.theta0))
        for _ in range(steps):
            c.step(s.q0, np.zeros(2), np.zeros(2))
        assert set(blas_threads()) == {1}  # numpy's and scipy's pools alike
        c.reset(s.q0, np.zeros(2))  # the run ends
        assert blas_threads()[: len(before)] == before
