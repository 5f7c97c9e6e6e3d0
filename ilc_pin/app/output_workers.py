"""A run's figures and ``viewer.html``, drawn by a process that gets ready while the trials run.

Written after the trials in the run's own process, the outputs would cost
about as much again as the learning (``bench/bench_speed.py`` measures
where: importing matplotlib and meshcat, a figure's first draw, which loads
fonts, loading the arm's meshes, and the figures' drawing, most of it).
:func:`drawn_beside` forks, when the run starts, one process that, on the
core beside the trials, imports what the outputs need, draws a warm-up
figure and does the outputs' work that needs no trial
(:func:`~ilc_pin.app.outputs.prepare_jobs`: the arm's meshes, the plant's
base parameters). When the run ends it gets the run's history through a
pipe, without the trials' records, which it reads from the files the run
saved, and forks a helper that shares it; the two take the jobs of
:data:`~ilc_pin.app.outputs.JOBS` from one queue, costliest first
(:data:`COST`), each the next when it is done, while the run's process
waits. (Figures drawn ahead while the trials came, and a second warm
process, were tried: on this shared two-core machine both cost the trials
more than they saved.)

Nothing changes in what is written: the same functions write the same
files (:func:`~ilc_pin.app.figures.write_figures`,
:func:`~ilc_pin.app.viewer.write_html`). What the processes could not write
(one died, or raised) is written in the run's process by
:func:`~ilc_pin.app.outputs.write_jobs`, so a failure costs time, never a
file. On one core, or where ``fork`` is not available, everything is
written in the run's process as before.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import multiprocessing
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from ..errors import IlcPinError
from ..experiment.results import trial_path
from ..experiment.run import RunResult
from ..experiment.setup import Setup
from ..learning.outcome import LearningHistory
from ..sim.rollout import Rollout
from .outputs import JOBS, VIEWER, jobs_for, prepare_jobs, write_jobs

COST = {
    "estimates.png": 0.24,
    "trajectories.png": 0.20,
    VIEWER: 0.18,
    "force.png": 0.16,
    "impedance_error.png": 0.14,
    "axes.png": 0.11,
    "learning.png": 0.10,
}
"""Seconds each of :data:`~ilc_pin.app.outputs.JOBS` takes on a warm process, the mean of
paper-s1-ks100 (20 trials) and panda-wall (8 trials): the processes take the jobs costliest
first, so that the last ones taken are short, and the warm-up prepares them in that order."""
WORKERS = 2
"""Processes that share the outputs when the run ends (the run's own process waits)."""


@dataclass
class _Worker:
    """The forked process, the outputs it writes and its end of the pipe."""

    jobs: list[str]
    process: Any
    connection: Connection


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
                worker.connection.send((result.folder, *_without_rollouts(result.history)))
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
def drawn_beside(
    setup: Setup, plots: bool = True, viewer: bool = True, folder: Path | None = None
) -> Iterator[Outputs]:
    """A worker for a run's outputs, started now; ``.write(result)`` when the run ends.

    Args:
        setup: The run's built scenario (the worker inherits it).
        plots: Write the figures.
        viewer: Write ``viewer.html``.
        folder: The run's folder: the worker reads each trial there as the run
            saves it (none: all of them when the run ends).
    """
    jobs = jobs_for(plots, viewer)
    outputs = Outputs(jobs)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if jobs and (cores or 1) > 1 and "fork" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("fork")
        mine, theirs = context.Pipe()
        process = context.Process(target=_serve, args=(theirs, setup, jobs, folder), daemon=True)
        process.start()
        theirs.close()
        outputs.workers.append(_Worker(jobs, process, mine))
    try:
        yield outputs
    finally:
        outputs.close()


def _serve(connection: Connection, setup: Setup, jobs: list[str], folder: Path | None) -> None:
    """The worker: get ready, wait for the run's history, write the jobs with a forked helper.

    While it waits it reads the trials the run saves in ``folder``, in the
    warm-up's thread of the lowest priority, between the warm-up's steps and
    then every 50 ms (a warm-up still going when the run ended had left them
    all to be read then, 0.04–0.07 s of paper-s1's 20): read
    at the process's own priority, about 4 ms a trial, they took the cores from
    the learner's two prediction threads, which wait for each other.

    The two take the jobs from one queue, the costliest first, each the next
    when it is done; this process takes the first before it forks, since the
    formulas it parsed ahead are its own (a forked process parses again the
    ones it draws, :mod:`~ilc_pin.app.figures_canvas`), and the costliest,
    ``estimates.png``, has the most. The answer is ``(paths written,
    warnings, jobs not written)``;
    a job a helper took and did not answer for (it died) is not written.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the run's; it stops us
    ready: list[str] = []
    read = _Trials(folder)
    ended = threading.Event()

    def going() -> bool:  # between the warm-up's steps: the trials saved since, read
        read.new()
        return not ended.is_set()

    def warm() -> None:
        try:
            ready.append(_warm_up(setup, jobs, going))
        except Exception:  # noqa: BLE001 - the jobs do it again, and report what fails there
            ready.append("")
        while not ended.wait(0.05):
            read.new()

    warming = threading.Thread(target=warm, daemon=True)
    warming.start()
    try:
        folder, history, saved = connection.recv()
    except (EOFError, OSError):  # the run ended without outputs
        return
    ended.set()
    if not _ready(warming):  # other processes hold the cores: the run's process writes them
        connection.send(([], [], jobs))
        return
    missing = ready[0] if ready else ""
    try:
        history = _with_rollouts(history, saved, _Trials(folder, read.rollouts))
    except (IlcPinError, OSError) as e:  # the run's process writes them all
        connection.send(([], [f"the output process could not read the trials ({e})"], jobs))
        return
    result = RunResult(folder, history, {}, setup)
    queue = _Queue(sorted(jobs, key=lambda job: -COST[job]))
    first = queue.take()  # the costliest, ours: it has the most formulas, parsed here ahead
    helpers = []
    for _ in range(WORKERS - 1):  # each in a child sharing the history
        theirs, mine = multiprocessing.Pipe(duplex=False)
        pid = os.fork()
        if pid == 0:
            connection.close()
            theirs.close()
            mine.send(_write_taken(result, queue))
            os._exit(0)
        mine.close()
        helpers.append((pid, theirs))
    answers = [_write_taken(result, queue, first)]
    answers += [_receive(theirs) for _, theirs in helpers]
    answered = [a for a in answers if a is not None]
    done = {job for a in answered for job in a[3]}
    written = [p for a in answered for p in a[0]]
    notes = [n for a in answered for n in a[1]] or ([missing] if missing else [])
    failed = [j for a in answered for j in a[2]] + [j for j in jobs if j not in done]
    connection.send((written, list(dict.fromkeys(notes)), failed))
    for pid, _ in helpers:  # after the answer: a helper's exit takes the kernel 10 ms
        os.waitpid(pid, 0)


def _without_rollouts(history: LearningHistory) -> tuple[LearningHistory, list[int]]:
    """``history`` without its trials' rollouts, and the indices of those that had one.

    The run saved each as ``trials/NNN.npz`` before it reported the trial:
    the output process reads them there (2 ms a trial) instead of a copy of
    them all through the pipe (22 MB, 0.09 s for paper-s1's 20 trials).
    """
    saved = [k for k, o in enumerate(history.outcomes) if o.rollout is not None]
    outcomes = [dataclasses.replace(o, rollout=None) for o in history.outcomes]
    return dataclasses.replace(history, outcomes=outcomes), saved


@dataclass
class _Trials:
    """The trials of a run's folder, read as they are saved (``trials/NNN.npz``).

    Each is kept with its file's identity when it was read (inode, size,
    time): a file replaced since (a folder that held another run's trials,
    resumed) is read again.
    """

    folder: Path | None
    rollouts: dict[int, tuple[tuple[int, int, int], Rollout]] = field(default_factory=dict)

    def new(self) -> None:
        """Read the trials saved since the last call (what cannot be read waits for the end)."""
        if self.folder is None:
            return
        k = len(self.rollouts)
        while True:
            path = trial_path(self.folder, k + 1)
            try:
                identity = _identity(path)
                self.rollouts[k] = (identity, Rollout.load(path))
            except (IlcPinError, OSError):
                return
            k += 1

    def rollout(self, k: int) -> Rollout:
        """Trial ``k`` (from 0), as read before if its file is the one read then."""
        path = trial_path(self.folder or Path(), k + 1)
        identity = _identity(path)
        if k in self.rollouts and self.rollouts[k][0] == identity:
            return self.rollouts[k][1]
        return Rollout.load(path)


def _identity(path: Path) -> tuple[int, int, int]:
    """What tells a file from the one that replaced it: inode, size and time [ns]."""
    status = path.stat()
    return status.st_ino, status.st_size, status.st_mtime_ns


def _with_rollouts(history: LearningHistory, saved: list[int], trials: _Trials) -> LearningHistory:
    """``history`` with the rollouts of trials ``saved`` read back from their files."""
    outcomes = list(history.outcomes)
    for k in saved:
        outcomes[k] = dataclasses.replace(outcomes[k], rollout=trials.rollout(k))
    return dataclasses.replace(history, outcomes=outcomes)


class _Queue:
    """Jobs that processes forked from this one take in turn, each job once."""

    def __init__(self, jobs: list[str]):
        self.jobs = jobs
        self._next = multiprocessing.RawValue("i", 0)  # shared memory: forks see one counter
        self._lock = multiprocessing.Lock()

    def take(self) -> str | None:
        """The next job no process has taken, or None."""
        with self._lock:
            k = self._next.value
            self._next.value = k + 1
        return self.jobs[k] if k < len(self.jobs) else None


def _write_taken(
    result: RunResult, queue: _Queue, first: str | None = None
) -> tuple[list[Path], list[str], list[str], list[str]]:
    """Write ``first``, then jobs from ``queue`` until none is left.

    Returns ``(paths, warnings, not written, taken)``.
    """
    paths: list[Path] = []
    notes: list[str] = []
    failed: list[str] = []
    taken: list[str] = []
    job = first if first is not None else queue.take()
    while job is not None:
        written, heard, lost = _write_share(result, [job])
        paths += written
        notes += heard
        failed += lost
        taken.append(job)
        job = queue.take()
    return paths, notes, failed, taken


def _write_share(result: RunResult, share: list[str]) -> tuple[list[Path], list[str], list[str]]:
    """Write ``share``; ``(paths, warnings heard, jobs not written)`` (all of them if it raised)."""
    try:
        with warnings.catch_warnings(record=True) as heard:
            warnings.simplefilter("always")
            written = write_jobs(result, share)
        return written, [str(w.message) for w in heard], []
    except Exception as e:  # noqa: BLE001 - the run's process writes the share instead
        return [], [f"an output process failed ({type(e).__name__}: {e}); written here"], share


STALLED = 0.1
"""Seconds over which a warm-up still going when the run ends must get half a core; three
such in a row, and it is given up (a disk read it waits on is not taken for other load)."""


def _ready(warming: threading.Thread) -> bool:
    """Whether the warm-up is done, waited for while it gets the cores.

    It runs at the lowest priority (:func:`_warm_up`), which a thread cannot
    leave: with the trials over it has the cores, unless other processes
    hold them, and then it would take minutes. It is given up when it got
    less than half a core over three :data:`STALLED` periods in a row.
    """
    try:
        clock = time.pthread_getcpuclockid(warming.ident or 0)
    except (AttributeError, OSError):  # no thread clocks here: wait as before
        warming.join()
        return True
    starved = 0
    while warming.is_alive():
        try:
            start = time.clock_gettime(clock)
            warming.join(STALLED)
            got = time.clock_gettime(clock) - start
        except OSError:  # the thread ended in between
            got = STALLED
        starved = starved + 1 if got < STALLED / 2 else 0
        if warming.is_alive() and starved == 3:
            return False
    return True


def _warm_up(setup: Setup, jobs: Sequence[str], wanted: Callable[[], bool]) -> str:
    """Import what ``jobs`` need, draw a small figure, prepare the jobs; why not, or ``""``.

    The figure loads the fonts and mathtext; preparing does the jobs' work that
    needs no trial (:func:`~ilc_pin.app.outputs.prepare_jobs`), the costliest
    first, until ``wanted()`` turns false: the run has ended, and the figures
    do the rest as they are drawn, in two processes, instead of this thread
    alone before the helper is forked.

    It runs in a thread of the lowest priority (``SCHED_IDLE``, and nice 19
    where that is refused; Linux), while the run's trials and the learner's
    two prediction threads take 1.5 of the two cores: it has the time they
    leave. At nice 19 alone it took 0.3 s of them (their run-queue wait
    went from 0.35 s to 1.1 s of a 2.3 s run): a prediction thread that woke
    waited for the warm-up's slice, and the other one for it. The process's
    main thread, which draws when the run ends, keeps its priority.

    What this process holds then is left out of the garbage collector's passes
    (``gc.freeze``): the figures' many small objects would have it walk the
    imported packages again and again, 5 % of their time.
    """
    if sys.platform.startswith("linux"):  # a thread's own policy and nice value, on Linux only
        me = threading.get_native_id()
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, me, 19)
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(me, os.SCHED_IDLE, os.sched_param(0))
    try:
        if any(j != VIEWER for j in jobs):
            from .figures_canvas import new_figure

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
    prepare_jobs(setup, sorted(jobs, key=lambda job: -COST[job]), wanted)
    gc.freeze()
    return ""
