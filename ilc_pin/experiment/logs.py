"""Logs of trials run elsewhere: CSV, NPZ or a ROS 2 bag, read as task position and force.

Accepted (``m`` task coordinates, ``n`` joints of the scenario's arm):

* CSV with the header ``t,x_1,...,x_m,f_1,...,f_m``: time [s], the task
  position from the start point with world-aligned axes [m], and the
  interaction force in task coordinates [N];
* CSV with the header ``t,q_1,...,q_n,dq_1,...,dq_n,f_1,...,f_m``: ``x`` is
  then the arm's kinematics at ``q`` minus the task origin;
* NPZ with the arrays ``t``, ``x``, ``f`` or ``t``, ``q``, ``dq``, ``f``;
* a ROS 2 bag (``.mcap``, :mod:`ilc_pin.experiment.bags`).

Columns may come in any order; others are ignored. A log may name its
trial: in a column ``trial``, a CSV also in a comment line ``# trial: N``,
an NPZ in an array ``trial``; a number that is not the next trial's is refused.
"""

from __future__ import annotations

import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import checked_path, npz_bytes, open_regular, read_regular, size_of
from ..errors import InputError
from .limits import MAX_LOG_BYTES
from .setup import Setup


@dataclass
class TrialLog:
    """A measured trial as read from its log.

    Attributes:
        t: Sample times [s], (K,).
        x: Task position from the start point [m], (K, m).
        f: Interaction force in task coordinates [N], (K, m).
        q, dq: Joint positions and velocities, (K, n), or None.
        trial: The trial number the log names, or None.
    """

    t: np.ndarray
    x: np.ndarray
    f: np.ndarray
    q: np.ndarray | None = None
    dq: np.ndarray | None = None
    trial: int | None = None

    @property
    def joints(self) -> dict[str, np.ndarray]:
        """``q`` and ``dq`` as keywords, or nothing if they were not logged."""
        return {} if self.q is None or self.dq is None else {"q": self.q, "dq": self.dq}


def read_log(path: str | Path, setup: Setup, **bag_topics: str) -> TrialLog:
    """A log of a trial of ``setup`` (see the module's docstring for the formats).

    Args:
        path: The log file.
        setup: The built scenario (its task's size, and its arm for joint logs).
        **bag_topics: ``joint_topic`` and ``wrench_topic`` of a ROS 2 bag.

    Raises:
        InputError: One line: an unknown format, a missing column, a cell that is no number.
    """
    path = checked_path(path, "a trial log")
    if not path.is_file():
        what = "not a regular file (a pipe, a device or a socket)" if path.exists() else ""
        raise InputError(f"{path}: {what or 'no such log file'}")
    suffix = path.suffix.lower()
    try:
        size = _npz_bytes(path) if suffix == ".npz" else size_of(path)
    except (OSError, zipfile.BadZipFile) as e:
        raise InputError(f"{path}: not a readable log ({e})") from None
    if size > MAX_LOG_BYTES:
        raise InputError(
            f"{path} is {size / 2**20:.0f} MiB{' of arrays' if suffix == '.npz' else ''}, "
            f"above the {MAX_LOG_BYTES // 2**20} MiB a trial's log may be; log at the control "
            "rate, or cut the log to the trial"
        )
    if suffix == ".npz":
        columns, trial = _npz(path)
    elif suffix == ".csv":
        columns, trial = _csv(path)
    elif suffix == ".mcap":
        from .bags import read_bag

        arm = setup.arm
        columns, trial = read_bag(path, arm.joint_names, arm.task_dim, **bag_topics), None
    else:
        raise InputError(f"{path}: a trial log is a .csv, .npz or .mcap file")
    return _trial_log(path, columns, trial, setup)


def _csv(path: Path) -> tuple[dict[str, np.ndarray], int | None]:
    """The named columns of a CSV log, and the trial its ``# trial: N`` comment names."""
    try:
        lines = read_regular(path, MAX_LOG_BYTES).decode("utf-8-sig").splitlines()
    except OSError as e:
        raise InputError(f"{path}: not a readable log ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text CSV file") from None
    trial = None
    rows: list[str] = []
    for line in lines:
        if line.lstrip().startswith("#"):
            found = re.match(r"#\s*trial\s*[:=]\s*(\S+)", line.strip())
            if found:
                trial = _whole(found.group(1), path)
        elif line.strip():
            rows.append(line)
    if not rows:
        raise InputError(f"{path}: an empty log (no header)")
    names = [name.strip() for name in rows[0].split(",")]
    values = np.full((len(rows) - 1, len(names)), np.nan)
    for k, row in enumerate(rows[1:]):
        cells = row.split(",")
        if len(cells) != len(names):
            raise InputError(f"{path}: row {k + 2} has {len(cells)} cells for {len(names)} columns")
        try:
            values[k] = [float(cell) for cell in cells]
        except ValueError:
            raise InputError(f"{path}: row {k + 2} holds a cell that is not a number") from None
    return {name: values[:, j] for j, name in enumerate(names)}, trial


def _npz_bytes(path: Path) -> int:
    """The arrays' bytes of an NPZ log, read from the file opened without waiting."""
    with open_regular(path) as (f, _):
        return npz_bytes(f)


def _npz(path: Path) -> tuple[dict[str, np.ndarray], int | None]:
    """The arrays of an NPZ log, each (K,) or (K, columns), and its ``trial``."""
    try:
        with open_regular(path) as (f, _), np.load(f, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise InputError(f"{path}: not a readable NPZ file ({e})") from None
    trial = arrays.pop("trial", None)
    columns: dict[str, np.ndarray] = {}
    for name, array in arrays.items():
        if array.ndim == 1:
            columns[name] = array
        elif array.ndim == 2:
            columns.update({f"{name}_{j + 1}": array[:, j] for j in range(array.shape[1])})
    return columns, None if trial is None else _whole(str(trial), path)


def _whole(text: str, path: Path) -> int:
    try:
        return int(text)
    except ValueError:
        raise InputError(f"{path}: the trial number {text!r} is not a whole number") from None


def _trial_log(
    path: Path, columns: dict[str, np.ndarray], trial: int | None, setup: Setup
) -> TrialLog:
    """The task position and force of the columns, from ``x`` or from the arm at ``q``."""
    m, n = setup.arm.task_dim, setup.arm.nv

    def take(prefix: str, count: int) -> np.ndarray:
        names = [f"{prefix}_{j + 1}" for j in range(count)]
        missing = [name for name in ["t", *names] if name not in columns]
        if missing:
            raise InputError(
                f"{path}: no column {', '.join(missing)}; a log has t,x_1..x_{m},f_1..f_{m} "
                f"or t,q_1..q_{n},dq_1..dq_{n},f_1..f_{m}"
            )
        return np.column_stack([np.asarray(columns[name], dtype=float) for name in names])

    if "trial" in columns:  # a column naming the trial on every row
        named = np.unique(columns["trial"])
        if len(named) != 1:
            raise InputError(f"{path}: the column trial names {len(named)} trials; a log is of one")
        trial = _whole(f"{named[0]:g}", path)
    t = np.asarray(columns.get("t", np.zeros(0)), dtype=float)
    f = take("f", m)
    if "x_1" in columns or "q_1" not in columns:
        return TrialLog(t, take("x", m), f, trial=trial)
    q, dq = take("q", n), take("dq", n)
    bad = ~np.all(np.isfinite(q), axis=1)
    if bad.any():
        raise InputError(f"{path}: q is not finite at sample {int(np.argmax(bad)) + 1}")
    x = np.array([setup.arm.task_position(row) for row in q]) - setup.origin
    return TrialLog(t, x, f, q, dq, trial)
