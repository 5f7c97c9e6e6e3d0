"""Benchmark: BLAS threads in the control loop, with the other core idle and busy.

On a 12-joint chain (``bench/chains.py``, r = 78 base parameters, the wall
case of ``bench_controller.py``), before excitation, every excitation check
multiplies a 78 × (ticks · n) block by its transpose and factors the 78 × 78
window. OpenBLAS spreads both over every core; when another process holds
one, its threads wait for it. ilc-pin pins those products to one BLAS thread
(``ilc_pin.threads.one_blas_thread``). This benchmark measures, in one run:

* ``controller.step`` [µs], median of batches, with the pin and without it
  (``one_blas_thread`` replaced by a no-op), the other core idle;
* the same with the other core busy (a process spinning on it);
* the check's product ``A @ A.T`` alone [ms], on the machine's threads and on one.

Target of the learner issue: with the other core busy, ``controller.step``
within 2× of its idle time (it was 37 → 400 µs without the pin).

Run: ``python bench/bench_blas.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import sys
import time

import numpy as np
from bench_controller import wall_case
from chains import chain_arm
from threadpoolctl import threadpool_limits
from timing import median_iqr, per_call_us

import ilc_pin.control.excitation as excitation

JOINTS = 12


def step_us(case, repeats: int) -> tuple[float, float]:  # noqa: ANN001
    """``controller.step`` of a fresh controller (checks every period, never excited) [µs]."""
    controller = case.make_controller()
    n, m = case.arm.nv, case.arm.task_dim
    q, dq, f = case.q0, np.zeros(n), np.zeros(m)
    controller.start(q, dq, case.reference)
    return per_call_us(lambda: controller.step(q, dq, f), repeats, inner=500)


def product_ms(r: int, columns: int, repeats: int, threads: int | None) -> tuple[float, float]:
    """``A @ A.T`` for A of shape (r, columns) [ms], on ``threads`` BLAS threads (None: all)."""
    A = np.random.default_rng(0).normal(size=(r, columns))
    limit = contextlib.nullcontext() if threads is None else threadpool_limits(threads, "blas")
    with limit:
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(20):
                A @ A.T
            samples.append((time.perf_counter() - start) / 20 * 1e3)
    return median_iqr(samples)


@contextlib.contextmanager
def busy_core():
    """A process spinning on a core for the duration of the block."""
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        yield
    finally:
        spinner.kill()
        spinner.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    arm = chain_arm(JOINTS)
    case = wall_case(f"chain-{JOINTS}", arm, np.tile([0.2, 0.8, -1.6], JOINTS)[:JOINTS])
    controller = case.make_controller()
    r = controller.r
    ticks = round(controller.gains.excitation_check_period * controller.gains.rate)
    pinned = excitation.one_blas_thread
    rows = {}
    for load, context in (("idle", contextlib.nullcontext), ("busy", busy_core)):
        with context():
            rows[f"controller.step, pinned, other core {load} [µs]"] = step_us(case, args.repeats)
            excitation.one_blas_thread = contextlib.nullcontext  # type: ignore[assignment]
            try:
                rows[f"controller.step, unpinned, other core {load} [µs]"] = step_us(
                    case, args.repeats
                )
            finally:
                excitation.one_blas_thread = pinned
            for threads in (None, 1):
                label = "all threads" if threads is None else "1 thread"
                rows[f"A @ A.T ({r} × {ticks * JOINTS}), {label}, other core {load} [ms]"] = (
                    product_ms(r, ticks * JOINTS, args.repeats, threads)
                )
    print(f"{JOINTS}-joint chain, r = {r}, an excitation check every {ticks} ticks")
    for label, (median, iqr) in rows.items():
        print(f"  {label:<62} {median:9.3f}  (IQR {iqr:.3f})")
    idle = rows["controller.step, pinned, other core idle [µs]"][0]
    busy = rows["controller.step, pinned, other core busy [µs]"][0]
    unpinned = rows["controller.step, unpinned, other core busy [µs]"][0]
    print(
        f"ratios, other core busy: pinned/idle = {busy / idle:.2f}   "
        f"unpinned/pinned = {unpinned / busy:.2f}"
    )


if __name__ == "__main__":
    main()
