"""From a URDF file or a robot name to the Pinocchio model of one chain.

The steps, in order:

1. check the XML and rewrite what must be (:mod:`ilc_pin.model.urdf`);
2. let Pinocchio build the full model, its C++ messages caught and reduced
   to one line;
3. choose the end-effector frame (given, or :func:`ilc_pin.model.frames.default_ee_frame`);
4. lock every joint off the chain from the base to that frame (a Panda's
   fingers, say) at a reference value, so that every remaining joint is a
   1-DoF revolute or prismatic joint and ``nq == nv``; a mimic joint on the
   chain is refused (its coupling would be lost);
5. check the chain's bodies are physical and that every joint moves some
   inertia (else the mass matrix is singular);
6. give joints without an effort limit an estimated one (:func:`estimated_effort`), with a warning.

Robots by name are the URDFs shipped with ilc-pin (``urdf/``) and every URDF
of the ``example-robot-data`` wheel, which ships data only.
"""

from __future__ import annotations

import re
import sysconfig
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import JointNotFound, ParameterError, RobotNotFound, URDFError
from .frames import default_ee_frame, frame_index
from .parameters import check_physical
from .urdf import captured_stderr, first_error, inspect_urdf

SHIPPED_URDF_DIRS = (
    Path(__file__).resolve().parent.parent / "urdf",  # installed wheel
    Path(__file__).resolve().parent.parent.parent / "urdf",  # source checkout
)

EFFORT_FROM_GRAVITY = 10.0
"""An estimated effort limit is this many times the joint's largest gravity torque ..."""
EFFORT_FROM_INERTIA = 20.0
"""... or its largest inertia times this acceleration [rad/s² or m/s²], whichever is larger."""


def shipped_urdf(name: str) -> Path:
    """Path of a URDF shipped with ilc-pin, e.g. ``"two_link_planar"``.

    Raises:
        RobotNotFound: If no shipped URDF has that name.
    """
    for folder in SHIPPED_URDF_DIRS:
        path = folder / f"{name}.urdf"
        if path.is_file():
            return path
    raise RobotNotFound(name, shipped_robot_names())


def shipped_robot_names() -> list[str]:
    """Names of the URDFs shipped with ilc-pin."""
    names = {p.stem for d in SHIPPED_URDF_DIRS if d.is_dir() for p in d.glob("*.urdf")}
    return sorted(names)


@lru_cache(maxsize=1)
def example_robot_data_share() -> Path | None:
    """The ``share`` folder of the ``example-robot-data`` wheel, or None if not installed.

    Its URDFs lie under ``<site-packages>/cmeel.prefix/share/example-robot-data/robots``;
    their ``package://example-robot-data/...`` mesh URIs resolve with this
    ``share`` folder as package directory.
    """
    roots = {sysconfig.get_paths()[key] for key in ("purelib", "platlib")}
    for root in roots:
        share = Path(root) / "cmeel.prefix" / "share"
        if (share / "example-robot-data" / "robots").is_dir():
            return share
    return None


@lru_cache(maxsize=1)
def example_robot_index() -> dict[str, Path]:
    """Map robot names to the URDF files of ``example-robot-data``, every one it ships.

    A file is reachable by its stem (``ur5_robot``, ``talos_left_arm``,
    ``kinova``) and, when no other file claims it, by the stem without a
    ``_robot`` suffix (``ur5``, ``ur3``: its ``ur3.urdf`` is an empty
    macro file, left out). Files under a ``urdf/`` folder win over others of
    the same stem.
    """
    share = example_robot_data_share()
    if share is None:
        return {}
    files = sorted(
        (share / "example-robot-data" / "robots").rglob("*.urdf"),
        key=lambda p: (p.parent.name != "urdf", str(p)),
    )
    files = [p for p in files if "<link" in p.read_text(errors="replace")]  # not macro-only files
    index: dict[str, Path] = {}
    for path in files:
        index.setdefault(path.stem, path)
    for path in files:
        index.setdefault(re.sub(r"_robot$", "", path.stem), path)
    return index


def is_urdf_path(source: str | Path) -> bool:
    """True if ``source`` names a URDF file rather than a robot: ``*.urdf``, a path, a file."""
    text = str(source)
    return text.endswith(".urdf") or "/" in text or Path(text).is_file()


def find_robot(name: str) -> tuple[Path, list[Path]]:
    """The URDF of a robot name and the package folders its meshes need.

    Raises:
        RobotNotFound: With the names that exist.
    """
    if name in shipped_robot_names():
        return shipped_urdf(name), []
    index = example_robot_index()
    if name not in index:
        raise RobotNotFound(name, [*shipped_robot_names(), *index])
    share = example_robot_data_share()
    return index[name], [share] if share is not None else []


@dataclass
class LoadedChain:
    """A URDF reduced to the chain of one end-effector frame (see :func:`load_chain`).

    Attributes:
        model: Pinocchio model of the chain (locked joints removed), gravity set.
        ee_frame: End-effector frame name.
        ee_frame_id: Its index in ``model`` (a link's frame before a joint's of the same name).
        text: The URDF text the model was built from (rewritten where needed).
        locked_joints: Names of the joints locked away, with their values.
        converted_continuous: Continuous joints turned into revolute ones.
        estimated_effort: Joints of the chain whose effort limit was estimated, with it.
    """

    model: pin.Model
    ee_frame: str
    ee_frame_id: int
    text: str
    locked_joints: dict[str, float] = field(default_factory=dict)
    converted_continuous: list[str] = field(default_factory=list)
    estimated_effort: dict[str, float] = field(default_factory=dict)


def load_chain(
    path: Path,
    ee_frame: str | None,
    *,
    lock: Iterable[str] = (),
    lock_configuration: Mapping[str, float] | None = None,
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
    effort_limit: float | Sequence[float] | None = None,
) -> LoadedChain:
    """Read a URDF file and reduce it to the chain from the base to ``ee_frame``.

    Args:
        path: URDF file.
        ee_frame: End-effector frame; None picks the tip of the arm
            (:func:`~ilc_pin.model.frames.default_ee_frame`).
        lock: Extra joints to lock, on top of those off the chain.
        lock_configuration: Values [rad] or [m] of locked joints; default 0
            clipped to the joint limits.
        gravity: Gravity in the world frame [m/s²].
        effort_limit: The chain's effort limits [N·m] or [N], one or per
            joint, instead of the URDF's (and of estimates where it gives none).

    Raises:
        URDFError: A missing file or a URDF that cannot be loaded (one line naming the element).
        FrameNotFound: ``ee_frame`` is not a frame of the model.
        JointNotFound: A name in ``lock`` is not a joint.
        ParameterError: Gravity is not 3 finite numbers, or the chain's
            inertias are not physical.
    """
    if not path.is_file():
        hint = " (a directory, not a file)" if path.is_dir() else ""
        raise URDFError(str(path), f"no such URDF file{hint}")
    try:
        raw = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise URDFError(str(path), f"not UTF-8 text ({e.reason} at byte {e.start})") from e
    facts = inspect_urdf(raw, str(path))
    with captured_stderr() as messages:
        try:
            full = pin.buildModelFromXML(facts.text)
        except (RuntimeError, ValueError) as e:
            error: Exception | None = e
        else:
            error = None
    if error is not None:
        reason = first_error(messages) or str(error).strip().splitlines()[0]
        raise URDFError(str(path), f"Pinocchio could not build a model: {reason}") from error
    g = np.asarray(gravity, dtype=float)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ParameterError(
            f"gravity must be 3 finite numbers [m/s²] in the world frame, got {g.tolist()}"
        )
    full.gravity = pin.Motion(g, np.zeros(3))
    ee_frame = ee_frame or default_ee_frame(full, facts)
    model, locked = reduce_to_chain(
        full, frame_index(full, ee_frame), lock, lock_configuration or {}, facts.mimic
    )
    model.name = full.name
    check_chain_inertia(model)
    if effort_limit is None:
        estimated = estimate_missing_effort(
            model, [j for j in model.names[1:] if j in facts.no_effort]
        )
    else:
        estimated = {}
        effort = np.broadcast_to(np.asarray(effort_limit, dtype=float), (model.nv,)).copy()
        if not np.all(effort > 0) or not np.all(np.isfinite(effort)):
            raise ParameterError(
                f"effort limits must be positive and finite, got {effort.tolist()}"
            )
        model.effortLimit = effort
    converted = [j for j in facts.converted if j in model.names]
    return LoadedChain(
        model, ee_frame, frame_index(model, ee_frame), facts.text, locked, converted, estimated
    )


def reduce_to_chain(
    full: pin.Model,
    ee_frame_id: int,
    lock: Iterable[str],
    lock_configuration: Mapping[str, float],
    mimic: Mapping[str, str],
) -> tuple[pin.Model, dict[str, float]]:
    """Lock every joint off the chain to the frame ``ee_frame_id``, plus those in ``lock``.

    Raises:
        JointNotFound: A joint to lock or a locked value names no joint.
        URDFError: A mimic joint on the chain.
    """
    names = list(full.names)
    lock = list(lock)
    for name in [*lock, *lock_configuration]:
        if name not in names[1:]:
            raise JointNotFound(name, names[1:])
    chain = set()
    jid = full.frames[ee_frame_id].parentJoint
    while jid > 0:
        chain.add(jid)
        jid = full.parents[jid]
    to_lock = [j for j in range(1, full.njoints) if j not in chain or names[j] in set(lock)]
    for j in sorted(set(range(1, full.njoints)) - set(to_lock)):
        if names[j] in mimic:
            raise URDFError(
                "<model>",
                f"joint {names[j]!r} on the chain to {full.frames[ee_frame_id].name!r} mimics "
                f"joint {mimic[names[j]]!r}; ilc-pin drives independent joints only: lock it "
                f"(lock=[{names[j]!r}]) or choose an end-effector frame before it",
            )
    q_ref = pin.neutral(full)
    locked: dict[str, float] = {}
    for j in to_lock:
        joint = full.joints[j]
        if joint.nq != 1:
            locked[names[j]] = float("nan")  # multi-DoF joints off the chain: their neutral value
            continue
        lo, hi = full.lowerPositionLimit[joint.idx_q], full.upperPositionLimit[joint.idx_q]
        value = float(np.clip(lock_configuration.get(names[j], 0.0), lo, hi))
        q_ref[joint.idx_q] = value
        locked[names[j]] = value
    if not to_lock:
        return full.copy(), locked
    full = _unique_locked_names(full, to_lock)
    return pin.buildReducedModel(full, to_lock, q_ref), locked


def _unique_locked_names(model: pin.Model, to_lock: list[int]) -> pin.Model:
    """A copy in which no joint frame shares its name with a link, ready to be reduced.

    Pinocchio looks frames up by name when it reduces a model, and a name a
    link and a joint share (SO-100's ``gripper``, Baxter's ``left_hand``) is
    ambiguous there. The joint's frame is renamed ``"<name> (joint)"``; a
    locked joint's name too (it vanishes from the reduced model). Links keep
    their names, which are what an end-effector frame names.
    """
    model = model.copy()
    links = {f.name for f in model.frames if f.type == pin.BODY}
    for i, f in enumerate(model.frames):
        if f.type in (pin.JOINT, pin.FIXED_JOINT) and f.name in links:
            f.name = f"{f.name} (joint)"
            model.frames[i] = f
    for j in to_lock:
        if model.names[j] in links:
            model.names[j] = f"{model.names[j]} (joint)"
    return model


def check_chain_inertia(model: pin.Model) -> None:
    """Refuse a chain whose bodies are not physical or whose mass matrix is singular.

    Raises:
        ParameterError: A body with a negative mass or an inertia that is not
            positive semi-definite or breaks the triangle inequality (naming
            the joint that carries it), a chain with no mass at all, or a
            joint that moves no inertia.
    """
    for j in range(1, model.njoints):
        block = model.inertias[j].toDynamicParameters()
        try:
            check_physical(block, f"the body moved by joint {model.names[j]!r}", strict=False)
        except ParameterError as e:
            raise ParameterError(f"{e}; fix the <inertial> of the links it carries") from None
    if all(model.inertias[j].mass <= 0 for j in range(1, model.njoints)):
        raise ParameterError(
            "no link of the arm has a mass: the URDF describes its kinematics only, and "
            "ilc-pin needs its dynamics (an <inertial> on each moving link)"
        )
    data = model.createData()
    q = np.clip(pin.neutral(model), model.lowerPositionLimit, model.upperPositionLimit)
    M = pin.crba(model, data, q)
    scale = max(float(np.abs(np.diag(M)).max(initial=0.0)), 1e-300)
    for k in range(1, model.njoints):
        i = model.joints[k].idx_v
        if M[i, i] <= 1e-12 * scale or M[i, i] <= 1e-15:
            raise ParameterError(
                f"joint {model.names[k]!r} moves no inertia (the links after it have no mass "
                "or inertia in the URDF), so the arm's mass matrix is singular; give those "
                f"links an <inertial>, or lock the joint (lock=[{model.names[k]!r}])"
            )


def estimate_missing_effort(
    model: pin.Model, joints: Sequence[str], samples: int = 200
) -> dict[str, float]:
    """Give joints without an effort limit an estimated one; returns the estimates.

    The estimate is the larger of :data:`EFFORT_FROM_GRAVITY` times the
    joint's largest gravity torque and :data:`EFFORT_FROM_INERTIA` times its
    largest inertia ``M_ii``, over ``samples`` configurations drawn within
    the limits (±π where unlimited, seeded), and no less than the effort of
    any joint after it on the chain (a real arm's motors do not get stronger
    towards the tip: a base yaw joint, with no gravity torque, is rated like
    the shoulder it turns): enough to hold the arm and accelerate it briskly,
    a guard against a diverging trial rather than a rating. A warning names
    the joints and the values.
    """
    if not joints:
        return {}
    data = model.createData()
    rng = np.random.default_rng(0)
    lo = np.maximum(model.lowerPositionLimit, -np.pi)
    hi = np.minimum(model.upperPositionLimit, np.pi)
    gravity, inertia = np.zeros(model.nv), np.zeros(model.nv)
    for q in rng.uniform(lo, hi, size=(samples, model.nq)):
        gravity = np.maximum(gravity, np.abs(pin.computeGeneralizedGravity(model, data, q)))
        inertia = np.maximum(inertia, np.diag(pin.crba(model, data, q)))
    missing = {model.joints[model.getJointId(name)].idx_v: name for name in joints}
    estimates: dict[str, float] = {}
    carried = 0.0  # the largest effort of the joints after this one on the chain
    for i in reversed(range(model.nv)):  # a chain: joint order is base to tip
        if i in missing:
            value = max(EFFORT_FROM_GRAVITY * gravity[i], EFFORT_FROM_INERTIA * inertia[i], carried)
            model.effortLimit[i] = estimates[missing[i]] = float(value)
        carried = max(carried, float(model.effortLimit[i]))
    estimates = {name: estimates[name] for name in joints}
    listed = ", ".join(f"{k} {v:.3g}" for k, v in estimates.items())
    warnings.warn(
        f"the URDF gives no effort limit for {len(estimates)} joint(s); using estimates "
        f"({listed}; {EFFORT_FROM_GRAVITY:g}× the largest gravity torque or "
        f"{EFFORT_FROM_INERTIA:g}× the largest inertia, and no less than a joint it carries) "
        "— set [arm] effort_limit to the real ones",
        stacklevel=3,
    )
    return estimates
