"""Checking a URDF before Pinocchio reads it: every problem refused in one line naming its element.

Real URDFs come with surprises that would otherwise surface as a multi-line
C++ message, a crash, or worse, a silently wrong model (urdfdom prints an
error for an ``<inertial>`` it cannot parse and carries on with a massless
link): masses that are not numbers, limits upside down, zero joint axes, a
link with two parents (a kinematic loop, which URDF cannot describe), limits
without an effort, a DTD that declares entities. :func:`inspect_urdf` checks
the XML with the line of every element, rewrites what it can represent
faithfully (continuous joints become unlimited revolute ones; a ``<limit>``
without ``effort`` or ``velocity`` gets 0, which ilc-pin reads as "not
given") and records what the loader must know (mimic joints, missing effort
limits, links whose inertia is not physical).

Numbers are read as urdfdom reads them: a decimal number, optionally signed,
with optional exponent, spaces before it allowed and none after; ``nan``,
``inf``, ``1e400`` and ``1_000`` are refused. Vectors are 3 such numbers
separated by spaces.
"""

from __future__ import annotations

import difflib
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn
from xml.parsers import expat

import numpy as np

from ..errors import URDFError

UNLIMITED = 1.0e10
"""Position limit written for continuous joints [rad]."""

MOVING = ("revolute", "continuous", "prismatic")
JOINT_TYPES = (*MOVING, "fixed", "floating", "planar")
"""The joint types of the URDF format."""

MAX_DEPTH = 64
"""Deepest element nesting accepted (a URDF nests a few levels; the C++ reader stops at 500)."""

INERTIA_TOLERANCE = 1e-6
"""Relative tolerance of the inertia checks, for the digits a URDF prints."""

MAX_MASS = 1e9  # largest mass of a link [kg]: above, mass × length² may overflow
MAX_INERTIA = 1e9  # largest entry of a link's inertia tensor [kg·m²]
MAX_LENGTH = 1e6  # largest coordinate of an origin [m]
NUMBER = re.compile(r"[ \t\n\v\f\r]*[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
"""A number as urdfdom's reader accepts it (C++ stream extraction that must use the whole text)."""

DETAILS = {
    "dynamics": ("damping", "friction"),
    "safety_controller": ("soft_lower_limit", "soft_upper_limit", "k_position", "k_velocity"),
    "calibration": ("rising", "falling"),
    "mimic": ("multiplier", "offset"),
}
"""The numbers of a joint's other elements."""


@dataclass
class UrdfFacts:
    """What the checks learned about a URDF beside its text.

    Attributes:
        text: The text to give Pinocchio: the checked tree written out, rewritten where needed.
        converted: Continuous joints turned into unlimited revolute ones.
        mimic: Mimic joints and the joint each follows.
        no_effort: Moving joints whose effort limit the file does not give (or gives as 0).
        parent: For each link, the joint it hangs from (the root has none).
        joints: For each joint, ``(type, parent link, child link)``.
        joint_lines, link_lines, material_lines: The line of each joint's,
            link's and (top-level) material's element.
        unphysical: Links whose inertia tensor is not physical, with what is
            wrong and by how much [kg·m²] (see :func:`inertia_problem`).
    """

    text: str
    converted: list[str] = field(default_factory=list)
    mimic: dict[str, str] = field(default_factory=dict)
    no_effort: list[str] = field(default_factory=list)
    parent: dict[str, str] = field(default_factory=dict)
    joints: dict[str, tuple[str, str, str]] = field(default_factory=dict)
    joint_lines: dict[str, int | None] = field(default_factory=dict)
    link_lines: dict[str, int | None] = field(default_factory=dict)
    material_lines: dict[str, int | None] = field(default_factory=dict)
    unphysical: dict[str, tuple[str, float]] = field(default_factory=dict)

    def line(self, name: str) -> int | None:
        """The line of the joint, else the link, else the material called ``name``, or None."""
        found = self.joint_lines.get(name) or self.link_lines.get(name)
        return found or self.material_lines.get(name)

    def carrier(self, link: str, joints: set[str]) -> str | None:
        """The first of ``joints`` above ``link`` in the tree (the body it belongs to), or None."""
        current = link
        while current in self.parent:
            joint = self.parent[current]
            if joint in joints:
                return joint
            current = self.joints[joint][1]
        return None


def inspect_urdf(text: str, path: str) -> UrdfFacts:
    """Check a URDF's XML and return the text Pinocchio should read, with what was learned.

    Raises:
        URDFError: An empty file, malformed XML, a DTD with declarations
            (entities), no ``<robot>`` root, duplicate names, a link with two
            parents, a cycle or several root links, a joint naming a missing
            link, an unknown joint type, a value that is not a finite number,
            a vector without 3 numbers, a negative mass, effort or velocity,
            an ``<inertial>`` without mass or inertia, a zero joint axis, a
            lower limit above the upper one, a revolute or prismatic joint
            without ``<limit>``, a ``<mimic>`` without the joint it follows.
            The message names the element and its line.
    """
    text = text.removeprefix("\ufeff")
    if not text.strip():
        raise URDFError(
            path,
            "the file is empty: a URDF is an XML document with a <robot> root element "
            "(was it written completely, or is it a xacro file to expand first?)",
        )
    root, lines = parse_xml(text, path)
    if root.tag != "robot":
        raise URDFError(path, f"root element is <{root.tag}>, a URDF needs <robot>", lines[root])
    facts = UrdfFacts(text)
    check = _Checker(facts, lines, path)
    check.links(root.findall("link"))
    for material in root.findall("material"):
        facts.material_lines.setdefault(material.get("name", ""), lines[material])
    if not root.get("name"):  # urdfdom refuses a nameless robot (example-robot-data's ur3)
        root.set("name", Path(path).stem or "robot")
    for joint in root.findall("joint"):
        check.joint(joint)
    check.tree()
    # Pinocchio reads the tree as checked, written out: the C++ reader neither normalises
    # white space in attributes nor reads a declared encoding as expat does
    facts.text = ET.tostring(root, encoding="unicode")
    return facts


def parse_xml(text: str, path: str) -> tuple[ET.Element, dict[ET.Element, int]]:
    """The element tree of ``text`` and the line of each element.

    Namespaces are not resolved (as urdfdom does not), and a DTD with
    declarations is refused before anything is expanded: entities are what
    a billion-laughs or an external-entity attack use, and urdfdom would not
    expand them anyway (so the two readers would disagree).

    Raises:
        URDFError: Malformed XML, a DTD with declarations, elements nested
            deeper than :data:`MAX_DEPTH`.
    """
    parser = expat.ParserCreate()
    builder = ET.TreeBuilder()
    lines: dict[ET.Element, int] = {}
    depth = [0]
    unexpanded = "which URDF readers do not expand (and which can read other files or grow "

    def start(tag: str, attributes: dict[str, str]) -> None:
        depth[0] += 1
        if depth[0] > MAX_DEPTH:
            where = parser.CurrentLineNumber
            raise URDFError(path, f"elements nest more than {MAX_DEPTH} deep: not a URDF", where)
        lines[builder.start(tag, attributes)] = parser.CurrentLineNumber

    def end(tag: str) -> None:
        depth[0] -= 1
        builder.end(tag)

    def doctype(name: str, system: str | None, public: str | None, internal: int) -> None:
        if internal:
            raise URDFError(
                path,
                f"the <!DOCTYPE {name} [...]> declares entities or attribute defaults, "
                f"{unexpanded}without bound): remove the [...] part and write the values out",
                parser.CurrentLineNumber,
            )

    def entity(name: str, *_: object) -> None:
        raise URDFError(
            path,
            f"the XML declares entity {name!r}, {unexpanded}without bound): write it out",
            parser.CurrentLineNumber,
        )

    parser.buffer_text = True
    parser.StartElementHandler, parser.EndElementHandler = start, end
    parser.CharacterDataHandler = builder.data
    parser.StartDoctypeDeclHandler, parser.EntityDeclHandler = doctype, entity
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    try:
        parser.Parse(text, True)
    except expat.ExpatError as e:
        raise URDFError(
            path,
            f"malformed XML at column {e.offset + 1}: {expat.ErrorString(e.code)}; fix the markup "
            "there (an unclosed or mismatched tag, a missing quote, a bare & to write as &amp;)",
            line=e.lineno,
        ) from None
    return builder.close(), lines


def inertia_problem(values: Mapping[str, float]) -> tuple[str, float] | None:
    """What is not physical about an inertia tensor about the centre of mass, or None.

    Physical means positive semi-definite with principal moments that
    satisfy the triangle inequality (each at most the sum of the other two),
    both up to :data:`INERTIA_TOLERANCE` of the largest.

    Returns:
        What is wrong, and by how much: the most negative principal moment,
        or how far the largest exceeds the sum of the other two [kg·m²].
    """
    v = values
    tensor = [[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]]]
    tensor.append([v["ixz"], v["iyz"], v["izz"]])
    try:
        with np.errstate(all="ignore"):
            eig = np.linalg.eigvalsh(np.array(tensor))
    except np.linalg.LinAlgError:
        eig = np.full(3, math.inf)
    scale = float(np.abs(eig).max())
    if not math.isfinite(scale):
        return "its inertia tensor is too large to compute with", math.inf
    moments = " ".join(f"{x:.4g}" for x in eig)
    if eig[0] < -INERTIA_TOLERANCE * scale:
        reason = f"its inertia tensor is not positive semi-definite (principal moments {moments}"
        return f"{reason} kg·m²; none may be negative)", float(-eig[0])
    if 2 * eig[-1] > eig.sum() + INERTIA_TOLERANCE * scale:
        return (
            f"its principal moments of inertia {moments} kg·m² break the triangle inequality "
            f"(the largest, {eig[-1]:.4g}, exceeds the sum of the other two, "
            f"{eig[0] + eig[1]:.4g})",
            float(2 * eig[-1] - eig.sum()),
        )
    return None


class _Checker:
    """The checks of :func:`inspect_urdf`, element by element, recording into ``facts``."""

    def __init__(self, facts: UrdfFacts, lines: dict[ET.Element, int], path: str):
        self.facts, self.lines, self.path = facts, lines, path

    def fail(self, element: ET.Element | None, reason: str) -> NoReturn:
        """Raise a :class:`URDFError` at the line of ``element``."""
        raise URDFError(self.path, reason, self.lines.get(element) if element is not None else None)

    def number(self, element: ET.Element, key: str, what: str) -> float | None:
        """Attribute ``key`` of ``element`` as a finite number read as urdfdom does, or None."""
        value = element.get(key)
        if value is None:
            return None
        if NUMBER.fullmatch(value) and math.isfinite(number := float(value)):
            return number
        example = "such as 0.5 or -1.2e-3 (no spaces after it)"
        self.fail(element, f"{what} is {value!r}, not a finite number: write a decimal {example}")

    def vector(self, element: ET.Element, key: str, what: str, example: str) -> list[float] | None:
        """Attribute ``key`` of ``element`` as 3 finite numbers separated by spaces (or None)."""
        value = element.get(key)
        if value is None:
            return None
        parts = [p for p in value.split(" ") if p]
        if len(parts) == 3 and all(NUMBER.fullmatch(p) for p in parts):
            numbers = [float(p) for p in parts]
            if all(math.isfinite(x) for x in numbers):
                return numbers
        self.fail(element, f"{what} is {value!r}: it must be 3 finite numbers separated by "
                           f"spaces, such as {example!r}")  # fmt: skip

    def origin(self, element: ET.Element | None, what: str) -> None:
        if element is not None:
            xyz = self.vector(element, "xyz", f"the origin xyz of {what}", "0 0 0.1")
            if xyz is not None and max(abs(x) for x in xyz) > MAX_LENGTH:
                self.fail(element, f"the origin xyz of {what} is {element.get('xyz')!r}: "
                                   f"beyond {MAX_LENGTH:g} m, no arm's size; give it in "
                                   "metres")  # fmt: skip
            self.vector(element, "rpy", f"the origin rpy of {what}", "0 0 1.5708")

    def links(self, links: list[ET.Element]) -> None:
        if not links:
            self.fail(None, "the <robot> has no <link>: nothing to load (a xacro macro file? "
                            "expand it first)")  # fmt: skip
        for link in links:
            name = link.get("name")
            if not name:
                self.fail(link, 'a <link> has no name: give it name="..." (joints refer to it)')
            if name in self.facts.link_lines:
                first = self.facts.link_lines[name]
                self.fail(link, f"two links are named {name!r} (lines {first} and "
                                f"{self.lines[link]}): rename one, and the joints that refer "
                                "to it")  # fmt: skip
            self.facts.link_lines[name] = self.lines[link]
            inertial = link.find("inertial")
            if inertial is not None:
                self.inertial(inertial, name)

    def inertial(self, inertial: ET.Element, name: str) -> None:
        """Mass and inertia given, finite, the mass not negative; records a non-physical tensor."""
        self.origin(inertial.find("origin"), f"the <inertial> of link {name!r}")
        mass = inertial.find("mass")
        if mass is None or mass.get("value") is None:
            self.fail(inertial, f'the <inertial> of link {name!r} has no <mass value="..."/>: '
                                "give its mass [kg] (or remove the <inertial> of a link without "
                                "mass)")  # fmt: skip
        m = self.number(mass, "value", f"the mass of link {name!r}") or 0.0
        if m < 0:
            self.fail(mass, f"link {name!r} has a negative mass ({m:g} kg): a mass must be >= 0; "
                            "fix its <mass value>")  # fmt: skip
        if m > MAX_MASS:
            self.fail(mass, f"link {name!r} has a mass of {m:g} kg, above the {MAX_MASS:g} kg "
                            "ilc-pin accepts (its dynamics would overflow); give it in "
                            "kg")  # fmt: skip
        inertia = inertial.find("inertia")
        all_six = "ixx, ixy, ixz, iyy, iyz and izz [kg·m²]"
        if inertia is None:
            self.fail(inertial, f"the <inertial> of link {name!r} has no <inertia>: give "
                                f"{all_six} about its centre of mass")  # fmt: skip
        values = {}
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            value = self.number(inertia, key, f"{key} of link {name!r}")
            if value is None:
                self.fail(inertia, f"the <inertia> of link {name!r} has no {key}: give all of "
                                   f"{all_six} (0 for those that are zero)")  # fmt: skip
            if abs(value) > MAX_INERTIA:
                self.fail(inertia, f"{key} of link {name!r} is {value:g} kg·m², beyond the "
                                   f"{MAX_INERTIA:g} kg·m² ilc-pin accepts (its dynamics would "
                                   "overflow); give it in kg·m²")  # fmt: skip
            values[key] = value
        if problem := inertia_problem(values):
            self.facts.unphysical[name] = problem

    def joint(self, joint: ET.Element) -> None:
        """Check one joint, rewriting what must be (see :meth:`limit`)."""
        facts, name, kind = self.facts, joint.get("name"), joint.get("type")
        if not name:
            self.fail(joint, 'a <joint> has no name: give it name="..."')
        if name in facts.joint_lines:
            self.fail(joint, f"two joints are named {name!r} (lines {facts.joint_lines[name]} "
                             f"and {self.lines[joint]}): rename one")  # fmt: skip
        facts.joint_lines[name] = self.lines[joint]
        if kind not in JOINT_TYPES:
            given = "has no type" if kind is None else f"has type {kind!r}"
            self.fail(joint, f"joint {name!r} {given}; valid types: {', '.join(JOINT_TYPES)}")
        ends = []
        for role in ("parent", "child"):
            element = joint.find(role)
            link = element.get("link") if element is not None else None
            if link is None:
                self.fail(joint, f'joint {name!r} has no <{role} link="..."/>: name the {role} '
                                 "link it connects")  # fmt: skip
            if link not in facts.link_lines:
                close = difflib.get_close_matches(link, list(facts.link_lines), n=1)
                hint = f"did you mean {close[0]!r}?" if close else "add that <link> or fix the name"
                self.fail(joint, f"joint {name!r} has {role} link {link!r}, which is not a "
                                 f"<link>; {hint}")  # fmt: skip
            ends.append(link)
        if ends[0] == ends[1]:
            self.fail(joint, f"joint {name!r} has link {ends[0]!r} as both parent and child: a "
                             "joint connects two links; fix its <parent> or <child>")  # fmt: skip
        facts.joints[name] = (kind, ends[0], ends[1])
        self.origin(joint.find("origin"), f"joint {name!r}")
        axis = joint.find("axis")
        if axis is not None and kind not in ("fixed", "floating"):
            self.axis(axis, name)
        self.details(joint, name)
        mimic = joint.find("mimic")
        if mimic is not None:
            facts.mimic[name] = mimic.get("joint", "")
        self.limit(joint, kind, name)

    def axis(self, axis: ET.Element, name: str) -> None:
        xyz = self.vector(axis, "xyz", f"the axis of joint {name!r}", "0 0 1")
        if xyz is None:
            self.fail(axis, f"joint {name!r} has an <axis> without xyz, which URDF readers take "
                            'as a zero axis: give xyz="x y z", or remove the <axis> for the '
                            "default 1 0 0")  # fmt: skip
        if math.hypot(*xyz) < 1e-12 or max(abs(x) for x in xyz) > MAX_LENGTH:
            self.fail(axis, f"joint {name!r} has axis {axis.get('xyz')!r}: it must be 3 numbers, "
                            'not all 0 nor huge (e.g. xyz="0 0 1" to move about or along '
                            "z)")  # fmt: skip

    def details(self, joint: ET.Element, name: str) -> None:
        """Numbers in the ``<dynamics>``, ``<safety_controller>``, ``<calibration>``, ``<mimic>``.

        Also what urdfdom requires there: damping or friction, k_velocity, the followed joint.
        """
        required = {
            "dynamics": (("damping", "friction"), "damping or friction (or remove the element)"),
            "safety_controller": (("k_velocity",), "k_velocity (or remove the element)"),
            "mimic": (("joint",), 'joint="..." naming the joint it follows'),
        }
        for tag, keys in DETAILS.items():
            element = joint.find(tag)
            if element is None:
                continue
            for key in keys:
                number = self.number(element, key, f"{key} in the <{tag}> of joint {name!r}")
                if tag == "dynamics" and number is not None and number < 0:
                    self.fail(element, f"joint {name!r} has a negative {key} ({number:g}) in its "
                                       "<dynamics>: it must be >= 0")  # fmt: skip
            needed, need = required.get(tag, ((), ""))
            if needed and not any(element.get(key) for key in needed):
                self.fail(element, f"the <{tag}> of joint {name!r} needs {need}")

    def limit(self, joint: ET.Element, kind: str, name: str) -> None:
        """Check a joint's ``<limit>`` and complete it (continuous: unlimited; effort, velocity)."""
        limit = joint.find("limit")
        if limit is None and kind in ("revolute", "prismatic"):
            unit, other = (
                ("rad", ' or make it type="continuous"') if kind == "revolute" else ("m", "")
            )
            self.fail(joint, f"joint {name!r} is {kind} but has no <limit>, which URDF requires: "
                             f'add <limit lower="..." upper="..." [{unit}] effort="..." '
                             f'velocity="..."/>{other}')  # fmt: skip
        values: dict[str, float | None] = {}
        if limit is not None:
            for key in ("lower", "upper", "effort", "velocity"):
                values[key] = self.number(limit, key, f"the {key} limit of joint {name!r}")
            for key in ("effort", "velocity"):
                if (value := values[key]) is not None and value < 0:
                    self.fail(limit, f"joint {name!r} has a negative {key} limit ({value:g}): it "
                                     "must be >= 0 (0, or leaving it out, means not given); fix "
                                     "its <limit>")  # fmt: skip
            lower, upper = values["lower"] or 0.0, values["upper"] or 0.0
            if kind in ("revolute", "prismatic") and lower > upper:
                self.fail(limit, f"joint {name!r} has lower limit {lower:g} above its upper "
                                 f"limit {upper:g}: swap them")  # fmt: skip
        if kind == "continuous":
            joint.set("type", "revolute")
            limit = ET.SubElement(joint, "limit") if limit is None else limit
            limit.set("lower", f"{-UNLIMITED:g}")
            limit.set("upper", f"{UNLIMITED:g}")
            self.facts.converted.append(name)
        if kind in MOVING and not (values.get("effort") or 0.0) > 0:
            self.facts.no_effort.append(name)
        for key in ("effort", "velocity"):  # urdfdom refuses a limit without them
            if limit is not None and limit.get(key) is None:
                limit.set(key, "0")

    def tree(self) -> None:
        """One parent per link, no cycle, one root link, mimics of joints that exist."""
        facts = self.facts
        for name, followed in facts.mimic.items():
            if followed == name or followed not in facts.joints:
                close = difflib.get_close_matches(followed, [j for j in facts.joints if j != name])
                hint = f"did you mean {close[0]!r}? " if close else ""
                what = "itself" if followed == name else f"{followed!r}, which is not a joint"
                raise URDFError(self.path, f"joint {name!r} mimics {what}; {hint}name the joint it "
                                'follows in its <mimic joint="...">, or remove the <mimic>',
                                facts.joint_lines.get(name))  # fmt: skip
        for name, (_, _parent, child) in facts.joints.items():
            if child in facts.parent:
                raise URDFError(
                    self.path,
                    f"link {child!r} is the child of joints {facts.parent[child]!r} and {name!r}: "
                    "a kinematic loop, which URDF (a tree) cannot describe; keep one of the joints",
                    facts.joint_lines.get(name),
                )
            facts.parent[child] = name
        done: set[str] = set()  # links known to lead to a root
        for link in facts.link_lines:
            path_up, current = [link], link
            while current in facts.parent and current not in done:
                current = facts.joints[facts.parent[current]][1]
                if current in path_up:
                    loop = ", ".join(
                        repr(facts.parent[x]) for x in path_up[path_up.index(current) :]
                    )
                    raise URDFError(
                        self.path,
                        f"the joints above link {current!r} form a cycle: a kinematic loop, which "
                        f"URDF (a tree) cannot describe; remove one of the joints {loop}",
                        facts.link_lines.get(current),
                    )
                path_up.append(current)
            done.update(path_up)
        roots = [link for link in facts.link_lines if link not in facts.parent]
        if len(roots) > 1:
            more = f" and {len(roots) - 4} more" if len(roots) > 4 else ""
            others = ", ".join(repr(r) for r in roots[1:4]) + more
            raise URDFError(
                self.path,
                f"several links have no parent joint ({roots[0]!r}, then {others}), but a URDF "
                f"has one root link: connect {roots[1]!r} with a <joint> (fixed, if it does not "
                "move) or remove it",
                facts.link_lines.get(roots[1]),
            )
