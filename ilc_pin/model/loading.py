"""From a URDF file or a robot name to the Pinocchio model of one chain.

The steps, in order:

1. read the file (:func:`read_urdf`: every way that fails is one line) and
   check the XML, rewriting what must be (:func:`~ilc_pin.model.urdf.inspect_urdf`);
2. let Pinocchio build the full model (:func:`build_model`), its C++ output
   caught: an error is refused in one line, even one urdfdom only printed
   before carrying on (an ``<inertial>`` it could not parse); a ``<visual>``
   or ``<collision>`` it could not parse is left out with a warning;
3. choose the end-effector frame (given, or :func:`ilc_pin.model.frames.default_ee_frame`);
4. lock every joint off the chain from the base to that frame (a Panda's
   fingers, say) at a reference value, so that every remaining joint is a
   1-DoF revolute or prismatic joint and ``nq == nv``; a mimic joint on the
   chain is refused (its coupling would be lost);
5. check the chain's joints are 1-DoF, that every link moving with them has a
   physical inertia, that the merged bodies are physical and that the mass
   matrix is finite and not singular (every joint moves some inertia);
6. give joints without an effort limit an estimated one, with a warning, and
   warn of limits that look like placeholders (:mod:`ilc_pin.model.effort`).

Steps 4 and 5 are :mod:`ilc_pin.model.frames`'. Robots by name are the URDFs
shipped with ilc-pin (``urdf/``) and every URDF of the ``example-robot-data``
wheel, which ships data only.
"""

from __future__ import annotations

import codecs
import contextlib
import ctypes
import errno
import os
import re
import stat
import sys
import sysconfig
import tempfile
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..atomic import read_regular
from ..errors import ParameterError, RobotNotFound, URDFError
from .chain_inertia import check_chain_inertia
from .effort import check_plausible_effort, estimate_missing_effort
from .frames import (
    check_chain_joints,
    default_ee_frame,
    frame_index,
    reduce_to_chain,
)
from .urdf import MOVING, UrdfFacts, inspect_urdf, parse_xml

SHIPPED_URDF_DIRS = (
    Path(__file__).resolve().parent.parent / "urdf",  # installed wheel
    Path(__file__).resolve().parent.parent.parent / "urdf",  # source checkout
)

BYTE_ORDER_MARKS = (
    (codecs.BOM_UTF8, "utf-8-sig"),
    (codecs.BOM_UTF32_LE, "utf-32"),
    (codecs.BOM_UTF32_BE, "utf-32"),
    (codecs.BOM_UTF16_LE, "utf-16"),
    (codecs.BOM_UTF16_BE, "utf-16"),
)
"""Byte-order marks a URDF, scenario or sweep file may start with, and the encoding each says.

UTF-32 LE before UTF-16 LE: the UTF-32 mark starts with the UTF-16 one.
"""
_DECLARED = re.compile(rb"""<\?xml[^>]*?encoding\s*=\s*["']([A-Za-z0-9._-]+)["']""")
_CLOSER = re.compile(r"Could not parse (\w+) element for Link \[(.*)\]")
_NAMES = re.compile(r"\[([^\]]+)\]")
_OS_REASONS = {
    errno.ENOENT: "no such URDF file: check the path (a relative one is from the current folder)",
    errno.ENOTDIR: "no such URDF file: a part of the path is a file, not a folder",
    errno.EACCES: "no permission to read the file: allow reading it (chmod u+r) or copy it",
    errno.EPERM: "no permission to read the file: allow reading it (chmod u+r) or copy it",
    errno.ELOOP: "the path loops through symbolic links: point it at the file itself",
}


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
    if text.endswith(".urdf") or "/" in text:
        return True
    try:
        return Path(text).is_file()
    except (OSError, ValueError):  # a name too long for a path, or with a NUL character
        return False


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
        URDFError: A file that cannot be read or a URDF that cannot be loaded
            (one line naming the file, the line and the element), a mimic
            joint on the chain, or a chain without a moving joint.
        FrameNotFound: ``ee_frame`` is not a frame of the model.
        JointNotFound: A name in ``lock`` is not a joint.
        UnsupportedJoint: A floating or planar joint on the chain.
        ParameterError: Gravity is not 3 finite numbers, or the chain's
            inertias are not physical or make its mass matrix singular.
    """
    facts = inspect_urdf(read_urdf(path), str(path))
    full = build_model(facts, str(path))
    g = np.asarray(gravity, dtype=float)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ParameterError(
            f"gravity must be 3 finite numbers [m/s²] in the world frame, got {g.tolist()}"
        )
    full.gravity = pin.Motion(g, np.zeros(3))
    if not any(kind in MOVING for kind, _, _ in facts.joints.values()):
        raise URDFError(
            str(path),
            "the URDF has no revolute, continuous or prismatic joint: there is no arm to drive",
        )
    ee_frame = ee_frame or default_ee_frame(full, facts)
    model, locked = reduce_to_chain(
        full, frame_index(full, ee_frame), lock, lock_configuration or {}, facts.mimic,
        path=str(path), facts=facts,
    )  # fmt: skip
    model.name = full.name
    with np.errstate(all="ignore"):  # what overflows is refused in one line, without warnings
        check_chain_joints(model, ee_frame, facts, str(path))
        check_chain_inertia(model, str(path), facts)
    if effort_limit is None:
        estimated = estimate_missing_effort(
            model, [j for j in model.names[1:] if j in facts.no_effort]
        )
        check_plausible_effort(model, skip=list(estimated), path=str(path))
    else:
        estimated = {}
        try:
            given = np.asarray(effort_limit, dtype=float)
            effort = np.broadcast_to(given, (model.nv,)).copy()
        except (TypeError, ValueError):
            raise ParameterError(
                f"effort_limit must be one number or {model.nv} numbers (one per joint of the "
                f"chain: {', '.join(model.names[1:])}), got {effort_limit!r}"
            ) from None
        if not np.all(effort > 0) or not np.all(np.isfinite(effort)):
            raise ParameterError(
                f"effort limits must be positive and finite, got {effort.tolist()}"
            )
        model.effortLimit = effort
    converted = [j for j in facts.converted if j in model.names]
    return LoadedChain(
        model, ee_frame, frame_index(model, ee_frame), facts.text, locked, converted, estimated
    )


def build_model(facts: UrdfFacts, path: str) -> pin.Model:
    """Pinocchio's model of a checked URDF, nothing of its C++ output reaching the terminal.

    Raises:
        URDFError: Pinocchio refused the file, or urdfdom reported an error
            and carried on (e.g. without an ``<inertial>``), with its first
            message and the line of the element it names.
    """
    with captured_stderr() as messages:
        try:
            full = pin.buildModelFromXML(facts.text)
        except (RuntimeError, ValueError) as e:
            error: Exception | None = e
        else:
            error = None
    fatal, skipped = urdfdom_errors(messages)
    if error is not None:
        lines = str(error).strip().splitlines()
        reason = (fatal[0] if fatal else "") or first_error(messages) or (lines[0] if lines else "")
        raise build_failure(path, reason, facts, fatal) from error
    if fatal:
        raise build_failure(path, fatal[0], facts, fatal)
    if skipped:
        facts.text = without_geometry(facts.text, {k: v[0] for k, v in skipped.items()})
        for link, (kinds, reason) in skipped.items():
            elements = " and ".join(f"<{k}>" for k in sorted(kinds))
            line = facts.link_lines.get(link)
            warnings.warn(
                f"{path}{f':{line}' if line else ''}: the {elements} of link {link!r} could not "
                f"be read ({reason}) and {'are' if len(kinds) > 1 else 'is'} left out (the "
                "dynamics do not use it); fix it to see it in the viewer",
                stacklevel=4,
            )
    return full


MAX_URDF_BYTES = 32 * 2**20
"""Largest URDF file [bytes] (the largest of ``example-robot-data`` is under 0.5 MiB)."""


def read_urdf(path: Path) -> str:
    """The text of a URDF file, every way reading it can fail refused in one line.

    At most :data:`MAX_URDF_BYTES` long (checked before it is read).

    The encoding is UTF-8, unless a byte-order mark (UTF-8, -16, -32) or the
    ``<?xml encoding="..."?>`` declaration says otherwise.

    Raises:
        URDFError: A path that does not exist, is too long, is a directory or
            not a regular file, cannot be read (permissions), or bytes that
            are not text in the file's encoding.
    """
    where = str(path)
    try:
        info = path.stat()
        mode = info.st_mode
        if stat.S_ISDIR(mode):
            raise URDFError(where, "is a directory, not a URDF file: name the .urdf file in it")
        if not stat.S_ISREG(mode):
            raise URDFError(where, "is not a regular file (a device, pipe or socket)")
        if info.st_size > MAX_URDF_BYTES:  # told before a byte is read
            raise URDFError(
                where,
                f"the file is larger than {MAX_URDF_BYTES // 2**20} MiB, the most a URDF may be "
                "(the largest arm URDFs are under 1 MiB): is it the right file? Meshes belong in "
                "files of their own",
            )
        raw = read_regular(path, MAX_URDF_BYTES)  # /proc/kmsg: EAGAIN, not a hang
    except OSError as e:
        reason = _OS_REASONS.get(e.errno or 0, f"cannot be read ({e.strerror or e}): check it")
        if e.errno == errno.EINVAL:  # not a file of its own size (read_regular)
            reason = f"cannot be read: {e.strerror}"
        if e.errno == errno.ENAMETOOLONG:
            reason = (
                f"the path is too long for the file system ({len(where)} characters; a name "
                "may have at most 255 bytes): rename the file or move it to a shorter path"
            )
        raise URDFError(where, reason) from None
    except ValueError as e:  # a NUL character in the path
        raise URDFError(where.replace("\0", "\\0"), f"not a usable path ({e})") from None
    encoding = next((name for bom, name in BYTE_ORDER_MARKS if raw.startswith(bom)), None)
    declared = _DECLARED.match(raw)
    if encoding is None and declared:
        try:
            encoding = codecs.lookup(declared.group(1).decode("ascii")).name
        except LookupError:
            name = declared.group(1).decode("ascii")
            reason = f"the <?xml?> declaration names encoding {name!r}, which is not known"
            raise URDFError(where, f"{reason}: save the file as UTF-8", line=1) from None
    try:
        return raw.decode(encoding or "utf-8")
    except UnicodeDecodeError as e:
        label = "UTF-8" if encoding in (None, "utf-8", "utf-8-sig") else encoding
        raise URDFError(
            where,
            f"not {label} text (byte 0x{raw[e.start]:02x} at byte offset {e.start} cannot be "
            f"decoded: {e.reason}); save the file as UTF-8",
            line=raw[: e.start].count(b"\n") + 1,
        ) from None


@contextlib.contextmanager
def captured_stderr() -> Iterator[list[str]]:
    """Collect what C++ code writes to the process's stderr and stdout (descriptors 2, 1) meanwhile.

    Nothing of it reaches the terminal; the caller summarises it (see
    :func:`first_error`, :func:`urdfdom_errors`).
    """
    lines: list[str] = []
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    with tempfile.TemporaryFile(mode="w+b") as sink:
        saved: dict[int, int] = {}
        for fd in (2, 1):
            with contextlib.suppress(OSError):
                saved[fd] = os.dup(fd)
                os.dup2(sink.fileno(), fd)
        try:
            yield lines
        finally:
            with contextlib.suppress(Exception):  # C's buffered streams: fflush(NULL)
                ctypes.CDLL(None).fflush(None)
            for fd, copy in saved.items():
                os.dup2(copy, fd)
                os.close(copy)
            sink.seek(0)
            lines.extend(sink.read().decode("utf-8", errors="replace").splitlines())


def first_error(lines: list[str]) -> str:
    """The first line of urdfdom's output that names a problem, stripped, or ``""``."""
    for line in lines:
        stripped = line.strip()
        if stripped.startswith("Error:"):
            return stripped[len("Error:") :].strip()
    return next((line.strip() for line in lines if line.strip()), "")


def urdfdom_errors(lines: list[str]) -> tuple[list[str], dict[str, tuple[set[str], str]]]:
    """Sort urdfdom's error messages: those that matter, and the geometry it skipped.

    urdfdom reports a problem inside a link as some messages followed by
    "Could not parse <kind> element for Link [name]" and carries on without
    that element. Without a ``<visual>`` or ``<collision>`` the dynamics are
    the same (the viewer draws less); without an ``<inertial>``, or after any
    other error, the model is wrong.

    Returns:
        The messages that matter, in order, and for each link with skipped
        geometry the kinds skipped (``"visual"``, ``"collision"``) and the
        first message about it.
    """
    fatal: list[str] = []
    skipped: dict[str, tuple[set[str], str]] = {}
    group: list[str] = []
    for line in lines:
        stripped = line.strip()
        if not stripped.startswith("Error:"):
            continue
        message = stripped[len("Error:") :].strip()
        closer = _CLOSER.search(message)
        if closer is None:
            group.append(message)
            continue
        if closer.group(1) in ("visual", "collision"):
            kinds, _ = skipped.setdefault(closer.group(2), (set(), group[0] if group else message))
            kinds.add(closer.group(1))
        else:
            fatal.extend([*group, message])
        group = []
    return fatal + group, skipped


def build_failure(
    path: str, reason: str, facts: UrdfFacts, context: Sequence[str] = ()
) -> URDFError:
    """A :class:`~.URDFError` for a message of Pinocchio's reader, at the line of what it names.

    Args:
        path: The URDF file.
        reason: The message.
        facts: What the checks learned (the lines of joints, links, materials).
        context: The messages that came with it: the first naming the
            element urdfdom could not parse (``Could not parse inertial
            element for Link [l1]``) is added, and gives the line.
    """
    reason = " ".join(reason.split()) or "no reason given"
    closer = next((m for m in context if _CLOSER.search(m) and m != reason), None)
    if closer is not None:
        reason = f"{reason} ({closer})"
    line = next((facts.line(n) for n in _NAMES.findall(reason) if facts.line(n)), None)
    return URDFError(
        path,
        f"Pinocchio could not build a model: {reason}; fix that element "
        "(the URDF format: https://wiki.ros.org/urdf/XML)",
        line,
    )


def without_geometry(text: str, skipped: Mapping[str, set[str]]) -> str:
    """``text`` without the ``<visual>`` or ``<collision>`` elements of the links in ``skipped``."""
    root, _ = parse_xml(text, "<string>")
    for link in root.findall("link"):
        for kind in skipped.get(link.get("name", ""), ()):
            for element in link.findall(kind):
                link.remove(element)
    return ET.tostring(root, encoding="unicode")
