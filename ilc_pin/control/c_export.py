"""The controller as self-contained C99: ``ilc-pin export SCENARIO --c DIR`` and :func:`export_c`.

The law of one tick is the same CasADi function the real-time step compiles
(:func:`~ilc_pin.control.law.build_update`, both regimes), generated as C by
CasADi's ``CodeGenerator``, with a small generated function for what a start
needs (``x_a = J q̇ + Ξ x``, ``Ω x_a``, ``Y_p(q, q̇)``). The rest is the
hand-written glue of :mod:`ilc_pin.control.c_glue`: the two state slots used
in turn, the excitation window of blocks, the check every check period
(Cholesky), the freeze at ``T_e`` (Jacobi eigen-factors of the implicit
step), with the offsets of the layouts (:mod:`ilc_pin.control.layouts`)
emitted as ``#define`` s. No heap, no Python, no CasADi runtime: the caller
owns one state buffer of :func:`state_doubles` doubles.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..errors import BuildError, InputError, StorageError
from ..model.structure import TASK_COORDINATES, TASK_DIMENSIONS
from ..version import __version__
from .c_glue import HEADER, PRAGMAS, SOURCE
from .c_window import WINDOW
from .controller import AdaptiveImpedanceController
from .excitation import TIME_TOLERANCE
from .law import update_function
from .layouts import pack_parameters, pack_state, parameter_layout, record_layout, state_layout

GENERATED = ("ilc_update_lean", "ilc_update_regression", "ilc_start_terms")
"""The CasADi functions of the export, one generated C file each."""

FILES = (
    "ilc_controller.h",
    "ilc_controller.c",
    *(f"{name}.c" for name in GENERATED),
    "ilc_controller.mk",
    "ilc_controller.cmake",
    "README.md",
)
"""Every file :func:`export_c` writes; a folder holding anything else is refused."""

HEADER_DOUBLES = 10
"""The counters at the start of the state (``H_*`` of the glue), stored as doubles."""


def export_c(source: Any, folder: str | Path, name: str | None = None) -> list[Path]:
    """Write the controller as self-contained C99 into ``folder`` (see docs/c_export.md).

    Args:
        source: An :class:`~ilc_pin.experiment.setup.Setup` (its controller and
            arm) or an :class:`~.AdaptiveImpedanceController` (its current
            estimate and excitation data are exported as ``ilc_init``'s).
        folder: The folder to write; created if missing. One that holds
            files other than an earlier export's is refused.
        name: What to call the export in its comments; default the scenario's name.

    Returns:
        The files written, in the order of :data:`FILES`.

    Raises:
        InputError: ``source`` is neither a setup nor a controller.
        StorageError: ``folder`` holds other files, or cannot be written.
        BuildError: A generated function the glue cannot call (see :func:`export_functions`).
    """
    controller, arm, label = _source(source)
    target = _checked_folder(Path(folder))
    functions = export_functions(controller)
    values = _template_values(controller, label if name is None else name, functions)
    texts = {
        "ilc_controller.h": HEADER.substitute(values),
        "ilc_controller.c": SOURCE.substitute(values),
        **{f"{k}.c": _generated_c(f) for k, f in functions.items()},
        "ilc_controller.mk": MAKEFILE,
        "ilc_controller.cmake": CMAKE,
        "README.md": readme(controller, arm, label if name is None else name, work_size(functions)),
    }
    written = []
    try:
        for file in FILES:
            (target / file).write_text(texts[file])
            written.append(target / file)
    except OSError as e:
        raise StorageError(f"cannot write {target}: {e.strerror or e}") from None
    return written


def _source(source: Any) -> tuple[AdaptiveImpedanceController, Any, str]:
    """``(controller, arm or None, name)`` of a setup or a controller."""
    if isinstance(source, AdaptiveImpedanceController):
        return source, None, "controller"
    controller = getattr(source, "controller", None)
    if callable(controller) and hasattr(source, "arm") and hasattr(source, "scenario"):
        return controller(), source.arm, source.scenario.name
    raise InputError(
        f"export_c takes a Setup (ilc_pin.build(scenario)) or an AdaptiveImpedanceController, "
        f"not {type(source).__name__}"
    )


def _checked_folder(folder: Path) -> Path:
    """``folder``, created; refused if it holds anything but an earlier export's files."""
    if folder.exists() and not folder.is_dir():
        raise StorageError(f"cannot export into {folder}: it is a file, not a folder")
    if folder.is_dir():
        ours = (*FILES, ".ilc-pin.lock")  # and the lock of ``ilc-pin export`` writing them
        others = sorted(p.name for p in folder.iterdir() if p.name not in ours)
        if others:
            raise StorageError(
                f"cannot export into {folder}: it holds other files ({', '.join(others[:3])}"
                f"{', ...' if len(others) > 3 else ''}); give an empty or new folder"
            )
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise StorageError(f"cannot create {folder}: {e.strerror or e}") from None
    return folder


def export_functions(controller: AdaptiveImpedanceController) -> dict[str, ca.Function]:
    """The CasADi functions of :data:`GENERATED`, named as the C calls them.

    Raises:
        BuildError: A function that needs more pointer or integer work than
            its own arguments (the glue passes none).
    """
    c = controller
    out = {}
    for regression, name in ((False, GENERATED[0]), (True, GENERATED[1])):
        f = update_function(c.reg, c.n, c.m, regression, c.damping, c.robot_gravity, False)
        inputs = f.sx_in()
        out[name] = ca.Function(name, inputs, f.call(inputs), f.name_in(), f.name_out())
    out[GENERATED[2]] = start_terms(controller)
    for f in out.values():  # the glue passes exactly one pointer per input and output
        if f.sz_arg() > f.n_in() or f.sz_res() > f.n_out() or f.sz_iw() > 0:
            raise BuildError(f"{f.name()} needs more than its own arguments; cannot export it")
    return out


def start_terms(controller: AdaptiveImpedanceController) -> ca.Function:
    """``(q, q̇, params) -> (x_a, Ω x_a, Y_p)``: what ``ilc_start`` computes (controller.reset).

    ``x_a = J q̇ + Ξ (φ(q) − x₀)`` makes ε(0) = 0 and the held input ``Ω x_a``
    keeps ``ẋ_a = 0`` until the first tick; ``Y_p(q, q̇)`` (n, r) is ``Y_p0`` of eq. (30).
    """
    c, m = controller, controller.m
    q, dq = ca.SX.sym("q", c.n), ca.SX.sym("dq", c.n)
    layout = parameter_layout(c.n, m, c.r)
    p = ca.SX.sym("params", layout.size)
    P = layout.split(p)
    Xi = ca.reshape(P["gains"][: m * m], m, m)  # see law.gain_vector
    Omega = ca.reshape(P["gains"][m * m : 2 * m * m], m, m)
    x = c.reg.symbolic_function("task_position")(q) - P["origin"]
    x_a = ca.mtimes(c.reg.symbolic_function("task_jacobian")(q), dq) + ca.mtimes(Xi, x)
    Y_p = c.reg.symbolic_function("momentum_base")(q, dq)
    return ca.Function(
        GENERATED[2], [q, dq, p], [x_a, ca.mtimes(Omega, x_a), Y_p],
        ["q", "dq", "params"], ["x_a", "x_a_input", "Y_p0"],
    )  # fmt: skip


def _generated_c(function: ca.Function) -> str:
    """The C of one function, without CasADi's exports, ``int`` indices and ``double`` reals."""
    options: dict[str, Any] = {
        "with_header": False,
        "with_export": False,
        "casadi_int": "int",
        "casadi_real": "double",
        "verbose": False,
    }
    gen = ca.CodeGenerator(f"{function.name()}.c", options)
    gen.add(function)
    return PRAGMAS + gen.dump()


def work_size(functions: dict[str, ca.Function]) -> int:
    """Doubles of work the generated functions need (at least 1: no empty array)."""
    return max(1, *(f.sz_w() for f in functions.values()))


def ring_capacity(controller: AdaptiveImpedanceController) -> int:
    """Blocks the window of an export holds at most, the one just pushed included.

    Each block holds at least ``⌊check_period / dt⌋ − 1`` samples (at the
    nominal period), and the blocks after the window's oldest hold fewer
    than ``window_samples``.
    """
    learning = controller.learning
    shortest = max(1, math.floor(learning.check_period / controller.dt + 1e-9) - 1)
    return 2 + (max(1, learning.window_samples) - 1) // shortest


def state_doubles(controller: AdaptiveImpedanceController, work: int = 0) -> int:
    """Doubles of an export's state buffer (``ilc_state_size() / 8``), with ``work`` of CasADi's."""
    n, m, r = controller.n, controller.m, controller.r
    full, params = state_layout(n, m, r, True).size, parameter_layout(n, m, r).size
    window = 2 * (r * r + r) + ring_capacity(controller) * (r * r + r + 1)
    scratch = r * r + n * r + 2 * n + record_layout(n, m, r).size + work
    return HEADER_DOUBLES + 2 * full + params + window + scratch


def _c_number(x: float) -> str:
    """A double as C reads it back exactly (``repr`` round-trips; C99's ``INFINITY``)."""
    if math.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    if not math.isfinite(x):
        raise InputError("the exported controller has a constant that is not a number")
    return repr(float(x))


def _c_array(values: np.ndarray) -> str:
    """The entries of an initialiser, four a line."""
    items = [_c_number(v) for v in np.asarray(values, dtype=float).ravel()]
    return ",\n".join("    " + ", ".join(items[i : i + 4]) for i in range(0, len(items), 4))


def _template_values(
    c: AdaptiveImpedanceController, label: str, functions: dict[str, ca.Function]
) -> dict[str, str]:
    n, m, r = c.n, c.m, c.r
    work = work_size(functions)
    state, params = state_layout(n, m, r, True), parameter_layout(n, m, r)
    defines = [f"#define STATE_FULL {state.size}", f"#define PARAM_SIZE {params.size}"]
    defines += [f"#define S_{k.upper()} {sl.start}" for k, sl in state.slices.items()]
    defines += [f"#define P_{k.upper()} {sl.start}" for k, sl in params.slices.items()]
    excitation = c.excitation
    constants = {
        "RECORD_SIZE": record_layout(n, m, r).size,
        "WORK_SIZE": work,
        "RING_CAPACITY": ring_capacity(c),
        "WINDOW_SAMPLES": f"{max(1, c.learning.window_samples)}.0",
        "CHECK_PERIOD": _c_number(c.learning.check_period),
        "THRESHOLD": _c_number(c.learning.threshold),
        "K2": _c_number(c.gains.K2),
        "DT": _c_number(c.dt),
        "TIME_TOLERANCE": _c_number(TIME_TOLERANCE),
        "EXPORTED_REGRESSION": "1.0" if excitation is None else "0.0",
        "EXPORTED_T_E": "-1.0" if excitation is None else _c_number(excitation.T_e),
    }
    defines += [f"#define {k} {v}" for k, v in constants.items()]
    lean = pack_state(c, False)  # psi is the only part ilc_init keeps
    return dict(
        scenario=label, version=__version__, n=str(n), m=str(m), r=str(r),
        rate=_c_number(1.0 / c.dt), defines="\n".join(defines), window=WINDOW,
        params=_c_array(pack_parameters(c)),
        psi=_c_array(lean[state_layout(n, m, r, False).slices["psi"]]),
    )  # fmt: skip


MAKEFILE = r"""# ilc_controller.mk: include from your Makefile; link $(ILC_LIB) and -lm.
#   include path/to/export/ilc_controller.mk
#   my_robot: my_robot.o $(ILC_LIB) ; $(CC) -o $@ $^ -lm
# The objects and the library go to $(ILC_BUILD) (default ilc_build/), not into the export.
# ISO C99 (no GNU extensions) keeps floating-point contraction off, so the export gives the
# numbers of ilc-pin's own step; never build it with -ffast-math (it drops the finite checks).
ILC_DIR := $(dir $(lastword $(MAKEFILE_LIST)))
ILC_BUILD ?= ilc_build/
ILC_CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror
ILC_OBJECTS := $(addprefix $(ILC_BUILD),ilc_controller.o ilc_update_lean.o \
	ilc_update_regression.o ilc_start_terms.o)
ILC_LIB := $(ILC_BUILD)libilc_controller.a

$(ILC_BUILD)%.o: $(ILC_DIR)%.c $(ILC_DIR)ilc_controller.h
	@mkdir -p $(ILC_BUILD)
	$(CC) $(ILC_CFLAGS) -c $< -o $@

$(ILC_LIB): $(ILC_OBJECTS)
	$(AR) rcs $@ $^
"""

CMAKE = r"""# ilc_controller.cmake: include() from your CMakeLists.txt, then
#   target_link_libraries(my_controller PRIVATE ilc_controller)
# ISO C99 (C_EXTENSIONS OFF) keeps floating-point contraction off; never use -ffast-math.
add_library(ilc_controller STATIC
  ${CMAKE_CURRENT_LIST_DIR}/ilc_controller.c
  ${CMAKE_CURRENT_LIST_DIR}/ilc_update_lean.c
  ${CMAKE_CURRENT_LIST_DIR}/ilc_update_regression.c
  ${CMAKE_CURRENT_LIST_DIR}/ilc_start_terms.c)
target_include_directories(ilc_controller PUBLIC ${CMAKE_CURRENT_LIST_DIR})
set_target_properties(ilc_controller PROPERTIES
  C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF POSITION_INDEPENDENT_CODE ON)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(ilc_controller PRIVATE -Wall -Wextra -Werror)
endif()
target_link_libraries(ilc_controller PUBLIC m)
"""


def readme(c: AdaptiveImpedanceController, arm: Any, label: str, work: int) -> str:
    """The README of an export: the interface, the units, the coordinates and the state layout.

    Args:
        c: The exported controller.
        arm: Its arm (joint names, frame, task), or None.
        label: What the export is called.
        work: Doubles of work of the generated functions (:func:`work_size`).
    """
    n, m, r = c.n, c.m, c.r
    task = next(k for k, v in TASK_DIMENSIONS.items() if v == m) if arm is None else arm.task
    joints = "" if arm is None else f" ({', '.join(arm.joint_names)})"
    frame = "the end effector" if arm is None else f"frame `{arm.ee_frame}`"
    state, params = state_layout(n, m, r, True), parameter_layout(n, m, r)
    rows = "\n".join(
        f"| `{k}` | {sl.start} | {sl.stop - sl.start} |" for k, sl in state.slices.items()
    )
    prows = "\n".join(
        f"| `{k}` | {sl.start} | {sl.stop - sl.start} |" for k, sl in params.slices.items()
    )
    gravity = (
        '`"robot"`: the returned torque leaves out g(q); the robot adds it'
        if c.robot_gravity
        else '`"command"`: the returned torque includes the estimate\'s gravity'
    )
    return README.format(
        label=label, version=__version__, n=n, m=m, r=r, rate=1.0 / c.dt, joints=joints,
        task=task, coordinates=TASK_COORDINATES[task], frame=frame, gravity=gravity,
        size=8 * state_doubles(c, work), ring=ring_capacity(c), rows=rows, prows=prows,
        check=c.learning.check_period, window=c.learning.window_samples * c.dt,
        full=state.size, lean=state_layout(n, m, r, False).size, nparams=params.size,
        psi0=10 + state.slices["psi"].start,
    )  # fmt: skip


README = """# The controller of `{label}` in C (ilc-pin {version})

Self-contained C99: no heap, no Python, no CasADi runtime, only `libm`. Build it with
`ilc_controller.mk` (make) or `ilc_controller.cmake` (CMake), as ISO C99 without
`-ffast-math`.

```c
size_t ilc_state_size(void);   /* {size} bytes, owned by the caller (8-byte aligned) */
int ilc_init(void *state);     /* the exported gains, impedance, initial estimate, task origin */
int ilc_start(void *state, const double *q, const double *dq);   /* a trial starts */
int ilc_step(void *state, const double *q, const double *dq,
             const double *f_ext, const double *x_r, double *tau);   /* one tick */
int ilc_nq(void); int ilc_task_dim(void);
const double *ilc_psi(const void *state);   /* the estimate (base parameters); NULL if the
                                                state is NULL or ilc_init never wrote it */
```

0 is success; 1 (`ILC_NOT_FINITE`) a `q`, `dq` or `x_r` with an entry that is not finite,
2 (`ILC_NOT_STARTED`) a step before `ilc_start` (or on bytes `ilc_init` did not write),
3 (`ILC_NOT_INITIALISED`) `ilc_start` on bytes `ilc_init` did not write, 4 (`ILC_NULL`) a
NULL `state`, `q`, `dq`, `x_r` or `tau`: on a nonzero return the state is unchanged and `tau`
is not written. An `f_ext` with an entry that is not finite or of 1e6 N (N·m) or more is a
sensor fault, not an error: the tick uses the last good force and skips the adaptation (as
ilc-pin's `controller.step`). A NULL `f_ext` is a robot without a force sensor: zero force.

`ilc_start` is `controller.start(q, dq)` with the estimate and the excitation data kept: the
filters, the window and the torque (0) start afresh, the rest posture is `q`. `ilc_step` is
`controller.step(q, dq, f_ext, x_r=x_r)` at the nominal period 1 / {rate:g} s: adaptation,
composite learning (a window of {window:g} s in blocks of {check:g} s, the excitation check at
every block, the freeze at T_e with the eigen-factors of the implicit step, by Jacobi: the one
tick that costs more, O(r³)), the effort and torque-rate limits. Gravity mode {gravity}.

## Units and coordinates

* `q` [rad or m], `dq` [rad/s or m/s], `tau` [N·m or N]: {n} joints{joints}.
* `x_r`, `f_ext`: {m} task coordinates of {frame} ({task}: {coordinates}) from the task
  origin, world-aligned axes; `x_r` in m (and rad), `f_ext` the force on the end effector in N
  (and the torque in N·m, in the orientation coordinates' dual).
* `ilc_psi`: the {r} base parameters of the estimate, in ilc-pin's base coordinates.

## The state ({size} bytes, doubles)

Counters first (stored as doubles): 0 the slot of the last tick, 1 ticks since the start,
2 regression (1 before T_e), 3 1437013 once initialised and 2874026 once started (values
stray bytes do not hold), 4 the next check time [s], 5 samples of the open block,
6 the window's oldest block, 7 blocks in the window, 8 its samples, 9 T_e [s] (-1 before).
Then two slots of the controller state ({full} doubles each, used in turn; after T_e only the
first {lean} are read), the parameters ({nparams}), the open block's sums (r×r, r), the
window's sums (r×r, r), a ring of {ring} blocks (r×r, r, count) and scratch. All matrices are
column-major. Copying the bytes copies the controller. `ilc_psi` points into the slot of the
last tick (in a fresh state, slot 0: the estimate from double {psi0}).

| slot entry | offset | size |
|---|---|---|
{rows}

| parameter | offset | size |
|---|---|---|
{prows}
"""
