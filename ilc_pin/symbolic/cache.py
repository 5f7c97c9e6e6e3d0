"""Generated code on disk: the cache folder of an arm, CasADi files and compiled libraries.

Expensive symbolic generation happens once per arm structure. Functions are
saved as CasADi files in a folder keyed by a hash of the model structure
(inertias excluded: a perturbed copy of an arm shares its cache), the version
of the generated code and of CasADi; with a C compiler they are also compiled
to a shared library beside them. Every file is written under a temporary
name and renamed into place (:mod:`ilc_pin.atomic`), so concurrent builders
never see half a file.

The cache holds code that ilc-pin runs, so nothing in it is trusted that
ilc-pin did not write:

* every file ilc-pin builds is recorded, with its SHA-256 and the key of the
  model it was built for, in the folder's ``manifest.json``; a file is
  loaded only if its hash matches the record and its key is the folder's
  (another arm's folder, manifest and all, put in place of this one's is
  rebuilt, not loaded).
  A missing record, a truncated, changed or foreign file is rebuilt with a
  warning, never loaded (a CasADi file can name an external library, and a
  shared library runs code when it is loaded);
* cache folders are created private (``0700``); a cache root or arm folder
  that other users can write to, or that belongs to another user, is
  refused in one line;
* an empty ``ILC_PIN_CACHE`` means "not set", and an empty or relative
  ``HOME`` or ``XDG_CACHE_HOME`` is not used: the cache never lands in the
  working directory or in ``/`` by accident. A root that is a symbolic link
  to a folder is that folder.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import logging
import os
import shutil
import stat
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TypeVar

import casadi as ca
from filelock import FileLock, Timeout

from ..atomic import atomic_path, checked_path, file_hash, write_json
from ..errors import BuildError

T = TypeVar("T")

SYMBOLIC_VERSION = "3"
"""Bumped whenever generated functions change, so that old caches are ignored."""

log = logging.getLogger("ilc_pin.build")
"""Says what a first build does and how long it took (the command line prints it)."""


@contextlib.contextmanager
def building(
    what: str, folder: Path, announce: bool = False, quiet: float = 0.5, done: str = "built"
) -> Iterator[None]:
    """Log a build that happens once per arm structure: its start (if ``announce``) and end.

    The end is logged when the build took more than ``quiet`` seconds or was
    announced, as ``done`` (``"derived"`` for the symbolic step that precedes a
    compile, so that its line does not read as the compile's end).
    """
    if announce:
        log.info("building %s, once for this arm (cached in %s) ...", what, folder)
    start = time.perf_counter()
    yield
    seconds = time.perf_counter() - start
    if announce or seconds > quiet:
        log.info("%s %s in %.1f s (cached in %s)", done, what, seconds, folder)


def default_cache_dir() -> Path:
    """The cache root: ``$ILC_PIN_CACHE`` if set and not empty, else the user's cache.

    The user's cache is ``$XDG_CACHE_HOME/ilc-pin`` or ``~/.cache/ilc-pin``. A
    relative path is taken from the working directory at the time of the call
    and made absolute.
    """
    chosen = os.environ.get("ILC_PIN_CACHE", "").strip()
    if chosen:
        return Path(chosen).expanduser().absolute()
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    if base and Path(base).is_absolute():  # the XDG rule: a relative one is ignored
        return Path(base) / "ilc-pin"
    return _home() / ".cache" / "ilc-pin"


def _home() -> Path:
    """The user's home folder: ``$HOME`` if absolute, else the password database's.

    Raises:
        BuildError: Neither names a home folder other than ``/``.
    """
    home = os.environ.get("HOME", "").strip()
    if not (home and Path(home).is_absolute()):
        try:
            import pwd

            home = pwd.getpwuid(os.getuid()).pw_dir
        except (ImportError, KeyError, OSError):
            home = ""
    if not home or not Path(home).is_absolute() or Path(home) == Path("/"):
        raise BuildError(
            f"no home folder to keep the cache in (HOME is {os.environ.get('HOME')!r}); set "
            "ILC_PIN_CACHE (or HOME) to a folder of your own"
        )
    return Path(home)


def private_folder(folder: Path, follow: bool = False) -> Path:
    """Create ``folder`` (and missing parents) as ``0700``; refuse one that others can write.

    With ``follow`` (the cache root) a symbolic link to a folder is that
    folder, checked as itself; otherwise a link is refused.

    Raises:
        BuildError: It cannot be created, is not a folder, belongs to another
            user, or can be written by the group or by everyone.
    """
    hint = "set ILC_PIN_CACHE to a folder of your own"
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        if follow:
            folder = folder.resolve()
        info = folder.lstat()
    except FileExistsError:
        raise BuildError(f"the cache path {folder} is a file, not a folder; {hint}") from None
    except OSError as e:
        raise BuildError(f"cannot create the cache folder {folder}: {e.strerror}; {hint}") from e
    if stat.S_ISLNK(info.st_mode):
        raise BuildError(
            f"the cache path {folder} is a symbolic link (to {os.readlink(folder)}), not a "
            f"folder; remove it, or {hint}"
        )
    if not stat.S_ISDIR(info.st_mode):
        raise BuildError(f"the cache path {folder} is not a folder; {hint}")
    if hasattr(os, "getuid") and info.st_uid != os.getuid():
        raise BuildError(
            f"the cache folder {folder} belongs to another user (uid {info.st_uid}); code in it "
            f"would run as you. {hint}"
        )
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise BuildError(
            f"the cache folder {folder} can be written by other users (mode "
            f"{stat.S_IMODE(info.st_mode):o}), so code in it could be replaced; run "
            f"chmod 700 {folder} or {hint}"
        )
    return folder


def cache_folder(structure: str, cache_dir: str | Path | None = None) -> Path:
    """The cache folder of one arm structure (see :func:`~ilc_pin.model.structure.structure_hash`).

    Both the cache root and the arm's folder are private (:func:`private_folder`).

    Args:
        structure: The arm's structure hash.
        cache_dir: Cache root; default :func:`default_cache_dir`.
    """
    key = f"ilc-pin-symbolic-{SYMBOLIC_VERSION}|casadi-{ca.CasadiMeta.version()}|{structure}"
    chosen = None if cache_dir is None else checked_path(cache_dir, "cache_dir").absolute()
    root = private_folder(chosen or default_cache_dir(), follow=True)
    folder = private_folder(root / key_name(key))
    _KEYS[folder] = key
    return folder


def key_name(key: str) -> str:
    """The name of the cache folder of a model's key."""
    return hashlib.sha256(key.encode()).hexdigest()[:20]


_KEYS: dict[Path, str] = {}
"""The key of every cache folder this process has asked for (:func:`cache_folder`)."""


def _key_of(folder: Path) -> str:
    """The key of the model ``folder`` holds code for: as asked for, else as its name says."""
    return _KEYS.get(folder, f"name:{folder.name}")


def _belongs(folder: Path, key: object) -> bool:
    """True if a manifest's ``key`` is that of the model ``folder`` is for."""
    if not isinstance(key, str):
        return False
    expected = _key_of(folder)
    if expected.startswith("name:"):  # a folder not asked for here: its name is its key's hash
        return key_name(key) == folder.name
    return key == expected


MANIFEST = "manifest.json"
"""The record, in each arm folder, of every file ilc-pin built there: its SHA-256 and model key."""


MAX_CACHE_FILE_BYTES = 2**30
"""A cache file larger than this is not one ilc-pin built (a 7-joint arm's library: 20 MB)."""

MAX_MANIFEST_BYTES = 16 * 2**20
"""A manifest larger than this is damaged (an arm's lists a few dozen files, a few kB)."""


def _manifest(folder: Path) -> dict[str, dict[str, str]]:
    path = folder / MANIFEST
    try:
        if not path.is_file() or path.stat().st_size > MAX_MANIFEST_BYTES:
            return {}
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict):
        return {}
    return {
        k: v
        for k, v in data.items()
        if isinstance(v, dict) and isinstance(v.get("sha256"), str) and "key" in v
    }


@contextlib.contextmanager
def _manifest_lock(folder: Path) -> Iterator[None]:
    try:
        with FileLock(str(folder / ".manifest.lock"), timeout=60):
            yield
    except Timeout:
        raise BuildError(
            f"the cache folder {folder} stayed locked for 60 s; another ilc-pin may hang there"
        ) from None


@contextlib.contextmanager
def built_file(path: Path) -> Iterator[Path]:
    """A temporary path to build ``path`` in; renamed into place and recorded in the manifest.

    The hash is recorded and the file renamed under the folder's lock, so a
    reader never sees a built file without its record. If the block raises,
    nothing is left behind.
    """

    def record_and_replace(tmp: Path, target: Path) -> None:
        with _manifest_lock(target.parent):
            manifest = _manifest(target.parent)
            key = _key_of(target.parent)
            manifest[target.name] = {"sha256": file_hash(tmp), "key": key}
            write_json(target.parent / MANIFEST, manifest)
            os.replace(tmp, target)

    with atomic_path(path, commit=record_and_replace) as tmp:
        yield tmp


def trusted_bytes(path: Path) -> bytes | None:
    """The bytes of ``path`` if ilc-pin built it and it is unchanged since, else None.

    The file is read once and that copy is hashed, so what the caller loads is
    exactly what was checked. A file that exists but does not match the
    manifest is reported with a warning; the caller rebuilds it.
    """
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_CACHE_FILE_BYTES:
            raise OSError(errno.EINVAL, "not a regular file of a plausible size", str(path))
        data = path.read_bytes()
    except OSError as e:
        if e.errno == errno.EINVAL:  # a pipe, a device or a giant: never read, rebuilt
            warnings.warn(
                f"cache file {path} is not a regular file of at most "
                f"{MAX_CACHE_FILE_BYTES // 2**20} MiB (a pipe, a device or a link to one); "
                "rebuilding it instead of loading it",
                stacklevel=3,
            )
        return None
    with _manifest_lock(path.parent):
        entry = _manifest(path.parent).get(path.name)
    if entry is None:
        why = "is not in the cache's manifest"
    elif not _belongs(path.parent, entry["key"]):
        why = "was built for another model (its manifest names another key)"
    elif hashlib.sha256(data).hexdigest() != entry["sha256"]:
        why = "does not match its hash"
    else:
        return data
    if entry is None and path.parent in _unlisted:
        return None  # a manifest damaged or gone fails every file of the folder: said once
    others = ""
    if entry is None:
        _unlisted.add(path.parent)
        others = "; the folder's other files missing from it are rebuilt without a further word"
    warnings.warn(
        f"cache file {path} {why} (changed, truncated, moved or not written by ilc-pin); "
        f"rebuilding it instead of loading it{others}",
        stacklevel=3,
    )
    return None


_unlisted: set[Path] = set()
"""The cache folders where this process said that a file is not in the manifest."""


@contextlib.contextmanager
def private_copy(path: Path, data: bytes) -> Iterator[Path]:
    """``data`` written to a fresh private file named like ``path``, removed after the block.

    Loaders open the copy, not the cache file: a change to the cache file
    after the check (or while a library is mapped) cannot reach them.
    """
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".load-") as tmp:
        copy = Path(tmp) / path.name
        copy.write_bytes(data)
        yield copy


def load_trusted(path: Path, load: Callable[[Path], T]) -> T | None:
    """``load`` applied to a private copy of ``path`` if it is trusted; None otherwise.

    Also None when ``load`` raises ``RuntimeError``, ``OSError``, ``ValueError``
    or ``KeyError`` (a file this version of CasADi, NumPy or the system loader
    cannot read).
    """
    data = trusted_bytes(path)
    if data is None:
        return None
    try:
        with private_copy(path, data) as copy:
            return load(copy)
    except (RuntimeError, OSError, ValueError, KeyError):
        return None


def save_function(f: ca.Function, path: Path) -> None:
    """Save ``f`` to ``path`` atomically and record it as built."""
    with built_file(path) as tmp:
        f.save(str(tmp))


def load_function(path: Path) -> ca.Function | None:
    """The function saved at ``path`` if it is trusted (:func:`trusted_bytes`) and loads."""
    return load_trusted(path, lambda copy: ca.Function.load(str(copy)))


def load_or_build(path: Path, build: Callable[[], ca.Function]) -> tuple[ca.Function, bool]:
    """The function saved at ``path``, or ``build()`` saved there; and whether it was built."""
    f = load_function(path)
    if f is not None:
        return f, False
    with building(path.stem.replace("_", " "), path.parent):
        f = build()
    save_function(f, path)
    return f, True


def c_compiler() -> str:
    """The C compiler: ``$CC`` if set, else ``gcc`` or ``cc``.

    Raises:
        BuildError: If there is none.
    """
    compiler = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if compiler is None:
        raise BuildError("no C compiler found (set CC, or use backend='vm')")
    return compiler


def compile_library(
    functions: list[ca.Function],
    folder: Path,
    name: str,
    extra_c: str = "",
    flags: Sequence[str] = (),
) -> Path:
    """Generate C for ``functions`` (plus ``extra_c``) and compile it to ``folder/name.so``.

    ``flags`` go to the compiler after the source (include folders, libraries to link).

    Raises:
        BuildError: No compiler, or the compiler failed.
    """
    compiler = c_compiler()
    target = folder / f"{name}.so"
    with tempfile.TemporaryDirectory(dir=folder) as tmp, built_file(target) as so:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        c_file = Path(gen.generate(tmp + os.sep))
        if extra_c:
            c_file.write_text(c_file.read_text() + extra_c)
        size = c_file.stat().st_size / 1e6
        cmd = [compiler, "-O1", "-shared", "-fPIC", "-o", str(so), str(c_file), *flags, "-lm"]
        what = f"{name} ({size:.1f} MB of generated C, with {Path(compiler).name})"
        with building(what, folder, announce=size > 0.5, quiet=0.0):  # a compile: always
            result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise BuildError(f"compiling {name} failed: {compiler_summary(result.stderr)}")
    return target


def compiler_summary(stderr: str) -> str:
    """The first error line of a compiler's output (one line for a message)."""
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    errors = [line for line in lines if "error" in line.lower()] or lines or ["no output"]
    return errors[0][:300]


def load_compiled(
    functions: dict[str, ca.Function], folder: Path, name: str
) -> tuple[dict[str, ca.Function], bool]:
    """The compiled versions of ``functions`` and whether they had to be compiled now.

    The shared library ``folder/name.so`` is compiled once and reused after,
    as long as it is trusted (:func:`trusted_bytes`).

    Raises:
        BuildError: It could not be compiled or loaded.
    """

    def external(so: Path) -> dict[str, ca.Function]:
        return {k: ca.external(f.name(), str(so)) for k, f in functions.items()}

    return load_or_compile(
        folder / f"{name}.so",
        external,
        lambda: compile_library(list(functions.values()), folder, name),
    )


def load_or_compile(
    so: Path, load: Callable[[Path], T], compile: Callable[[], object]
) -> tuple[T, bool]:
    """``load`` of the trusted library ``so``, compiled first if it is missing or untrusted.

    Returns:
        What ``load`` gave, and whether the library had to be compiled now.

    Raises:
        BuildError: It could not be compiled, or the library just built does not load.
    """
    loaded = load_trusted(so, load)
    if loaded is not None:
        return loaded, False
    compile()
    loaded = load_trusted(so, load)
    if loaded is None:
        raise BuildError(f"could not load the compiled library {so} just built")
    return loaded, True
