"""From a URDF file or a robot name to the Pinocchio model of one chain.

The steps, in order: read and check the XML (a malformed file is refused with
its line), rewrite continuous joints as unlimited revolute ones (an angle
coordinate instead of Pinocchio's ``(cos, sin)`` pair), let Pinocchio build
the full model, and lock every joint off the chain from the base to the
end-effector frame (a Panda's fingers, say) at a reference value, so that
every remaining joint is a 1-DoF revolute or prismatic joint and
``nq == nv``.

Robots by name are the URDFs shipped with ilc-pin (``urdf/``) and those of
the ``example-robot-data`` wheel, which ships data only.
"""

from __future__ import annotations

import re
import sysconfig
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import FrameNotFound, JointNotFound, ParameterError, RobotNotFound, URDFError

SHIPPED_URDF_DIRS = (
    Path(__file__).resolve().parent.parent / "urdf",  # installed wheel
    Path(__file__).resolve().parent.parent.parent / "urdf",  # source checkout
)

UNLIMITED = 1.0e10
"""Position limit written for continuous joints [rad]."""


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

    The wheel ships data only: URDFs under
    ``<site-packages>/cmeel.prefix/share/example-robot-data/robots``, whose
    ``package://example-robot-data/...`` mesh URIs resolve with this ``share``
    folder as package directory.
    """
    roots = {sysconfig.get_paths()[key] for key in ("purelib", "platlib")}
    for root in roots:
        share = Path(root) / "cmeel.prefix" / "share"
        if (share / "example-robot-data" / "robots").is_dir():
            return share
    return None


@lru_cache(maxsize=1)
def example_robot_index() -> dict[str, Path]:
    """Map robot names to URDF files of ``example-robot-data``.

    A URDF ``ur_description/urdf/ur5_robot.urdf`` is reachable as ``ur5_robot``
    and, since no other file claims it, as ``ur5``; ``panda.urdf`` as ``panda``.
    """
    share = example_robot_data_share()
    if share is None:
        return {}
    files = sorted((share / "example-robot-data" / "robots").glob("*/urdf/*.urdf"))
    index: dict[str, Path] = {p.stem: p for p in files}
    for path in files:
        alias = re.sub(r"_robot$", "", path.stem)
        index.setdefault(alias, path)
    return index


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
        model: Pinocchio model of the chain (locked joints removed), with gravity set.
        ee_frame: End-effector frame name.
        text: The URDF text the model was built from (continuous joints rewritten).
        locked_joints: Names of the joints locked away, with their values.
        converted_continuous: Continuous joints turned into revolute ones.
    """

    model: pin.Model
    ee_frame: str
    text: str
    locked_joints: dict[str, float] = field(default_factory=dict)
    converted_continuous: list[str] = field(default_factory=list)


def load_chain(
    path: Path,
    ee_frame: str | None,
    *,
    lock: Iterable[str] = (),
    lock_configuration: Mapping[str, float] | None = None,
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
) -> LoadedChain:
    """Read a URDF file and reduce it to the chain from the base to ``ee_frame``.

    Args:
        path: URDF file.
        ee_frame: End-effector frame; None takes the model's last frame.
        lock: Extra joints to lock, on top of those off the chain.
        lock_configuration: Values [rad] or [m] of locked joints; default 0
            clipped to the joint limits.
        gravity: Gravity in the world frame [m/s²].

    Raises:
        URDFError: Missing file, malformed XML (with its line), or a URDF
            Pinocchio rejects.
        FrameNotFound: ``ee_frame`` is not a frame of the model.
        JointNotFound: A name in ``lock`` is not a joint.
        ParameterError: Gravity is not 3 finite numbers.
    """
    if not path.is_file():
        hint = " (a directory, not a file)" if path.is_dir() else ""
        raise URDFError(str(path), f"no such URDF file{hint}")
    text = path.read_text(encoding="utf-8", errors="replace")
    text, converted = continuous_to_revolute(text, str(path))
    try:
        full = pin.buildModelFromXML(text)
    except (RuntimeError, ValueError) as e:
        raise URDFError(str(path), f"Pinocchio could not build a model: {e}") from e
    g = np.asarray(gravity, dtype=float)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ParameterError(
            f"gravity must be 3 finite numbers [m/s²] in the world frame, got {g.tolist()}"
        )
    full.gravity = pin.Motion(g, np.zeros(3))
    frames = [f.name for f in full.frames]
    if ee_frame is None:
        ee_frame = frames[-1]
    if not full.existFrame(ee_frame):
        raise FrameNotFound(ee_frame, frames)
    model, locked = reduce_to_chain(full, ee_frame, lock, lock_configuration or {})
    model.name = full.name
    return LoadedChain(model, ee_frame, text, locked, converted)


def continuous_to_revolute(text: str, path: str) -> tuple[str, list[str]]:
    """Check the XML and rewrite continuous joints as unlimited revolute ones.

    Returns:
        The URDF text to give Pinocchio, and the names of the joints rewritten.

    Raises:
        URDFError: Malformed XML (with the parser's line) or no ``<robot>`` root.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        line, column = e.position
        raise URDFError(path, f"malformed XML at column {column}: {e.msg}", line=line) from e
    if root.tag != "robot":
        raise URDFError(path, f"root element is <{root.tag}>, a URDF needs <robot>", line=1)
    converted = []
    for joint in root.iter("joint"):
        if joint.get("type") != "continuous":
            continue
        joint.set("type", "revolute")
        limit = joint.find("limit")
        if limit is None:
            limit = ET.SubElement(joint, "limit", effort="0", velocity="0")
        limit.set("lower", f"{-UNLIMITED:g}")
        limit.set("upper", f"{UNLIMITED:g}")
        converted.append(joint.get("name", "?"))
    if not converted:
        return text, []
    return ET.tostring(root, encoding="unicode"), converted


def reduce_to_chain(
    full: pin.Model,
    ee_frame: str,
    lock: Iterable[str],
    lock_configuration: Mapping[str, float],
) -> tuple[pin.Model, dict[str, float]]:
    """Lock every joint off the chain to ``ee_frame``, plus those in ``lock``."""
    names = list(full.names)
    lock = list(lock)
    for name in [*lock, *lock_configuration]:
        if name not in names[1:]:
            raise JointNotFound(name, names[1:])
    chain = set()
    jid = full.frames[full.getFrameId(ee_frame)].parentJoint
    while jid > 0:
        chain.add(jid)
        jid = full.parents[jid]
    to_lock = [j for j in range(1, full.njoints) if j not in chain or names[j] in set(lock)]
    q_ref = pin.neutral(full)
    locked: dict[str, float] = {}
    for j in to_lock:
        joint = full.joints[j]
        if joint.nq != 1:
            # multi-DoF joints off the chain are frozen at their neutral value
            locked[names[j]] = float("nan")
            continue
        lo, hi = full.lowerPositionLimit[joint.idx_q], full.upperPositionLimit[joint.idx_q]
        value = float(np.clip(lock_configuration.get(names[j], 0.0), lo, hi))
        q_ref[joint.idx_q] = value
        locked[names[j]] = value
    if not to_lock:
        return full.copy(), locked
    return pin.buildReducedModel(full, to_lock, q_ref), locked
