"""Benchmark: the exported C step on the Panda against the Pinocchio C++ primitives it replaces.

The export of panda-wall (``ilc_pin.export_c``) is built as its Makefile
snippet builds it (gcc ``-std=c99 -O2``) and timed in C, one
``clock_gettime`` pair around each ``ilc_step``, over 100,000 steps that
replay a recorded closed-loop trial (the Python controller against the
true arm, 4000 ticks, ``ilc_start`` untimed at each pass): median, p99.9
and max [µs]. Both regimes: before excitation (the regression filters; a
wall push does not excite the Panda's 43 base parameters, so every tick of
the trial is one) and after it (the lean update: the controller is given
excitation data before the export, an identity ``Q_e``; the step's cost
does not depend on their values).

Against it, in the same C++ program, the sum of the Pinocchio primitives
the step replaces, on the same recorded states: 4 ABA, 5 frame Jacobians
(the end effector, ``LOCAL_WORLD_ALIGNED``) and 1 joint-torque regressor,
timed the same way around each sum, tick by tick after each exported step
(so that both see the same load of the machine). The pip ``pin`` wheel's C++ headers
and libraries are usable: its ``cmeel.prefix`` has Pinocchio's headers and
``libpinocchio_default``, CasADi's wheel has Eigen 3.4's headers, and the
compile definitions are those of Pinocchio's CMake targets; the model is
the Arm's reduced Pinocchio model, passed through Pinocchio's binary
serialisation (the wheel has no urdfdom headers). The program checks its
ABA against Pinocchio's Python bindings on the first state.

Target: the exported step's median ≤ 0.8× the primitives'.

Run: ``python bench/bench_c_export.py [--steps N]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

import ilc_pin
from ilc_pin.control.excitation import Excitation
from ilc_pin.control.state import ControllerState
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.integrators import rk4_step
from ilc_pin.sim.trial import interaction, plant_acceleration
from ilc_pin.symbolic.regressors import Regressors

SITE = Path(ca.__file__).resolve().parents[1]  # site-packages, where both wheels are
PREFIX = SITE / "cmeel.prefix"
EIGEN = SITE / "casadi" / "include" / "eigen3"
DEFINES = [
    "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
    "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30",
    "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
    "-DBOOST_FUSION_INVOKE_MAX_ARITY=12",
    "-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION",
]

PROGRAM = r"""
#include <time.h>
#include <cstdio>
#include <cstdlib>
#include <vector>
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/regressor.hpp>
extern "C" {
#include "ilc_controller.h"
}

static double now() {
    timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e6 + t.tv_nsec * 1e-3;
}

int main(int, char **argv) {  // rows (q, dq, f, x_r, tau per tick), model, frame, steps, out
    const int n = ILC_NQ, m = ILC_TASK_DIM, width = 3 * n + 2 * m;
    std::vector<double> rows;
    FILE *in = std::fopen(argv[1], "rb");
    double value;
    while (std::fread(&value, sizeof value, 1, in) == 1) rows.push_back(value);
    std::fclose(in);
    const long ticks = (long)rows.size() / width, steps = std::atol(argv[4]);
    pinocchio::Model model;
    model.loadFromBinary(argv[2]);
    pinocchio::Data data(model);
    const pinocchio::FrameIndex frame = std::atoi(argv[3]);
    std::vector<double> state(ilc_state_size() / sizeof(double)), times(2 * steps);
    double tau[ILC_NQ], sink = 0.0;
    ilc_init(state.data());
    Eigen::MatrixXd J(6, n);
    for (long i = 0; i < steps; ++i) {  // the two, tick by tick: both see the same machine
        const double *row = rows.data() + (i % ticks) * width;
        if (i % ticks == 0 && ilc_start(state.data(), row, row + n) != 0) return 3;
        double start = now();
        const int code = ilc_step(state.data(), row, row + n, row + 2 * n, row + 2 * n + m, tau);
        times[i] = now() - start;
        if (code != 0) return 4;
        sink += tau[0];
        Eigen::Map<const Eigen::VectorXd> q(row, n), v(row + n, n), t(row + 2 * n + 2 * m, n);
        start = now();
        for (int k = 0; k < 4; ++k) pinocchio::aba(model, data, q, v, t);
        for (int k = 0; k < 5; ++k) {
            J.setZero();
            pinocchio::computeFrameJacobian(
                model, data, q, frame, pinocchio::LOCAL_WORLD_ALIGNED, J);
        }
        pinocchio::computeJointTorqueRegressor(model, data, q, v, data.ddq);
        times[steps + i] = now() - start;
        sink += data.ddq[0] + J(0, 0);
    }
    {
        const double *row = rows.data();
        Eigen::Map<const Eigen::VectorXd> q(row, n), v(row + n, n), t(row + 2 * n + 2 * m, n);
        pinocchio::aba(model, data, q, v, t);
        std::printf("aba0");
        for (int k = 0; k < n; ++k) std::printf(" %.17g", data.ddq[k]);
        std::printf("\nsink %g\n", sink);
    }
    FILE *out = std::fopen(argv[5], "wb");
    std::fwrite(times.data(), sizeof(double), times.size(), out);
    std::fclose(out);
    return 0;
}
"""


def recorded_trial(setup, excited: bool) -> np.ndarray:
    """A closed-loop panda-wall trial of the Python step (CasADi's VM): rows q, dq, f, x_r, τ."""
    reg = Regressors.for_arm(setup.arm, backend="vm")
    c = ilc_pin.AdaptiveImpedanceController(
        setup.arm, setup.impedance, setup.initial_estimate, setup.gains, setup.origin, reg
    )
    if excited:
        c.load_state(ControllerState(c.psi, Excitation(1.0, np.eye(c.r), np.zeros(c.r))))
    arm, dt = setup.true_arm, c.dt
    contact = interaction(arm.task_position_and_jacobian, setup.environment.force, setup.origin)
    reference = setup.reference.at(np.array([0.06, 0.0, 0.0]))  # into the wall
    q, dq = setup.q0.copy(), np.zeros(c.n)
    rows = []
    c.start(q, dq)
    for k in range(int(round(setup.task.duration / dt))):
        f, x_r = contact(q, dq, k * dt)[2], reference(k * dt)
        tau = c.step(q, dq, f, x_r=x_r)
        rows.append(np.concatenate([q, dq, f, x_r, c.tau_held]))
        accel = plant_acceleration(arm.forward_dynamics, contact, c.tau_held, setup.friction)
        q, dq = rk4_step(accel, q, dq, k * dt, dt)
        assert np.all(np.isfinite(tau))
    return np.array(rows)


def compile_all(folder: Path, c_dirs: dict[str, Path]) -> dict[str, Path]:
    """Each export built as its Makefile snippet builds it, linked into the timing program."""
    source = folder / "bench_step.cpp"
    source.write_text(PROGRAM)
    pinocchio = [
        *DEFINES,
        "-DNDEBUG",
        "-Wno-deprecated-declarations",
        f"-I{PREFIX / 'include'}",
        f"-I{EIGEN}",
    ]
    main_object = folder / "bench_step.o"
    jobs = [subprocess.Popen(["g++", "-std=c++17", "-O2", *pinocchio, "-I", str(next(iter(
        c_dirs.values()))), "-c", str(source), "-o", str(main_object)])]  # fmt: skip
    objects: dict[str, list[Path]] = {}
    for name, export in c_dirs.items():
        objects[name] = []
        for c_file in sorted(export.glob("*.c")):
            obj = folder / f"{name}-{c_file.stem}.o"
            flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]
            jobs.append(subprocess.Popen(["gcc", *flags, "-c", str(c_file), "-o", str(obj)]))
            objects[name].append(obj)
            if len(jobs) >= 2:
                assert jobs.pop(0).wait() == 0
    assert all(job.wait() == 0 for job in jobs)
    libs = [f"-L{PREFIX / 'lib'}", "-lpinocchio_default", "-lboost_serialization"]
    programs = {}
    for name, objs in objects.items():
        program = folder / f"bench-{name}"
        cmd = ["g++", str(main_object), *map(str, objs), *libs, f"-Wl,-rpath,{PREFIX / 'lib'}"]
        subprocess.run([*cmd, "-lm", "-o", str(program)], check=True)
        programs[name] = program
    return programs


def stats(times: np.ndarray) -> str:
    return (
        f"median {np.median(times):6.2f} µs, p99.9 {np.percentile(times, 99.9):6.2f} µs, "
        f"max {times.max():7.2f} µs"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    steps = parser.parse_args().steps
    setup = build(Scenario.load("panda-wall"))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rows, dirs = {}, {}
        for name, excited in (("regression", False), ("lean", True)):
            rows[name] = recorded_trial(setup, excited)
            dirs[name] = folder / f"export-{name}"
            ilc_pin.export_c(fresh_controller(setup, excited), dirs[name], name="panda-wall")
        model = folder / "panda.bin"
        setup.arm.model.saveToBinary(str(model))
        programs = compile_all(folder, dirs)
        print(f"panda-wall, {steps} steps replaying a {len(rows['lean'])}-tick trial")
        ratios = []
        for name, program in programs.items():
            rows[name].tofile(folder / f"{name}.rows")
            out = folder / f"{name}.times"
            args = [str(folder / f"{name}.rows"), str(model), str(setup.arm.ee_frame_id)]
            result = subprocess.run(
                [str(program), *args, str(steps), str(out)],
                check=True, capture_output=True, text=True,
            )  # fmt: skip
            q, v, tau = np.split(rows[name][0, [*range(14), *range(20, 27)]], 3)
            expected = pin.aba(setup.arm.model, setup.arm.model.createData(), q, v, tau)
            got = np.array(result.stdout.split()[1:8], dtype=float)
            assert np.abs(got - expected).max() <= 1e-9 * np.abs(expected).max(), (got, expected)
            times = np.fromfile(out).reshape(2, steps)
            ratio = np.median(times[0]) / np.median(times[1])
            ratios.append(ratio)
            print(f"  exported step ({name:10s}): {stats(times[0])}")
            print(f"  Pinocchio primitives     : {stats(times[1])}   ratio {ratio:.2f}")
        worst = max(ratios)
        verdict = "meets" if worst <= 0.8 else "misses"
        print(f"  the exported step {verdict} the target (≤ 0.8× the primitives): {worst:.2f}")
        sys.exit(0)


def fresh_controller(setup, excited: bool) -> ilc_pin.AdaptiveImpedanceController:
    """The scenario's controller, with identity excitation data if ``excited``: what is exported."""
    c = setup.controller()
    if excited:
        c.load_state(ControllerState(c.psi, Excitation(1.0, np.eye(c.r), np.zeros(c.r))))
    return c


if __name__ == "__main__":
    main()
