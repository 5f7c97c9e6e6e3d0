"""Benchmark: the MuJoCo plant against the compiled Pinocchio engine, in one run.

For the paper's 2-link arm in its divergent field (paper-s1-ks100, the field
applied at the tool) and the Panda pressing its wall (panda-wall, a MuJoCo
contact), prints the median and interquartile range of

* one MuJoCo physics step (``mj_step``, RK4: four ``mj_forward``) with the
  scenario's model, at a state inside the field or the wall [µs];
* one ``mj_forward``, which the engine adds once per control tick to read the
  sensors at the tick's state [µs];
* a whole 4 s trial at 1 kHz through ``simulate`` on ``engine="mujoco"``, in
  its C loop and in its Python reference loop (``backend="vm"``: the
  controller stepped from Python, ``controller.step``, with the engine's own
  per-tick reads and checks), and on ``engine="compiled"`` (the Pinocchio
  plant's closed loop in C), later trials of one controller, at the
  scenario's neutral θ [ms];

and the ratios of the trials. In the C loop the physics is most of the
time, as the per-step figures show (five ``mj_forward`` a tick: one to read
the sensors, four in RK4).

Run: ``python bench/bench_mujoco.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
from timing import median_iqr, per_call_us

from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import Setup, build
from ilc_pin.sim.engines import simulate
from ilc_pin.sim.mujoco_engine import plant_for
from ilc_pin.sim.trial import Trial


def trial_ms(setup: Setup, engine: str, repeats: int, backend: str = "auto") -> tuple[float, float]:
    """Median and IQR of a whole trial [ms] (one warm-up trial first, same controller)."""
    controller = setup.controller()
    reference = setup.reference.at(setup.neutral_theta())
    samples = []
    for k in range(repeats + 1):
        start = time.perf_counter()
        rollout = simulate(
            setup.true_arm, controller, setup.environment, reference, setup.task.duration,
            setup.q0, task=setup.task, record_lyapunov=False, friction=setup.friction,
            substeps=setup.substeps, engine=engine, backend=backend,
        )  # fmt: skip
        if k:
            samples.append((time.perf_counter() - start) * 1e3)
        assert rollout.status == "ok", rollout.reason
    return median_iqr(samples)


def physics_us(setup: Setup, repeats: int) -> dict[str, tuple[float, float]]:
    """``mj_step`` and ``mj_forward`` [µs] of the scenario's model, mid-trial."""
    trial = Trial(
        setup.true_arm, setup.controller(), setup.environment,
        setup.reference.at(setup.neutral_theta()), setup.task.duration, setup.q0,
        np.zeros(setup.arm.nv), substeps=setup.substeps, friction=setup.friction,
    )  # fmt: skip
    rollout = simulate(
        setup.true_arm, setup.controller(), setup.environment, trial.reference,
        setup.task.duration, setup.q0, record_lyapunov=False, friction=setup.friction,
        substeps=setup.substeps, engine="mujoco",
    )  # fmt: skip
    busiest = int(np.argmax(np.linalg.norm(rollout.f_ext, axis=1)))  # in the field or the wall
    plant = plant_for(trial)
    data = mujoco.MjData(plant.model)
    state = (rollout.q[busiest], rollout.dq[busiest], rollout.tau[busiest])

    def step() -> None:
        data.qpos[:], data.qvel[:], data.qfrc_applied[:] = state
        mujoco.mj_step(plant.model, data)

    def forward() -> None:
        data.qpos[:], data.qvel[:], data.qfrc_applied[:] = state
        mujoco.mj_forward(plant.model, data)

    step()
    contacts = int(data.ncon)
    return {
        f"mj_step (RK4), {contacts} contact(s) [µs]": per_call_us(step, repeats, inner=2000),
        "mj_forward [µs]": per_call_us(forward, repeats, inner=2000),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    print(f"MuJoCo {mujoco.__version__}")
    for name in ("paper-s1-ks100", "panda-wall"):
        setup = build(Scenario.load(name))
        results = physics_us(setup, max(args.repeats, 4))
        mj = trial_ms(setup, "mujoco", args.repeats)
        python = trial_ms(setup, "mujoco", args.repeats, backend="vm")
        compiled = trial_ms(setup, "compiled", args.repeats)
        results["4 s trial, engine='mujoco', C loop [ms]"] = mj
        results["4 s trial, engine='mujoco', Python loop [ms]"] = python
        results["4 s trial, engine='compiled' [ms]"] = compiled
        print(
            f"\n== {name}: {setup.arm.nv} joints, task {setup.arm.task}, "
            f"{type(setup.environment).__name__}"
        )
        print(f"{'':<46}{'median':>10}{'IQR':>9}")
        for label, (median, iqr) in results.items():
            print(f"{label:<46}{median:10.2f}{iqr:9.2f}")
        print(
            f"ratios: MuJoCo C loop / Pinocchio compiled = {mj[0] / compiled[0]:.1f}×, "
            f"MuJoCo Python loop / C loop = {python[0] / mj[0]:.1f}×"
        )


if __name__ == "__main__":
    main()
