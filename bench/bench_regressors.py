"""Benchmark: regressor build time (fresh and cached) and per-call cost.

For the paper's 2-link arm and Panda, prints

* the build time of all regressors into an empty cache, and the reload time
  from that cache, for both backends (compiled C and CasADi's VM);
* the median and interquartile range of one call of each regressor through
  ``ilc_pin.Regressors`` (NumPy in, NumPy out), beside Pinocchio's
  ``computeJointTorqueRegressor`` (which computes ``Y(q, v, a)`` only, the
  ``v_r = v`` special case of the Slotine–Li regressor) timed in the same run.

Run: ``python bench/bench_regressors.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np
import pinocchio as pin
from timing import per_call_us

import ilc_pin
from ilc_pin.symbolic.regressors import regressors

ARMS = {
    "two_link_planar": dict(ee_frame="ee", task="xy", gravity=(0.0, -9.81, 0.0)),
    "panda": dict(ee_frame="panda_hand", task="xyz"),
}


def bench_arm(name: str, options: dict, repeats: int) -> None:
    """Print build and per-call figures for one arm."""
    arm = ilc_pin.Arm.from_robot(name, **options)
    print(f"\n== {name}: {arm.nv} joints, task {arm.task}, {10 * arm.n_bodies} parameters")
    regs = {}
    for backend in ("vm", "compiled"):
        cache = tempfile.mkdtemp(prefix=f"ilc-pin-bench-{backend}-")  # empty cache per backend
        fresh = regressors(arm, backend=backend, cache_dir=cache)
        cached = regressors(arm, backend=backend, cache_dir=cache)
        assert not fresh.from_cache and cached.from_cache
        print(
            f"build {backend:<8} fresh {fresh.seconds:7.3f} s   "
            f"cached reload {cached.seconds * 1e3:7.1f} ms"
        )
        regs[backend] = cached
    rng = np.random.default_rng(0)
    q = arm.random_configuration(rng)
    v, vr, ar = rng.normal(size=(3, arm.nv))
    a, b = rng.normal(size=(2, arm.task_dim))
    print(f"{'call':<28}{'median µs':>12}{'IQR µs':>10}{'vs pinocchio':>15}")
    t_pin, iqr = per_call_us(
        lambda: pin.computeJointTorqueRegressor(arm.model, arm.data, q, v, ar),
        repeats,
    )
    print(f"{'pin.computeJointTorqueRegressor':<28}{t_pin:12.2f}{iqr:10.2f}{1.0:15.2f}")
    for backend, reg in regs.items():
        calls = {
            "slotine_li": lambda reg=reg: reg.slotine_li(q, v, vr, ar),
            "slotine_li_base": lambda reg=reg: reg.slotine_li_base(q, v, vr, ar),
            "momentum": lambda reg=reg: reg.momentum(q, v),
            "filtered_bias": lambda reg=reg: reg.filtered_bias(q, v),
        }
        if not arm.is_redundant:
            calls["task"] = lambda reg=reg: reg.task(q, v, a, b)
        for label, f in calls.items():
            t, iqr = per_call_us(f, repeats)
            print(f"{label + ' [' + backend + ']':<28}{t:12.2f}{iqr:10.2f}{t / t_pin:15.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    for name, options in ARMS.items():
        bench_arm(name, options, args.repeats)


if __name__ == "__main__":
    main()
