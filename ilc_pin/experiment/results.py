"""Results folders: ``summary.json`` and ``trials/NNN.npz``, written trial by trial, read checked.

Results folder::

    summary.json        config, versions, every trial's V and parts, θ, status,
                        metrics (ilc_pin.sim.metrics), the prediction, best
    trials/NNN.npz      each trial's Rollout, numbered from 001 like the summary's trials
    next/               trials run elsewhere only (ilc_pin.experiment.elsewhere):
                        trial.json and reference.csv of the next trial

(the app layer adds figures and ``viewer.html``). The summary is rewritten
atomically after every trial, so a killed run keeps every finished trial.
A folder written in another results format is refused rather than misread.

A results folder owns its contents:

* a run starts only in a new or empty folder (:func:`claim_folder`), writes
  its ``summary.json`` before the first trial, and holds the folder's lock
  (``.ilc-pin.lock``) while it writes, so a second run into the same folder
  is refused instead of interleaving its trials;
* the summary carries the SHA-256 of its own content and of every trial
  file; readers and ``--resume`` check both (:func:`verify_folder`) and
  refuse a folder whose summary was edited or whose trial files were
  changed. A trial file the summary does not list is not read;
* ``summary.json`` is strict JSON: a number that is not finite is ``null``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import platform
from collections.abc import Iterator
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from ..atomic import checked_path, file_hash, left_by_a_killed_write, strict, write_json
from ..errors import ResultsError, StorageError
from ..learning.outcome import TrialOutcome, best_index
from ..sim.rollout import Rollout
from ..version import __version__
from .folders import (
    LOCK,
    FolderLock,
    check_inside,
    check_not_in_records,
    held_elsewhere,
    holder_of,
    locked_folder,
)
from .limits import MAX_SUMMARY_BYTES
from .scenario import Scenario

RESULTS_FORMAT = 4
"""Version of the results folder layout, bumped whenever an older reader would misread it."""


def versions() -> dict[str, str]:
    """Versions of ilc-pin and the libraries it stands on."""
    return {
        "ilc_pin": __version__,
        "pinocchio": pin.__version__,
        "casadi": ca.CasadiMeta.version(),
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def trial_path(folder: Path, number: int) -> Path:
    """Where trial ``number`` (counted from 1, as everywhere a user sees) is saved."""
    return folder / "trials" / f"{number:03d}.npz"


def summary_hash(summary: dict) -> str:
    """SHA-256 of a summary's content (every key but the hash itself), as canonical JSON."""
    content = {k: v for k, v in summary.items() if k != "summary_sha256"}
    text = json.dumps(content, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


NEXT_TRIAL = Path("next") / "trial.json"
"""In a run whose trials happen elsewhere (``ilc-pin trials``): the next trial to run."""


_held: dict[Path, FolderLock] = {}

_BEING_WRITTEN = (
    "{folder} is being written by {holder}; wait for it to finish, or choose another --out folder"
)


@contextlib.contextmanager
def claim_folder(folder: str | Path, resume: bool = False, what: str = "run") -> Iterator[Path]:
    """Hold ``folder`` for one run: created or checked, then locked until the block ends.

    Without ``resume`` the folder must be new or empty; with it, it must hold
    a run. Claiming a folder this process already holds is a no-op, so the
    command line can hold a folder across :func:`~ilc_pin.experiment.run.run`
    and the figures written after it. A folder created here that is still
    empty at the end (the run was refused) is removed.

    Raises:
        ResultsError: ``folder`` is a file, holds files of no run or of
            another run, or is being written by another process.
        StorageError: It cannot be created (permissions, read-only, full).
    """
    folder = checked_path(folder, "a results folder").absolute()
    if folder in _held:
        yield folder
        return
    check_folder(folder, resume)

    def busy(holder: str) -> str:
        return _BEING_WRITTEN.format(folder=folder, holder=holder)

    with locked_folder(folder, busy, "; choose another --out folder", what) as lock:
        _held[folder] = lock
        try:
            check_folder(folder, resume)  # again, now that no other run can start here
            yield folder
        finally:
            del _held[folder]


def check_folder(folder: str | Path, resume: bool = False) -> None:
    """Refuse a folder a run cannot claim (see :func:`claim_folder`), without writing anything."""
    folder = checked_path(folder, "a results folder")
    if folder.exists() and not folder.is_dir():
        raise ResultsError(f"{folder} is a file, not a folder; choose a folder for the results")
    if folder.absolute() not in _held and held_elsewhere(folder / LOCK):
        holder = holder_of(folder / LOCK)  # before its half-written files are judged
        raise ResultsError(_BEING_WRITTEN.format(folder=folder, holder=holder))
    check_not_in_records(folder)  # nor a run of a stopped sweep, resumed or new
    has_summary = (folder / "summary.json").is_file()
    if resume:
        if not has_summary:
            raise ResultsError(f"{folder}: nothing to resume (no summary.json)")
        return
    if has_summary:
        raise ResultsError(
            f"{folder} already holds a run; use --resume {folder} to continue it or choose "
            "another --out folder"
        )
    try:
        names = [p.name for p in folder.iterdir() if p.name != LOCK]
        # a run killed while it wrote its first file left only that file's temporary
        foreign = sorted(name for name in names if not left_by_a_killed_write(name))
    except FileNotFoundError:
        return
    except OSError as e:
        raise StorageError(f"cannot read {folder}: {e.strerror}; choose another --out") from e
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise ResultsError(
            f"{folder} is not empty and holds no ilc-pin run ({shown}); a run writes only "
            "into a new or empty folder: choose another --out folder"
        )


def verify_folder(folder: str | Path, summary: dict) -> None:
    """Check that a summary and its folder's trial files belong together.

    Raises:
        ResultsError: The summary no longer matches its hash (it was edited),
            lists more trials than its configuration allows, or a trial it
            lists is missing or changed.
    """
    folder = Path(folder)
    if summary.get("summary_sha256") != summary_hash(summary):
        raise ResultsError(
            f"{folder}/summary.json was changed after the run wrote it (it no longer matches "
            "the hash recorded in it); rerun the scenario into a new folder"
        )
    rows = summary["trials"]
    learning = summary["config"].get("learning")
    budget = learning.get("trials") if isinstance(learning, dict) else None
    if isinstance(budget, int) and len(rows) > budget:
        raise ResultsError(
            f"{folder}/summary.json lists {len(rows)} trials for a budget of {budget}; rerun "
            "the scenario into a new folder"
        )
    for i, row in enumerate(rows):
        path = trial_path(folder, i + 1)
        if row["file_sha256"] is None:
            raise ResultsError(
                f"{folder}/summary.json records no hash for trial {i + 1}, so {path.name} cannot "
                "be checked; rerun the scenario into a new folder"
            )
        try:
            found: str | None = file_hash(path)
            what = "was changed after the run wrote it (it does not match summary.json's hash)"
        except FileNotFoundError:
            found, what = None, "is missing"
        except OSError as e:  # a pipe or a device in its place
            found, what = None, f"cannot be read: {e.strerror}"
        if found != row["file_sha256"]:
            raise ResultsError(
                f"{path} {what}; the folder's trials and summary do not belong together: rerun "
                "into a new folder"
            )


def load_trials(folder: str | Path, summary: dict) -> list[Rollout]:
    """The trials a verified summary lists, in order (files it does not list are not read)."""
    folder = Path(folder)
    return [Rollout.load(trial_path(folder, i + 1)) for i in range(len(summary["trials"]))]


def load_results(folder: str | Path) -> tuple[Scenario, dict, list[Rollout]]:
    """Read a results folder: its scenario, ``summary.json`` and every trial it lists.

    Raises:
        ResultsError: The folder holds no run of this version, or its summary
            and trial files do not belong together (:func:`verify_folder`).
    """
    folder = checked_path(folder, "a results folder")
    summary = read_summary(folder)
    verify_folder(folder, summary)
    scenario = Scenario.from_dict(summary["config"])
    return scenario, summary, load_trials(folder, summary)


def read_summary(folder: str | Path) -> dict:
    """``summary.json`` of a results folder, refused unless this version can read the folder.

    Raises:
        ResultsError: No summary, an unreadable one, or one of another results format.
    """
    path = checked_path(folder, "a results folder") / "summary.json"
    if not path.is_file():
        raise ResultsError(
            f"{folder}: not a results folder (no summary.json); make one with ilc-pin run"
        )
    try:
        if path.stat().st_size > MAX_SUMMARY_BYTES:
            raise ResultsError(
                f"{path} is larger than {MAX_SUMMARY_BYTES // 2**20} MiB, more than the summary "
                "of the longest run ilc-pin makes; it is no summary of a run"
            )
        summary = json.loads(path.read_text(encoding="utf-8-sig"))
    except OSError as e:
        raise StorageError(f"cannot read {path}: {e.strerror}") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultsError(f"{path}: not a readable summary ({e}); rerun into a new folder") from e
    except RecursionError:
        raise ResultsError(f"{path}: not a readable summary (nested too deeply)") from None
    found = summary.get("format") if isinstance(summary, dict) else None
    if found != RESULTS_FORMAT:
        made = summary.get("versions") if isinstance(summary, dict) else None
        made_by = made.get("ilc_pin", "?") if isinstance(made, dict) else "?"
        raise ResultsError(
            f"{folder} was written in results format {found!r} (ilc-pin {made_by!r}); this "
            f"ilc-pin {__version__} reads format {RESULTS_FORMAT} only. Rerun the scenario "
            "into a new folder: its trials cannot be read safely"
        )
    problem = _shape_problem(summary)
    if problem:
        raise ResultsError(
            f"{path}: not a summary ilc-pin wrote ({problem}); rerun the scenario into a new folder"
        )
    return summary


_NUMBER = (int, float, type(None))
_TOP = {
    "scenario": (str,),
    "config": (dict,),
    "summary_sha256": (str,),
    "finished": (bool,),
    "trials_used": (int,),
    "trials": (list,),
    "best": (dict, type(None)),
}
_ROW = {
    "trial": (int,),
    "theta": (list,),
    "status": (str,),
    "reason": (str,),
    "engine": (str,),
    "saturated_samples": (int,),
    "sensor_faults": (int,),
    "V": _NUMBER,
    "tracking": _NUMBER,
    "force": _NUMBER,
    "best_V_so_far": _NUMBER,
    "start_force": _NUMBER,
    "peak_force": _NUMBER,
    "impedance_rms": _NUMBER,
    "estimate_error": _NUMBER,
    "file_sha256": (str, type(None)),
}


def _shape_problem(summary: dict) -> str:
    """What is wrong with the structure of a summary, or "" (its readers then cannot fail)."""

    def wrong(table: dict, where: str, shape: dict) -> str:
        for key, types in shape.items():
            if key not in table:
                return f"{where}no {key!r}"
            if not isinstance(table[key], types) or (
                types[0] is not bool and isinstance(table.get(key), bool)
            ):
                return f"{where}{key!r} is {type(table.get(key)).__name__}"
        return ""

    problem = wrong(summary, "", _TOP)
    if problem:
        return problem
    for i, row in enumerate(summary["trials"]):
        if not isinstance(row, dict):
            return f"trial {i + 1} is not a table"
        problem = wrong(row, f"trial {i + 1}: ", _ROW)
        if problem:
            return problem
        if row["trial"] != i + 1 or not all(isinstance(v, _NUMBER) for v in row["theta"]):
            return f"trial {i + 1}: its index or θ"
    best = summary["best"]
    if best is not None and not (
        isinstance(best.get("trial"), int) and 1 <= best["trial"] <= len(summary["trials"])
    ):
        return "'best' names no trial of the run"
    return ""


def trials_elsewhere(folder: Path, summary: dict) -> bool:
    """Whether the run in ``folder`` is one of trials run elsewhere (``ilc-pin trials``).

    Its summary says so (``"elsewhere"``, since this version), or a trial was
    told, or it has ``next/``: so a run whose ``next/`` was deleted is still known.
    """
    told = any(isinstance(r, dict) and r.get("engine") == "measured" for r in summary["trials"])
    return summary.get("elsewhere") is True or told or (Path(folder) / "next").exists()


def _finite(value: float | None) -> float | None:
    """``value`` as a float, or None when it is missing or not finite (strict JSON)."""
    return float(value) if value is not None and np.isfinite(value) else None


METRICS = ("start_force", "peak_force", "impedance_rms", "estimate_error")
"""The trial metrics (:func:`~ilc_pin.sim.metrics.trial_metrics`) a summary row carries."""


def _metrics(outcome: TrialOutcome) -> dict[str, float | None]:
    """The row's metrics: None for a trial without a record or run before they were kept."""
    found = outcome.rollout.meta.get("metrics", {}) if outcome.rollout is not None else {}
    return {k: _finite(found.get(k)) for k in METRICS}


REAL_TIME = ("deadline_misses", "late_reads")
"""The counts of the loop (:func:`~ilc_pin.hardware.loop.run_trial`) a real-time trial keeps."""


def _real_time(outcome: TrialOutcome) -> dict[str, int]:
    """The row's ``deadline_misses`` and ``late_reads`` for a real-time trial, else nothing."""
    found = outcome.rollout.meta if outcome.rollout is not None else {}
    return {k: int(found[k]) for k in REAL_TIME if k in found}


def _learned_impedance(outcome: TrialOutcome) -> dict[str, dict]:
    """``{"impedance": {...}}`` for a trial whose impedance was learned with θ, else nothing.

    Its θ then is the learned vector: the reference's θ, then the impedance's
    log factors (:mod:`~ilc_pin.experiment.impedance_search`).
    """
    found = outcome.rollout.meta.get("impedance") if outcome.rollout is not None else None
    return {"impedance": found} if found else {}


def _measured(outcome: TrialOutcome) -> dict:
    """The row's ``predicted`` (V, peak force, shrink, note) and ``resampled``, where known.

    The learner's prediction of the trial and, for every trial with a record,
    the measured ``max_force`` (the largest ``|f_ext|`` [N], set beside the
    prediction; trial 1 has none, but its force was measured all the same);
    for a trial run elsewhere, how its log was resampled.
    """
    meta = outcome.rollout.meta if outcome.rollout is not None else {}
    found: dict = {k: meta[k] for k in ("predicted", "resampled") if k in meta}
    if outcome.rollout is not None:
        force = np.linalg.norm(outcome.rollout.f_ext, axis=1)
        found["max_force"] = _finite(float(force.max(initial=0.0)))
    return found


def write_summary(
    path: Path,
    scenario: Scenario,
    outcomes: list[TrialOutcome],
    finished: bool = False,
    files: list[str | None] | None = None,
    stopped: str = "",
    arm: dict | None = None,
    inputs: dict[str, str] | None = None,
    elsewhere: bool = False,
) -> dict:
    """Write ``summary.json`` for the trials so far; returns it.

    Args:
        path: The summary's path.
        scenario: The run's scenario.
        outcomes: Every trial so far.
        finished: The run has used its budget or stopped.
        files: SHA-256 of each trial's file (None for a trial without one).
        stopped: Why the learner stopped before its budget, or ``""``.
        arm: What the run drives (:meth:`~ilc_pin.experiment.setup.Setup.choices`),
            kept as ``"arm"``.
        inputs: SHA-256 of each input file (:mod:`~ilc_pin.experiment.inputs`), kept
            as ``inputs``.
        elsewhere: The run's trials happen elsewhere (``ilc-pin trials``): kept as
            ``"elsewhere": true`` (see :func:`trials_elsewhere`).

    Raises:
        StorageError: It could not be written (the previous summary is kept).
    """
    values = [o.value for o in outcomes]
    files = files if files is not None else [None] * len(outcomes)
    trials = []
    for i, o in enumerate(outcomes):
        so_far = best_index(values[: i + 1])
        trials.append(
            {
                "trial": i + 1,
                "theta": [_finite(v) for v in o.theta],
                "status": o.rollout.status if o.rollout is not None else "failed",
                "reason": o.rollout.reason if o.rollout is not None else "",
                "engine": o.rollout.meta.get("engine", "") if o.rollout is not None else "",
                "saturated_samples": int(o.rollout.saturated.sum()) if o.rollout else 0,
                "sensor_faults": int(o.rollout.sensor_fault.sum()) if o.rollout else 0,
                "V": _finite(o.value) if o.feasible else None,
                "tracking": _finite(o.cost.tracking) if o.cost else None,
                "force": _finite(o.cost.force) if o.cost else None,
                "best_V_so_far": _finite(values[so_far]) if so_far is not None else None,
                **_metrics(o),
                **_learned_impedance(o),
                **_real_time(o),
                **_measured(o),
                "file_sha256": files[i],
            }
        )
    best = best_index(values)
    summary: dict = {
        "format": RESULTS_FORMAT,
        "scenario": scenario.name,
        "config": scenario.data,
        "versions": versions(),
        "finished": finished,
        "stopped": stopped,
        "trials_used": len(outcomes),
        **({"arm": arm} if arm is not None else {}),
        **({"elsewhere": True} if elsewhere else {}),
        "trials": trials,
        "best": None
        if best is None
        else {
            "trial": best + 1,
            "theta": trials[best]["theta"],
            "V": _finite(outcomes[best].value),
        },
    }
    if inputs is not None:
        summary["inputs"] = dict(inputs)
    summary = strict(summary)  # as it reads back, so that its hash does
    summary["summary_sha256"] = summary_hash(summary)
    try:
        write_json(path, summary)
    except OSError as e:
        raise StorageError(
            f"could not write {path}: {e.strerror}; it still holds the trials before this "
            f"one. Free space or fix permissions, then continue with ilc-pin run --resume "
            f"{path.parent}"
        ) from e
    return summary


def save_trial(rollout: Rollout, folder: Path, number: int) -> str:
    """Save trial ``number`` (from 1); returns its file's SHA-256 for the summary.

    Raises:
        StorageError: It could not be written; the trials before it are kept.
    """
    path = check_inside(folder, trial_path(folder, number))
    try:
        rollout.save(path)
        return file_hash(path)
    except OSError as e:
        raise StorageError(
            f"could not write {path}: {e.strerror}; the {number - 1} trials before it are kept in "
            f"{folder}. Free space or fix permissions, then continue with ilc-pin run "
            f"--resume {folder}"
        ) from e
