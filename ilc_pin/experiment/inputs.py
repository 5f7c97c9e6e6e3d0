"""The files a run stands on, each with the SHA-256 of its content, and their check on resume.

A run's ``summary.json`` holds its configuration, but the arm it names lives
in files: the URDF (a path, or the file a robot name resolves to in
ilc-pin's or ``example-robot-data``'s data) and the meshes it draws with,
and an environment type the user registered lives in a file of theirs.
:func:`input_hashes` records each with its SHA-256, and the scenario's
content (its table, as the run uses it, environment included) beside them; :func:`check_inputs`
refuses to resume a run when any of them changed or is gone, naming it: a
resumed run's later trials would otherwise be of another arm than its first.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import re
from pathlib import Path
from typing import Any

from ..atomic import file_hash
from ..environments import environment_type
from ..errors import IlcPinError, ResultsError
from ..model.loading import find_robot
from .limits import MAX_MESH_BYTES
from .scenario import Scenario

SCENARIO = "scenario"
"""The key of the scenario's own content among a run's inputs."""

PACKAGE = Path(__file__).resolve().parent.parent
"""ilc-pin's own package: its environment types are not inputs of a run (its version is)."""

_MESH = re.compile(r"""<mesh\b[^>]*?\bfilename\s*=\s*["']([^"']+)["']""")


def without_budget(data: dict[str, Any]) -> dict[str, Any]:
    """A scenario table without ``[learning] trials``: what a resumed run must keep."""
    learning = data.get("learning")
    if not isinstance(learning, dict) or "trials" not in learning:
        return data
    return {**data, "learning": {k: v for k, v in learning.items() if k != "trials"}}


def config_hash(data: dict[str, Any]) -> str:
    """SHA-256 of a scenario table as canonical JSON, but for its trial budget."""
    text = json.dumps(without_budget(data), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def arm_files(scenario: Scenario) -> tuple[Path | None, list[Path]]:
    """The URDF a scenario's arm is loaded from, and the folders its mesh URIs resolve in."""
    a = scenario.arm
    dirs = [Path(p) for p in a.package_dirs]
    if a.urdf is not None:
        urdf = Path(a.urdf).absolute()
        return urdf, dirs or [urdf.parent]
    if a.robot is None:
        return None, dirs
    urdf, found = find_robot(a.robot)
    return urdf.absolute(), [*dirs, *found] or [urdf.parent]


def mesh_files(urdf: Path, dirs: list[Path]) -> list[Path]:
    """The mesh files a URDF's ``<mesh filename=...>`` elements name and that exist, in order."""
    try:
        text = urdf.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    found: dict[Path, None] = {}
    for name in _MESH.findall(text):
        if name.startswith("package://"):
            rest = name[len("package://") :]
            candidates = [d / rest for d in dirs] + [d / rest.partition("/")[2] for d in dirs]
        elif name.startswith("file://"):
            candidates = [Path(name[len("file://") :])]
        else:
            candidates = [urdf.parent / name, *(d / name for d in dirs)]
        chosen = next((p for p in candidates if p.is_file()), None)
        if chosen is not None:
            found[chosen.absolute()] = None
    return list(found)


def environment_file(scenario: Scenario) -> Path | None:
    """The source file of the scenario's environment type, if it is not ilc-pin's own.

    A type registered by the user (:func:`~ilc_pin.environments.register_environment`)
    is code of theirs that a resumed run would run again.
    """
    try:
        found = inspect.getsourcefile(environment_type(scenario.environment.type))
    except (TypeError, OSError, KeyError, IlcPinError):  # a class defined at the prompt
        return None
    if found is None or Path(found).resolve().is_relative_to(PACKAGE):
        return None
    return Path(found).resolve()


def input_hashes(scenario: Scenario) -> dict[str, str]:
    """The run's inputs: ``{"scenario": hash of its table, path: SHA-256, ...}``.

    The paths are the URDF's, its meshes' and the file of an environment type
    of the user's (:func:`environment_file`).
    """
    hashes = {SCENARIO: config_hash(scenario.data)}
    urdf, dirs = arm_files(scenario)
    files = [] if urdf is None or not urdf.is_file() else [urdf, *mesh_files(urdf, dirs)]
    environment = environment_file(scenario)
    for path in [*files, *([environment] if environment else [])]:
        try:  # a mesh over the viewer's limit, or not a regular file, is never read: not hashed
            hashes[str(path)] = file_hash(path, limit=MAX_MESH_BYTES)
        except OSError:
            continue
    return hashes


def check_inputs(folder: Path, recorded: dict[str, str], scenario: Scenario) -> None:
    """Refuse to resume when an input recorded by the run changed or is gone.

    Raises:
        ResultsError: Naming the first such file, and how to go on.
    """
    fix = "restore it, or rerun the scenario into a new folder"
    for name, expected in recorded.items():
        if name == SCENARIO:
            if config_hash(scenario.data) != expected:
                raise ResultsError(
                    f"{folder}: the scenario is not the one the run started with; {fix}"
                )
            continue
        try:
            found: str | None = file_hash(name, limit=MAX_MESH_BYTES)
        except OSError:
            found = None
        if found != expected:
            what = "is gone" if found is None else "was changed"
            raise ResultsError(
                f"{name} {what} since the run in {folder} started (it no longer matches the "
                f"SHA-256 in its summary.json), so its next trials would be of another arm; {fix}"
            )
