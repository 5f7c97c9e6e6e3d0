"""Benchmark: the compiled closed loop against Pinocchio's primitives and a NumPy baseline.

For the paper's 2-link arm, ``ur5`` and Panda, prints the median and
interquartile range of

* (a) ``controller.step(q, q̇, f)``, the fixed-rate tick (after excitation,
  the regime of every trial but the first; and before it, with the
  regression filters);
* (b) one closed-loop step of the compiled trial (the plant's RK4 step with
  4 ABA and 4 Jacobians, the environment, the controller tick), timed inside
  the trial: the driver's time divided by its ticks;
* (c) one whole 4 s trial at 1 kHz through ``simulate`` (the later trials,
  and the first one, which reaches excitation);
* (d) the Pinocchio primitives one step needs, each timed in this run: 4
  ``aba`` + 5 frame Jacobians + 1 joint-torque regressor (the limit);
* (e) the same step written plainly in NumPy with a Pinocchio call per
  primitive (``bench/baseline.py``), and the reference path of
  ``simulate(engine="python")`` per step;

with the ratios (b)/(d) and (e)/(b). Then a scaling table over generated
serial chains of 2, 4, 7 and 12 joints (``bench/chains.py``), with the
exponent of the growth of (b) with the joint count.

Run: ``python bench/bench_controller.py [--repeats N] [--joints 2 4 7 12] [--cold]``
(``--cold``: a fresh cache, so the build column shows what a first use costs).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from baseline import BaselineStep
from chains import chain_arm
from timing import median_iqr, per_call_us

import ilc_pin
from ilc_pin.control.controller import AdaptiveImpedanceController
from ilc_pin.control.gains import ControllerGains
from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.environments import Environment, Wall
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.sim.compiled_step import CompiledLoop, compiled_loop
from ilc_pin.sim.engines import simulate
from ilc_pin.trajectory import Bezier


@dataclass
class Case:
    """One arm with a controller, an environment and a 4 s reference."""

    name: str
    arm: ilc_pin.Arm
    make_controller: Callable[[], AdaptiveImpedanceController]
    environment: Environment
    reference: Callable[[float], np.ndarray]
    q0: np.ndarray
    duration: float = 4.0


def scenario_case(name: str, theta: np.ndarray | None = None) -> Case:
    s = build(Scenario.load(name))
    reference = s.reference.at(s.theta0 if theta is None else theta)
    return Case(name, s.true_arm, s.controller, s.environment, reference, s.q0)


def wall_case(name: str, arm: ilc_pin.Arm, q0: np.ndarray) -> Case:
    """A position task pressing 3 cm into a wall 5 cm ahead, like panda-wall."""
    m = arm.task_dim
    imp = TargetImpedance.create(1.0, 40.0, 300.0, m)
    origin = arm.task_position(q0)

    def make_controller() -> AdaptiveImpedanceController:
        return AdaptiveImpedanceController(
            arm, imp, arm.estimated_parameters(0.5), ControllerGains(K1=10.0, adaptation=10.0),
            origin=origin,
        )  # fmt: skip

    ahead = np.eye(m)[0]
    reference = Bezier(np.zeros(m), 0.08 * ahead, 2, 4.0).at(np.zeros(m))
    wall = Wall(0.05 * ahead, -ahead, stiffness=2000.0, damping=10.0)
    return Case(name, arm, make_controller, wall, reference, q0)


def timed_runs(loop: CompiledLoop) -> list[tuple[bool, float, int]]:
    """Wrap ``loop.run`` to record (regression, seconds, ticks) of every call."""
    calls: list[tuple[bool, float, int]] = []
    run = loop.run

    def timed(regression: bool, z, U, P, record, regression_out) -> None:  # noqa: ANN001
        start = time.perf_counter()
        run(regression, z, U, P, record, regression_out)
        calls.append((regression, time.perf_counter() - start, len(U)))

    loop.run = timed  # type: ignore[method-assign]
    return calls


def trial(case: Case, controller: AdaptiveImpedanceController, engine: str = "auto"):  # noqa: ANN201
    return simulate(
        case.arm, controller, case.environment, case.reference, case.duration, case.q0,
        record_lyapunov=False, engine=engine,
    )  # fmt: skip


def measure(case: Case, repeats: int) -> dict[str, tuple[float, float]]:
    """Every figure of the module docstring for one case [µs, or ms for trials]."""
    arm, n = case.arm, case.arm.nv
    start = time.perf_counter()
    controller = case.make_controller()
    loop = compiled_loop(controller, arm, case.environment, 1)
    setup_s = time.perf_counter() - start
    calls = timed_runs(loop)
    results: dict[str, tuple[float, float]] = {}

    # (c) and (b): whole trials; the first of each fresh controller reaches excitation
    first, later, step_lean, step_regression = [], [], [], []
    for _ in range(max(3, repeats // 4)):
        controller = case.make_controller()
        for k in range(3):
            calls.clear()
            clock = time.perf_counter()
            rollout = trial(case, controller)
            (first if k == 0 else later).append((time.perf_counter() - clock) * 1e3)
            assert rollout.status == "ok", rollout.reason
            for regression, seconds, ticks in calls:
                (step_regression if regression else step_lean).append(seconds / ticks * 1e6)
    excited = controller.excitation is not None
    results["(c) trial, later [ms]"] = median_iqr(later)
    results["(c) trial, first [ms]"] = median_iqr(first)
    if step_lean:
        results["(b) step, excited"] = median_iqr(step_lean)
    if step_regression:
        results["(b) step, before excitation"] = median_iqr(step_regression)

    # (a): the fixed-rate tick, from an excited controller and from a fresh one
    q, dq, f = case.q0, np.zeros(n), np.zeros(arm.task_dim)
    if excited:
        controller.start(q, dq, case.reference)
        results["(a) controller.step, excited"] = per_call_us(
            lambda: controller.step(q, dq, f), repeats
        )
    fresh = case.make_controller()
    fresh.start(q, dq, case.reference)
    results["(a) controller.step, before excitation"] = per_call_us(
        lambda: fresh.step(q, dq, f), repeats
    )

    # (d): the primitives, in this run
    model, data, frame = arm.model, arm.data, arm.ee_frame_id
    v = np.full(n, 0.1)
    aba = per_call_us(lambda: pin.aba(model, data, q, v, v), repeats)
    jac = per_call_us(
        lambda: pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED), repeats
    )
    regressor = per_call_us(lambda: pin.computeJointTorqueRegressor(model, data, q, v, v), repeats)
    results["    pin.aba"] = aba
    results["    pin.computeFrameJacobian"] = jac
    results["    pin.computeJointTorqueRegressor"] = regressor
    total = 4 * aba[0] + 5 * jac[0] + regressor[0]
    spread = 4 * aba[1] + 5 * jac[1] + regressor[1]
    results["(d) primitives: 4 aba + 5 J + 1 regressor"] = (total, spread)

    # (e): the NumPy + Pinocchio baseline and the reference path
    baseline = BaselineStep(case.make_controller(), arm, case.environment)
    baseline.reset(case.q0, np.zeros(n))
    x_r = np.asarray(case.reference.sample(1e-3 * np.arange(int(case.duration * 1e3) + 1)))  # type: ignore[attr-defined]
    state = {"k": 0, "q": case.q0.copy(), "dq": np.zeros(n)}

    def baseline_step() -> None:
        k = state["k"] % len(x_r)
        state["q"], state["dq"], _ = baseline.step(k * 1e-3, state["q"], state["dq"], x_r[k])
        state["k"] += 1

    results["(e) baseline step (NumPy + Pinocchio)"] = per_call_us(baseline_step, repeats, inner=50)
    reference_steps = []
    for _ in range(2):
        controller = case.make_controller()
        clock = time.perf_counter()
        rollout = trial(case, controller, engine="python")
        reference_steps.append((time.perf_counter() - clock) / len(rollout.t) * 1e6)
    results["(e) reference simulate(engine='python') per step"] = (
        float(np.median(reference_steps)),
        float(np.ptp(reference_steps)),
    )
    results["setup: controller + compiled loop [s]"] = (setup_s, 0.0)
    return results


def print_case(case: Case, results: dict[str, tuple[float, float]], backend: str) -> None:
    c = case.make_controller()
    print(
        f"\n== {case.name}: {case.arm.nv} joints, task {case.arm.task}, {c.r} base parameters, "
        f"{backend} closed loop"
    )
    print(f"{'':<52}{'median':>10}{'IQR':>9}   (µs unless marked)")
    for label, (median, iqr) in results.items():
        print(f"{label:<52}{median:10.2f}{iqr:9.2f}")
    step = results.get("(b) step, excited", results.get("(b) step, before excitation"))
    assert step is not None
    limit = results["(d) primitives: 4 aba + 5 J + 1 regressor"][0]
    baseline = results["(e) baseline step (NumPy + Pinocchio)"][0]
    reference = results["(e) reference simulate(engine='python') per step"][0]
    print(
        f"ratios: ours/limit (b)/(d) = {step[0] / limit:.2f}   baseline/ours (e)/(b) = "
        f"{baseline / step[0]:.1f}×   reference path/ours = {reference / step[0]:.0f}×"
    )


def scaling(joints: list[int], repeats: int) -> None:
    """Per-step cost against the joint count, on generated chains."""
    print("\n== scaling: serial chains (bench/chains.py), xyz task (xy for 2), a wall 5 cm ahead")
    header = (
        f"{'joints':>6}{'r':>5}{'build s':>9}{'(a) tick':>10}{'(b) step':>10}{'(d) limit':>11}"
        f"{'(b)/(d)':>9}  regime of (a), (b)"
    )
    print(header + "   (µs)")
    steps = []
    for n in joints:
        arm = chain_arm(n)  # xyz, or xy for 2 joints
        q0 = np.tile([0.2, 0.8, -1.6], n)[:n]  # bent, away from singularities
        case = wall_case(f"chain-{n}", arm, q0)
        res = measure(case, repeats)
        regime = "excited" if "(b) step, excited" in res else "before excitation"
        step = res[f"(b) step, {regime}"]
        tick = res[f"(a) controller.step, {regime}"]
        limit = res["(d) primitives: 4 aba + 5 J + 1 regressor"][0]
        build = res["setup: controller + compiled loop [s]"][0]
        r = case.make_controller().r
        print(
            f"{n:>6}{r:>5}{build:9.1f}{tick[0]:10.2f}{step[0]:10.2f}{limit:11.2f}"
            f"{step[0] / limit:9.2f}  {regime}"
        )
        steps.append(step[0])
    slope = np.polyfit(np.log(joints), np.log(steps), 1)[0]
    print(f"growth of (b): ∝ n^{slope:.2f} over n = {joints[0]}…{joints[-1]} (target: ≤ n^2)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--joints", type=int, nargs="+", default=[2, 4, 7, 12])
    parser.add_argument(
        "--cold", action="store_true", help="build everything in a fresh cache (build times)"
    )
    args = parser.parse_args()
    if args.cold:
        os.environ["ILC_PIN_CACHE"] = tempfile.mkdtemp(prefix="ilc-pin-cold-cache-")
    ur5 = ilc_pin.Arm.from_robot("ur5", ee_frame="tool0", task="xyz")
    cases = [
        scenario_case("paper-s1-ks100", np.array([0.6, 0.4])),
        wall_case("ur5-wall", ur5, np.array([0.0, -1.2, 1.6, -1.9, -1.57, 0.0])),
        scenario_case("panda-wall"),
    ]
    for case in cases:
        results = measure(case, args.repeats)
        loop = compiled_loop(case.make_controller(), case.arm, case.environment, 1)
        print_case(case, results, loop.backend)
    scaling(args.joints, args.repeats)


if __name__ == "__main__":
    main()
