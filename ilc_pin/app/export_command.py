"""``ilc-pin export SCENARIO --c DIR``: the scenario's controller as self-contained C99.

The scenario options are those of ``run`` (``--urdf``, ``--robot``, ``--set``...);
see :func:`ilc_pin.control.c_export.export_c` and docs/c_export.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..model.structure import TASK_DIMENSIONS
from .options import add_scenario_options, scenario_from_args


def add_export_parser(sub: argparse._SubParsersAction) -> None:
    """The ``export`` subcommand of ``ilc-pin``."""
    export = sub.add_parser(
        "export",
        help="write the scenario's controller as self-contained C99 (no heap, no Python)",
    )
    export.add_argument(
        "scenario", nargs="?", help="shipped scenario name (default paper-s1-ks100)"
    )
    export.add_argument("--c", required=True, metavar="DIR", help="the folder to write")
    export.add_argument("--config", help="a scenario TOML file instead of a shipped name")
    export.add_argument("--urdf", help="an arm's URDF: alone, its generic scenario")
    export.add_argument("--robot", help="an example-robot-data or shipped robot name")
    export.add_argument("--ee-frame", help="end-effector frame of the arm")
    export.add_argument("--task", choices=list(TASK_DIMENSIONS), help="task space of the arm")
    add_scenario_options(export)
    export.set_defaults(handler=_export, trials=None, learner=None, plant=None)


def _export(args: argparse.Namespace) -> int:
    from ..control.c_export import export_c
    from ..control.stability import check_sampled_stability
    from ..errors import StorageError
    from ..experiment.folders import check_not_in_records, locked_folder
    from ..experiment.setup import build

    folder = Path(args.c)
    check_not_in_records(folder)  # not among a run's or a sweep's records
    if folder.exists() and not folder.is_dir():
        raise StorageError(f"cannot export into {folder}: it is a file, not a folder")

    def busy(holder: str) -> str:
        return f"{folder} is being written by {holder}; wait for it to finish, or give another one"

    with locked_folder(folder, busy, what="export"):  # before the build: a second one is refused
        setup = build(scenario_from_args(args))
        # the C runs on a robot: gains its rate cannot carry are refused before a file is written
        check_sampled_stability(setup.controller(), setup.true_arm, setup.q0)
        for path in export_c(setup, folder):
            print(path)
    return 0
