"""Reading a URDF before Pinocchio does: every problem refused in one line naming its element.

Real URDFs come with surprises that would otherwise surface as a multi-line
C++ message, a crash, or worse, a silently wrong model: masses that are not
numbers, limits upside down, zero joint axes, a link with two parents (a
kinematic loop, which URDF cannot describe), limits without an effort. This
module checks the XML, rewrites what it can represent faithfully
(continuous joints become unlimited revolute ones; a ``<limit>`` without
``effort`` or ``velocity`` gets 0, which ilc-pin reads as "not given") and
records what the loader must know (mimic joints, missing effort limits).
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import URDFError

UNLIMITED = 1.0e10
"""Position limit written for continuous joints [rad]."""

MOVING = ("revolute", "continuous", "prismatic")


@dataclass
class UrdfFacts:
    """What the checks learned about a URDF beside its text.

    Attributes:
        text: The text to give Pinocchio (rewritten where needed).
        converted: Continuous joints turned into unlimited revolute ones.
        mimic: Mimic joints and the joint each follows.
        no_effort: Moving joints whose effort limit the file does not give (or gives as 0).
        parent: For each link, the joint it hangs from (the root has none).
        joints: For each joint, ``(type, parent link, child link)``.
    """

    text: str
    converted: list[str] = field(default_factory=list)
    mimic: dict[str, str] = field(default_factory=dict)
    no_effort: list[str] = field(default_factory=list)
    parent: dict[str, str] = field(default_factory=dict)
    joints: dict[str, tuple[str, str, str]] = field(default_factory=dict)


def line_of(text: str, *needles: str) -> int | None:
    """The line of the first of ``needles`` found in ``text`` (for messages), or None."""
    for needle in needles:
        at = text.find(needle)
        if at >= 0:
            return text.count("\n", 0, at) + 1
    return None


def inspect_urdf(text: str, path: str) -> UrdfFacts:
    """Check a URDF's XML and return the text Pinocchio should read, with what was learned.

    Raises:
        URDFError: Malformed XML, no ``<robot>`` root, duplicate names, a
            link with two parents or a cycle, a joint naming a missing link,
            a value that is not a finite number, a negative mass, a zero
            joint axis, or a lower limit above the upper one. The message
            names the element and, where it can be found, its line.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        line, column = e.position
        raise URDFError(path, f"malformed XML at column {column}: {e.msg}", line=line) from e
    if root.tag != "robot":
        raise URDFError(path, f"root element is <{root.tag}>, a URDF needs <robot>", line=1)
    facts = UrdfFacts(text)
    links = _check_links(root, text, path)
    changed = not root.get("name")
    if (
        changed
    ):  # urdfdom refuses a nameless robot (example-robot-data's ur3): name it after the file
        root.set("name", Path(path).stem or "robot")
    for joint in root.findall("joint"):
        changed |= _check_joint(joint, facts, links, text, path)
    _check_tree(facts, links, text, path)
    if changed:
        facts.text = ET.tostring(root, encoding="unicode")
    return facts


def _number(
    value: str | None, default: float, where: str, text: str, path: str, needle: str
) -> float:
    if value is None:
        return default
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not math.isfinite(number):
        raise URDFError(path, f"{where} is {value!r}, not a finite number", line_of(text, needle))
    return number


def _check_links(root: ET.Element, text: str, path: str) -> set[str]:
    if root.find("link") is None:
        raise URDFError(
            path, "the <robot> has no <link>: nothing to load (a xacro macro file? expand it first)"
        )
    links: set[str] = set()
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise URDFError(path, "a <link> has no name", line_of(text, "<link>", "<link "))
        if name in links:
            raise URDFError(path, f"two links are named {name!r}", line_of(text, f'name="{name}"'))
        links.add(name)
        inertial = link.find("inertial")
        if inertial is None:
            continue
        needle = f'<link name="{name}"'
        mass = inertial.find("mass")
        value = _number(
            mass.get("value") if mass is not None else None, 0.0,
            f"the mass of link {name!r}", text, path, needle,
        )  # fmt: skip
        if value < 0:
            raise URDFError(
                path, f"link {name!r} has a negative mass ({value:g} kg)", line_of(text, needle)
            )
        inertia = inertial.find("inertia")
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            raw = inertia.get(key) if inertia is not None else None
            _number(raw, 0.0, f"{key} of link {name!r}", text, path, needle)
    return links


def _check_joint(
    joint: ET.Element, facts: UrdfFacts, links: set[str], text: str, path: str
) -> bool:
    """Check one joint; returns True if its element was rewritten."""
    name = joint.get("name")
    kind = joint.get("type", "")
    if not name:
        raise URDFError(path, "a <joint> has no name", line_of(text, "<joint "))
    needle = f'<joint name="{name}"'
    if name in facts.joints:
        raise URDFError(path, f"two joints are named {name!r}", line_of(text, needle))
    parent = joint.find("parent")
    child = joint.find("child")
    ends = [e.get("link") if e is not None else None for e in (parent, child)]
    for role, link in zip(("parent", "child"), ends, strict=True):
        if link not in links:
            raise URDFError(
                path,
                f"joint {name!r} has {role} link {link!r}, which is not a <link>",
                line_of(text, needle),
            )
    facts.joints[name] = (kind, ends[0], ends[1])  # type: ignore[assignment]
    if kind not in MOVING:
        return False
    axis = joint.find("axis")
    if axis is not None:
        values = (axis.get("xyz") or "1 0 0").split()
        numbers = [
            _number(v, 0.0, f"the axis of joint {name!r}", text, path, needle) for v in values
        ]
        if len(numbers) != 3 or math.hypot(*numbers) < 1e-12:
            raise URDFError(
                path,
                f"joint {name!r} has axis {axis.get('xyz')!r}: it must be 3 numbers, not all 0",
                line_of(text, needle),
            )
    mimic = joint.find("mimic")
    if mimic is not None:
        facts.mimic[name] = mimic.get("joint", "?")
    limit = joint.find("limit")
    changed = False
    if kind == "continuous":
        joint.set("type", "revolute")
        if limit is None:
            limit = ET.SubElement(joint, "limit")
        limit.set("lower", f"{-UNLIMITED:g}")
        limit.set("upper", f"{UNLIMITED:g}")
        facts.converted.append(name)
        changed = True
    if limit is None:
        facts.no_effort.append(name)
        return changed
    lower = _number(
        limit.get("lower"), 0.0, f"the lower limit of joint {name!r}", text, path, needle
    )
    upper = _number(
        limit.get("upper"), 0.0, f"the upper limit of joint {name!r}", text, path, needle
    )
    if lower > upper:
        raise URDFError(
            path,
            f"joint {name!r} has lower limit {lower:g} above its upper limit {upper:g}",
            line_of(text, needle),
        )
    effort = _number(
        limit.get("effort"), 0.0, f"the effort limit of joint {name!r}", text, path, needle
    )
    _number(limit.get("velocity"), 0.0, f"the velocity limit of joint {name!r}", text, path, needle)
    if effort <= 0:
        facts.no_effort.append(name)
    for key in ("effort", "velocity"):  # urdfdom refuses a limit without them
        if limit.get(key) is None:
            limit.set(key, "0")
            changed = True
    return changed


def _check_tree(facts: UrdfFacts, links: set[str], text: str, path: str) -> None:
    """One parent per link, and no cycle: URDF describes trees only."""
    for name, (_, _parent, child) in facts.joints.items():
        if child in facts.parent:
            other = facts.parent[child]
            raise URDFError(
                path,
                f"link {child!r} is the child of joints {other!r} and {name!r}: a kinematic "
                "loop, which URDF (a tree) cannot describe; keep one of the joints",
                line_of(text, f'<joint name="{name}"'),
            )
        facts.parent[child] = name
    for link in links:
        seen, current = {link}, link
        while current in facts.parent:
            current = facts.joints[facts.parent[current]][1]
            if current in seen:
                raise URDFError(
                    path,
                    f"the joints above link {link!r} form a cycle: a kinematic loop",
                    line_of(text, f'name="{link}"'),
                )
            seen.add(current)


@contextlib.contextmanager
def captured_stderr() -> Iterator[list[str]]:
    """Collect what C++ code writes to the process's stderr (file descriptor 2) meanwhile."""
    lines: list[str] = []
    with tempfile.TemporaryFile(mode="w+b") as sink:
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(sink.read().decode("utf-8", errors="replace").splitlines())


def first_error(lines: list[str]) -> str:
    """The first line of urdfdom's output that names a problem, stripped, or ``""``."""
    for line in lines:
        stripped = line.strip()
        if stripped.startswith("Error:"):
            return stripped[len("Error:") :].strip()
    return next((line.strip() for line in lines if line.strip()), "")
