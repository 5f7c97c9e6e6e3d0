"""The C export: the exported step replays recorded trials of the Python controller's step.

Each arm runs the Python controller (``start`` + ``step`` with a streamed
``x_r``) in a closed loop against its true arm; the recorded ``q, q̇, f, x_r``
go through the export, built with gcc ``-Wall -Wextra -Werror -std=c99``, in
a small C harness (tests/c/harness.c). The paper's arm runs the compiled
Python step and the 5-7 joint arms CasADi's virtual machine (the same law
evaluated another way, without a compiler's minute); the export's C is
generated separately from the same symbolic functions. Large generated files
are compiled quickly (tests/conftest.py, ``quick_compiles``).
"""

from __future__ import annotations

import copy
import dataclasses
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import ilc_pin
from ilc_pin.app.cli import main
from ilc_pin.control.c_export import FILES, HEADER_DOUBLES, export_c
from ilc_pin.control.controller import AdaptiveImpedanceController
from ilc_pin.control.excitation import Excitation
from ilc_pin.control.layouts import parameter_layout, state_layout
from ilc_pin.errors import StorageError
from ilc_pin.experiment.generic import generic_scenario
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import Setup, build
from ilc_pin.integrators import rk4_step
from ilc_pin.sim.trial import interaction, plant_acceleration
from ilc_pin.symbolic.regressors import Regressors

HARNESS = Path(__file__).parent / "c" / "harness.c"
FREEZE = Path(__file__).parent / "c" / "freeze.c"
EXAMPLE = Path(__file__).parents[1] / "examples" / "c" / "two_link_loop.cpp"
FLAGS = ["-std=c99", "-O1", "-Wall", "-Wextra", "-Werror"]


def compiler() -> str:
    return os.environ.get("CC") or shutil.which("gcc") or "gcc"


def build_export(folder: Path) -> list[Path]:
    """The export's objects, and gcc's warnings checked on every file.

    ``$CC`` may compile a large file with tcc (tests/conftest.py), so gcc
    reads each one too, with ``-pedantic`` on top of the flags.
    """
    sources = [folder / f for f in FILES if f.endswith(".c")]
    gcc = shutil.which("gcc") or "gcc"
    jobs = [
        subprocess.Popen([gcc, *FLAGS, "-pedantic", "-fsyntax-only", str(s)]) for s in sources
    ] + [
        subprocess.Popen([compiler(), *FLAGS, "-c", str(s), "-o", str(s.with_suffix(".o"))])
        for s in sources
    ]
    assert all(job.wait() == 0 for job in jobs)
    return [s.with_suffix(".o") for s in sources]


def harness(folder: Path, source: Path = HARNESS) -> Path:
    """The harness (or another program of tests/c) linked with the export in ``folder``."""
    objects = build_export(folder)
    program = folder.parent / f"{folder.name}-{source.stem}"
    cmd = ["gcc", *FLAGS, "-I", str(folder), str(source), *map(str, objects), "-lm"]
    subprocess.run([*cmd, "-o", str(program)], check=True)
    return program


def controller_of(setup: Setup, backend: str) -> AdaptiveImpedanceController:
    reg = Regressors.for_arm(setup.arm, backend=backend)
    return AdaptiveImpedanceController(
        setup.arm, setup.impedance, setup.initial_estimate, setup.gains, setup.origin, reg
    )


def record(setup: Setup, c: AdaptiveImpedanceController, trials: int, ticks: int):
    """Trials of ``c.step`` with a streamed ``x_r`` against the true arm.

    Returns:
        The trials' ``(q0, dq0, rows of [q, dq, f, x_r])``, the torques of
        ``step`` per tick, and per trial the estimate and ``T_e`` (-1 if none).
    """
    arm, dt = setup.true_arm, c.dt
    contact = interaction(arm.task_position_and_jacobian, setup.environment.force, setup.origin)
    reference = setup.reference.at(setup.theta0)
    runs, taus, ends = [], [], []
    for _ in range(trials):
        q, dq = setup.q0.copy(), np.zeros(c.n)
        c.start(q, dq)
        rows = []
        for k in range(ticks):
            f = contact(q, dq, k * dt)[2]
            x_r = reference(k * dt)
            taus.append(c.step(q, dq, f, x_r=x_r))
            rows.append(np.concatenate([q, dq, f, x_r]))
            accel = plant_acceleration(arm.forward_dynamics, contact, c.tau_held, setup.friction)
            q, dq = rk4_step(accel, q, dq, k * dt, dt)
        runs.append((setup.q0.copy(), np.zeros(c.n), np.array(rows)))
        ends.append((c.psi.copy(), -1.0 if c.excitation is None else c.excitation.T_e))
    return runs, np.array(taus), ends


def replay(program: Path, runs, copy_at: int, n: int, r: int):
    """The harness's torques, the copy's, the per-trial ends and the refused steps."""
    data = [float(len(runs))]
    for q0, dq0, rows in runs:
        data += [float(len(rows)), *q0, *dq0, *rows.ravel()]
    inputs, outputs = program.with_suffix(".in"), program.with_suffix(".out")
    np.asarray(data).tofile(inputs)
    state = program.with_suffix(".state")
    subprocess.run([str(program), str(inputs), str(outputs), str(copy_at), str(state)], check=True)
    out = np.fromfile(outputs)
    ticks, at = sum(len(rows) for _, _, rows in runs), 0
    taus, copies, ends = [], [], []
    for _, _, rows in runs:
        block = out[at : at + 2 * n * len(rows)].reshape(len(rows), 2, n)
        taus.append(block[:, 0])
        copies.append(block[:, 1])
        at += 2 * n * len(rows)
        ends.append((out[at : at + r], out[at + r]))
        at += r + 1
    parts = out[at:].reshape(4, 2)
    assert at + 8 == out.size and len(np.concatenate(taus)) == ticks
    return np.concatenate(taus), np.concatenate(copies), ends, parts


def check_replay(setup: Setup, backend: str, trials: int, folder: Path, bounds=(1e-12,)):
    """Record whole trials, export, replay: the torques within ``bounds`` (per trial).

    Each bound is on the largest torque difference of a trial relative to the
    largest torque of all; the estimate at each trial's end agrees to 1e-10 (measured: 1.1e-12,
    a tick's step of eq. (34) where a command within rounding of its limit clipped in one only).
    """
    c = controller_of(setup, backend)
    export_c(c, folder, name=setup.scenario.name)  # before the trials: the initial estimate
    program = harness(folder)
    ticks = int(round(setup.task.duration * setup.gains.rate))
    runs, taus, ends = record(setup, c, trials, ticks)
    copy_at = ticks // 2 + 7
    got, copies, c_ends, refused = replay(program, runs, copy_at, c.n, c.r)
    scale = np.abs(taus).max()
    errors = np.abs(got - taus).reshape(trials, ticks, c.n).max(axis=(1, 2)) / scale
    print(f"{setup.scenario.name}: max |Δτ| / max |τ| per trial of {ticks} ticks: {errors}")
    assert np.all(errors <= np.asarray(bounds)), errors
    assert np.array_equal(copies[copy_at:], got[copy_at:])  # the copied bytes go on alike
    assert np.all(copies[:copy_at] == 0)
    assert refused[0].tolist() == [2.0, 1.0]  # a step before ilc_start
    assert refused[1:].tolist() == [[1.0, 1.0]] * 3  # q NaN, dq inf, x_r NaN: state kept
    for (psi, T_e), (c_psi, c_T_e) in zip(ends, c_ends, strict=True):
        assert np.abs(c_psi - psi).max() <= 1e-10 * np.abs(psi).max()  # a clip's step apart
        assert c_T_e == pytest.approx(T_e, abs=1e-12)
    z = np.fromfile(program.with_suffix(".state"))  # ilc_state_size() bytes, as README says
    assert f"## The state ({z.nbytes} bytes, doubles)" in (folder / "README.md").read_text()
    window, (Q, count) = c.learning.window, window_sums(z, c)
    assert count == window.count  # the ring of blocks: the window's samples
    assert np.abs(Q - window.Q).max() <= 1e-12 * max(np.abs(window.Q).max(), 1e-300)
    return c, ends, program.with_suffix(".state")


def window_sums(z: np.ndarray, c: AdaptiveImpedanceController) -> tuple[np.ndarray, float]:
    """The window's ``Σ dt WᵀW`` (r, r) and sample count in a state, at README.md's offsets."""
    full, params, r = state_layout(c.n, c.m, c.r, True), parameter_layout(c.n, c.m, c.r), c.r
    start = HEADER_DOUBLES + 2 * full.size + params.size + r * r + r  # after the open block
    return z[start : start + r * r].reshape(r, r, order="F"), z[8]


def test_the_two_link_export_reproduces_step_through_the_freeze_and_a_second_trial(
    tmp_path: Path,
) -> None:
    """paper-s1-ks100 reaches T_e ≈ 0.26 s; the second trial starts frozen, estimate kept.

    Up to T_e the torques are identical bit for bit. The frozen data then
    differ by ~1e-16 (the window's sums in another order than BLAS's, the
    eigen-factors of another solver: both within ~4e-16 of the exact
    implicit step), and the estimate's fixed point amplifies that by the
    conditioning of Q_e (λ_max / λ_min ≈ 4400) and the slowest mode of the
    implicit step (1.5e-4 per tick): the estimates differ by ~1e-13 and the
    torques by 2.1e-12 and 2.2e-12 of the largest (150 N·m) at ticks where
    the law swings from +150 to -150 N·m within 3 ms. Since the estimate
    does not adapt on a tick clipped at the effort limits, a law's torque
    within rounding of 150 N·m may be clipped in one and not in the other,
    and the estimates then differ by a tick's step of eq. (34): the torques
    by 5.3e-11 and 2.1e-11 of the largest. The bound is 5e-10.
    """
    setup = build(Scenario.load("paper-s1-ks100"))
    c, ends, state = check_replay(setup, "auto", 2, tmp_path / "two_link", (5e-10, 5e-10))
    assert 0.2 < ends[0][1] < 0.3 and ends[1][1] == ends[0][1]
    left, right, lam, b = frozen_factors(state, c)
    e, gain, r = c.excitation, c.gains.K2 * c.adaptation, c.r
    L, R, lam_py, b_py = c.learning.implicit_factors(gain)
    for dt in (c.dt, 0.1, 10.0):  # the implicit step (I + dt G Q_e)⁻¹ as a matrix function
        F = left @ np.diag(1 / (1 + dt * lam)) @ right
        F_py = L @ np.diag(1 / (1 + dt * lam_py)) @ R
        assert np.abs(F - F_py).max() <= 1e-13 * max(1.0, np.abs(F_py).max())
        exact = np.linalg.solve(np.eye(r) + dt * gain[:, None] * e.Q_e, np.eye(r))
        assert np.abs(F - exact).max() <= 1e-13
    assert np.abs(b - b_py).max() <= 1e-13 * np.abs(b_py).max()


def test_misuse_of_the_c_api_is_a_return_code_never_a_nan_torque_or_a_crash(tmp_path) -> None:
    """A stray state (0xff bytes) was stepped into a NaN torque with 0 returned; NULLs crashed."""
    setup = build(Scenario.load("paper-s1-ks100"))
    folder = tmp_path / "two_link"
    export_c(setup.controller(), folder, name=setup.scenario.name)
    program = harness(folder, HARNESS.with_name("misuse.c"))
    said = subprocess.run([str(program), *map(str, setup.q0)], capture_output=True, text=True,
                          check=True).stdout.split()  # fmt: skip
    not_started, not_initialised, null = "2", "3", "4"
    assert said[:4] == [not_started, not_initialised, not_started, "13"]  # zeroed, then stray
    # bytes (13: ilc_start refused them, and ilc_psi gives NULL for them, not a garbage pointer)
    assert said[4:11] == [null] * 7 and said[11] == "1"  # init, start, step × 5; ilc_psi(NULL)
    assert said[12:] == ["0", "1"]  # a NULL f_ext: no sensor, the torque of a zero force


def test_the_robot_gravity_mode_is_exported(tmp_path: Path) -> None:
    """With ``gravity = "robot"`` the command leaves out g(q); the plant gets it added.

    1.3e-10 of the largest torque apart after the freeze, for the reason of the test above.
    """
    setup = build(Scenario.load("paper-s1-ks100"))
    setup = dataclasses.replace(setup, gains=dataclasses.replace(setup.gains, gravity="robot"))
    check_replay(setup, "auto", 1, tmp_path / "robot", (5e-10,))


def test_the_panda_export_reproduces_a_whole_wall_trial(tmp_path: Path) -> None:
    check_replay(build(Scenario.load("panda-wall")), "vm", 1, tmp_path / "panda")


def test_the_ur5_export_reproduces_a_whole_trial(tmp_path: Path) -> None:
    check_replay(build(Scenario.from_dict(generic_scenario("ur5"))), "vm", 1, tmp_path / "ur5")


def test_the_jacobi_freeze_of_43_parameters_is_numpys_eigh_as_a_matrix_function(
    tmp_path: Path,
) -> None:
    """The Panda's window given a sum with eigenvalues from 0.1 to 1e3: the factors at T_e.

    (The wall trial does not excite the Panda's 43 base parameters, so the
    window is written into the state: its offset is README.md's.)
    """
    c = build(Scenario.load("panda-wall")).controller()
    export_c(c, tmp_path / "panda")
    program = harness(tmp_path / "panda", FREEZE)
    r, rng = c.r, np.random.default_rng(3)
    U = np.linalg.qr(rng.normal(size=(r, r)))[0]
    (U @ np.diag(np.geomspace(0.1, 1e3, r)) @ U.T).T.tofile(tmp_path / "Q")
    full = state_layout(c.n, c.m, c.r, True).size
    offset = HEADER_DOUBLES + 2 * full + parameter_layout(c.n, c.m, r).size + r * r + r
    state = tmp_path / "state"
    subprocess.run([str(program), str(tmp_path / "Q"), str(offset), str(state)], check=True)
    z = np.fromfile(state)
    assert z[9] == c.dt and z[2] == 0.0  # T_e: the second tick; the lean update next
    Q, _ = window_sums(z, c)  # the given sum and the tick's sample
    r_e = z[offset + r * r : offset + r * r + r]
    learning = copy.deepcopy(c.learning)
    learning.excitation = Excitation(c.dt, Q, r_e)
    gain = c.gains.K2 * c.adaptation
    L, R, lam_py, b_py = learning.implicit_factors(gain)
    left, right, lam, b = frozen_factors(state, c)
    assert np.abs(np.sort(lam) - lam_py).max() <= 1e-13 * lam_py.max()
    # the factors are G^½ W and Wᵀ G^-½ (W the eigenvectors): an eigenvector error ε
    # reaches F amplified by up to the condition of G^½ (36 for the Panda's scaled Γ⁻¹)
    kappa = np.sqrt(gain.max() / gain.min())
    for dt in (c.dt, 0.1, 10.0):
        F = left @ np.diag(1 / (1 + dt * lam)) @ right
        F_py = L @ np.diag(1 / (1 + dt * lam_py)) @ R
        assert np.abs(F - F_py).max() <= 1e-13 * kappa * max(1.0, np.abs(F_py).max())
    assert np.array_equal(b, b_py)


def frozen_factors(path: Path, c: AdaptiveImpedanceController) -> list[np.ndarray]:
    """The implicit step's factors in a state's bytes, at the offsets README.md gives."""
    z = np.fromfile(path)
    full, layout = state_layout(c.n, c.m, c.r, True), parameter_layout(c.n, c.m, c.r)
    params = z[HEADER_DOUBLES + 2 * full.size :][: layout.size]
    P = layout.split(params)
    square = [P[k].reshape(c.r, c.r, order="F") for k in ("implicit_left", "implicit_right")]
    return [*square, P["implicit_lambda"], P["implicit_b"]]


def test_a_folder_with_other_files_is_refused_and_an_export_may_be_rewritten(
    tmp_path: Path,
) -> None:
    setup = build(Scenario.load("paper-s1-ks100"))
    written = ilc_pin.export_c(setup, tmp_path / "out")
    assert [p.name for p in written] == list(FILES)
    assert ilc_pin.export_c(setup, tmp_path / "out") == written  # its own files: rewritten
    (tmp_path / "out" / "notes.txt").write_text("mine")
    with pytest.raises(StorageError, match="holds other files"):
        ilc_pin.export_c(setup, tmp_path / "out")
    with pytest.raises(StorageError, match="is a file"):
        ilc_pin.export_c(setup, tmp_path / "out" / "notes.txt")


def test_the_cli_exports_a_scenario_and_refuses_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "c"
    assert main(["export", "paper-s1-ks100", "--c", str(out), "--set", "controller.K2=2"]) == 0
    assert "ilc_controller.h" in capsys.readouterr().out
    assert "#define K2 2.0" in (out / "ilc_controller.c").read_text()
    assert main(["export", "no-such-scenario", "--c", str(tmp_path / "d")]) == 2
    assert main(["export", "paper-s1-ks100", "--c", str(out / "README.md")]) == 2
    fast = ["--set", "controller.adaptation=1e6"]  # ω dt ≈ 17 on the paper arm at 1 kHz
    assert main(["export", "paper-s1-ks100", "--c", str(tmp_path / "e"), *fast]) == 2
    assert not (tmp_path / "e").exists()
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 3 and all(e.startswith("ilc-pin: error:") for e in errors)
    assert "adaptation = 1e+06 is a raw Γ⁻¹" in errors[2]


def test_the_layout_offsets_of_the_readme_match_the_layouts(tmp_path: Path) -> None:
    setup = build(Scenario.load("paper-s1-ks100"))
    export_c(setup, tmp_path)
    c = setup.controller()
    text = (tmp_path / "README.md").read_text()
    full = state_layout(c.n, c.m, c.r, True)
    for name, sl in full.slices.items():
        assert f"| `{name}` | {sl.start} | {sl.stop - sl.start} |" in text
    params = parameter_layout(c.n, c.m, c.r)
    assert f"the parameters ({params.size})" in text
    assert f"double {HEADER_DOUBLES + full.slices['psi'].start}" in text


def test_the_cpp_example_runs_the_export_as_the_python_controller_runs(tmp_path: Path) -> None:
    """examples/c/two_link_loop.cpp against its closed-form plant, and the Python controller
    against Pinocchio's dynamics of the same arm: the same tracking error and estimate.

    The export is built by its own Makefile snippet (ilc_controller.mk).
    """
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("no g++ (make test installs it)")
    setup = build(Scenario.load("paper-s1-ks100"))
    export_c(setup, tmp_path / "export")
    (tmp_path / "Makefile").write_text("include export/ilc_controller.mk\nall: $(ILC_LIB)\n")
    subprocess.run(["make", "-s", "-C", str(tmp_path), "ILC_CFLAGS=" + " ".join(FLAGS)], check=True)
    library = tmp_path / "ilc_build" / "libilc_controller.a"  # built by the export's snippet
    program = tmp_path / "two_link_loop"
    flags = ["-std=c++17", "-O1", "-Wall", "-Wextra", "-Werror"]
    cmd = [gxx, *flags, "-I", str(tmp_path / "export"), str(EXAMPLE), str(library), "-lm"]
    subprocess.run([*cmd, "-o", str(program)], check=True)
    words = subprocess.run([str(program)], capture_output=True, text=True, check=True).stdout
    worst, psi0 = float(words.split()[6]), float(words.split()[-1])
    c, arm, dt = setup.controller(), setup.true_arm, 1.0 / setup.gains.rate
    q, v, largest = setup.q0.copy(), np.zeros(2), 0.0
    c.start(q, v)
    for k in range(4000):
        x_r = np.array([0.0, 0.5 * (k * dt / 4.0) ** 2])
        tau = c.step(q, v, np.zeros(2), x_r=x_r).copy()
        q, v = rk4_step(lambda q_, v_, _, tau=tau: arm.forward_dynamics(q_, v_, tau), q, v, 0, dt)
        largest = max(largest, float(np.linalg.norm(arm.task_position(q) - setup.origin - x_r)))
    assert worst == pytest.approx(largest, rel=1e-9)
    assert psi0 == pytest.approx(c.psi[0], rel=1e-9)
