"""A run's figures and ``viewer.html``, drawn by processes that get ready while the trials run.

Written after the trials in the run's own process, the outputs cost about
twice the learning (``bench/bench_speed.py`` measures where: importing
matplotlib and meshcat, a figure's first draw, which loads fonts, and the
figures' layout and drawing, most of it). :func:`drawn_beside` forks, when
the run starts, two processes that import what their share needs and draw a
warm-up figure on the core beside the trials. The figures of the first and
the best trial (:data:`AHEAD`) are drawn as the trials come
(:meth:`Outputs.watching`), on the colour scale of the run's budget, and kept
if the finished run's inputs to them are the same
(:func:`~ilc_pin.app.figures.figure_inputs`): the best trial usually stays
the best over the last trials. When the run ends, each worker gets the run's
history and writes the rest of its share of :data:`~ilc_pin.app.outputs.JOBS`,
split by their measured cost (:data:`COST`), while the run's process waits.

Nothing changes in what is written: the same functions draw the same
pictures (:func:`~ilc_pin.app.figures.write_figures`,
:func:`~ilc_pin.app.viewer.write_html`). A share a worker could not write
(it died, or raised) is written in the run's process by
:func:`~ilc_pin.app.outputs.write_jobs`, so a worker's failure costs time,
never a file. On one core, or where ``fork`` is not available, everything
is written in the run's process as before.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import signal
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from ..errors import IlcPinError
from ..experiment.run import RunResult
from ..experiment.setup import Setup
from ..learning.outcome import LearningHistory, TrialOutcome
from .outputs import JOBS, VIEWER, jobs_for, write_jobs

COST = {
    "estimates.png": 0.7,
    "force.png": 0.35,
    "impedance_error.png": 0.3,
    "learning.png": 0.25,
    "trajectories.png": 0.22,
    VIEWER: 0.2,
    "axes.png": 0.15,
}
"""Seconds each of :data:`~ilc_pin.app.outputs.JOBS` takes on a warm process (paper-s1-ks100,
20 trials, ``bench/bench_outputs.py``): only their ratios matter."""
WORKERS = 2
"""Processes that share the outputs (the run's own process waits)."""
AHEAD = ("axes.png", "impedance_error.png", "estimates.png")
"""The figures of a few trials (the first, the best), drawn ahead while the trials run."""


def shares(jobs: Sequence[str], workers: int) -> list[list[str]]:
    """``jobs`` split into ``workers`` lists of about equal cost when the run ends (longest first).

    A figure of :data:`AHEAD` counts a tenth of its :data:`COST`: it is
    usually drawn before the run ends.
    """
    split: list[list[str]] = [[] for _ in range(workers)]
    loads = [0.0] * workers
    for job in sorted(jobs, key=lambda j: -final_cost(j)):
        k = loads.index(min(loads))
        split[k].append(job)
        loads[k] += final_cost(job)
    return [s for s in split if s]


def final_cost(job: str) -> float:
    """What ``job`` is expected to cost when the run ends [s]."""
    return COST[job] * (0.1 if job in AHEAD else 1.0)


@dataclass
class _Worker:
    """One forked process, the outputs it writes and its end of the pipe."""

    jobs: list[str]
    process: Any
    connection: Connection


@dataclass
class Outputs:
    """The outputs of one run, and the workers that will write them (none: written here)."""

    jobs: list[str]
    workers: list[_Worker] = field(default_factory=list)

    def watching(
        self, on_trial: Callable[[int, TrialOutcome], None]
    ) -> Callable[[int, TrialOutcome], None]:
        """``on_trial`` that first hands each finished trial to the workers that draw ahead."""
        ahead = [w for w in self.workers if set(w.jobs) & set(AHEAD)]
        if not ahead:
            return on_trial

        def fed(index: int, outcome: TrialOutcome) -> None:
            for worker in ahead:
                with contextlib.suppress(OSError, ValueError):  # a dead worker: written here
                    worker.connection.send(("trial", index, outcome))
            on_trial(index, outcome)

        return fed

    def write(self, result: RunResult) -> list[Path]:
        """Write the finished run's outputs; returns their paths, in the order written.

        Each worker writes its share; what a worker did not write is written here.
        """
        for worker in self.workers:
            with contextlib.suppress(OSError, ValueError):
                worker.connection.send(("write", result.folder, result.history))
        written: list[Path] = []
        left: list[str] = []
        for worker in self.workers:
            answer = _receive(worker.connection)
            if answer is None or answer[0] == "error":
                left += worker.jobs
                if answer is not None:
                    warnings.warn(
                        f"an output process failed ({answer[1]}); written here", stacklevel=2
                    )
            elif answer[0] == "skipped":
                warnings.warn(answer[1], stacklevel=2)
                written += answer[2]
            else:
                written += answer[1]
        if not self.workers:
            left = self.jobs
        written += write_jobs(result, [j for j in self.jobs if j in left])
        return sorted(written, key=lambda path: JOBS.index(path.name))

    def close(self) -> None:
        """Stop the workers (they are done, or the run ended without outputs)."""
        for worker in self.workers:
            worker.connection.close()
        for worker in self.workers:
            worker.process.join(timeout=1.0)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join()


def _receive(connection: Connection) -> tuple | None:
    """The worker's answer, or None if it died."""
    try:
        return connection.recv()
    except (EOFError, OSError):
        return None


@contextlib.contextmanager
def drawn_beside(setup: Setup, plots: bool = True, viewer: bool = True) -> Iterator[Outputs]:
    """Workers for a run's outputs, started now; ``.write(result)`` when the run ends.

    Args:
        setup: The run's built scenario (the workers inherit it).
        plots: Write the figures.
        viewer: Write ``viewer.html``.
    """
    jobs = jobs_for(plots, viewer)
    outputs = Outputs(jobs)
    budget = setup.scenario.learning.trials
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if jobs and (cores or 1) > 1 and "fork" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("fork")
        for share in shares(jobs, WORKERS):
            mine, theirs = context.Pipe()
            process = context.Process(
                target=_serve, args=(theirs, setup, share, budget), daemon=True
            )
            process.start()
            theirs.close()
            outputs.workers.append(_Worker(share, process, mine))
    try:
        yield outputs
    finally:
        outputs.close()


def _serve(connection: Connection, setup: Setup, jobs: list[str], budget: int) -> None:
    """A worker: get ready for ``jobs``, draw ahead while trials come, then write them, answer.

    Messages are read by a thread as they come, so that the run's process
    never waits for a worker that is drawing.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the run's; it stops us
    inbox: queue.Queue = queue.Queue()
    threading.Thread(target=_read, args=(connection, inbox), daemon=True).start()
    missing = _warm_up(jobs)
    outcomes: dict[int, TrialOutcome] = {}
    drawn: dict[str, tuple[tuple, bytes]] = {}
    while True:
        message = inbox.get()
        if message is None:  # the run ended without outputs
            return
        if message[0] == "write":
            break
        outcomes[message[1]] = message[2]
        if inbox.empty() and not missing:
            _draw_ahead(setup, outcomes, budget, [j for j in jobs if j in AHEAD], drawn, inbox)
    _, folder, history = message
    try:
        result = RunResult(folder, history, {}, setup)
        with warnings.catch_warnings(record=True) as heard:
            warnings.simplefilter("always")
            kept = _keep_drawn(result, jobs, drawn)
            written = kept + write_jobs(result, [j for j in jobs if folder / j not in kept])
        if missing or heard:
            note = "; ".join(str(w.message) for w in heard) or missing
            connection.send(("skipped", note, written))
        else:
            connection.send(("ok", written))
    except Exception as e:  # noqa: BLE001 - the run's process writes the share instead
        connection.send(("error", f"{type(e).__name__}: {e}"))


def _read(connection: Connection, inbox: queue.Queue) -> None:
    """Every message of the run's process into ``inbox``; None when it is gone."""
    while True:
        try:
            inbox.put(connection.recv())
        except (EOFError, OSError):
            inbox.put(None)
            return


def _draw_ahead(
    setup: Setup,
    outcomes: dict[int, TrialOutcome],
    budget: int,
    jobs: list[str],
    drawn: dict[str, tuple[tuple, bytes]],
    inbox: queue.Queue,
) -> None:
    """Draw the figures of :data:`AHEAD` of the trials so far, as the run's last would show them.

    The colour scale is the run's trial budget; a figure whose inputs
    (:func:`~ilc_pin.app.figures.figure_inputs`) are those of the finished run is
    not drawn again. Stops at the next message.
    """
    from .figures import figure_inputs, figure_makers
    from .figures_common import Trials, png_bytes

    count = 0
    while count in outcomes:
        count += 1
    history = LearningHistory([outcomes[k] for k in range(count)])
    trials = Trials.from_history(history)
    trials.count = max(budget, trials.count)
    makers = figure_makers(setup, history, trials)
    for name in jobs:
        inputs = figure_inputs(name, trials)
        if not inbox.empty():
            return
        if name in makers and inputs is not None and drawn.get(name, ((),))[0] != inputs:
            drawn[name] = (inputs, png_bytes(makers[name]()))


def _keep_drawn(
    result: RunResult, jobs: list[str], drawn: dict[str, tuple[tuple, bytes]]
) -> list[Path]:
    """Write the figures drawn ahead whose inputs are the finished run's; their paths."""
    from .figures import figure_inputs, figure_makers
    from .figures_common import Trials

    trials = Trials.from_history(result.history)
    makers = figure_makers(result.setup, result.history, trials)
    kept = []
    for name in jobs:
        if name in drawn and name in makers and drawn[name][0] == figure_inputs(name, trials):
            path = result.folder / name
            path.write_bytes(drawn[name][1])
            kept.append(path)
    return kept


def _warm_up(jobs: Sequence[str]) -> str:
    """Import what ``jobs`` need and draw a small figure (fonts, mathtext); why not, or ``""``."""
    try:
        if any(j != VIEWER for j in jobs):
            from .figures_common import new_figure

            fig = new_figure(2.0, 1.5)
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
