"""What keeps a results folder whole: its lock, no writes through links, no output over its records.

* :class:`FolderLock` is the lock a run holds in its folder
  (``.ilc-pin.lock``): an advisory ``flock`` that the system releases if the
  process dies, and a file that is removed when the lock is released, so a
  finished, failed or interrupted run leaves none behind;
* :func:`check_inside` refuses a path of a run (``trials/NNN.npz``,
  ``next/trial.json``) that reaches outside the run's folder through a
  symbolic link planted in it;
* :func:`check_output` refuses an output of ``view`` or ``export`` that would
  replace a file of a run or a sweep, or write among its records.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

from ..errors import ResultsError, StorageError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: filelock's lock, whose file stays
    fcntl = None  # type: ignore[assignment]

RECORDS = ("summary.json", "sweep.json", "sweep.csv", ".ilc-pin.lock", "error.txt")
"""The files that make a folder a run's or a sweep's: never an output of another command."""

LOCK = ".ilc-pin.lock"
"""The lock file a run or a sweep holds in its folder while it writes (removed when it ends)."""

RECORD_FOLDERS = ("trials", "next", "runs")
"""A run's (and a sweep's) folders of records: nothing else is written into them."""


def held_elsewhere(path: Path) -> bool:
    """Whether another process holds the lock file at ``path`` (nothing is created or locked).

    The probe is a shared, non-blocking ``flock`` on the existing file, let
    go at once: it fails only while a holder has the exclusive lock. A lock
    this process holds through another descriptor also reads as held, so
    callers ask only about folders they do not hold.
    """
    if fcntl is None:  # pragma: no cover - filelock's file stays after its run
        return False
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)  # a FIFO planted in its place does not wait for a writer
    except OSError:  # no lock file (or a link planted in its place): no holder
        return False
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return False  # no lock: the claim refuses it, naming it
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # closing the descriptor lets the probe's shared lock go
    return False


def holder_of(path: Path) -> str:
    """What holds the lock file at ``path``, as its holder wrote it (``ilc-pin export``).

    Read without waiting and at most 64 bytes; ``an ilc-pin command`` if the
    file says nothing readable.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return "an ilc-pin command"
    try:
        said = os.read(fd, 64).decode("ascii", "replace").split()
    except OSError:
        said = []
    finally:
        os.close(fd)
    if len(said) == 2 and said[0] in HOLDERS and said[1].isdigit():
        return f"an ilc-pin {said[0].replace('-', ' ')} (process {said[1]})"
    return "an ilc-pin command"


HOLDERS = ("run", "export", "sweep", "trials-start", "trials-tell", "trials-status")
"""What may hold a folder's lock, as its lock file names it (see :func:`holder_of`)."""


class FolderLock:
    """An exclusive, non-blocking lock on a file, removed when released.

    The file names its holder and process (``export 1234``), so that a
    refused command can say what holds the folder (:func:`holder_of`).

    Args:
        path: The lock file (created).
        what: The holder, one of :data:`HOLDERS`.
    """

    def __init__(self, path: Path, what: str = "run"):
        self.path = path
        self.what = what
        self._fd: int | None = None
        self._fallback = None

    def acquire(self) -> bool:
        """Take the lock; False if another process holds it.

        A lock file removed by its holder between our ``open`` and our
        ``flock`` is not a lock: the file is opened again until the locked
        file is the one at the path.

        Raises:
            StorageError: Something else than a regular file is in its place (a link, a
                folder, a pipe planted there): never taken for the lock.
            OSError: The file cannot be created (permissions, read-only, full).
        """
        with contextlib.suppress(FileNotFoundError):
            mode = os.lstat(self.path).st_mode
            if not stat.S_ISREG(mode):
                kind = ("a symbolic link" if stat.S_ISLNK(mode) else "a folder"
                        if stat.S_ISDIR(mode) else "a pipe, a device or a socket")  # fmt: skip
                raise StorageError(
                    f"{self.path} is {kind}, not ilc-pin's lock file (a run's lock is a "
                    "regular file): remove it, then run the command again"
                )
        if fcntl is None:  # pragma: no cover
            from filelock import FileLock, Timeout

            self._fallback = FileLock(str(self.path), timeout=0)
            try:
                self._fallback.acquire()
            except Timeout:
                return False
            return True
        flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
        for _ in range(100):
            fd = os.open(self.path, flags, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                return False
            try:
                here = os.stat(self.path, follow_symlinks=False)
                held = os.fstat(fd)
                if (here.st_dev, here.st_ino) == (held.st_dev, held.st_ino):
                    self._fd = fd
                    with contextlib.suppress(OSError):  # a full disk: the lock holds all the same
                        os.ftruncate(fd, 0)
                        os.write(fd, f"{self.what} {os.getpid()}\n".encode("ascii"))
                    return True
            except FileNotFoundError:
                pass
            os.close(fd)
        return False

    def release(self) -> None:
        """Remove the lock file, then let the lock go."""
        if self._fallback is not None:  # pragma: no cover
            self._fallback.release()
            return
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        os.close(self._fd)
        self._fd = None


@contextlib.contextmanager
def locked_folder(
    folder: Path, busy: Callable[[str], str], advice: str = "", what: str = "run"
) -> Iterator[FolderLock]:
    """``folder``, created if new and locked until the block ends; removed if left empty.

    Args:
        folder: The folder a command writes (a run's, an export's).
        busy: The refusal when another process holds it, given what holds it
            (:func:`holder_of`).
        advice: Appended to the one line of a folder that cannot be created.
        what: What takes the lock (:data:`HOLDERS`).

    Raises:
        ResultsError: ``busy``: another process holds the folder.
        StorageError: It cannot be created or locked (permissions, read-only, full).
    """
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        lock = FolderLock(folder / LOCK, what)
        taken = lock.acquire()
    except OSError as e:
        raise StorageError(f"cannot write into {folder}: {e.strerror or e}{advice}") from e
    if not taken:
        raise ResultsError(busy(holder_of(folder / LOCK)))
    try:
        yield lock
    finally:
        lock.release()
        with contextlib.suppress(OSError):
            if created and not any(folder.iterdir()):  # refused: leave nothing
                folder.rmdir()


def check_inside(folder: Path, path: Path) -> Path:
    """``path``, refused if a folder between ``folder`` and it is a symbolic link.

    The results folder itself may be a link (an ``--out`` given so); a link
    inside it, such as a ``trials`` planted as a link to another folder,
    would take the run's files out of it.

    Raises:
        ResultsError: Naming the link and where it points.
    """
    folder = Path(folder)
    relative = Path(path).relative_to(folder)
    here = folder
    for part in relative.parts[:-1]:
        here = here / part
        try:
            mode = here.lstat().st_mode
        except (FileNotFoundError, NotADirectoryError):
            return path
        if stat.S_ISLNK(mode):
            raise ResultsError(
                f"{here} is a symbolic link (to {os.readlink(here)}), not a folder of the run: "
                f"its files would be written outside {folder}. Remove the link; the run's "
                "files are checked against summary.json"
            )
    return path


def _run_folder_of(path: Path) -> tuple[Path, Path] | None:
    """The run or sweep folder ``path`` lies in, and the path relative to it; or None.

    A run's folder holds ``summary.json`` and ``trials/`` (a run makes both
    before its first trial), or a ``summary.json`` that starts as ilc-pin
    writes one (a run whose ``trials/`` was deleted is still a run); a sweep's
    holds ``sweep.json``.
    """
    for parent in path.parents:
        summary = parent / "summary.json"
        run = summary.is_file() and ((parent / "trials").is_dir() or _written_by_a_run(summary))
        if run or (parent / "sweep.json").is_file():
            return parent, path.relative_to(parent)
    return None


_SUMMARY_START = re.compile(rb'\{\s*"format":\s*\d+,\s*"scenario":')
"""How a run's ``summary.json`` begins (:func:`ilc_pin.experiment.results.write_summary`)."""


def _written_by_a_run(summary: Path) -> bool:
    """Whether the regular file ``summary`` begins as a run's summary does (its first bytes)."""
    try:
        fd = os.open(summary, os.O_RDONLY | os.O_NONBLOCK)
    except OSError:
        return False
    try:
        start = os.read(fd, 256) if stat.S_ISREG(os.fstat(fd).st_mode) else b""
    except OSError:
        return False
    finally:
        os.close(fd)
    return _SUMMARY_START.match(start) is not None


def _owners(path: Path) -> Iterator[tuple[Path, Path, Path]]:
    """``(candidate, folder, relative)`` of ``path``, and of where its links lead, in a run.

    Each candidate lies in a run's or a sweep's folder (:func:`_run_folder_of`).
    """
    for candidate in dict.fromkeys((path.absolute(), Path(os.path.realpath(path)))):
        found = _run_folder_of(candidate)
        if found is not None:
            yield candidate, *found


def check_output(path: str | Path, what: str) -> Path:
    """``path`` for an output of ``view`` or ``export``, refused if it is a file of a run.

    Refused: an existing file in a run's or a sweep's folder (its summary,
    its trials, its page and figures: files another command wrote), any path
    among its records (``summary.json``, ``trials/``, ``next/``, ``runs/``),
    also when reached through a symbolic link. A new file beside a run's
    files is fine.

    Raises:
        ResultsError: Naming the run and what to do.
    """
    path = Path(path)
    for candidate, folder, relative in _owners(path):
        record = relative.parts[0] in RECORD_FOLDERS or relative.name in RECORDS
        if record or candidate.exists() or candidate.is_symlink():
            raise ResultsError(
                f"{path} is {'a record' if record else 'a file'} of the run in {folder}; "
                f"writing {what} there would replace it: give a new file name (beside the run "
                "is fine) or write elsewhere"
            )
    return path


def check_outputs(outputs: Mapping[str, str | None]) -> None:
    """:func:`check_output` of each output given, ``{what: path or None}``."""
    for what, path in outputs.items():
        if path:
            check_output(path, what)


def check_not_in_records(folder: Path) -> None:
    """Refuse a new folder of results inside the records of a run or a sweep.

    The records are a run's ``trials/`` and ``next/``, and a sweep's
    ``runs/`` unless that sweep is running (it makes its runs there); also
    when ``folder`` reaches them through a symbolic link.

    Raises:
        ResultsError: Naming the run or the sweep.
    """
    folder = Path(folder)
    for _, owner, relative in _owners(folder):
        kind = relative.parts[0]
        sweeping = kind == "runs" and held_elsewhere(owner / LOCK)  # the sweep's own runs
        if kind in RECORD_FOLDERS and not sweeping:
            whose = "sweep" if kind == "runs" else "run"
            raise ResultsError(
                f"{folder} is inside the records of the {whose} in {owner} ({kind}/); choose a "
                "folder of its own for the results"
            )
