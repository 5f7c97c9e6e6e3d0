"""The command line's standard streams and signals: what keeps every way out one line.

Errors, warnings, build notes and argparse's refusals each say one line on
stderr (:func:`say`, :func:`show_warning`, :class:`BuildNotes`,
:class:`OneLineParser`); besides:

* a character the terminal's encoding cannot show (``PYTHONIOENCODING=ascii``)
  is written as an escape instead of ending the command;
* a closed standard output is refused before anything is done, and a write
  to it that fails (a full disk, ``/dev/full``) is marked ``from_stdout``, told
  apart from the files a command writes; a standard error that is closed,
  full, read-only or whose reader left is written past (the exit code
  tells): a warning that cannot be shown never stops a run;
* every line said (:func:`printable`) shows a newline, a carriage return or
  a right-to-left override from a file's names as an escape, so that a
  message stays one line and cannot forge another;
* a process whose own memory limit (``ulimit -v``) is below what the
  numerical libraries need to load is refused before they load
  (:func:`address_space_refusal`): they would hang or crash;
* SIGTERM and SIGHUP raise :class:`Terminated` (a ``KeyboardInterrupt``) in
  the main thread, so that a killed run releases its folder and keeps its
  trials as after Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import threading
import unicodedata
from collections.abc import Iterator
from typing import NoReturn


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread so that every ``finally`` runs."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


@contextlib.contextmanager
def terminating_signals_raise() -> Iterator[None]:
    """While the block runs, SIGTERM and SIGHUP raise :class:`Terminated` (if not handled).

    A killed run thus releases its folder (no lock file is left) and keeps its
    finished trials, as after Ctrl-C. A signal with a handler or ignored
    (``nohup``) is left alone.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _RECEIVED.clear()

    def terminate(signum: int, frame: object) -> None:
        _RECEIVED.append(signum)
        raise Terminated(signum)

    chosen = [s for s in (signal.SIGTERM, signal.SIGHUP) if signal.getsignal(s) is signal.SIG_DFL]
    previous = {s: signal.signal(s, terminate) for s in chosen}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


_RECEIVED: list[int] = []
"""The signals :func:`terminating_signals_raise` turned into :class:`Terminated`, in order."""


def terminated_by() -> int | None:
    """The signal that raised :class:`Terminated` in the last block, or None.

    An exception raised while a C function's arguments are converted
    (``ctypes``) comes out as ``ctypes.ArgumentError``, its type lost: a
    SIGTERM that arrives then is a failure of the command's code to the
    caller, unless the caller asks here.
    """
    return _RECEIVED[0] if _RECEIVED else None


MIN_ADDRESS_SPACE = 768 * 2**20
"""The least address space and data (``ulimit -v``, ``ulimit -d``) the command starts under.

Below about 540 MiB, the numerical libraries fail as they load: OpenBLAS
spins forever at full CPU (deaf to SIGTERM), a library cannot be mapped, or
a thread cannot be started; a run of the paper's scenario with every output
needs 586 MiB. Above this floor the memory budget of a run
(:func:`~ilc_pin.experiment.memory.process_headroom`) says in one line what
does not fit. It is checked before anything heavy is imported.
"""


def address_space_refusal() -> str:
    """Why the process's own memory limits are too small for ilc-pin to start, or ``""``."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return ""
    for limit, option in (("RLIMIT_AS", "-v"), ("RLIMIT_DATA", "-d")):
        soft, _ = resource.getrlimit(getattr(resource, limit))
        if soft != resource.RLIM_INFINITY and 0 <= soft < MIN_ADDRESS_SPACE:
            return (
                f"the process may use {soft // 2**20} MiB (ulimit {option}), less than the "
                f"{MIN_ADDRESS_SPACE / 2**20:.0f} MiB ilc-pin's numerical libraries need to "
                f"start; raise it (ulimit {option} {MIN_ADDRESS_SPACE // 1024} or more)"
            )
    return ""


def printable(text: str, keep: str = "") -> str:
    r"""``text`` with its control and format characters as escapes (``\n``, ``\u202e``).

    The characters in ``keep`` (standard output's line breaks and tabs) stay as they are.
    """
    if text.isprintable():
        return text
    shown = []
    for c in text:
        if c not in keep and unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp"):
            shown.append(c.encode("unicode_escape").decode("ascii"))
        else:
            shown.append(c)
    return "".join(shown)


def say(text: str) -> None:
    """``text`` as one line on stderr, if there is a stderr to write to (never on stdout)."""
    if sys.stderr is None:
        return
    with contextlib.suppress(OSError, ValueError, AttributeError):
        print(printable(text), file=sys.stderr, flush=True)


def quiet_stdout() -> None:
    """Point descriptor 1 at /dev/null, so that what is still buffered for it is dropped."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def streams_forgiving() -> bool:
    """Make stdout and stderr write any character; False if stdout is closed.

    A character the terminal's encoding cannot show (``PYTHONIOENCODING=ascii``)
    is written as an escape (a backslash and its code) instead of ending the command.
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, ValueError, OSError):
            stream.reconfigure(errors="backslashreplace")  # type: ignore[union-attr]
    if sys.stdout is None:
        return False
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, OSError):  # io.StringIO in tests, or closed
        return not getattr(sys.stdout, "closed", False)
    try:
        os.fstat(fd)
    except OSError:
        return False
    return True


class Stdout:
    """Standard output whose write errors say that they are its (a reader that left aside).

    Control and format characters but line breaks and tabs are written as escapes: a
    name or a path read from a file (a URDF's joint, a scenario's name) cannot move the
    terminal's cursor, clear it, overwrite a line with a carriage return or reverse text.
    """

    def __init__(self, stream):
        self._stream = stream

    def write(self, text: str) -> int:
        """Write ``text``; an ``OSError`` but a reader that left is marked ``from_stdout``."""
        try:
            self._stream.write(printable(text, keep="\n\t"))
            return len(text)
        except BrokenPipeError:
            raise
        except OSError as e:
            e.from_stdout = True  # type: ignore[attr-defined]
            raise

    def flush(self) -> None:
        """Flush; an ``OSError`` but a reader that left is marked ``from_stdout``."""
        try:
            self._stream.flush()
        except BrokenPipeError:
            raise
        except OSError as e:
            e.from_stdout = True  # type: ignore[attr-defined]
            raise

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


class Stderr:
    """Standard error that is written past when it cannot be written (full, read-only, gone)."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text: str) -> int:
        """Write ``text``, or drop it if standard error cannot take it."""
        with contextlib.suppress(OSError, ValueError):
            return self._stream.write(text)
        return len(text)

    def flush(self) -> None:
        """Flush, or drop what cannot be written."""
        with contextlib.suppress(OSError, ValueError):
            self._stream.flush()

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextlib.contextmanager
def standard_streams() -> Iterator[bool]:
    """While the block runs, stdout's errors are marked ``from_stdout``; yields False if closed.

    A closed standard output is said in one line on stderr: nothing the
    command does could be reported.
    """
    closed_stderr = sys.stderr is None  # nothing can be said; the exit code still tells
    if closed_stderr:
        sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - closed in the finally below
    usable = streams_forgiving()
    if not usable:
        say(
            "ilc-pin: error: standard output is closed, so ilc-pin could not say what it did; "
            "send it to a file or to /dev/null (> out.txt)"
        )
    stdout, stderr = sys.stdout, sys.stderr
    if stdout is not None:
        sys.stdout = Stdout(stdout)
    sys.stderr = Stderr(stderr)
    try:
        yield usable
    finally:
        sys.stdout, sys.stderr = stdout, stderr
        if closed_stderr:
            sys.stderr.close()
            sys.stderr = None


def from_stdout(error: BaseException) -> bool:
    """True for an error of writing to standard output (see :class:`Stdout`)."""
    return bool(getattr(error, "from_stdout", False))


def say_stream_or_memory_error(error: BaseException) -> int:
    """One line for a failed write to stdout or for memory run out; the exit code, 2."""
    if from_stdout(error):
        quiet_stdout()
        reason = getattr(error, "strerror", None) or error
        say(f"ilc-pin: error: cannot write to standard output: {reason}")
    else:
        say(
            "ilc-pin: error: out of memory (the machine's, or the process's own limit: ulimit "
            "-v); shorten the trial, lower the rate or run fewer trials (finished trials are "
            "kept; --resume continues a run)"
        )
    return 2


class OneLineParser(argparse.ArgumentParser):
    """argparse's parser whose refusals are one line, as every other error (not its usage)."""

    def error(self, message: str) -> NoReturn:
        """Say ``message`` in one line on stderr, pointing at the command's --help; exit 2."""
        command = self.prog.removeprefix("ilc-pin").strip()
        where = f"{command}: " if command else ""
        say(f"ilc-pin: error: {where}{message} (see {self.prog} --help)")
        sys.exit(2)


class BuildNotes(logging.Handler):
    """First-build messages on stderr, between progress-bar redraws."""

    def emit(self, record: logging.LogRecord) -> None:
        """Write ``record`` as one line."""
        from tqdm import tqdm

        tqdm.write(printable(f"ilc-pin: {record.getMessage()}"), file=sys.stderr)


def show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line on stderr, between progress-bar redraws."""
    from tqdm import tqdm

    tqdm.write(printable(f"ilc-pin: warning: {message}"), file=sys.stderr)
