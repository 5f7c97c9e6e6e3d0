"""The compiled closed-loop step: one control period of plant, environment, sensor and controller.

One **closed-loop step** (the plant's RK4 over one control period with the
torque held, the environment's force at the new state, the force sensor,
then one controller tick of :func:`ilc_pin.control.law.build_update`) is a
single CasADi function, built from the same interaction closure, plant
acceleration and RK4 step as the reference engine (:mod:`ilc_pin.sim.trial`).
The plant's dynamics are the Articulated Body Algorithm of
:mod:`ilc_pin.symbolic.aba` with the *true* inertial parameters, an
independent derivation from the controller's regressors.

The step is an ``MX`` graph of three ``SX`` functions it calls: the plant's
acceleration (once per RK4 stage), its contact, and the controller's update.
Inlined into one ``SX`` graph, the four stages copied the Articulated Body
Algorithm four times over (Panda: 1.8 instead of 1.4 MB of C for gcc).

A small C driver generated beside the step runs it tick after tick over a
stretch of the trial, so Python is out of the inner loop. Why a hand-written
driver rather than CasADi's ``mapaccum``: a stretch has any length (it ends
at the next excitation check, or at the trial's end), which a ``mapaccum``
fixes when it is built; and mapping the step's ``SX`` graph symbolically
copies it once per tick, which gcc then takes minutes to compile.

Without a C compiler the step runs tick by tick in CasADi's virtual machine:
the same numbers, slower.
"""

from __future__ import annotations

import ctypes
import hashlib
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..control.controller import AdaptiveImpedanceController
from ..control.law import TICK_VERSION, build_update
from ..control.layouts import (
    Layout,
    pack_parameters,
    parameter_layout,
    record_layout,
    state_layout,
)
from ..environments.base import Environment
from ..errors import BuildError, IlcPinError
from ..integrators import rk4_step
from ..model.arm import Arm
from ..symbolic.aba import build_plant_functions
from ..symbolic.cache import compile_library, load_or_build, load_or_compile
from ..symbolic.evaluate import Kernel
from .trial import interaction, plant_acceleration

STEP_VERSION = "6"
"""Bumped whenever the generated step or its driver changes, so that caches are rebuilt."""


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
            ("controller", pack_parameters(controller).size),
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
            ("rate_limited", 1),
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
    state, see ``_layouts()``): the plant's ``substeps`` RK4 steps under the
    held torque plus ``Jᵀ f_ext − b ⊙ q̇``, the environment's force at the new
    state, the sensor (``f + bias + noise``), and the controller tick ``k``
    of :func:`~ilc_pin.control.law.build_update` over the nominal period
    (before excitation, with its window sample as the ``regression`` output).
    The plant holds the joint torque ``tau`` of the controller state: the
    command, plus ``g(q)`` when the robot compensates gravity.
    """
    n, m, r = controller.n, controller.m, controller.r
    L = _layouts(controller, environment, plant.n_bodies, regression)
    accel, contact = _plant_functions(plant, environment, L.params, n, m)
    update = build_update(
        controller.reg, n, m, regression, controller.damping, controller.robot_gravity
    )
    z, u, p = (
        ca.MX.sym(k, lay.size) for k, lay in (("z", L.state), ("u", L.tick), ("p", L.params))
    )
    Z, U, P = L.state.split(z), L.tick.split(u), L.params.split(p)
    controller_params = P["controller"]
    states = state_layout(n, m, r, regression)
    held = states.split(Z["controller"])["tau"]
    period = controller_params[parameter_layout(n, m, r).slices["dt"]]

    def held_accel(q: ca.MX, dq: ca.MX, t: ca.MX) -> ca.MX:
        return accel(q, dq, held, p)

    q, dq, h = Z["q"], Z["dq"], P["h"]
    for _ in range(substeps):  # t is not an input: the built-in fields do not depend on it
        q, dq = rk4_step(held_accel, q, dq, 0, h)
    x, xdot, f, J = contact(q, dq, p)
    f_measured = f + P["bias"] + U["noise"]
    outputs = update(
        U["t"], period, q, dq, f_measured, U["x_r"], Z["controller"], controller_params
    )
    state, rec = outputs[0], outputs[2]
    tau = states.split(state)["tau"]
    R = record_layout(n, m, r).split(rec)
    record = ca.vertcat(
        q, dq, x, xdot, f, f_measured, tau, ca.vec(J),
        R["eps"], R["s"], R["psi"], R["saturated"], R["rate_limited"], R["sensor_fault"],
        R["projected"],
    )  # fmt: skip
    results = [ca.vertcat(q, dq, state), record]
    if regression:
        results.append(outputs[4])
    name = "closed_loop_step" + ("_regression" if regression else "")
    return ca.Function(name, [z, u, p], results)


def _plant_functions(
    plant: Arm, environment: Environment, params: Layout, n: int, m: int
) -> tuple[ca.Function, ca.Function]:
    """The true arm's acceleration and contact, as ``SX`` functions the step calls.

    ``plant_accel(q, q̇, τ, params) ↦ q̈`` (:func:`~ilc_pin.sim.trial.plant_acceleration`)
    and ``plant_contact(q, q̇, params) ↦ (x, ẋ, f_ext, J)``
    (:func:`~ilc_pin.sim.trial.interaction`), called by the step's ``MX``
    graph, so that the generated C holds the Articulated Body Algorithm once.
    """
    functions = build_plant_functions(
        plant.model, plant.ee_frame_id, plant.task, plant.orientation_centre
    )
    plant_dynamics, task = functions["plant_dynamics"], functions["plant_task"]
    q, dq, tau = (ca.SX.sym(k, n) for k in ("q", "dq", "tau"))
    p = ca.SX.sym("p", params.size)
    P = params.split(p)
    origin = P["controller"][:m]  # parameter_layout puts the origin first

    def force(x: ca.SX, xdot: ca.SX, t: ca.SX) -> ca.SX:
        return environment.symbolic_force(x, xdot, P["environment"])

    def dynamics(q_: ca.SX, dq_: ca.SX, torque: ca.SX) -> ca.SX:
        return plant_dynamics(q_, dq_, torque, P["pi"], P["armature"])

    contact = interaction(task, force, origin)  # type: ignore[arg-type]
    accel = plant_acceleration(dynamics, contact, tau, P["friction"])
    return (
        ca.Function("plant_accel", [q, dq, tau, p], [accel(q, dq, 0)]),
        ca.Function("plant_contact", [q, dq, p], list(contact(q, dq, 0))),
    )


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
                STEP_VERSION,
                TICK_VERSION,
                controller.damping.key,
                f"g{int(controller.robot_gravity)}",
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

            def step(regression: bool = reg) -> ca.Function:
                return build_step(controller, plant, environment, substeps, regression)

            self._functions[reg], _ = load_or_build(folder / f"{self.name}_{int(reg)}.casadi", step)
        self.backend = "vm"
        self._library: ctypes.CDLL | None = None
        if backend != "vm" and controller.reg.backend == "compiled":
            try:
                self._library = self._load(folder)
                self.backend = "compiled"
            except BuildError as e:
                if backend == "compiled":
                    raise
                warnings.warn(
                    f"{e}; the closed loop runs in CasADi's virtual machine", stacklevel=2
                )
        elif backend == "compiled":
            raise BuildError("the compiled closed loop needs the compiled regressors")
        self._kernels: dict[bool, Kernel] = {}

    def _load(self, folder: Path) -> ctypes.CDLL:
        library, _ = load_or_compile(
            folder / f"{self.name}.so",
            lambda copy: ctypes.CDLL(str(copy)),
            lambda: _compile_with_drivers(self._functions, self.layouts, folder, self.name),
        )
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
            z: State, laid out as the ``state`` of ``self.layouts``.
            U: Per-tick inputs, (N, tick size), C-contiguous.
            P: Constants.
            record: (N, record size) output, C-contiguous.
            regression_out: (N, regression size) output (ignored by the lean step).
        """
        N = len(U)
        if self._library is not None:
            run = getattr(self, f"_run_{int(regression)}")
            if run(z, U, P, N, record, regression_out) != 0:
                raise BuildError("the compiled closed loop failed to evaluate")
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
        controller.damping.key,
        controller.robot_gravity,
        plant.model_hash(),
        environment.symbolic_key,
        substeps,
        backend,
        controller.r,
    )
    if key not in _LOOPS:
        _LOOPS[key] = CompiledLoop(controller, plant, environment, substeps, backend)
    return _LOOPS[key]
