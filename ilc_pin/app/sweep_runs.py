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
"""

from __future__ import annotations

import csv
import json
import multiprocessing
import traceback
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from ..atomic import atomic_path, write_json, write_text
from ..errors import ConfigError, IlcPinError, ResultsError
from ..experiment.results import read_summary, trial_path
from ..experiment.run import run
from ..experiment.scenario import Scenario
from ..sim.rollout import Rollout
from .outputs import write_outputs
from .sweep import Sweep, SweepPoint

Key = TypeVar("Key")
METRICS = ("success", "V", "tracking", "force", "rms_distance", "peak_force", "trials_used")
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
        workers: Processes (local) or Dask workers of a started ``LocalCluster``;
            default: the number of cores. 1 with ``local`` runs in this process.
        scheduler: Address of a running Dask scheduler (``dask`` only); without
            one a ``LocalCluster`` is started. Its workers must import ilc-pin
            and see ``folder`` (a shared file system): they write the runs.
        plots: Write each run's PNG figures and the sweep's ``sweep.png``.
        viewer: Write each run's ``viewer.html``.
        on_run: Called with each run's row as it finishes (e.g. a progress bar).
        on_start: Called once with (runs already finished, runs in the sweep).
    """
    if backend not in ("local", "dask"):
        raise ConfigError(f"unknown backend {backend!r}; use 'local' or 'dask'")
    if scheduler is not None and backend != "dask":
        raise ConfigError("--scheduler needs --backend dask")
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    folder = Path(folder)
    _claim(folder, sweep)
    points = sweep.points()
    rows: dict[int, dict[str, Any]] = {}
    tasks = []
    for point in points:
        out = folder / "runs" / point.label
        scenario = sweep.scenario(point)
        if _finished(out, scenario):
            rows[point.index] = _row(point, read_run(out))
        else:
            tasks.append((point, (scenario.data, str(out), plots, viewer)))
    if on_start is not None:
        on_start(len(rows), len(points))
    _write_csv(folder / "sweep.csv", sweep, rows)
    for point, metrics in run_points(tasks, backend, workers, scheduler):
        rows[point.index] = _row(point, metrics)
        _write_csv(folder / "sweep.csv", sweep, rows)
        if on_run is not None:
            on_run(rows[point.index])
    ordered = [rows[i] for i in sorted(rows)]
    if plots:
        try:
            from .figures import sweep_figure
        except IlcPinError as e:
            warnings.warn(f"sweep.png skipped: {e}", stacklevel=2)
        else:
            sweep_figure(folder / "sweep.png", sweep.name, sweep.keys, set(sweep.zipped), ordered)
    return SweepResult(folder, ordered, len(points) - len(tasks))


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
    """Metrics of a finished run folder: its best trial's V, parts, distance and force.

    ``rms_distance`` is the RMS of ``|x − x_t|`` over the best trial,
    ``peak_force`` the largest ``|f_ext|`` in it.
    """
    summary = read_summary(folder)
    best = summary["best"]
    if best is None:
        return {
            "success": False,
            "trials_used": summary["trials_used"],
            "error": "no trial succeeded",
        }
    trial = summary["trials"][best["trial"]]
    rollout = Rollout.load(trial_path(folder, best["trial"]))
    return {
        "success": True,
        "V": trial["V"],
        "tracking": trial["tracking"],
        "force": trial["force"],
        "rms_distance": rollout.rms_distance(),
        "peak_force": rollout.peak_force(),
        "trials_used": summary["trials_used"],
        "error": "",
    }


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``sweep.csv`` as written (strings)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def run_points(
    tasks: list[tuple[Key, tuple]],
    backend: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
) -> Iterator[tuple[Key, dict[str, Any]]]:
    """Run :func:`run_point` on each task's arguments; yield (key, metrics) as they finish.

    Args:
        tasks: ``(key, (scenario data, folder, plots, viewer))`` pairs.
        backend: ``"local"`` or ``"dask"`` (see :func:`run_sweep`).
        workers: Processes or LocalCluster workers; default: the cores.
        scheduler: Address of a running Dask scheduler.
    """
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    if not tasks:
        return
    n = workers or multiprocessing.cpu_count()
    if backend == "local" and n == 1:
        for key, args in tasks:
            yield key, run_point(*args)
        return
    if backend == "local":
        context = multiprocessing.get_context("spawn")  # no fork of a process holding threads
        with ProcessPoolExecutor(max_workers=min(n, len(tasks)), mp_context=context) as pool:
            futures: dict[Future, Key] = {pool.submit(run_point, *args): key for key, args in tasks}
            try:
                for future in as_completed(futures):
                    yield futures[future], future.result()
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
        return
    try:
        from distributed import Client, LocalCluster
        from distributed import as_completed as dask_completed
    except ImportError as e:
        raise ConfigError(
            f"the dask backend needs distributed ({e}): pip install 'ilc-pin[dask]'"
        ) from e

    if scheduler is None:
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
    else:
        cluster, client = None, Client(scheduler)
    try:
        dask_futures = {
            client.submit(
                run_point, *args, pure=False, key=f"ilc-pin-{i}-{Path(args[1]).name}"
            ): key
            for i, (key, args) in enumerate(tasks)
        }
        for future in dask_completed(list(dask_futures)):
            yield dask_futures[future], future.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _claim(folder: Path, sweep: Sweep) -> None:
    """Create ``folder`` for this sweep, or check that it already holds this sweep."""
    path = folder / "sweep.json"
    definition = json.loads(json.dumps(sweep.definition))  # as it reads back
    if path.is_file():
        if json.loads(path.read_text()) != definition:
            raise ResultsError(
                f"{folder} holds another sweep (its sweep.json differs); rerun that sweep "
                "there, or choose a new --out folder"
            )
        return
    if folder.is_dir() and any(folder.iterdir()):
        raise ResultsError(f"{folder} is not empty and holds no sweep; choose a new --out folder")
    folder.mkdir(parents=True, exist_ok=True)
    write_json(path, definition)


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
