"""A run's figures and ``viewer.html``, drawn by a process that gets ready while the trials run.

Written after the trials in the run's own process, the outputs would cost
about as much again as the learning (``bench/bench_speed.py`` measures
where: importing matplotlib and meshcat, a figure's first draw, which loads
fonts, and the figures' drawing, most of it). :func:`drawn_beside` forks, when
the run starts, one process that imports what the outputs need and draws a
warm-up figure on the core beside the trials. When the run ends it gets the
run's history (one copy through a pipe), forks a helper that shares it, and
the two write their halves of :data:`~ilc_pin.app.outputs.JOBS`, split by
their measured cost (:data:`COST`), while the run's process waits. (Figures
drawn ahead while the trials came, and a second warm process, were tried:
on this shared two-core machine both cost the trials more than they saved.)

Nothing changes in what is written: the same functions write the same
files (:func:`~ilc_pin.app.figures.write_figures`,
:func:`~ilc_pin.app.viewer.write_html`). What the process could not write
(it died, or raised) is written in the run's process by
:func:`~ilc_pin.app.outputs.write_jobs`, so its failure costs time, never a
file. On one core, or where ``fork`` is not available, everything is
written in the run's process as before.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from ..errors import IlcPinError
from ..experiment.run import RunResult
from ..experiment.setup import Setup
from .outputs import JOBS, VIEWER, jobs_for, write_jobs

COST = {
    "estimates.png": 0.4,
    "force.png": 0.25,
    "trajectories.png": 0.23,
    "impedance_error.png": 0.18,
    "learning.png": 0.12,
    "axes.png": 0.11,
    VIEWER: 0.1,
}
"""Seconds each of :data:`~ilc_pin.app.outputs.JOBS` takes on a warm process (paper-s1-ks100,
20 trials, ``bench/bench_speed.py``): only their ratios matter."""
WORKERS = 2
"""Processes that share the outputs when the run ends (the run's own process waits)."""


def shares(jobs: Sequence[str], workers: int) -> list[list[str]]:
    """``jobs`` split into ``workers`` lists of about equal :data:`COST` (longest first)."""
    split: list[list[str]] = [[] for _ in range(workers)]
    loads = [0.0] * workers
    for job in sorted(jobs, key=lambda j: -COST[j]):
        k = loads.index(min(loads))
        split[k].append(job)
        loads[k] += COST[job]
    return [s for s in split if s]


@dataclass
class _Worker:
    """The forked process, the outputs it writes (in shares) and its end of the pipe."""

    shares: list[list[str]]
    process: Any
    connection: Connection

    @property
    def jobs(self) -> list[str]:
        return [job for share in self.shares for job in share]


@dataclass
class Outputs:
    """The outputs of one run, and the process that will write them (none: written here)."""

    jobs: list[str]
    workers: list[_Worker] = field(default_factory=list)

    def write(self, result: RunResult) -> list[Path]:
        """Write the finished run's outputs; returns their paths, in the order written.

        What the worker did not write is written here.
        """
        written: list[Path] = []
        left = list(self.jobs) if not self.workers else []
        for worker in self.workers:
            answer = None
            with contextlib.suppress(OSError, ValueError):
                worker.connection.send((result.folder, result.history))
                answer = _receive(worker.connection)
            if answer is None:  # it died: all of it here
                left += worker.jobs
                continue
            done, notes, failed = answer
            written += done
            left += failed
            for note in notes:
                warnings.warn(note, stacklevel=2)
        written += write_jobs(result, [j for j in self.jobs if j in left])
        return sorted(written, key=lambda path: JOBS.index(path.name))

    def close(self) -> None:
        """Stop the worker (it is done, or the run ended without outputs)."""
        for worker in self.workers:
            worker.connection.close()
        for worker in self.workers:
            worker.process.join(timeout=1.0)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join()


def _receive(connection: Connection) -> Any:
    """The answer at the other end, or None if it died."""
    try:
        return connection.recv()
    except (EOFError, OSError):
        return None


@contextlib.contextmanager
def drawn_beside(setup: Setup, plots: bool = True, viewer: bool = True) -> Iterator[Outputs]:
    """A worker for a run's outputs, started now; ``.write(result)`` when the run ends.

    Args:
        setup: The run's built scenario (the worker inherits it).
        plots: Write the figures.
        viewer: Write ``viewer.html``.
    """
    jobs = jobs_for(plots, viewer)
    outputs = Outputs(jobs)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if jobs and (cores or 1) > 1 and "fork" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("fork")
        split = shares(jobs, WORKERS)
        mine, theirs = context.Pipe()
        process = context.Process(target=_serve, args=(theirs, setup, split), daemon=True)
        process.start()
        theirs.close()
        outputs.workers.append(_Worker(split, process, mine))
    try:
        yield outputs
    finally:
        outputs.close()


def _serve(connection: Connection, setup: Setup, split: list[list[str]]) -> None:
    """The worker: get ready, wait for the run's history, write the shares (one forked), answer.

    The answer is ``(paths written, warnings, jobs not written)``.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the run's; it stops us
    missing = _warm_up([job for share in split for job in share])
    try:
        folder, history = connection.recv()
    except (EOFError, OSError):  # the run ended without outputs
        return
    result = RunResult(folder, history, {}, setup)
    helpers = []
    for share in split[1:]:  # each in a child sharing the history
        theirs, mine = multiprocessing.Pipe(duplex=False)
        pid = os.fork()
        if pid == 0:
            connection.close()
            theirs.close()
            mine.send(_write_share(result, share))
            os._exit(0)
        mine.close()
        helpers.append((pid, theirs, share))
    answers = [_write_share(result, split[0])]
    for pid, theirs, share in helpers:
        answer = _receive(theirs)
        os.waitpid(pid, 0)
        answers.append(answer if answer is not None else ([], [], share))
    written = [p for a in answers for p in a[0]]
    notes = [n for a in answers for n in a[1]] or ([missing] if missing else [])
    connection.send((written, list(dict.fromkeys(notes)), [j for a in answers for j in a[2]]))


def _write_share(result: RunResult, share: list[str]) -> tuple[list[Path], list[str], list[str]]:
    """Write ``share``; ``(paths, warnings heard, jobs not written)`` (all of them if it raised)."""
    try:
        with warnings.catch_warnings(record=True) as heard:
            warnings.simplefilter("always")
            written = write_jobs(result, share)
        return written, [str(w.message) for w in heard], []
    except Exception as e:  # noqa: BLE001 - the run's process writes the share instead
        return [], [f"an output process failed ({type(e).__name__}: {e}); written here"], share


def _warm_up(jobs: Sequence[str]) -> str:
    """Import what ``jobs`` need and draw a small figure (fonts, mathtext); why not, or ``""``."""
    try:
        if any(j != VIEWER for j in jobs):
            from .figures_common import new_figure

            fig = new_figure(2.0, 1.5, layout=None)  # the fonts, not constrained layout's passes
            ax = fig.add_subplot()
            ax.plot([0.0, 1.0], [0.0, 1.0], label="x")
            ax.set_xlabel(r"$\|x - x_t\|$ [m]")
            ax.set_title("trial 1 · V = 0.3")
            ax.legend()
            fig.canvas.draw()
        if VIEWER in jobs:
            from . import viewer  # noqa: F401
    except IlcPinError as e:
        return str(e)
    return ""
