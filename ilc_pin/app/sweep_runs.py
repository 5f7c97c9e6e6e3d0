"""Running a sweep: its points on a process pool or a Dask cluster, one results folder each.

Results folder::

    sweep.json          the sweep's definition (a rerun checks it is the same sweep)
    sweep.csv           one row per finished run: swept values, best V and parts, ...
    sweep.png           best V and RMS distance from the task versus each swept key
    runs/NNN-.../       each run's folder, as ``ilc-pin run`` writes it

Runs go to a process pool on this machine (``backend="local"``) or to a Dask
cluster (``backend="dask"``): an existing scheduler, or a ``LocalCluster``
started for the sweep. A finished run is never redone; an interrupted one
resumes from its last finished trial; a failed one is recorded with its error
(and ``error.txt`` in its folder) and does not stop the sweep.

Points are made one at a time as the sweep runs, and only a few more than
there are workers are handed out at once, so a sweep of many points starts
its first run at once. A worker process that dies (killed, or out of memory)
fails the run it was running, recorded as "worker process died (killed or out
of memory)"; the runs that were in flight beside it go to a new pool. If pools
die three times in a row the sweep stops with a
:class:`~ilc_pin.errors.WorkerError`: the finished runs are kept, and
rerunning the sweep does the rest (see :mod:`ilc_pin.app.workers`). A Dask
scheduler given by address is checked before anything is written, with a
connect timeout of 5 s.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import json
import multiprocessing
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from ..atomic import atomic_path, write_json, write_text
from ..errors import ConfigError, IlcPinError, ResultsError, WorkerError
from ..experiment.folders import FolderLock, check_inside, check_not_in_records, holder_of
from ..experiment.limits import MAX_SUMMARY_BYTES, one_line
from ..experiment.results import LOCK, read_summary, trial_path, verify_folder
from ..experiment.results import METRICS as TRIAL_METRICS
from ..experiment.run import run
from ..experiment.scenario import Scenario
from ..experiment.schema import show
from ..sim.rollout import Rollout
from .outputs import write_outputs
from .sweep import Sweep, SweepPoint
from .workers import WORKER_DIED as WORKER_DIED  # the error of a run whose worker died
from .workers import check_scheduler, check_workers, run_dask, run_local

Key = TypeVar("Key")
METRICS = (
    "success",
    "V",
    "tracking",
    "force",
    "rms_distance",
    *TRIAL_METRICS,
    "trials_used",
)
"""Result columns of ``sweep.csv`` after the swept values (then ``error`` and ``folder``)."""


@dataclass
class SweepResult:
    """What :func:`run_sweep` returns."""

    folder: Path
    rows: list[dict[str, Any]]
    skipped: int

    @property
    def failed(self) -> list[dict[str, Any]]:
        """Rows of the runs that failed."""
        return [r for r in self.rows if not r["success"]]


def run_sweep(
    sweep: Sweep,
    folder: str | Path,
    backend: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
    plots: bool = True,
    viewer: bool = True,
    on_run: Callable[[dict[str, Any]], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Run every point of ``sweep`` not yet finished in ``folder``; write ``sweep.csv``.

    Args:
        sweep: The sweep.
        folder: Results folder (created; an existing one must hold the same sweep).
        backend: ``"local"`` (a process pool) or ``"dask"``.
        workers: Processes (local) or Dask workers of a started ``LocalCluster``,
            at most 256; default: the number of cores. 1 with
            ``local`` runs in this process.
        scheduler: Address of a running Dask scheduler (``dask`` only); without
            one a ``LocalCluster`` is started. Its workers must import ilc-pin
            and see ``folder`` (a shared file system): they write the runs.
        plots: Write each run's PNG figures and the sweep's ``sweep.png``.
        viewer: Write each run's ``viewer.html``.
        on_run: Called with each run's row as it finishes (e.g. a progress bar).
        on_start: Called once with (runs already finished, runs in the sweep).
    """
    if backend not in ("local", "dask"):
        raise ConfigError(f"unknown backend {show(backend)}; use 'local' or 'dask'")
    if scheduler is not None and backend != "dask":
        raise ConfigError("--scheduler needs --backend dask")
    check_workers(workers)
    if scheduler is not None:
        check_scheduler(scheduler)  # before anything is written
    folder = Path(folder)
    lock = _claim(folder, sweep)
    try:
        options = (backend, workers, scheduler, plots, viewer, on_run, on_start)
        return _sweep_in(folder, sweep, *options)
    finally:
        lock.release()


def _sweep_in(
    folder: Path,
    sweep: Sweep,
    backend: str,
    workers: int | None,
    scheduler: str | None,
    plots: bool,
    viewer: bool,
    on_run: Callable[[dict[str, Any]], None] | None,
    on_start: Callable[[int, int], None] | None,
) -> SweepResult:
    """:func:`run_sweep` in a folder it holds."""
    check_inside(folder, folder / "runs" / "x")  # a runs/ planted as a link: refused
    with contextlib.suppress(OSError):  # and a run's folder planted as one
        for entry in (folder / "runs").iterdir():
            check_inside(folder, entry / "summary.json")
    total = sweep.count
    rows = _finished_rows(folder, sweep)
    if on_start is not None:
        on_start(len(rows), total)
    csv_path = folder / "sweep.csv"
    _write_csv(csv_path, sweep, rows)
    already = set(rows)

    def tasks() -> Iterator[tuple[SweepPoint, tuple]]:
        for point in sweep.iter_points():
            if point.index not in already:
                out = str(folder / "runs" / point.label)
                yield point, (sweep.data(point), out, plots, viewer)

    written = time.monotonic()
    try:
        for point, metrics in run_points(tasks(), backend, workers, scheduler):
            rows[point.index] = _row(point, metrics)
            if len(rows) <= 1000 or time.monotonic() - written > 1.0:  # O(rows) a rewrite
                _write_csv(csv_path, sweep, rows)
                written = time.monotonic()
            if on_run is not None:
                on_run(rows[point.index])
    except WorkerError as e:
        _write_csv(csv_path, sweep, rows)
        done = sum(1 for r in rows.values() if r["success"])
        if not rows:  # nothing ran: nothing to keep
            raise
        raise WorkerError(
            f"{e}; the {done} finished runs are kept in {folder}, and rerunning the sweep "
            "does the rest"
        ) from e
    finally:
        _write_csv(csv_path, sweep, rows)
    ordered = [rows[i] for i in sorted(rows)]
    if plots:
        try:
            from .figures import sweep_figure
        except IlcPinError as e:
            warnings.warn(f"sweep.png skipped: {e}", stacklevel=2)
        else:
            sweep_figure(folder / "sweep.png", sweep.name, sweep.keys, set(sweep.zipped), ordered)
    return SweepResult(folder, ordered, len(already))


def _finished_rows(folder: Path, sweep: Sweep) -> dict[int, dict[str, Any]]:
    """The rows of the runs already finished in ``folder`` (only its run folders are read)."""
    runs = folder / "runs"
    try:
        present = {p.name for p in runs.iterdir()} if runs.is_dir() else set()
    except OSError:
        present = set()
    rows: dict[int, dict[str, Any]] = {}
    if not present:
        return rows
    for point in sweep.iter_points():
        if point.label not in present:
            continue
        out = runs / point.label
        try:
            if _finished(out, sweep.scenario(point)):
                rows[point.index] = _row(point, read_run(out))
        except IlcPinError:  # not a valid point, or an unreadable run: running it says which
            continue
    return rows


def run_point(data: dict[str, Any], folder: str, plots: bool, viewer: bool) -> dict[str, Any]:
    """Run (or resume) one sweep point into ``folder``; its metrics (see :func:`read_run`).

    Never raises: a failure is returned as ``{"success": False, "error": ...}``
    and its traceback written to ``folder/error.txt``.
    """
    out = Path(folder)
    error_file = out / "error.txt"
    try:
        scenario = Scenario.from_dict(data)
        resume = (out / "summary.json").is_file()
        result = run(scenario, out, resume=resume, workers=1)  # the runs are the parallel part
        write_outputs(result, plots=plots, viewer=viewer)
        error_file.unlink(missing_ok=True)
        return read_run(out)
    except Exception as e:  # noqa: BLE001 - a failed run must not stop the sweep
        out.mkdir(parents=True, exist_ok=True)
        write_text(error_file, traceback.format_exc())
        return {"success": False, "error": f"{type(e).__name__}: {e}"}


def read_run(folder: Path) -> dict[str, Any]:
    """Metrics of a finished run folder: its best trial's V, parts, distance, force and fit.

    ``rms_distance`` is the RMS of ``|x − x_t|`` over the best trial;
    ``start_force`` the largest ``|f_ext|`` of its start burst and
    ``peak_force`` the largest after it; ``impedance_rms`` how far the arm
    was from its target impedance [N]; ``estimate_error`` the relative error
    of the final parameter estimate (empty on the ideal plant). See
    :func:`~ilc_pin.sim.metrics.trial_metrics`.
    """
    summary = read_summary(folder)
    verify_folder(folder, summary)  # its best trial is read from a file the summary vouches for
    best = summary["best"]
    if best is None:
        return {
            "success": False,
            "trials_used": summary["trials_used"],
            "error": "no trial succeeded",
        }
    trial = summary["trials"][best["trial"] - 1]
    rollout = Rollout.load(trial_path(folder, best["trial"]))
    return {
        "success": True,
        "V": trial["V"],
        "tracking": trial["tracking"],
        "force": trial["force"],
        "rms_distance": rollout.rms_distance(),
        **{k: trial[k] for k in TRIAL_METRICS},
        "trials_used": summary["trials_used"],
        "error": "",
    }


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``sweep.csv`` as written (strings)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def run_points(
    tasks: Iterable[tuple[Key, tuple]],
    backend: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
) -> Iterator[tuple[Key, dict[str, Any]]]:
    """Run :func:`run_point` on each task's arguments; yield (key, metrics) as they finish.

    Tasks are taken from ``tasks`` as workers come free (a generator is never
    read far ahead). A run whose worker process dies is yielded as failed
    with :data:`~ilc_pin.app.workers.WORKER_DIED`; the other runs go on in a new pool.

    Args:
        tasks: ``(key, (scenario data, folder, plots, viewer))`` pairs.
        backend: ``"local"`` or ``"dask"`` (see :func:`run_sweep`).
        workers: Processes or LocalCluster workers; default: the cores.
        scheduler: Address of a running Dask scheduler.

    Raises:
        WorkerError: Pools died three times in a row, a Dask
            scheduler could not be reached, or it was lost.
    """
    check_workers(workers)
    source = iter(tasks)
    first = next(source, None)
    if first is None:
        return
    source = itertools.chain([first], source)
    n = workers or multiprocessing.cpu_count()
    if backend == "local" and n == 1:
        for key, args in source:
            yield key, run_point(*args)
        return
    if backend == "local":
        yield from run_local(source, n, run_point)
        return
    yield from run_dask(source, n, scheduler, run_point)


def _claim(folder: Path, sweep: Sweep) -> FolderLock:
    """Create ``folder`` for this sweep, or check that it already holds this sweep; lock it.

    A second sweep started into the same folder while this one runs is
    refused in one line (the lock is released, and its file removed, when
    the sweep ends).
    """
    if folder.exists() and not folder.is_dir():
        raise ResultsError(f"{folder} is a file, not a folder; choose a folder for the sweep")
    check_not_in_records(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lock = FolderLock(folder / LOCK, "sweep")
    if not lock.acquire():
        raise ResultsError(
            f"{folder} is being written by {holder_of(folder / LOCK)}; wait for it to finish "
            "(then rerun this sweep there to do what is left), or choose another --out folder"
        )
    try:
        path = folder / "sweep.json"
        definition = json.loads(json.dumps(sweep.definition))  # as it reads back
        if path.is_file():
            if _recorded_sweep(path) != definition:
                raise ResultsError(
                    f"{folder} holds another sweep (its sweep.json differs); rerun that sweep "
                    "there, or choose a new --out folder"
                )
            return lock
        if any(p.name != LOCK for p in folder.iterdir()):
            raise ResultsError(
                f"{folder} is not empty and holds no sweep; choose a new --out folder"
            )
        write_json(path, definition)
    except BaseException:
        lock.release()
        raise
    return lock


def _recorded_sweep(path: Path) -> Any:
    """The definition a sweep folder's ``sweep.json`` records; one line if it cannot be read."""
    try:
        if path.stat().st_size > MAX_SUMMARY_BYTES:
            raise ValueError(f"larger than {MAX_SUMMARY_BYTES // 2**20} MiB")
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ResultsError(
            f"{path} cannot be read as a sweep's record ({one_line(str(e), 200)}); rerun the "
            "sweep into a new --out folder"
        ) from None


def _finished(folder: Path, scenario: Scenario) -> bool:
    try:
        summary = read_summary(folder)
    except ResultsError:
        return False  # missing, or unreadable: running it will say which
    return bool(summary.get("finished")) and summary.get("config") == json.loads(
        json.dumps(scenario.data)
    )


def _row(point: SweepPoint, metrics: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"run": point.index, **point.values}
    for key in METRICS:
        row[key] = metrics.get(key, False if key == "success" else None)
    row["error"] = metrics.get("error", "")
    row["folder"] = f"runs/{point.label}"
    return row


def _write_csv(path: Path, sweep: Sweep, rows: dict[int, dict[str, Any]]) -> None:
    """Rewrite ``sweep.csv`` (atomically) with the rows so far, in sweep order."""
    columns = ["run", *sweep.keys, *METRICS, "error", "folder"]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        for i in sorted(rows):
            writer.writerow(
                {k: json.dumps(v) if isinstance(v, list) else v for k, v in rows[i].items()}
            )
