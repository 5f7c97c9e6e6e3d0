"""Command-line options that make or change a scenario: ``--set``, ``--urdf``, ``--q0``, ...

``--set section.key=VALUE`` (repeatable) sets any scenario key; VALUE is
read as TOML (``3``, ``1.5``, ``[0.1, 0.2]``, ``true``, ``"tool0"``), and a
bare word that is not TOML is taken as a string (``--set arm.ee_frame=tool0``).
``--set name=NAME`` and ``--set description=TEXT`` set the scenario's own.
The result is checked like a scenario file (a name must be a plain name, see
:func:`~ilc_pin.experiment.limits.check_name`), once, with every option applied.
``--urdf`` / ``--robot`` with no scenario named make the generic scenario of that arm
(:mod:`ilc_pin.experiment.generic`); with one, they replace its arm.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError

if TYPE_CHECKING:  # the parser is built without the library: `ilc-pin --help` stays quick
    from ..experiment.scenario import Scenario

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def parse_sets(items: Sequence[str] | None) -> dict[str, Any]:
    """``["learning.trials=5", ...]`` as ``{"learning.trials": 5, ...}``.

    ``name=...`` and ``description=...`` (no section) are the scenario's own.

    Raises:
        ConfigError: An item that is not ``section.key=VALUE``, or a VALUE
            nested too deeply.
    """
    from ..experiment.limits import MAX_DEPTH, check_depth
    from ..experiment.schema import show

    values: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        key = key.strip()
        section, dot, leaf = key.partition(".")
        top = key in ("name", "description")
        if not sep or not (top or (dot and section and leaf)):
            raise ConfigError(
                f"--set {show(item)}: write section.key=VALUE, e.g. --set learning.trials=5 "
                "or --set environment.stiffness=200 (or name=NAME)"
            )
        if "\n" in text or "\r" in text:
            raise ConfigError(f"--set {key}: VALUE must be one line, got {show(text)}")
        try:
            values[key] = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            values[key] = text.strip()  # a bare word: a string
        except RecursionError:
            raise ConfigError(
                f"--set {key}: VALUE is nested more than {MAX_DEPTH} levels deep"
            ) from None
        check_depth(values[key], f"--set {key}")
    return values


def arm_options(args: argparse.Namespace) -> dict[str, Any]:
    """The ``[arm]`` keys the shortcut options give (those given only)."""
    options = {
        "arm.ee_frame": getattr(args, "ee_frame", None),
        "arm.task": getattr(args, "task", None),
        "arm.q0": list(args.q0) if getattr(args, "q0", None) else None,
        "arm.lock": list(args.lock) if getattr(args, "lock", None) else None,
        "arm.package_dirs": list(args.package_dir) if getattr(args, "package_dir", None) else None,
    }
    return {k: v for k, v in options.items() if v is not None}


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario ``ilc-pin run`` was asked for, with every option applied.

    The scenario is checked once, with every option applied (so ``--task`` and
    ``--set`` values that only fit together are taken together).
    """
    from ..experiment.files import apply_overrides
    from ..experiment.generic import generic_scenario
    from ..experiment.scenario import Scenario, load_scenario

    arm_source = args.urdf or args.robot
    if args.urdf and args.robot:
        raise ConfigError("give --urdf (a file) or --robot (a name), not both")
    if args.config and args.scenario:
        raise ConfigError(
            f"give a scenario name ({args.scenario}) or --config FILE ({args.config}), not both"
        )
    named = args.config or args.scenario
    overrides: dict[str, Any] = {}
    sets = parse_sets(args.set)
    if arm_source and not named:  # any arm, no scenario file: its generic scenario
        given = {**sets, **arm_options(args)}  # the design sees the arm the run will load
        data = generic_scenario(
            arm_source,
            ee_frame=given.get("arm.ee_frame"),
            task=given.get("arm.task"),
            q0=given.get("arm.q0"),
            lock=given.get("arm.lock", ()),
            package_dirs=given.get("arm.package_dirs", ()),
            gravity=given.get("arm.gravity", (0.0, 0.0, -9.81)),
            effort_limit=given.get("arm.effort_limit"),
        )
    else:
        data = load_scenario(named or "paper-s1-ks100")
        overrides = arm_options(args)
        if arm_source:  # another arm in this scenario: its own frame and start unless given
            table = data.get("arm")
            arm = {k: v for k, v in (table if isinstance(table, dict) else {}).items()}
            arm = {k: v for k, v in arm.items() if k not in ("robot", "urdf")}
            if args.q0 is None:
                arm.pop("q0", None)
            if args.ee_frame is None:
                arm.pop("ee_frame", None)
            arm["urdf" if args.urdf else "robot"] = _absolute(args.urdf) or args.robot
            data = {**data, "arm": arm}
    overrides.update(
        {
            "learning.trials": args.trials,
            "learning.learner": args.learner,
            "learning.plant": args.plant,
            "plant.engine": "realtime" if getattr(args, "realtime", False) else None,
        }
    )
    overrides.update(sets)
    return Scenario.from_dict(apply_overrides(data, overrides))


RESUMED = {
    "scenario": "a scenario name",
    "config": "--config",
    "urdf": "--urdf",
    "robot": "--robot",
    "ee_frame": "--ee-frame",
    "task": "--task",
    "learner": "--learner",
    "plant": "--plant",
    "realtime": "--realtime",
    "set": "--set",
    "q0": "--q0",
    "lock": "--lock",
    "package_dir": "--package-dir",
    "out": "--out",
}
"""The options of ``ilc-pin run`` a resumed run cannot honour: it continues its own scenario."""


def resumed_scenario(args: argparse.Namespace, summary: dict) -> Scenario:
    """The scenario of a run resumed with ``--resume``: the run's own, ``--trials`` applied.

    ``summary`` is the run's, checked (:func:`~ilc_pin.experiment.run.check_resume`).

    Raises:
        ConfigError: An option that would change the scenario or the folder
            (:data:`RESUMED`), named; the run continues the scenario it began.
    """
    from ..experiment.files import apply_overrides
    from ..experiment.scenario import Scenario

    unset: tuple[object, ...] = (None, False, [], ())
    given = [flag for key, flag in RESUMED.items() if getattr(args, key, None) not in unset]
    if given:
        raise ConfigError(
            f"--resume continues the run's own scenario in its own folder, so {given[0]} cannot "
            "be honoured; leave it out (only --trials, to give the run more trials, --workers, "
            "--view, --no-plots and --no-viewer-html go with --resume), or start a new run"
        )
    data, done = summary["config"], len(summary["trials"])
    if args.trials is not None and args.trials < done:
        raise ConfigError(f"--trials {args.trials}: the run already has {done} trials")
    if args.trials is not None:
        data = apply_overrides(data, {"learning.trials": args.trials})
    return Scenario.from_dict(data)


def _absolute(path: str | None) -> str | None:
    return None if path is None else str(Path(path).resolve())


def add_scenario_options(parser: argparse.ArgumentParser, arm: bool = True) -> None:
    """The options that change a scenario: ``--set`` and, with ``arm``, the arm's shortcuts."""
    parser.add_argument(
        "--set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="set any scenario key (VALUE in TOML syntax; repeatable), "
        "e.g. --set environment.stiffness=200 --set controller.rate=500",
    )
    if not arm:
        return
    parser.add_argument("--q0", type=float, nargs="+", metavar="Q", help="start configuration")
    parser.add_argument("--lock", nargs="+", metavar="JOINT", help="joints to lock")
    parser.add_argument(
        "--package-dir",
        action="append",
        metavar="DIR",
        help="a folder package:// mesh URIs resolve against (repeatable)",
    )
