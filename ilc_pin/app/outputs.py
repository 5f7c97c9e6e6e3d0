"""What the app writes beside a run's records: the figures and the viewer page.

The core run (:func:`ilc_pin.experiment.run.run`) writes ``summary.json``
and the trials; the command line, sweeps and ``reproduce`` call
:func:`write_outputs` after it. A missing optional part (matplotlib for the
figures, meshcat for the viewer) is skipped with a warning naming the extra
to install, never a failed run.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from ..errors import IlcPinError
from ..experiment.run import RunResult


def write_outputs(result: RunResult, plots: bool = True, viewer: bool = True) -> list[Path]:
    """Write a finished run's figures and ``viewer.html`` into its folder; returns their paths."""
    written: list[Path] = []
    if plots:
        try:
            from .figures import write_figures
        except IlcPinError as e:
            warnings.warn(f"figures skipped: {e}", stacklevel=2)
        else:
            written += write_figures(result.folder, result.setup, result.history)
    if viewer and result.rollouts:
        try:
            from .viewer import write_html
        except IlcPinError as e:
            warnings.warn(f"viewer.html skipped: {e}", stacklevel=2)
        else:
            written.append(write_html(result.setup, result.rollouts, result.folder / "viewer.html"))
    return written
