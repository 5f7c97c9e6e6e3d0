"""Benchmark: one controller tick and one closed-loop step (controller + plant).

For the paper's 2-link arm and Panda, prints the median and interquartile
range of

* ``controller.step`` alone (the CasADi tick, the update law, the filters);
* one closed-loop step of :func:`ilc_pin.simulate.simulate`: a tick plus the
  plant's 4 RK4 substeps, the environment and the logging (a 1 s trial
  divided by its 1000 steps);
* Pinocchio's ``aba`` in the same run, as a yardstick of the primitives.

Run: ``python bench/bench_controller.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pinocchio as pin
from timing import median_iqr, per_call_us

import ilc_pin
from ilc_pin.controller import AdaptiveImpedanceController, ControllerGains
from ilc_pin.environment import NoEnvironment
from ilc_pin.impedance import TargetImpedance
from ilc_pin.simulate import simulate

CASES = {
    "two_link_planar": dict(
        load=dict(ee_frame="ee", task="xy", gravity=(0.0, -9.81, 0.0)),
        q0=[np.pi / 3, -2 * np.pi / 3],
        impedance=(0.1, 0.5, 0.6),
    ),
    "panda": dict(
        load=dict(ee_frame="panda_hand", task="xyz"),
        q0=[0, -0.785, 0, -2.356, 0, 1.571, 0.785],
        impedance=(1.0, 40.0, 300.0),
    ),
}


def bench(name: str, case: dict, repeats: int) -> None:
    arm = ilc_pin.Arm.from_robot(name, **case["load"])
    q0 = np.array(case["q0"], dtype=float)
    imp = TargetImpedance.create(*case["impedance"], arm.task_dim)
    ctrl = AdaptiveImpedanceController(
        arm,
        imp,
        arm.estimated_parameters(0.5),
        ControllerGains(adaptation=10.0),
        origin=arm.task_position(q0),
    )

    def reference(t: float) -> np.ndarray:
        return 0.02 * np.sin(t) * np.ones(arm.task_dim)

    ctrl.reset(q0, np.zeros(arm.nv))
    f, dq = np.zeros(arm.task_dim), np.zeros(arm.nv)
    clock = [0.0]

    def tick() -> None:
        clock[0] += ctrl.dt
        ctrl.tick(clock[0], q0, dq, f, reference(clock[0]))

    ticks = per_call_us(tick, repeats)
    aba = per_call_us(lambda: pin.aba(arm.model, arm.data, q0, dq, dq), repeats)
    steps = []
    for _ in range(max(3, repeats // 6)):
        start = time.perf_counter()
        run = simulate(
            arm, ctrl, NoEnvironment(arm.task_dim), reference, 1.0, q0, record_lyapunov=False
        )
        steps.append((time.perf_counter() - start) / len(run.t) * 1e6)
    print(
        f"\n== {name}: {arm.nv} joints, task {arm.task}, {ctrl.r} base parameters, "
        f"{ctrl.reg.backend} backend"
    )
    print(f"{'':<34}{'median µs':>12}{'IQR µs':>10}")
    for label, (med, iqr) in (
        ("controller tick", ticks),
        ("closed-loop step (tick + 4 RK4)", median_iqr(steps)),
        ("pin.aba (one call)", aba),
    ):
        print(f"{label:<34}{med:12.1f}{iqr:10.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    for name, case in CASES.items():
        bench(name, case, args.repeats)


if __name__ == "__main__":
    main()
