"""The compiled closed loop: whole stretches of a trial in one call of generated C.

:func:`ilc_pin.simulate.simulate` is the reference: Python ticks of the
controller around Pinocchio's ABA. Here one **closed-loop step** (the plant's
RK4 over one control period with the torque held, the environment, the force
sensor, then one controller tick of :func:`ilc_pin.controller.build_update`)
is a single CasADi ``SX`` function, and a small C driver generated beside it
runs that step tick after tick over a stretch of the trial, so Python is out
of the inner loop. The plant's dynamics are the Articulated Body Algorithm of
:mod:`ilc_pin.dynamics` with the *true* inertial parameters, an independent
derivation from the controller's regressors.

Python keeps what is not a fixed-size algebra, once per stretch:

* before excitation, stretches end at the excitation checks (every
  ``excitation_check_period``); their window samples ``Σ dt WᵀW, Σ dt Wᵀy``
  are summed by one matrix product and pushed as a block, and ``λ_min(Q)`` is
  checked (eq. 31–33);
* after excitation (and in every later trial, which keeps ``Q_e, r_e``) the
  lean step without the regression filters runs the rest of the trial in one
  call;
* the state checks (finite, joint limits, manipulability) run vectorised on
  each stretch's record, and a failed trial is cut at the first bad tick with
  the reference's message.

The first tick of a trial (nothing to propagate yet) runs the reference
:meth:`~ilc_pin.controller.AdaptiveImpedanceController.tick`. The sensor's
noise is drawn up front from the same generator, in the same order, so a
compiled trial reproduces the reference trial (tested to 1e-9).

Without a C compiler the step runs tick by tick in CasADi's virtual machine:
the same numbers, slower.

Why a hand-written driver rather than CasADi's ``mapaccum``: a stretch has
any length (it ends at the next excitation check, or at the trial's end),
which a ``mapaccum`` fixes when it is built; and mapping the step's ``SX``
graph symbolically copies it once per tick, which gcc then takes minutes to
compile.
"""

from __future__ import annotations

import ctypes
import hashlib
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .controller import (
    TICK_VERSION,
    AdaptiveImpedanceController,
    Layout,
    build_update,
    record_layout,
    state_layout,
)
from .dynamics import build_plant_functions
from .environment import Environment, ForceSensor, as_environment
from .errors import IlcPinError
from .robot import Arm
from .simulate import Rollout, Trajectory, check_state, conclude_trial, trial_record
from .symbolic import Kernel, atomic_save, compile_library
from .trajectory import vectorised

FASTPATH_VERSION = "1"
"""Bumped whenever the generated step or its driver changes, so that caches are rebuilt."""


def unsupported_reason(environment: Environment, sensor: ForceSensor | None) -> str:
    """Why a trial cannot take the compiled path, or ``""`` if it can.

    The compiled step needs an environment with a CasADi form (the built-in
    fields; not a user callable) and the plain :class:`ForceSensor`.
    """
    if not environment.supports_symbolic:
        return f"the environment {type(environment).__name__} has no CasADi form"
    if sensor is not None and type(sensor) is not ForceSensor:
        return f"the force sensor {type(sensor).__name__} is not the plain ForceSensor"
    return ""


@dataclass(frozen=True)
class _Layouts:
    """Vectors of the closed-loop step: its state ``z``, per-tick input ``u``, constants, record."""

    state: Layout
    tick: Layout
    params: Layout
    record: Layout
    regression: int  # entries of the regression output (0 for the lean step)


def _layouts(
    controller: AdaptiveImpedanceController,
    environment: Environment,
    n_bodies: int,
    regression: bool,
) -> _Layouts:
    n, m, r = controller.n, controller.m, controller.r
    controller_state = state_layout(n, m, r, regression)
    state = Layout([("q", n), ("dq", n), ("controller", controller_state.size)])
    tick = Layout([("t", 1), ("x_r", m), ("noise", m)])
    params = Layout(
        [
            ("controller", controller.parameter_vector().size),
            ("environment", environment.parameter_vector().size),
            ("pi", 10 * n_bodies),
            ("armature", n),
            ("friction", n),
            ("bias", m),
            ("h", 1),
        ]
    )
    rec = record_layout(n, m, r).slices
    record = Layout(
        [
            ("q", n),
            ("dq", n),
            ("x", m),
            ("xdot", m),
            ("f", m),
            ("f_measured", m),
            ("tau", n),
            ("J", m * n),
            *((k, rec[k].stop - rec[k].start) for k in ("eps", "s", "psi")),
            ("saturated", 1),
            ("sensor_fault", 1),
            ("projected", 1),
        ]
    )
    return _Layouts(state, tick, params, record, n * r + n if regression else 0)


def build_step(
    controller: AdaptiveImpedanceController,
    plant: Arm,
    environment: Environment,
    substeps: int,
    regression: bool,
) -> ca.Function:
    """One closed-loop step as a CasADi function ``(z, u, params) -> (z⁺, record[, regression])``.

    From the state ``z`` after tick ``k − 1`` (joint state and controller
    state, see :func:`_layouts`): the plant's ``substeps`` RK4 steps under the
    held torque plus ``Jᵀ f_ext − b ⊙ q̇``, the environment's force at the new
    state, the sensor (``f + bias + noise``), and the controller tick ``k``
    of :func:`~ilc_pin.controller.build_update`.
    """
    n, m = controller.n, controller.m
    L = _layouts(controller, environment, plant.n_bodies, regression)
    functions = build_plant_functions(plant.model, plant.ee_frame_id, plant.task)
    dynamics, task = functions["plant_dynamics"], functions["plant_task"]
    update = build_update(controller.reg, n, m, regression)
    z, u, p = (
        ca.SX.sym(k, lay.size) for k, lay in (("z", L.state), ("u", L.tick), ("p", L.params))
    )
    Z, U, P = L.state.split(z), L.tick.split(u), L.params.split(p)
    C = controller_params = P["controller"]
    origin = C[:m]  # parameter_layout puts the origin first
    held = state_layout(n, m, controller.r, regression).split(Z["controller"])["tau"]

    def interaction(q: ca.SX, dq: ca.SX) -> tuple[ca.SX, ...]:
        x, J = task(q)
        x = x - origin
        xdot = ca.mtimes(J, dq)
        return x, xdot, environment.symbolic_force(x, xdot, P["environment"]), J

    def accel(q: ca.SX, dq: ca.SX) -> ca.SX:
        _, _, f, J = interaction(q, dq)
        torque = held + ca.mtimes(J.T, f) - P["friction"] * dq
        return dynamics(q, dq, torque, P["pi"], P["armature"])

    q, dq, h = Z["q"], Z["dq"], P["h"]
    for _ in range(substeps):  # the same RK4 as simulate.rk4_step
        a1 = accel(q, dq)
        q2, v2 = q + 0.5 * h * dq, dq + 0.5 * h * a1
        a2 = accel(q2, v2)
        q3, v3 = q + 0.5 * h * v2, dq + 0.5 * h * a2
        a3 = accel(q3, v3)
        q4, v4 = q + h * v3, dq + h * a3
        a4 = accel(q4, v4)
        q, dq = q + h / 6 * (dq + 2 * v2 + 2 * v3 + v4), dq + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    x, xdot, f, J = interaction(q, dq)
    f_measured = f + P["bias"] + U["noise"]
    outputs = update(U["t"], q, dq, f_measured, U["x_r"], Z["controller"], controller_params)
    state, tau, rec = outputs[0], outputs[1], outputs[2]
    R = record_layout(n, m, controller.r).split(rec)
    record = ca.vertcat(
        q, dq, x, xdot, f, f_measured, tau, ca.vec(J),
        R["eps"], R["s"], R["psi"], R["saturated"], R["sensor_fault"], R["projected"],
    )  # fmt: skip
    results = [ca.vertcat(q, dq, state), record]
    if regression:
        results.append(outputs[3])
    name = "closed_loop_step" + ("_regression" if regression else "")
    return ca.Function(name, [z, u, p], results)


_DRIVER = """
/* ilc-pin: run {name} over N ticks; z (in/out) is the state, U the per-tick inputs
   (N columns of {nu}), P the constants; record and regression get N rows each. */
#include <stdlib.h>
#include <string.h>
int {name}_run(double* z, const double* U, const double* P, long long N,
               double* record, double* regression) {{
    casadi_int sz_arg, sz_res, sz_iw, sz_w, k;
    {name}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    casadi_int* iw = (casadi_int*) malloc(sizeof(casadi_int) * (sz_iw + 1));
    double* w = (double*) malloc(sizeof(double) * (sz_w + 2 * {nz}));
    double* next = w + sz_w;
    double* scratch = next + {nz};
    const double** arg = (const double**) malloc(sizeof(double*) * (sz_arg + 3));
    double** res = (double**) malloc(sizeof(double*) * (sz_res + 3));
    int flag = 0;
    for (k = 0; k < N && !flag; ++k) {{
        arg[0] = z; arg[1] = U + k * {nu}; arg[2] = P;
        res[0] = next; res[1] = record + k * {nrec};
        res[2] = {nreg} ? regression + k * {nreg} : scratch;
        flag = {name}(arg, res, iw, w, 0);
        memcpy(z, next, sizeof(double) * {nz});
    }}
    free(iw);
    free(w);
    free(arg);
    free(res);
    return flag;
}}
"""


class CompiledLoop:
    """The closed-loop steps of one (controller, plant, environment, substeps), compiled.

    Builds the lean and the regression step, generates C for them with one
    driver each, compiles a shared library once per structure (cached beside
    the controller's regressors) and calls it with ctypes. Without a
    compiler, :meth:`run` falls back to CasADi's virtual machine, tick by tick.

    Args:
        controller: The controller (its structure and gains layout).
        plant: The true arm (only its structure is baked in; masses are inputs).
        environment: The field (only its kind is baked in; numbers are inputs).
        substeps: RK4 steps of the plant per control period.
        backend: ``"auto"``, ``"compiled"`` or ``"vm"``.
    """

    def __init__(
        self,
        controller: AdaptiveImpedanceController,
        plant: Arm,
        environment: Environment,
        substeps: int,
        backend: str = "auto",
    ):
        if backend not in ("auto", "compiled", "vm"):
            raise IlcPinError(f"unknown backend {backend!r}; use 'auto', 'compiled' or 'vm'")
        self.layouts = {
            reg: _layouts(controller, environment, plant.n_bodies, reg) for reg in (False, True)
        }
        key = "|".join(
            [
                FASTPATH_VERSION,
                TICK_VERSION,
                plant.model_hash(),
                environment.symbolic_key,
                str(substeps),
                str(self.layouts[False].params.size),
            ]
        )
        self.name = "closed_loop_" + hashlib.sha256(key.encode()).hexdigest()[:16]
        folder = controller.reg.folder
        self._functions: dict[bool, ca.Function] = {}
        for reg in (False, True):
            path = folder / f"{self.name}_{int(reg)}.casadi"
            try:
                f = ca.Function.load(str(path))
            except RuntimeError:
                f = build_step(controller, plant, environment, substeps, reg)
                atomic_save(f, path)
            self._functions[reg] = f
        self.backend = "vm"
        self._library: ctypes.CDLL | None = None
        if backend != "vm" and controller.reg.backend == "compiled":
            try:
                self._library = self._load(folder)
                self.backend = "compiled"
            except IlcPinError as e:
                if backend == "compiled":
                    raise
                warnings.warn(
                    f"{e}; the closed loop runs in CasADi's virtual machine", stacklevel=2
                )
        elif backend == "compiled":
            raise IlcPinError("the compiled closed loop needs the compiled regressors")
        self._kernels: dict[bool, Kernel] = {}

    def _load(self, folder: Path) -> ctypes.CDLL:
        so = folder / f"{self.name}.so"
        if not so.exists():
            _compile_with_drivers(self._functions, self.layouts, folder, self.name)
        try:
            library = ctypes.CDLL(str(so))
        except OSError as e:
            raise IlcPinError(f"could not load the compiled closed loop {so}: {e}") from e
        for reg, f in self._functions.items():
            run = getattr(library, f"{f.name()}_run")
            pointer = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
            run.argtypes = [pointer, pointer, pointer, ctypes.c_longlong, pointer, pointer]
            run.restype = ctypes.c_int
            setattr(self, f"_run_{int(reg)}", run)
        return library

    def run(
        self,
        regression: bool,
        z: np.ndarray,
        U: np.ndarray,
        P: np.ndarray,
        record: np.ndarray,
        regression_out: np.ndarray,
    ) -> None:
        """Advance ``z`` (in place) over ``len(U)`` ticks, writing one record row per tick.

        Args:
            regression: Use the step with the regression filters.
            z: State, :attr:`layouts`'s ``state``.
            U: Per-tick inputs, (N, tick size), C-contiguous.
            P: Constants.
            record: (N, record size) output, C-contiguous.
            regression_out: (N, regression size) output (ignored by the lean step).
        """
        N = len(U)
        if self._library is not None:
            run = getattr(self, f"_run_{int(regression)}")
            if run(z, U, P, N, record, regression_out) != 0:
                raise IlcPinError("the compiled closed loop failed to evaluate")
            return
        kernel = self._kernels.get(regression)
        if kernel is None:
            kernel = self._kernels[regression] = Kernel(self._functions[regression])
        nz = z.size
        next_z = np.zeros(nz)
        for k in range(N):
            kernel.bind_input(0, z)
            kernel.bind_input(1, U[k])
            kernel.bind_input(2, P)
            kernel.bind_output(0, next_z)
            kernel.bind_output(1, record[k])
            if regression:
                kernel.bind_output(2, regression_out[k])
            kernel()
            z[:] = next_z


def _compile_with_drivers(
    functions: dict[bool, ca.Function], layouts: dict[bool, _Layouts], folder: Path, name: str
) -> None:
    """Generate C for the steps plus their drivers and compile ``folder/name.so``."""
    drivers = "".join(
        _DRIVER.format(
            name=f.name(),
            nz=layouts[reg].state.size,
            nu=layouts[reg].tick.size,
            nrec=layouts[reg].record.size,
            nreg=layouts[reg].regression,
        )
        for reg, f in functions.items()
    )
    compile_library(list(functions.values()), folder, name, drivers)


def simulate_compiled(
    arm: Arm,
    controller: AdaptiveImpedanceController,
    environment: Environment | Callable | None,
    reference: Trajectory,
    duration: float,
    q0: np.ndarray,
    dq0: np.ndarray | None = None,
    *,
    task: Trajectory | None = None,
    sensor: ForceSensor | None = None,
    substeps: int = 1,
    keep_estimate: bool = True,
    manipulability_threshold: float = 1e-4,
    record_lyapunov: bool = True,
    friction: np.ndarray | float = 0.0,
    backend: str = "auto",
) -> Rollout:
    """:func:`ilc_pin.simulate.simulate` on the compiled closed loop: the same trial, faster.

    Arguments as :func:`~ilc_pin.simulate.simulate`, plus ``backend``
    (``"auto"``, ``"compiled"`` or ``"vm"``).

    Raises:
        IlcPinError: If the environment or sensor has no compiled form (see
            :func:`unsupported_reason`); :func:`~ilc_pin.simulate.simulate`
            then takes the reference path by itself.
    """
    n, m = arm.nv, arm.task_dim
    environment = as_environment(environment, m)
    why = unsupported_reason(environment, sensor)
    if why:
        raise IlcPinError(f"no compiled closed loop: {why}")
    loop = compiled_loop(controller, arm, environment, substeps, backend)
    sensor = sensor or ForceSensor()
    sensor.reset()
    origin, dt = controller.origin, controller.dt
    steps = int(round(duration / dt))
    times = dt * np.arange(steps + 1)
    x_r = np.asarray(vectorised(reference)(times), dtype=float).reshape(steps + 1, m)
    snapshot = controller.snapshot()
    q = np.array(q0, dtype=float)
    dq = np.zeros(n) if dq0 is None else np.array(dq0, dtype=float)
    controller.reset(q, dq, 0.0, keep_estimate=keep_estimate)

    # tick 0: nothing to propagate; the reference tick
    x, J = arm.task_position_and_jacobian(q)
    x = x - origin
    xdot = J @ dq
    f = environment.force(x, xdot, 0.0)
    f_measured = sensor.measure(f)
    tau = controller.tick(0.0, q, dq, f_measured, x_r[0])
    lean = loop.layouts[False]
    rows = np.zeros((steps + 1, lean.record.size))
    first = dict(
        q=q, dq=dq, x=x, xdot=xdot, f=f, f_measured=f_measured, tau=tau, J=J,
        eps=controller.eps, s=controller.s, psi=controller.psi,
        saturated=float(controller.saturated), sensor_fault=float(controller.sensor_fault),
        projected=float(controller.projected),
    )  # fmt: skip
    rows[0] = lean.record.pack(first)
    status, reason = "ok", ""
    problem = check_state(
        arm, q, dq, tau, J, arm.lower_limit, arm.upper_limit, manipulability_threshold
    )
    last = 0
    if problem:
        status, reason = "failed", f"t = 0.000 s: {problem}"
    else:
        noise = np.zeros((steps, m))
        if sensor.noise_std > 0:  # the reference's draws, in its order
            noise = sensor.noise_std * sensor.rng.standard_normal((steps, m))
        ticks = np.zeros((steps + 1, lean.tick.size))
        ticks[:, 0] = times
        ticks[:, 1 : 1 + m] = x_r
        ticks[1:, 1 + m :] = noise
        status, reason, last = _run_stretches(
            loop, controller, arm, environment, sensor, friction, substeps, ticks, rows,
            manipulability_threshold,
        )  # fmt: skip
    rows = rows[: last + 1]
    R = {k: rows[:, sl] for k, sl in lean.record.slices.items()}
    faults = R["sensor_fault"][:, 0] > 0.5
    t = times[: last + 1]
    status, reason, excitation = conclude_trial(controller, snapshot, status, reason, t, faults)
    lyapunov = np.full((len(t), 2), np.nan)
    if record_lyapunov:
        psi_true = controller.reg.base.project(arm.inertial_parameters())
        e = R["psi"] - psi_true
        lyapunov[:, 1] = 0.5 * np.sum(e * (e / controller.adaptation), axis=1)
        for k, (qk, sk) in enumerate(zip(R["q"], R["s"], strict=True)):
            lyapunov[k, 0] = 0.5 * sk @ arm.mass_matrix(qk) @ sk
    return Rollout(
        t=t,
        x=R["x"].copy(),
        xdot=R["xdot"].copy(),
        x_r=x_r[: last + 1].copy(),
        x_t=np.zeros((len(t), m)) if task is None else np.asarray(vectorised(task)(t), dtype=float),
        f_ext=R["f"].copy(),
        f_measured=R["f_measured"].copy(),
        q=R["q"].copy(),
        dq=R["dq"].copy(),
        tau=R["tau"].copy(),
        eps=R["eps"].copy(),
        psi=R["psi"].copy(),
        saturated=R["saturated"][:, 0] > 0.5,
        sensor_fault=faults,
        lyapunov=lyapunov,
        plant="arm",
        status=status,
        reason=reason,
        **trial_record(arm, controller, excitation, substeps, f"compiled ({loop.backend})"),
    )


def _run_stretches(
    loop: CompiledLoop,
    controller: AdaptiveImpedanceController,
    arm: Arm,
    environment: Environment,
    sensor: ForceSensor,
    friction: np.ndarray | float,
    substeps: int,
    ticks: np.ndarray,
    rows: np.ndarray,
    manipulability_threshold: float,
) -> tuple[str, str, int]:
    """Ticks 1 … K−1 in stretches; returns ``(status, reason, last tick recorded)``."""
    n, m, r = controller.n, controller.m, controller.r
    dt = controller.dt
    steps = len(ticks) - 1
    regression = controller.excitation is None
    layouts = loop.layouts[regression]
    P = layouts.params.pack(
        dict(
            controller=controller.parameter_vector(),
            environment=environment.parameter_vector(),
            pi=arm.inertial_parameters(),
            armature=np.asarray(arm.model.armature, dtype=float),
            friction=np.broadcast_to(np.asarray(friction, dtype=float), (n,)),
            bias=np.broadcast_to(sensor.bias, (m,)),
            h=dt / substeps,
        )
    )
    z = np.concatenate([rows[0, :n], rows[0, n : 2 * n], controller.state_vector(regression)])
    stride, whole = controller.window_blocks()
    regression_rows = np.zeros((stride, n * r + n))
    lean = loop.layouts[False].record
    limits = (arm.lower_limit, arm.upper_limit)
    k = 1
    while k <= steps:
        if regression and controller.excitation is not None:  # excited at the last check
            regression = False
            P[loop.layouts[False].params.slices["controller"]] = controller.parameter_vector()
            z = z[: loop.layouts[False].state.size].copy()
        count = min(stride - (k - 1) % stride, steps - k + 1) if regression else steps - k + 1
        U = ticks[k : k + count]
        record = rows[k : k + count]
        loop.run(regression, z, U, P, record, regression_rows[:count])
        bad = _first_bad_tick(record, lean, limits, manipulability_threshold, n, m)
        if bad is not None:
            R = {key: record[bad, sl] for key, sl in lean.slices.items()}
            J = R["J"].reshape(n, m).T
            problem = (
                check_state(arm, R["q"], R["dq"], R["tau"], J, *limits, manipulability_threshold)
                or "the state or the torque is not finite (NaN or inf)"
            )
            t = ticks[k + bad, 0]
            return "failed", f"t = {t:.3f} s: {problem}", k + bad
        if regression:
            controller.record_regression_rows(
                ticks[k : k + count, 0], regression_rows[:count], whole
            )
        k += count
    projected = int(np.sum(rows[1:, lean.slices["projected"]]))
    controller.load_state(
        z[2 * n :], _controller_record(rows[steps], lean, controller), ticks[steps, 0], projected
    )
    return "ok", "", steps


def _controller_record(
    row: np.ndarray, lean: Layout, controller: AdaptiveImpedanceController
) -> np.ndarray:
    """The controller's record (:func:`~ilc_pin.controller.record_layout`) of one step's row."""
    R = {k: row[sl] for k, sl in lean.slices.items()}
    values = dict(
        eps=R["eps"], s=R["s"], x=R["x"], dx=R["xdot"], psi=R["psi"], saturated=R["saturated"],
        sensor_fault=R["sensor_fault"], projected=R["projected"],
    )  # fmt: skip
    return record_layout(controller.n, controller.m, controller.r).pack(values)


def _first_bad_tick(
    record: np.ndarray,
    lean: Layout,
    limits: tuple[np.ndarray, np.ndarray],
    manipulability_threshold: float,
    n: int,
    m: int,
) -> int | None:
    """Index of the first row where :func:`~ilc_pin.simulate.check_state` would stop, or None."""
    S = lean.slices
    q, dq, tau = record[:, S["q"]], record[:, S["dq"]], record[:, S["tau"]]
    bad = ~(np.isfinite(q).all(1) & np.isfinite(dq).all(1) & np.isfinite(tau).all(1))
    bad |= ((q < limits[0]) | (q > limits[1])).any(1)
    J = record[:, S["J"]].reshape(-1, n, m).transpose(0, 2, 1)
    with np.errstate(invalid="ignore"):
        w = np.sqrt(np.maximum(np.linalg.det(J @ J.transpose(0, 2, 1)), 0.0))
    bad |= ~(w >= manipulability_threshold)
    hits = np.flatnonzero(bad)
    return int(hits[0]) if hits.size else None


_LOOPS: dict[tuple, CompiledLoop] = {}


def compiled_loop(
    controller: AdaptiveImpedanceController,
    plant: Arm,
    environment: Environment,
    substeps: int,
    backend: str = "auto",
) -> CompiledLoop:
    """The :class:`CompiledLoop` for this structure, built once per process."""
    key = (
        str(controller.reg.folder),
        plant.model_hash(),
        environment.symbolic_key,
        substeps,
        backend,
        controller.r,
    )
    if key not in _LOOPS:
        _LOOPS[key] = CompiledLoop(controller, plant, environment, substeps, backend)
    return _LOOPS[key]
