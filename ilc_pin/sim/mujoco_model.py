"""The MuJoCo model of an arm trial: the true arm's bodies, a tool, and the environment's geoms.

The model is built with MuJoCo's ``MjSpec`` from the same Pinocchio model
the other engines integrate (``arm.model`` of the true arm: locked joints
removed, continuous joints converted, the inertias as estimated or scaled), so
MuJoCo is a second plant of the same arm, integrated by other code:

* one body per joint, placed at ``model.jointPlacements[j]`` in its parent's
  body, with a hinge or slide joint along the joint's axis (aligned or not),
  ``armature`` and the plant's viscous friction as ``damping``; its inertial
  is ``model.inertias[j]`` (mass, centre of mass, inertia about it; for a
  body without mass, :data:`LEAST_MASS` and :data:`LEAST_INERTIA`). Joint
  limits exert no force (the Pinocchio plant has none: a trial fails there),
  and no link has a collision geom;
* the **tool**: a massless body welded to the end-effector frame's joint body
  at the frame's placement, with a site, a sphere of :data:`TOOL_RADIUS` (the
  arm's only collision geom, frictionless: ``condim = 1``) and a force and a
  torque sensor on the site;
* gravity ``arm.gravity``; a step of ``dt / substeps`` with MuJoCo's RK4 (the
  Pinocchio plant is RK4 with the torque held over the control period);
  equality, friction loss, limits, actuation and the automatic reset on a bad
  state are disabled, and contacts too when there is no contact geom.

**Environments.** An environment is given in task coordinates relative to the
controller's origin ``x₀``; a point of it is at ``x₀ + x`` in the world (zero
for the axes a planar task lacks). A :class:`~ilc_pin.environments.wall.Wall`
becomes a plane, a :class:`~ilc_pin.environments.soft_body.SoftBody` a box (a
planar one :data:`SLAB` deep along z). Both are moved by the tool's radius (the
plane into the wall, the box's faces inwards), so that contact starts when
the end-effector *point* reaches the surface, as in the penalty model. Every
other environment (:class:`~ilc_pin.environments.divergent_field.DivergentField`,
a user callable, a new type) has no geom: the engine applies its force at the
tool (:mod:`ilc_pin.sim.mujoco_engine`).

**Contact stiffness and damping.** MuJoCo's soft contact with ``solref =
(−S, −B)`` (the direct form) and a constant impedance ``solimp = (d, d, …)``
has ``k = S / d`` and ``b = B / d`` in its reference acceleration
``a_ref = −b v − k r`` (``r`` the signed distance, ``v`` the normal velocity)
and the regulariser ``R = (1 − d) / d · Â``, where ``Â`` is MuJoCo's
approximation of the inverse inertia along the normal, a constant of the
model (for this contact, ``body_invweight0`` of the tool body, which
:func:`set_tool_mobility` takes at the trial's start). For a
single frictionless contact whose force is not clipped at zero, the solver's
optimality condition is ``a_c + R f = a_ref`` with ``a_c`` the constrained
normal acceleration, so the normal force is exactly::

    f = (S · depth − B · v) / ((1 − d) Â)  −  d / ((1 − d) Â) · a_c

The first term is the penalty wall ``K · depth − D · v`` for
``S = K (1 − d) Â`` and ``B = D (1 − d) Â``; the second is an added mass
``d / ((1 − d) Â)`` in contact, which the impedance :data:`IMPEDANCE` = 10⁻³
makes 0.1 % of the arm's own apparent mass ``1 / Â``. (With ``d = 0.5`` the
added mass would equal the arm's: the contact would feel the arm twice as
heavy along the normal.) Because ``Â`` is a constant, not the configuration's
own inverse inertia, ``K`` does not vary as the arm moves. A static press
with force ``F`` therefore penetrates ``F / K`` (tested).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from ..environments.base import Environment
from ..environments.free import NoEnvironment
from ..environments.soft_body import SoftBody
from ..environments.wall import Wall
from ..errors import ModelError
from ..model.arm import Arm
from ..model.structure import SUPPORTED_JOINTS, joint_axis
from .trial import contact_constants

TOOL_RADIUS = 0.005
"""Radius of the tool's sphere [m]."""
IMPEDANCE = 1e-3
"""The contacts' constant impedance ``d`` (``solimp = (d, d, …)``).

The contact's added mass is ``d / (1 − d)`` of the arm's apparent one."""
LEAST_MASS = 1e-10
"""The mass [kg] of a moving body that has none (Pinocchio allows it, MuJoCo does not)."""
LEAST_INERTIA = 1e-14
"""The least principal inertia [kg·m²] of a moving body, for the same reason."""
SLAB = 10.0
"""Half depth along z of the box of a planar soft body [m]."""
CACHED_PLANTS = 16
"""Built models kept per process (the least recently used goes first)."""


@dataclass
class Plant:
    """A compiled MuJoCo model of an arm trial and the ids the engine reads.

    Each trial makes its own ``mujoco.MjData(plant.model)``.

    Attributes:
        model: The compiled ``mujoco.MjModel``.
        tool_body: The tool's body.
        site: The tool's site (the end-effector frame).
        force_adr: Address of the force sensor's 3 values in ``data.sensordata``.
        torque_adr: Address of the torque sensor's 3 values.
        contact: The environment's geom, or -1 when the environment has none.
        applied: True when the engine applies the environment's force itself.
        stiffness: The contact's ``K`` [N/m] (0 without a contact geom).
    """

    model: Any
    tool_body: int
    site: int
    force_adr: int
    torque_adr: int
    contact: int
    applied: bool
    stiffness: float


_CACHE: OrderedDict[tuple, Plant] = OrderedDict()
_CACHE_LOCK = threading.Lock()


def contact_kind(environment: Environment) -> str:
    """``"wall"`` or ``"box"`` for an environment MuJoCo models as a geom; ``""`` for the rest.

    Only these exact types: a subclass may compute another force, so it is
    applied as a force like any environment without a geom.
    """
    kind = {Wall: "wall", SoftBody: "box"}.get(type(environment), "")
    if kind and contact_constants(environment) == (0.0, 0.0):
        return ""  # no material: no force, nothing to collide with
    return kind


def unsupported_environment(environment: Environment) -> str:
    """Why MuJoCo cannot model ``environment``, or ``""``."""
    if contact_kind(environment) == "box":
        assert isinstance(environment, SoftBody)
        thinnest = float(np.min(environment.upper - environment.lower))
        if thinnest <= 2 * TOOL_RADIUS:
            return (
                f"the soft body is {thinnest:.3g} m thin, not more than the tool sphere's "
                f"diameter {2 * TOOL_RADIUS:g} m"
            )
    return ""


def world_point(origin: np.ndarray, point: np.ndarray) -> np.ndarray:
    """The world position of a task-space point relative to the origin, shape (3,)."""
    p = np.zeros(3)
    n = min(len(point), 3)
    p[:n] = np.asarray(origin, dtype=float)[:n] + np.asarray(point, dtype=float)[:n]
    return p


def padded(vector: np.ndarray) -> np.ndarray:
    """A task-space direction as a world vector (zero for the missing axes), shape (3,)."""
    v = np.zeros(3)
    n = min(len(vector), 3)
    v[:n] = vector[:n]
    return v


def arm_spec(arm: Arm, friction: np.ndarray, timestep: float) -> Any:
    """The ``mujoco.MjSpec`` of the true arm with its tool (see the module docstring)."""
    model = arm.model
    spec = mujoco.MjSpec()
    spec.modelname = f"ilc-pin {arm.name}"
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.balanceinertia = False
    spec.compiler.autolimits = False
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.gravity = arm.gravity
    off = mujoco.mjtDisableBit
    spec.option.disableflags = (
        off.mjDSBL_EQUALITY | off.mjDSBL_FRICTIONLOSS | off.mjDSBL_LIMIT | off.mjDSBL_ACTUATION
        | off.mjDSBL_AUTORESET
    )  # fmt: skip
    bodies = [spec.worldbody]
    for j in range(1, model.njoints):
        placement, inertia = model.jointPlacements[j], model.inertias[j]
        body = bodies[model.parents[j]].add_body()
        body.name = f"joint {model.names[j]}"
        body.pos = placement.translation
        body.quat = rotation_quaternion(placement.rotation)
        body.explicitinertial = True
        body.mass, body.ipos, body.fullinertia = inertial(inertia)
        joint = body.add_joint()
        joint.name = model.names[j]
        kind = SUPPORTED_JOINTS[model.joints[j].shortname()]
        joint.type = (
            mujoco.mjtJoint.mjJNT_HINGE if kind == "revolute" else mujoco.mjtJoint.mjJNT_SLIDE
        )
        joint.axis = joint_axis(model.joints[j])
        v = model.joints[j].idx_v
        joint.armature = float(model.armature[v])
        linear_coefficient(joint, "damping", float(friction[v]))
        joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        low, high = model.lowerPositionLimit[v], model.upperPositionLimit[v]
        if np.isfinite(low) and np.isfinite(high):
            joint.range = [low, high]  # recorded, not enforced (limited is false)
        bodies.append(body)
    frame = arm.model.frames[arm.ee_frame_id]
    tool = bodies[frame.parentJoint].add_body()
    tool.name = "tool"
    tool.pos = frame.placement.translation
    tool.quat = rotation_quaternion(frame.placement.rotation)
    tool.explicitinertial = True
    tool.mass = 0.0
    tool.inertia = [0.0, 0.0, 0.0]
    site = tool.add_site()
    site.name = "tool"
    sphere = tool.add_geom()
    sphere.name = "tool"
    sphere.type = mujoco.mjtGeom.mjGEOM_SPHERE
    sphere.size = [TOOL_RADIUS, 0.0, 0.0]
    sphere.condim = 1
    for name, kind in (("tool force", "mjSENS_FORCE"), ("tool torque", "mjSENS_TORQUE")):
        sensor = spec.add_sensor()
        sensor.name = name
        sensor.type = getattr(mujoco.mjtSensor, kind)
        sensor.objtype = mujoco.mjtObj.mjOBJ_SITE
        sensor.objname = "tool"
    return spec


def inertial(inertia: Any) -> tuple[float, np.ndarray, list[float]]:
    """Mass, centre of mass and MuJoCo's ``fullinertia`` of a Pinocchio inertia.

    A moving body MuJoCo would refuse (no mass, or an inertia about the centre
    of mass that is not positive definite) gets :data:`LEAST_MASS` and
    :data:`LEAST_INERTIA`; any other is taken exactly.
    """
    I = np.array(inertia.inertia)  # noqa: E741  (about the centre of mass, body axes)
    least = float(np.linalg.eigvalsh(0.5 * (I + I.T))[0])
    if least < LEAST_INERTIA:
        I = I + (LEAST_INERTIA - least) * np.eye(3)  # noqa: E741
    full = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    return max(float(inertia.mass), LEAST_MASS), np.array(inertia.lever), full


def linear_coefficient(element: object, name: str, value: float) -> None:
    """Set a scalar attribute, or the linear term of one that is a polynomial (newer MuJoCo)."""
    current = getattr(element, name)
    setattr(element, name, [value] + [0.0] * (len(current) - 1) if np.ndim(current) else value)


def rotation_quaternion(rotation: np.ndarray) -> np.ndarray:
    """The unit quaternion ``(w, x, y, z)`` of a rotation matrix."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=float).ravel())
    return quat


def add_contact(spec: Any, environment: Environment, origin: np.ndarray) -> bool:
    """Add the environment's geom to the world of the ``mujoco.MjSpec``; False if it has none.

    See :func:`contact_kind`.
    """
    kind = contact_kind(environment)
    if not kind:
        return False
    geom = spec.worldbody.add_geom()
    geom.name = "environment"
    geom.condim = 1
    geom.priority = 1  # its solref and solimp, not a mix with the tool's
    if isinstance(environment, Wall):
        normal = padded(environment.normal)
        geom.type = mujoco.mjtGeom.mjGEOM_PLANE
        geom.size = [0.0, 0.0, 1.0]
        geom.pos = world_point(origin, environment.point) - TOOL_RADIUS * normal
        quat = np.zeros(4)
        mujoco.mju_quatZ2Vec(quat, normal)
        geom.quat = quat
    else:
        assert isinstance(environment, SoftBody)
        lower, upper = padded(environment.lower), padded(environment.upper)
        half = 0.5 * (upper - lower) - TOOL_RADIUS
        center = world_point(origin, 0.5 * (environment.lower + environment.upper))
        if environment.dim == 2:
            half[2], center[2] = SLAB, 0.0
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = half
        geom.pos = center
    return True


def set_contact_material(plant: Plant, stiffness: float, damping: float) -> None:
    """Make the contact a spring ``stiffness`` [N/m] and a damper ``damping`` [N·s/m].

    ``solref = (−K (1 − d) Â, −D (1 − d) Â)`` (see the module docstring).
    """
    model = plant.model
    mobility = float(model.body_invweight0[plant.tool_body, 0])  # Â of the tool's contacts
    scale = (1.0 - IMPEDANCE) * mobility
    # a zero stiffness is given as the least negative number: solref[0] = 0 is not the direct form
    model.geom_solref[plant.contact] = [-max(stiffness * scale, 1e-300), -damping * scale]
    model.geom_solimp[plant.contact] = [IMPEDANCE, IMPEDANCE, 1e-3, 0.5, 2.0]
    plant.stiffness = stiffness


def set_tool_mobility(plant: Plant, q0: np.ndarray) -> None:
    """Set the contact's ``Â`` (``body_invweight0``) to ``tr(J_p M⁻¹ J_pᵀ) / 3`` at ``q0``.

    MuJoCo's own definition of a body's translational ``invweight0``, but at
    the trial's start rather than at ``q = 0``, where an arm may hold its tool
    on its joint axes (``Â`` near 0 would make the contact's added mass
    ``d / ((1 − d) Â)`` large). The stiffness mapping holds for any ``Â``.
    """
    model = plant.model
    data = mujoco.MjData(model)
    data.qpos[:] = q0
    mujoco.mj_forward(model, data)
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, None, plant.site)
    solved = np.zeros((3, model.nv))
    mujoco.mj_solveM(model, data, solved, jacp)  # rows: M⁻¹ J_pᵀ
    mobility = float(np.trace(jacp @ solved.T)) / 3.0
    if np.isfinite(mobility) and mobility > 0.0:
        model.body_invweight0[plant.tool_body, 0] = mobility


def plant_key(
    arm: Arm,
    environment: Environment,
    origin: np.ndarray,
    timestep: float,
    friction: np.ndarray,
    q0: np.ndarray | None = None,
) -> tuple:
    """What a :class:`Plant` depends on: the arm's dynamics, the contact, the step, the friction."""
    kind = contact_kind(environment)
    contact: tuple = ("none",) if isinstance(environment, NoEnvironment) else ("applied",)
    if kind:
        start = np.zeros(0) if q0 is None else np.asarray(q0, dtype=float)
        numbers = np.concatenate([environment.parameter_vector(), np.asarray(origin, float), start])
        contact = (kind, environment.dim, numbers.tobytes())
    model = arm.model
    return (
        arm.model_hash(),
        arm.inertial_parameters().tobytes(),
        np.asarray(model.armature, dtype=float).tobytes(),
        contact,
        float(timestep),
        np.asarray(friction, dtype=float).tobytes(),
    )


def build_plant(
    arm: Arm,
    environment: Environment,
    origin: np.ndarray,
    timestep: float,
    friction: np.ndarray,
    q0: np.ndarray | None = None,
) -> Plant:
    """A compiled :class:`Plant` (cached per :func:`plant_key` in this process).

    Args:
        arm: The true arm.
        environment: The environment, in task coordinates relative to ``origin``.
        origin: The task origin ``x₀`` (the end effector at the trial's start).
        timestep: MuJoCo's step [s].
        friction: Viscous joint friction [N·m·s/rad], (n,).
        q0: The trial's start, where the contact's ``Â`` is taken
            (:func:`set_tool_mobility`); None: MuJoCo's, at ``q = 0``.

    Raises:
        ModelError: MuJoCo refused the model (its message in one line).
    """
    key = plant_key(arm, environment, origin, timestep, friction, q0)
    with _CACHE_LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
    spec = arm_spec(arm, friction, timestep)
    has_contact = add_contact(spec, environment, origin)
    if not has_contact:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    try:
        model = spec.compile()
    except ValueError as e:
        message = " ".join(str(e).split())
        raise ModelError(f"MuJoCo refused the model of {arm.name!r}: {message}") from None
    plant = Plant(
        model=model,
        tool_body=model.body("tool").id,
        site=model.site("tool").id,
        force_adr=int(model.sensor_adr[model.sensor("tool force").id]),
        torque_adr=int(model.sensor_adr[model.sensor("tool torque").id]),
        contact=model.geom("environment").id if has_contact else -1,
        applied=not has_contact and not isinstance(environment, NoEnvironment),
        stiffness=0.0,
    )
    if has_contact:
        if q0 is not None:
            set_tool_mobility(plant, q0)
        set_contact_material(plant, *contact_constants(environment))
    with _CACHE_LOCK:
        _CACHE[key] = plant
        while len(_CACHE) > CACHED_PLANTS:
            _CACHE.popitem(last=False)
    return plant
