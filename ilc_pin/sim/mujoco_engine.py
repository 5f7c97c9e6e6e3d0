"""The MuJoCo engine: the same trial on a second, independent plant with real contacts.

The true arm is rebuilt as a MuJoCo model (:mod:`ilc_pin.sim.mujoco_model`)
and integrated by MuJoCo's RK4 at ``dt / substeps``; the controller runs
once per control period (:meth:`~ilc_pin.control.controller.AdaptiveImpedanceController.step`,
one compiled call, which computes what its reference tick computes) and sees
only ``q, q̇`` and the force sensor's reading. Per tick:

1. ``mj_forward`` at the state; the tool's task position, velocity and
   Jacobian are read from MuJoCo's site (not from Pinocchio);
2. the force on the end effector: for a contact geom (a wall, a soft body),
   the tool's force and torque sensors, turned from the site frame into the
   world and negated (they read the force of the arm on the massless tool,
   minus the contact's force); for a field without a geom, the environment's
   force at the tool's task state, which the engine applies itself
   (``mj_applyFT``) at each physics step and holds over it (MuJoCo's force
   sensor does not see it). The controller gets ``sensor.measure(f)``;
3. the torque, held over the ``substeps`` MuJoCo steps in ``qfrc_applied``.

These ticks run in C where they can (:mod:`ilc_pin.sim.mujoco_compiled`:
the ``"xy"`` and ``"xyz"`` tasks, the plain sensor, a C compiler); the
Python loop of ``_run_ticks`` is the reference, which ``backend="vm"``
asks for and every other trial takes. The two give the same trial: on the
paper's Scenario 1 the same numbers to the last bit, on the Panda at its
wall V to 4·10⁻¹⁵ (the sensor's rotation summed in another order).
``rollout.meta["mujoco_loop"]`` says which ran.

A field held over each physics step differs from the Pinocchio plant, which
evaluates it at every RK4 stage, to first order in the step: on the paper's
Scenario 1 V differs by 4·10⁻⁵ (relative) at 1 kHz, and the difference halves
with each doubling of ``substeps``. A contact geom is evaluated by MuJoCo at
every stage.

In task coordinates a force is the tool's force in the world (its x, y for
``"xy"``); for ``"pose"`` the last three entries are the torque about the end
effector expressed as conjugate to the rates of ``log₃(R')``, ``R' = R R_cᵀ``
in the arm's orientation chart (:mod:`ilc_pin.model.task`), ``Jlog₃(R')⁻ᵀ R'ᵀ τ``,
so that ``Jᵀ f`` is the joint torque of the wrench.

A trial fails, with the reason, at the checks of :func:`~.checks.first_problem`
and when MuJoCo goes wrong: a warning (bad acceleration, velocity or position,
too many contacts or constraints), or a penetration deeper than both
:data:`DEEP_PENETRATION` and ten times what the contact's stiffness explains
at the largest force so far (``10 · max|f| / K``) — the contact no longer
holds the tool. No exception of a trial escapes :meth:`MujocoEngine.run`.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ..environments.base import Environment
from ..environments.free import NoEnvironment
from ..errors import BuildError, IlcPinError
from ..model.arm import Arm
from .checks import conclude_trial, first_problem
from .mujoco_compiled import MujocoLoop, mujoco_loop, run_ticks, unsupported
from .rollout import Rollout
from .trial import TickRecord, Trial, assemble_rollout, friction_vector

if TYPE_CHECKING:
    from .mujoco_model import Plant

DEEP_PENETRATION = 0.05
"""A contact deeper than this [m] (and than ``10 · max|f| / K``) fails the trial."""
WARNINGS = ("BADQACC", "BADQVEL", "BADQPOS", "CONTACTFULL", "CNSTRFULL", "INERTIA")
"""The MuJoCo warnings that fail a trial (``mjWARN_…``)."""


def plant_for(trial: Trial) -> Plant:
    """The trial's MuJoCo model, built once per process (:func:`.mujoco_model.build_plant`).

    Raises:
        IlcPinError: MuJoCo refused the model.
    """
    from .mujoco_model import build_plant

    controller = trial.controller
    return build_plant(
        trial.arm, trial.environment, controller.origin, controller.dt / trial.substeps,
        trial.friction, trial.q0,
    )  # fmt: skip


class Tool:
    """Reads the tool of a :class:`~.mujoco_model.Plant`: its task state and the force on it.

    Args:
        plant: The plant.
        data: Its data, which holds the state read.
        task: The arm's task, ``"xy"``, ``"xyz"`` or ``"pose"``.
        origin: The task origin ``x₀``, (m,).
        centre: The ``"pose"`` orientation chart's centre ``R_c``, (3, 3)
            (see :mod:`ilc_pin.model.task`): the identity if not given.
    """

    def __init__(
        self,
        plant: Plant,
        data: Any,
        task: str,
        origin: np.ndarray,
        centre: np.ndarray | None = None,
    ):
        import mujoco

        self.mujoco = mujoco
        self.plant, self.data, self.task = plant, data, task
        self.origin = np.asarray(origin, dtype=float)
        self.centre = np.eye(3) if centre is None else np.asarray(centre, dtype=float)
        n = plant.model.nv
        self.jacp, self.jacr = np.zeros((3, n)), np.zeros((3, n))
        self.rows = {"xy": 2, "xyz": 3, "pose": 6}[task]

    def rotation(self) -> np.ndarray:
        """The end-effector frame's rotation in the world, (3, 3)."""
        return self.data.site_xmat[self.plant.site].reshape(3, 3).copy()

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, ẋ, J)`` of the end effector in task coordinates, from MuJoCo's kinematics."""
        plant, data = self.plant, self.data
        self.mujoco.mj_jacSite(plant.model, data, self.jacp, self.jacr, plant.site)
        position = data.site_xpos[plant.site]
        if self.task == "pose":
            R = self.rotation() @ self.centre.T  # the chart's R' (see ilc_pin.model.task)
            x = np.concatenate([position, pin.log3(R)])
            J = np.vstack([self.jacp, pin.Jlog3(R) @ R.T @ self.jacr])
        else:
            x, J = position[: self.rows].copy(), self.jacp[: self.rows].copy()
        return x - self.origin, J @ data.qvel, J

    def sensed(self) -> np.ndarray:
        """The force and torque sensors' reading as the task force on the end effector, (m,)."""
        plant, data = self.plant, self.data
        R = self.rotation()
        force = -R @ data.sensordata[plant.force_adr : plant.force_adr + 3]
        if self.task != "pose":
            return force[: self.rows].copy()
        torque = -R @ data.sensordata[plant.torque_adr : plant.torque_adr + 3]
        R = R @ self.centre.T  # the chart's R'
        return np.concatenate([force, np.linalg.solve(pin.Jlog3(R).T, R.T @ torque)])

    def apply(self, f: np.ndarray) -> None:
        """Add the task force ``f`` on the end effector to ``qfrc_applied``."""
        plant, data = self.plant, self.data
        force, torque = np.zeros(3), np.zeros(3)
        force[: min(self.rows, 3)] = f[:3]
        if self.task == "pose":
            R = self.rotation() @ self.centre.T  # the chart's R'
            torque = R @ pin.Jlog3(R).T @ f[3:]
        point = data.site_xpos[plant.site].copy()
        self.mujoco.mj_applyFT(
            plant.model, data, force, torque, point, plant.tool_body, data.qfrc_applied
        )

    def penetration(self) -> float:
        """The deepest contact now [m] (0 without contact)."""
        contact = self.data.contact
        return float(max(0.0, -np.min(contact.dist, initial=0.0)))


class MujocoEngine:
    """Runs a :class:`~ilc_pin.sim.trial.Trial` on MuJoCo (see the module docstring)."""

    name = "mujoco"

    def unsupported(self, trial: Trial) -> str:
        """Why MuJoCo cannot run ``trial`` (it does not import, a geometry it lacks), or ``""``."""
        try:
            from .mujoco_model import unsupported_environment
        except ImportError as e:  # installed but broken
            return f"MuJoCo does not import ({e}); pip install 'ilc-pin[mujoco]'"
        why = unsupported_environment(trial.environment)
        if why:
            return why
        try:
            plant_for(trial)
        except IlcPinError as e:
            return str(e)
        return ""

    def run(self, trial: Trial) -> Rollout:
        """The trial's :class:`~.Rollout` (``meta["mujoco"]``: MuJoCo's version)."""
        import mujoco

        controller = trial.controller
        plant = plant_for(trial)
        data = mujoco.MjData(plant.model)
        data.qpos[:], data.qvel[:] = trial.q0, trial.dq0
        trial.sensor.reset()
        start = controller.export_state()
        controller.start(trial.q0.copy(), trial.dq0.copy(), keep_estimate=trial.keep_estimate)
        loop = _compiled_loop(trial, plant)
        if loop is not None:
            tool = Tool(plant, data, trial.arm.task, controller.origin)
            warned = [getattr(mujoco.mjtWarning, f"mjWARN_{name}") for name in WARNINGS]
            record, status, reason = run_ticks(
                trial, plant, data, loop, np.array(warned, dtype=np.int32),
                lambda largest: mujoco_problem(plant, tool, largest),
                lambda depth, largest: deep_contact(plant, depth, largest),
            )  # fmt: skip
        else:
            rows = TickRecord()
            try:
                with _warnings_kept_in_memory():
                    status, reason = _run_ticks(trial, plant, data, rows)
            except mujoco.FatalError as e:  # MuJoCo's own error: the trial fails, nothing escapes
                why = " ".join(str(e).split())
                status, reason = "failed", f"t = {rows.last_time:.3f} s: MuJoCo stopped: {why}"
            record = rows.arrays()
        status, reason, excitation = conclude_trial(controller, start, status, reason, record)
        rollout = assemble_rollout(trial, record, status, reason, excitation, self.name)
        rollout.meta["mujoco"] = mujoco.__version__
        rollout.meta["mujoco_loop"] = "python" if loop is None else "compiled"
        return rollout


def _compiled_loop(trial: Trial, plant: Plant) -> MujocoLoop | None:
    """The C loop for this trial (:mod:`.mujoco_compiled`), or None: the reference loop runs it.

    A C loop that does not compile is said once, as a warning, and the
    reference loop runs the trial.
    """
    if unsupported(trial, plant):
        return None
    try:
        return mujoco_loop(trial.controller, trial.environment, plant.applied)
    except BuildError as e:
        warnings.warn(f"{e}; the MuJoCo trial runs in Python", stacklevel=3)
        return None


@contextlib.contextmanager
def _warnings_kept_in_memory() -> Iterator[list[str]]:
    """MuJoCo's warnings into a list while the block runs, not into ``MUJOCO_LOG.TXT``.

    By default MuJoCo appends every warning to a log file in the working
    directory; the trial reads the warnings from ``data.warning`` instead
    (:func:`mujoco_problem`) and says them in its reason.
    """
    import mujoco

    previous = mujoco.get_mju_user_warning()
    heard: list[str] = []
    mujoco.set_mju_user_warning(heard.append)
    try:
        yield heard
    finally:
        mujoco.set_mju_user_warning(previous)


def _run_ticks(trial: Trial, plant: Plant, data: Any, rows: TickRecord) -> tuple[str, str]:
    """Tick after tick of ``trial`` into ``rows``; returns ``(status, reason)``."""
    import mujoco

    model, controller, sensor = plant.model, trial.controller, trial.sensor
    dt, h = controller.dt, controller.dt / trial.substeps
    tool = Tool(plant, data, trial.arm.task, controller.origin, trial.arm.orientation_centre)
    force = task_force(plant, tool, trial.environment)
    largest = 0.0
    for k in range(trial.steps + 1):
        t = k * dt
        mujoco.mj_forward(model, data)
        q, dq = data.qpos.copy(), data.qvel.copy()
        x, xdot, J = tool.state()
        f = force(x, xdot, t)
        f_measured = sensor.measure(f)
        x_r = trial.reference_samples[k]
        finite = bool(np.all(np.isfinite(q)) and np.all(np.isfinite(dq)))
        if finite:  # the reference streamed: its samples are the trial's
            controller.step(q, dq, f_measured, x_r=x_r)
            tau = controller.tau_held  # the command, + g(q) where the robot adds it
        else:
            tau = np.full(len(q), np.nan)
        rows.add(controller, t, x, xdot, x_r, f, f_measured, q, dq, tau)
        if finite and np.all(np.isfinite(f)):
            largest = max(largest, float(np.linalg.norm(f[:3])))
        problem = first_problem(
            q[None], dq[None], tau[None], J[None], trial.limits,
            trial.manipulability_threshold, trial.joint_names,
        )  # fmt: skip
        why = mujoco_problem(plant, tool, largest) or (problem[1] if problem is not None else "")
        if why:
            return "failed", f"t = {t:.3f} s: {why}"
        if k == trial.steps:
            break
        for i in range(trial.substeps):  # τ held over the control period
            data.qfrc_applied[:] = tau
            if plant.applied:
                if i > 0:  # the field at this physics step's state
                    mujoco.mj_kinematics(model, data)
                    mujoco.mj_comPos(model, data)
                    f = force(*tool.state()[:2], t + i * h)
                tool.apply(f)
            mujoco.mj_step(model, data)
    return "ok", ""


def task_force(
    plant: Plant, tool: Tool, environment: Environment
) -> Callable[[np.ndarray, np.ndarray, float], np.ndarray]:
    """``(x, ẋ, t) ↦ f``: the sensors' reading for a contact geom, else the environment's force."""
    if plant.applied:
        return environment.force
    if plant.contact >= 0:
        return lambda x, xdot, t: tool.sensed()
    return lambda x, xdot, t: np.zeros(len(x))


def mujoco_problem(plant: Plant, tool: Tool, largest_force: float) -> str:
    """Why MuJoCo's state can no longer be trusted, or ``""`` (see the module docstring)."""
    import mujoco

    data = tool.data
    for name in WARNINGS:
        warning = data.warning[getattr(mujoco.mjtWarning, f"mjWARN_{name}")]
        if warning.number:
            return (
                f"MuJoCo warned {name} ({warning.number} times, info {warning.lastinfo}): the "
                "simulation went unstable or out of its sizes"
            )
    if plant.contact < 0:
        return ""
    return deep_contact(plant, tool.penetration(), largest_force)


def deep_contact(plant: Plant, depth: float, largest_force: float) -> str:
    """Why a contact ``depth`` [m] deep no longer holds the tool, or ``""`` (module docstring)."""
    explained = 10.0 * largest_force / plant.stiffness if plant.stiffness > 0 else np.inf
    if depth > max(DEEP_PENETRATION, explained):
        return (
            f"the tool is {depth * 100:.1f} cm deep in the contact, more than "
            f"{DEEP_PENETRATION * 100:g} cm and 10 × max|f| / K = {explained * 100:.2g} cm: "
            "the contact no longer holds it"
        )
    return ""


def replay_torques(
    arm: Arm,
    torques: np.ndarray,
    dt: float,
    q0: np.ndarray,
    dq0: np.ndarray | None = None,
    substeps: int = 1,
    friction: Any = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The arm in free space on MuJoCo under a torque sequence held ``dt`` each, open loop.

    For comparing the plants: the torques of a trial of another engine,
    replayed.

    Args:
        arm: The true arm.
        torques: ``τ`` of each period, (K, n); the last one is not applied.
        dt: The period [s].
        q0: Initial joint positions, (n,).
        dq0: Initial joint velocities (default zero).
        substeps: MuJoCo steps per period.
        friction: Viscous joint friction [N·m·s/rad], scalar or (n,).

    Returns:
        ``(q, q̇, p)`` at the start of each period: (K, n), (K, n) and the
        end effector's world position (K, 3).
    """
    import mujoco

    from .mujoco_model import build_plant

    n = arm.nv
    friction = friction_vector(friction, n)
    free = NoEnvironment(min(arm.task_dim, 3))
    plant = build_plant(arm, free, np.zeros(arm.task_dim), dt / substeps, friction)
    model = plant.model
    data = mujoco.MjData(model)
    data.qpos[:] = q0
    data.qvel[:] = np.zeros(n) if dq0 is None else dq0
    K = len(torques)
    q, dq, p = np.zeros((K, n)), np.zeros((K, n)), np.zeros((K, 3))
    for k in range(K):
        mujoco.mj_forward(model, data)
        q[k], dq[k], p[k] = data.qpos, data.qvel, data.site_xpos[plant.site]
        if k < K - 1:
            data.qfrc_applied[:] = torques[k]
            for _ in range(substeps):
                mujoco.mj_step(model, data)
    return q, dq, p
