"""Benchmark: ``controller.step`` as a robot's 1 kHz loop sees it, every tick, from a cold cache.

On the Panda pressing a wall (panda-wall, θ 3 cm into it), with the plant
(RK4 on Pinocchio's ABA) outside the timing:

* ``start`` with a cold cache (the compile a first use pays, once per arm)
  and again with a warm one;
* 10,000 consecutive steps, the first after ``start`` included: median,
  p99, p99.9 and max [µs], and the median of the ticks before excitation
  (with the regression filters) and after it (lean); for a first trial
  (cold and warm cache) and a later one (excitation reached before);
* a Drake user's operational-space step on the same Panda from Python
  (``bench/drake_peer.py``), timed in the same run, and the ratio of its
  median to ours.

Targets (on an idle core): median ≤ 12 µs, p99.9 ≤ 100 µs, max ≤ 500 µs,
and at least 2.5× faster than the Drake step. This machine's speed varies by
up to 2× over a day: compare the ratios of one run, not runs.

Run: ``python bench/bench_realtime.py [--steps N] [--warm]``
(``--warm``: keep the user's cache instead of a fresh one).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from ilc_pin.control.excitation import Excitation
from ilc_pin.control.state import ControllerState
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.hardware.loop import PRIORITY
from ilc_pin.integrators import rk4_step
from ilc_pin.sim.trial import interaction, plant_acceleration
from ilc_pin.threads import realtime_thread


def closed_loop_step_times(steps: int, excited: bool = False) -> dict[str, float | bool]:
    """Time ``start`` and every ``step`` of one long wall-pressing run; the plant is not timed.

    With ``excited``, the controller starts with excitation data (as every
    trial after the one that reached ``T_e``): the lean update throughout.
    A wall push alone does not excite the Panda's 43 base parameters, so the
    data are set here (an identity ``Q_e``; the step's cost does not depend
    on their values).
    """
    setup = build(Scenario.load("panda-wall"))
    arm, controller = setup.true_arm, setup.controller()
    if excited:
        r = controller.r
        data = Excitation(1.0, np.eye(r), np.zeros(r))
        controller.load_state(ControllerState(controller.psi, data))
    reference = setup.reference.at(np.array([0.06, 0.0, 0.0]))
    q, dq = setup.q0.copy(), np.zeros(arm.nv)
    contact = interaction(arm.task_position_and_jacobian, setup.environment.force, setup.origin)
    dt = controller.dt
    clock = time.perf_counter
    begin = clock()
    controller.start(q, dq, reference, duration=steps * dt)
    start_s = clock() - begin
    times, lean = np.zeros(steps), np.zeros(steps, dtype=bool)
    with realtime_thread(PRIORITY) as fifo:  # as run_trial runs a robot's loop
        for k in range(steps):
            _, _, f, _ = contact(q, dq, k * dt)
            begin = clock()
            controller.step(q, dq, f)
            times[k] = clock() - begin
            lean[k] = controller.excitation is not None
            accel = plant_acceleration(arm.forward_dynamics, contact, controller.tau_held, 0.0)
            q, dq = rk4_step(accel, q, dq, k * dt, dt)
    us = times * 1e6
    return dict(
        start_s=start_s, median=float(np.median(us)), p99=float(np.percentile(us, 99)),
        p999=float(np.percentile(us, 99.9)), max=float(us.max()), first=float(us[0]),
        regression=float(np.median(us[~lean])) if (~lean).any() else float("nan"),
        lean=float(np.median(us[lean])) if lean.any() else float("nan"),
        excited_at=float(np.argmax(lean) * dt) if lean.any() else float("nan"), fifo=fifo,
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--warm", action="store_true", help="keep the user's cache")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        if not args.warm:
            os.environ["ILC_PIN_CACHE"] = cache
        cold = closed_loop_step_times(args.steps)
        warm = closed_loop_step_times(args.steps)
        later = closed_loop_step_times(args.steps, excited=True)
    where = "under SCHED_FIFO, the garbage collector off" if cold["fifo"] else "at normal priority"
    print(f"controller.step on the Panda, {args.steps} steps of a wall-pressing run [µs], {where}")
    print(f"  start: {cold['start_s']:.1f} s cold cache, {warm['start_s'] * 1e3:.0f} ms warm")
    print("  run    median    p99  p99.9     max  first  regression  lean  (T_e)")
    for name, r in (("cold", cold), ("warm", warm), ("later", later)):
        print(
            f"  {name:5} {r['median']:7.1f} {r['p99']:6.1f} {r['p999']:6.1f} {r['max']:7.1f} "
            f"{r['first']:6.1f} {r['regression']:11.1f} {r['lean']:5.1f}  ({r['excited_at']:.2f} s)"
        )
    try:
        from drake_peer import drake_step_us
    except ImportError as e:
        print(f"  Drake peer skipped: {e}")
        return
    drake, _ = drake_step_us(repeats=20)  # right after the later trial's run
    print(
        f"  Drake's operational-space step from Python: {drake:.1f} µs, "
        f"{drake / later['median']:.2f}x a later trial's step (lean, the same regime: no "
        f"learning), {drake / cold['median']:.2f}x a first trial's (with the regression filters)"
    )


if __name__ == "__main__":
    main()
