"""Files written whole or not at all.

Every file ilc-pin writes (trial records, summaries, tables, pages, cached
code) goes through :func:`atomic_path`: it is written under a temporary name
in the same folder and renamed into place, so a reader or a killed process
never sees half a file, and a failed write leaves nothing behind. A file
written so gets the mode a plain ``open`` would give it, ``0666 & ~umask``
(``0644`` under umask 022), not the ``0600`` of the temporary file.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import math
import os
import re
import stat
import tempfile
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from .errors import InputError, StorageError


def current_umask() -> int:
    """The process's umask, read without changing it (Linux), else set and restored at once."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode of a new file under the umask, as ``open`` gives it: ``0666 & ~umask``."""
    return 0o666 & ~current_umask()


_TEMPORARY_SUFFIX = ".tmp"
_TEMPORARY = re.compile(r"\.[^/]+\.[a-z0-9_]{8}" + re.escape(_TEMPORARY_SUFFIX))
"""The name :func:`atomic_path` gives a file while it is written: ``.``, the file's own name,
``mkstemp``'s eight random letters and :data:`_TEMPORARY_SUFFIX`."""


def left_by_a_killed_write(name: str) -> bool:
    """Whether ``name`` is a temporary file of :func:`atomic_path` whose writer was killed.

    A process killed while it wrote (``SIGKILL``, a power cut) leaves it
    behind, hidden; the file it was writing is as it was before.
    """
    return _TEMPORARY.fullmatch(name) is not None


@contextlib.contextmanager
def atomic_path(
    path: str | Path,
    commit: Callable[[Path, Path], None] | None = None,
    mode: int | None = None,
) -> Iterator[Path]:
    """A temporary path beside ``path``; renamed to ``path`` if the block succeeds.

    ``commit(tmp, path)`` does the rename (default :func:`os.replace`); a
    caller may wrap it (the cache records the file's hash under a lock as it
    renames it). The file gets ``mode`` (default :func:`file_mode`, what the
    umask allows) before it is renamed.

    Example::

        with atomic_path("out/summary.json") as tmp:
            tmp.write_text(text)

    If the block raises, the temporary file is removed and ``path`` is left
    as it was.

    Raises:
        StorageError: ``path`` is a folder.
        OSError: The file could not be written (full, read-only, permissions).
    """
    path = Path(path)
    if path.is_dir():
        raise StorageError(f"{path} is a folder; give the name of a file to write")
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=_TEMPORARY_SUFFIX)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, file_mode() if mode is None else mode)
        (commit or os.replace)(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def strict(data: Any) -> Any:
    """``data`` with every float that is not finite replaced by None (JSON has no NaN or inf)."""
    if isinstance(data, dict):
        return {k: strict(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [strict(v) for v in data]
    if isinstance(data, float) and not math.isfinite(data):
        return None
    return data


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented, strict JSON atomically (a non-finite number is ``null``)."""
    return write_text(path, json.dumps(strict(data), indent=2, allow_nan=False))


def checked_path(value: Any, what: str) -> Path:
    """``value`` as a path: a ``str`` or ``os.PathLike`` that names something.

    Raises:
        InputError: Anything else (None, a number, a list, bytes), or an empty name.
    """
    if isinstance(value, os.PathLike):
        value = os.fspath(value)
    if not isinstance(value, str) or not value.strip():
        raise InputError(f"{what} must be a str or a Path; got {value!r:.60}")
    return Path(value)


def file_hash(path: str | Path, limit: int | None = None) -> str:
    """SHA-256 of a regular file's bytes, in hex (read in blocks: a large file is not held).

    Only the bytes the file's size gives are read, so that a file that never
    ends (``/proc/self/pagemap``, size 0) ends there; a pipe or a device,
    which could block or never end, is not read at all.

    Args:
        path: The file.
        limit: The most bytes it may have, or None.

    Raises:
        OSError: It cannot be read, is not a regular file (``EINVAL``) or is
            larger than ``limit`` (``EFBIG``).
    """
    digest = hashlib.sha256()
    with open_regular(path, limit) as (f, left):
        while left > 0 and (block := f.read(min(left, 1 << 20))):
            digest.update(block)
            left -= len(block)
    return digest.hexdigest()


@contextlib.contextmanager
def open_regular(path: str | Path, limit: int | None = None) -> Iterator[tuple[BinaryIO, int]]:
    """The open file at ``path`` and the size it states, if it is a regular file within ``limit``.

    Opened without waiting: a pipe's open does not wait for a writer.

    Raises:
        OSError: It cannot be opened, is not a regular file (``EINVAL``) or is
            larger than ``limit`` bytes (``EFBIG``).
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    with os.fdopen(os.open(path, flags), "rb") as f:
        info = os.fstat(f.fileno())
        if not stat.S_ISREG(info.st_mode):
            what = "not a regular file (a pipe, a device or a socket)"
            raise OSError(errno.EINVAL, what, str(path))
        if limit is not None and info.st_size > limit:
            raise OSError(errno.EFBIG, f"larger than {limit} bytes", str(path))
        yield f, info.st_size


def read_regular(path: str | Path, limit: int) -> bytes:
    """A regular file's bytes, read as :func:`file_hash` reads them: to the size the file states.

    The file is opened without waiting (a pipe's open waits for a writer;
    ``/proc/kmsg`` blocks its reader), so a file that would block raises
    ``EAGAIN`` instead of hanging; one that states a size of 0 but is not
    empty (``/proc/self/status``) is refused rather than read as empty.

    Raises:
        OSError: It cannot be read, is not a regular file (``EINVAL``) or is
            larger than ``limit`` bytes (``EFBIG``).
    """
    with open_regular(path, limit) as (f, size):
        if size == 0 and os.read(f.fileno(), 1):  # /proc/kmsg: EAGAIN, not a wait
            raise OSError(
                errno.EINVAL, "its size is not known (a /proc or /sys file): copy it to a file",
                str(path),
            )  # fmt: skip
        return f.read(size)


def npz_bytes(path: str | Path | BinaryIO) -> int:
    """The bytes the arrays of an ``.npz`` file (or one open) take once read (uncompressed).

    A file that is not a zip file raises ``zipfile.BadZipFile``.

    Raises:
        OSError: It cannot be read.
    """
    with zipfile.ZipFile(path) as archive:
        return sum(info.file_size for info in archive.infolist())


def size_of(path: str | Path) -> int:
    """A file's size [bytes] (0 for what is not a regular file)."""
    info = os.stat(path)
    return info.st_size if os.path.isfile(path) else 0
