"""What the app writes beside a run's records: the figures and the viewer page.

The core run (:func:`ilc_pin.experiment.run.run`) writes ``summary.json``
and the trials; the command line, sweeps and ``reproduce`` call
:func:`write_outputs` after it (``ilc-pin run`` has them drawn by processes
made ready while its trials run, :mod:`ilc_pin.app.output_workers`). A
missing optional part (matplotlib for the figures, meshcat for the viewer)
is skipped with a warning naming the extra to install, never a failed run.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from ..errors import IlcPinError
from ..experiment.run import RunResult
from ..experiment.setup import Setup

VIEWER = "viewer.html"
JOBS = ("trajectories.png", "axes.png", "force.png", "impedance_error.png",
        "estimates.png", "learning.png", VIEWER)  # fmt: skip
"""Everything a run may write beside its records, in the order written: the figures of
:data:`ilc_pin.app.figures.FIGURES`, then the viewer page."""


def jobs_for(plots: bool, viewer: bool) -> list[str]:
    """The :data:`JOBS` asked for: the figures with ``plots``, the page with ``viewer``."""
    return [job for job in JOBS if (viewer if job == VIEWER else plots)]


def write_outputs(result: RunResult, plots: bool = True, viewer: bool = True) -> list[Path]:
    """Write a finished run's figures and ``viewer.html`` into its folder; returns their paths."""
    return write_jobs(result, jobs_for(plots, viewer))


def prepare_jobs(
    setup: Setup, jobs: Sequence[str], wanted: Callable[[], bool] = lambda: True
) -> None:
    """Do the part of ``jobs`` that needs no trial, so that writing them later costs less.

    The figures' axes and formulas, and the plant's base parameters for
    ``estimates.png`` (:func:`~.figures.prepare`, in the order of ``jobs``),
    then the arm's meshes for the viewer page: each is kept for the setup
    (and the warnings it heard are given again when it is used). Nothing
    here is needed: what fails is
    done again, and fails in its place, when the job is written; what is
    left when ``wanted()`` turns false (the run has ended) is done then too.
    """
    try:
        figures = [job for job in jobs if job != VIEWER]
        if figures:
            from .figures import prepare

            prepare(setup, figures, wanted)
        if VIEWER in jobs and wanted():
            from .arm_geometry import ArmGeometry

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # heard, and kept, for when the page is written
                ArmGeometry.of(setup.arm)
    except Exception:  # noqa: BLE001, S110 - the job itself raises it where it is reported
        pass


def write_jobs(result: RunResult, jobs: Sequence[str]) -> list[Path]:
    """Write those of :data:`JOBS` a finished run has into its folder; returns their paths.

    A figure a run has no data for (``estimates.png`` of an ideal plant) is not written.
    """
    written: list[Path] = []
    figures = [job for job in jobs if job != VIEWER]
    if figures:
        try:
            from .figures import write_figures
        except IlcPinError as e:
            warnings.warn(f"figures skipped: {e}", stacklevel=3)
        else:
            written += write_figures(result.folder, result.setup, result.history, only=figures)
    if VIEWER in jobs and result.rollouts:
        try:
            from .viewer import write_html
        except IlcPinError as e:
            warnings.warn(f"viewer.html skipped: {e}", stacklevel=3)
        else:
            written.append(write_html(result.setup, result.rollouts, result.folder / VIEWER))
    return written
