"""The MuJoCo trial loop in C: controller update, ``mj_step`` and the sensor read, per tick.

``ilc_pin.sim.mujoco_engine._run_ticks`` is the reference: Python around
MuJoCo's compiled step, the controller stepped through
``controller.step``, a few NumPy calls per tick. Here the same ticks run in a
small C driver, linked against the ``mujoco`` wheel's ``libmujoco`` (its
headers ship in the wheel) and compiled with the CasADi-generated C of the
controller's update (:func:`~ilc_pin.control.law.update_function`, lean and
with the regression filters) and, for a field the engine applies, of the
environment's force. Per tick, as the reference does:

1. ``mj_forward``; ``q, q̇``; the site's position and Jacobian
   (``mj_jacSite``): ``x − x₀``, ``ẋ = J q̇``;
2. the force: the environment's at ``(x, ẋ)`` (a field), or the force
   sensor's reading turned into the world and negated (a contact geom), or 0;
   measured as ``f + bias + noise`` (the noise drawn for the whole trial at
   its start, in the reference's order);
3. the update, which writes the next controller state and the torque held;
4. a MuJoCo warning of :data:`~ilc_pin.sim.mujoco_engine.WARNINGS` ends the
   stretch at this tick (nothing stepped after it, as the reference stops);
5. the ``substeps`` physics steps with the torque in ``qfrc_applied`` (and a
   field's force by ``mj_applyFT``, evaluated again at each physics step's state).

The driver runs a stretch of ticks: to the next excitation check before
``T_e`` (where Python adds the window samples and checks, as
:class:`~ilc_pin.control.realtime.CompiledRun` does per step), else to the
trial's end. After each stretch the engine looks for the first tick at which
the reference would have stopped (:func:`~.checks.first_problem`, the
contact's depth) and ends the trial there, with the reference's reason.

While the driver runs, MuJoCo's error and warning callbacks are the driver's
own: a warning is still counted in ``mjData.warning`` (step 4), and an error
(``mju_error``) ends the stretch and fails the trial with its message, as
``mujoco.FatalError`` does in the reference.

It runs the ``"xy"`` and ``"xyz"`` tasks with the plain
:class:`~ilc_pin.environments.sensor.ForceSensor`, on arms whose joints are
all hinges or slides, when a C compiler and the compiled regressors are
there (:func:`unsupported`); other trials run in the reference loop.
"""

from __future__ import annotations

import ctypes
import glob
import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..control.controller import AdaptiveImpedanceController
from ..control.excitation import TIME_TOLERANCE
from ..control.law import update_function
from ..control.layouts import record_layout, state_layout
from ..environments.base import Environment
from ..environments.sensor import ForceSensor
from ..errors import BuildError
from ..symbolic.cache import c_compiler, compile_library, load_or_compile

NONE, APPLIED, SENSED = 0, 1, 2
"""How the driver gets the force: none, the field's (applied by the engine), the sensor's."""
STOPPED = {1: "a state that is not finite", 2: "a MuJoCo warning", 3: "MuJoCo error"}
"""Why the driver ended a stretch early, by its return code."""

DRIVER = Path(__file__).with_name("mujoco_loop.c")
"""The driver's C, appended to the generated C after the arm's sizes."""


def mujoco_folder() -> Path:
    """The ``mujoco`` wheel's folder, which holds ``libmujoco`` and ``include/mujoco``."""
    import mujoco

    return Path(mujoco.__file__).resolve().parent


def unsupported(trial: Any, plant: Any) -> str:
    """Why the C loop cannot run this trial (it runs in the reference loop), or ``""``."""
    controller = trial.controller
    if trial.backend == "vm":
        return "backend 'vm' asks for the reference loop"
    if trial.arm.task not in ("xy", "xyz"):
        return f"the {trial.arm.task!r} task (orientation coordinates) runs in Python"
    if type(trial.sensor) is not ForceSensor:
        return f"the force sensor {type(trial.sensor).__name__} is not the plain ForceSensor"
    if plant.applied and not trial.environment.supports_symbolic:
        return f"the environment {type(trial.environment).__name__} has no CasADi form"
    if plant.model.nq != plant.model.nv or plant.model.nv != controller.n:
        return "the MuJoCo model has joints that are not hinges or slides"
    if controller.reg.backend != "compiled":
        return "the controller's regressors are not compiled"
    try:
        c_compiler()
        if not glob.glob(str(mujoco_folder() / "libmujoco.so*")):
            return "the mujoco wheel has no libmujoco.so to link"
    except BuildError as e:
        return str(e)
    return ""


class MujocoLoop:
    """The C driver of one controller structure and environment kind, compiled and loaded.

    The controller's updates are not compiled again: the driver calls them
    in the libraries the controller itself loads (the regressors' cache,
    :func:`~ilc_pin.control.law.update_function`), through pointers it is
    handed, so that only the driver and the field's force are compiled here
    (a second per arm). The libraries stay loaded as long as this object.

    Args:
        controller: The controller (its structure, damping and gravity mode).
        environment: The environment (its kind, when the engine applies its force).
        applied: Whether the engine applies the environment's force (a field without a geom).
    """

    def __init__(self, controller: AdaptiveImpedanceController, environment: Environment,
                 applied: bool):  # fmt: skip
        import mujoco

        c = controller
        n, m, r = c.n, c.m, c.r
        self.n, self.m = n, m
        self.full, self.lean = state_layout(n, m, r, True), state_layout(n, m, r, False)
        self.crec = record_layout(n, m, r)
        self.nsample = n * r + n
        self.nrec = 3 * n + 4 * m + m * n + self.crec.size + 1 + n
        folder = Path(c.reg.folder)
        symbolic = {
            reg: update_function(c.reg, n, m, reg, c.damping, c.robot_gravity, compiled=False)
            for reg in (False, True)
        }
        self._updates = {reg: _update_library(f, folder) for reg, f in symbolic.items()}
        x, xdot = ca.SX.sym("x", m), ca.SX.sym("xdot", m)
        p = ca.SX.sym("p", environment.parameter_vector().size)
        force = environment.symbolic_force(x, xdot, p) if applied else ca.SX.zeros(m)
        self.force = ca.Function("ilc_mj_force", [x, xdot, p], [force])
        functions = [*symbolic.values(), self.force]
        work = max(f.sz_w() for f in functions), max(f.sz_iw() for f in functions)
        defines = {
            "ILC_N": n, "ILC_M": m, "ILC_NZ_FULL": self.full.size, "ILC_NZ_LEAN": self.lean.size,
            "ILC_NREC": self.nrec, "ILC_NCREC": self.crec.size, "ILC_NSAMPLE": self.nsample,
            "ILC_TAU_AT": self.full.slices["tau"].start, "ILC_W": work[0] + 1,
            "ILC_IW": work[1] + 1,
        }  # fmt: skip
        self._driver = "".join(f"#define {k} {v}\n" for k, v in defines.items())
        self._driver += DRIVER.read_text()
        kind = environment.symbolic_key if applied else "-"
        key = "|".join([self._driver, kind, mujoco.__version__])
        self.name = "mujoco_loop_" + hashlib.sha256(key.encode()).hexdigest()[:16]
        self.library = self._load(folder)

    def _load(self, folder: Path) -> ctypes.CDLL:
        wheel = mujoco_folder()
        (lib,) = sorted(glob.glob(str(wheel / "libmujoco.so*")))[:1]
        flags = [f"-I{wheel / 'include'}", lib, f"-Wl,-rpath,{wheel}"]
        library, _ = load_or_compile(
            folder / f"{self.name}.so",
            lambda copy: ctypes.CDLL(str(copy), mode=os.RTLD_LOCAL),
            lambda: compile_library([self.force], folder, self.name, self._driver, flags),
        )
        pointer = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
        ints = np.ctypeslib.ndpointer(dtype=np.int32, flags="C_CONTIGUOUS")
        run = library.ilc_mujoco_run
        i, vp = ctypes.c_int, ctypes.c_void_p
        run.argtypes = [
            vp, vp, vp, vp, i, pointer, pointer, pointer, pointer, pointer, pointer,
            ctypes.c_longlong, i, i, i, i, i, i, ints, i, pointer, pointer,
            ctypes.POINTER(ctypes.c_longlong),
        ]  # fmt: skip
        run.restype = ctypes.c_int
        library.ilc_mujoco_message.restype = ctypes.c_char_p
        self._run = run
        return library

    def slices(self) -> dict[str, slice]:
        """Where each quantity sits in a record row."""
        n, m = self.n, self.m
        sizes = [("q", n), ("dq", n), ("x", m), ("xdot", m), ("f", m), ("f_measured", m),
                 ("tau", n), ("command", n), ("J", m * n), ("controller", self.crec.size),
                 ("depth", 1)]  # fmt: skip
        out, at = {}, 0
        for name, size in sizes:
            out[name] = slice(at, at + size)
            at += size
        return out

    def run(self, model: Any, data: Any, regression: bool, z: np.ndarray, U: np.ndarray,
            P: np.ndarray, E: np.ndarray, bias: np.ndarray, origin: np.ndarray, step_last: bool,
            substeps: int, ids: tuple[int, int, int, int], warnings: np.ndarray,
            record: np.ndarray, samples: np.ndarray) -> tuple[int, int, str]:  # fmt: skip
        """One stretch of ``len(U)`` ticks; returns ``(code, ticks recorded, MuJoCo's error)``.

        ``z`` (the controller state, full size) is advanced in place; ``record``
        and ``samples`` get a row per tick recorded.
        """
        done = ctypes.c_longlong(0)
        site, body, force_adr, mode = ids
        code = self._run(
            model._address, data._address, self._updates[False][1], self._updates[True][1],
            int(regression), z, U, P, E, bias, origin, len(U),
            int(step_last), substeps, site, body, force_adr, mode, warnings, len(warnings),
            record, samples, ctypes.byref(done),
        )  # fmt: skip
        message = self.library.ilc_mujoco_message().decode(errors="replace") if code == 3 else ""
        return code, int(done.value), message


def _update_library(update: ca.Function, folder: Path) -> tuple[ctypes.CDLL, int]:
    """The library of a controller update and the address of its function.

    The same library, by name and content, as the controller's own compiled
    update (:meth:`~ilc_pin.symbolic.regressors.Regressors.derived_function`):
    loaded from the cache, compiled there first if it is not.
    """
    name = update.name()
    library, _ = load_or_compile(
        folder / f"{name}.so",
        lambda copy: ctypes.CDLL(str(copy), mode=os.RTLD_LOCAL),
        lambda: compile_library([update], folder, name),
    )
    address = ctypes.cast(getattr(library, name), ctypes.c_void_p).value
    if address is None:  # pragma: no cover - a library without its function
        raise BuildError(f"the library of {name} has no function {name}")
    return library, address


_LOOPS: dict[tuple, MujocoLoop] = {}


def mujoco_loop(
    controller: AdaptiveImpedanceController, environment: Environment, applied: bool
) -> MujocoLoop:
    """The :class:`MujocoLoop` for this structure, built once per process."""
    key = (
        str(controller.reg.folder), controller.damping.key, controller.robot_gravity,
        controller.n, controller.m, controller.r,
        environment.symbolic_key if applied else "-",
    )  # fmt: skip
    if key not in _LOOPS:
        _LOOPS[key] = MujocoLoop(controller, environment, applied)
    return _LOOPS[key]


def stretch_end(times: np.ndarray, k: int, next_check: float, room: int) -> int:
    """The last tick of a stretch before ``T_e`` from tick ``k``: the next check's, or sooner.

    A check is due at the first propagating tick (tick ≥ 1) whose time reaches
    ``next_check`` (:class:`~ilc_pin.control.realtime.CompiledRun`), or when
    the run's sample buffer, with ``room`` rows left, is full.
    """
    first = max(k, 1)
    due = int(np.searchsorted(times, next_check - TIME_TOLERANCE))
    return min(max(due, first), first + room - 1, len(times) - 1)


def run_ticks(
    trial: Any,
    plant: Any,
    data: Any,
    loop: MujocoLoop,
    warnings: np.ndarray,
    warned: Callable[[float], str],
    too_deep: Callable[[float, float], str],
) -> tuple[dict[str, np.ndarray], str, str]:
    """Every tick of ``trial`` in C; returns the per-tick arrays, the status and the reason.

    The arrays are those of :class:`~.trial.TickRecord`; the trial stops at
    the tick the reference loop would stop at, with its reason.

    Args:
        trial: The trial; its controller just started (``controller.start``).
        plant: Its MuJoCo plant.
        data: The plant's data, at the trial's start.
        loop: The compiled driver.
        warnings: The ``mjtWarning`` values that end a trial, int32.
        warned: ``largest |f| ↦`` why MuJoCo's data can no longer be trusted, or ``""``
            (:func:`~.mujoco_engine.mujoco_problem`).
        too_deep: ``(depth, largest |f|) ↦`` why the contact no longer holds, or ``""``.
    """
    controller, sensor = trial.controller, trial.sensor
    run = controller.compiled_run
    m, steps = controller.m, trial.steps
    times = controller.dt * np.arange(steps + 1)
    U = np.zeros((steps + 1, 2 + 2 * m))
    U[:, 0], U[1:, 1], U[:, 2 : 2 + m] = times, controller.dt, trial.reference_samples
    if sensor.noise_std > 0:  # the reference's draws, in its order
        U[:, 2 + m :] = sensor.noise_std * sensor.rng.standard_normal((steps + 1, m))
    E = trial.environment.parameter_vector() if plant.applied else np.zeros(1)
    E = np.ascontiguousarray(E, dtype=float) if E.size else np.zeros(1)
    bias = np.array(np.broadcast_to(sensor.bias, (m,)), dtype=float)
    origin = np.array(controller.origin, dtype=float)
    mode = APPLIED if plant.applied else SENSED if plant.contact >= 0 else NONE
    ids = (plant.site, plant.tool_body, plant.force_adr, mode)
    S, C = loop.slices(), loop.crec.slices
    record = np.zeros((steps + 1, loop.nrec))
    samples = np.zeros((len(run.rows), loop.nsample))
    z = run.state.copy()
    k, largest, status, reason, last = 0, 0.0, "ok", "", steps
    while k <= steps:
        regression = run.regression
        room = len(run.rows) - run.buffered
        end = stretch_end(times, k, controller.learning.next_check, room) if regression else steps
        rows = record[k : end + 1]
        code, done, message = loop.run(
            plant.model, data, regression, z, U[k : end + 1], run.params, E, bias, origin,
            end < steps, trial.substeps, ids, warnings, rows, samples,
        )  # fmt: skip
        if code == 4:
            raise BuildError(f"the compiled MuJoCo loop's update failed at t = {times[k + done]} s")
        updated = done - 1 if code == 1 else done  # a state not finite: its tick did not update
        if updated:
            first = 1 if k == 0 else 0  # tick 0 propagates nothing: no window sample
            run.ran(z, rows[updated - 1, S["command"]], rows[updated - 1, S["controller"]],
                    samples[first:updated] if regression else samples[:0],
                    float(times[k + updated - 1]), updated)  # fmt: skip
        if updated < done and k + updated > 0:  # the reference records the last tick's
            record[k + updated, S["controller"]] = record[k + updated - 1, S["controller"]]
        bad, why, running = _first_stop(trial, plant, rows[:done], S, largest, too_deep)
        if code in (1, 2) and (bad is None or bad == done - 1):  # MuJoCo's reasons come first
            bad, why = done - 1, warned(running) or why
        if bad is not None:
            status, reason, last = "failed", f"t = {times[k + bad]:.3f} s: {why}", k + bad
            break
        if code == 3:  # MuJoCo's error after the ticks recorded
            last = k + done - 1
            when = times[last] if last >= 0 else 0.0
            status, reason = (
                "failed",
                f"t = {when:.3f} s: MuJoCo stopped: {' '.join(message.split())}",
            )
            break
        largest, k = running, end + 1
    rows = record[: last + 1]
    controller_rows = rows[:, S["controller"]]
    arrays = {
        "t": times[: last + 1], "x_r": trial.reference_samples[: last + 1],
        "f_ext": rows[:, S["f"]],
        **{key: rows[:, S[key]] for key in ("x", "xdot", "f_measured", "q", "dq", "tau")},
        **{key: controller_rows[:, C[key]] for key in ("eps", "s", "psi")},
        "saturated": controller_rows[:, C["saturated"]][:, 0] > 0.5,
        "sensor_fault": controller_rows[:, C["sensor_fault"]][:, 0] > 0.5,
    }  # fmt: skip
    return arrays, status, reason


def _first_stop(
    trial: Any,
    plant: Any,
    ticks: np.ndarray,
    S: dict[str, slice],
    largest: float,
    too_deep: Callable[[float, float], str],
) -> tuple[int | None, str, float]:
    """The first of these ticks the reference would stop at, why, and the largest |f| after them.

    At one tick the contact's depth comes before the checks of
    :func:`~.checks.first_problem`, as in the reference.
    """
    from .checks import first_problem

    if not len(ticks):
        return None, "", largest
    n, m = trial.controller.n, trial.controller.m
    q, dq, f = ticks[:, S["q"]], ticks[:, S["dq"]], ticks[:, S["f"]]
    finite = np.isfinite(q).all(1) & np.isfinite(dq).all(1) & np.isfinite(f).all(1)
    norms = np.where(finite, np.linalg.norm(np.where(finite[:, None], f[:, :3], 0.0), axis=1), 0.0)
    running = np.maximum.accumulate(np.maximum(norms, largest))
    problem = first_problem(
        q, dq, ticks[:, S["tau"]], ticks[:, S["J"]].reshape(-1, m, n), trial.limits,
        trial.manipulability_threshold, trial.joint_names,
    )  # fmt: skip
    limit = len(ticks) if problem is None else problem[0] + 1
    if plant.contact >= 0:
        depth = ticks[:limit, S["depth"]][:, 0]
        for b in np.flatnonzero(depth > 0.0):
            why = too_deep(float(depth[b]), float(running[b]))
            if why:
                return int(b), why, float(running[b])
    if problem is not None:
        return problem[0], problem[1], float(running[problem[0]])
    return None, "", float(running[-1])
