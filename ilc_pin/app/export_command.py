"""``ilc-pin export SCENARIO --c DIR``: the scenario's controller as self-contained C99.

The scenario options are those of ``run`` (``--urdf``, ``--robot``, ``--set``...);
see :func:`ilc_pin.control.c_export.export_c` and docs/c_export.md.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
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
    from ..experiment.folders import check_not_in_records
    from ..experiment.setup import build

    folder = Path(args.c)
    check_not_in_records(folder)  # not among a run's or a sweep's records
    with _held(folder):  # before the build: a second export at once is refused at once
        setup = build(scenario_from_args(args))
        # the C runs on a robot: gains its rate cannot carry are refused before a file is written
        check_sampled_stability(setup.controller(), setup.true_arm, setup.q0)
        for path in export_c(setup, folder):
            print(path)
    return 0


@contextlib.contextmanager
def _held(folder: Path) -> Iterator[None]:
    """``folder`` locked for one export (a second at once is refused); created if new.

    A folder created here that is still empty at the end (the export was
    refused) is removed.
    """
    from ..errors import ResultsError, StorageError
    from ..experiment.folders import LOCK, FolderLock

    if folder.exists() and not folder.is_dir():
        raise StorageError(f"cannot export into {folder}: it is a file, not a folder")
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        lock = FolderLock(folder / LOCK)
        taken = lock.acquire()
    except OSError as e:
        raise StorageError(f"cannot write into {folder}: {e.strerror or e}") from None
    if not taken:
        raise ResultsError(
            f"{folder} is being written by another ilc-pin export; wait for it to finish, or "
            "give another folder"
        )
    try:
        yield
    finally:
        lock.release()
        with contextlib.suppress(OSError):
            if created and not any(folder.iterdir()):
                folder.rmdir()
