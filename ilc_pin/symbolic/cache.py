"""Generated code on disk: the cache folder of an arm, CasADi files and compiled libraries.

Expensive symbolic generation happens once per arm structure. Functions are
saved as CasADi files in a folder keyed by a hash of the model structure
(inertias excluded: a perturbed copy of an arm shares its cache), the version
of the generated code and of CasADi; with a C compiler they are also compiled
to a shared library beside them. Every file is written under a temporary
name and renamed into place (:mod:`ilc_pin.atomic`), so concurrent builders
never see half a file.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import casadi as ca

from ..atomic import atomic_path
from ..errors import BuildError

SYMBOLIC_VERSION = "1"
"""Bumped whenever generated functions change, so that old caches are ignored."""

log = logging.getLogger("ilc_pin.build")
"""Says what a first build does and how long it took (the command line prints it)."""


@contextlib.contextmanager
def building(what: str, folder: Path, announce: bool = False, quiet: float = 0.5) -> Iterator[None]:
    """Log a build that happens once per arm structure: its start (if ``announce``) and end.

    The end is logged when the build took more than ``quiet`` seconds or was announced.
    """
    if announce:
        log.info("building %s, once for this arm (cached in %s) ...", what, folder)
    start = time.perf_counter()
    yield
    seconds = time.perf_counter() - start
    if announce or seconds > quiet:
        log.info("built %s in %.1f s (cached in %s)", what, seconds, folder)


def default_cache_dir() -> Path:
    """``$ILC_PIN_CACHE`` if set, else ``$XDG_CACHE_HOME/ilc-pin`` or ``~/.cache/ilc-pin``."""
    if "ILC_PIN_CACHE" in os.environ:
        return Path(os.environ["ILC_PIN_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ilc-pin"


def cache_folder(structure: str, cache_dir: str | Path | None = None) -> Path:
    """The cache folder of one arm structure (see :func:`~ilc_pin.model.structure.structure_hash`).

    Args:
        structure: The arm's structure hash.
        cache_dir: Cache root; default :func:`default_cache_dir`.
    """
    key = f"ilc-pin-symbolic-{SYMBOLIC_VERSION}|casadi-{ca.CasadiMeta.version()}|{structure}"
    folder = Path(cache_dir or default_cache_dir()) / hashlib.sha256(key.encode()).hexdigest()[:20]
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BuildError(f"cannot create the cache folder {folder}: {e}; set ILC_PIN_CACHE") from e
    return folder


def save_function(f: ca.Function, path: Path) -> None:
    """Save ``f`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        f.save(str(tmp))


def load_or_build(path: Path, build: Callable[[], ca.Function]) -> tuple[ca.Function, bool]:
    """The function saved at ``path``, or ``build()`` saved there; and whether it was built."""
    try:
        return ca.Function.load(str(path)), False
    except RuntimeError:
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
    functions: list[ca.Function], folder: Path, name: str, extra_c: str = ""
) -> Path:
    """Generate C for ``functions`` (plus ``extra_c``) and compile it to ``folder/name.so``.

    Raises:
        BuildError: No compiler, or the compiler failed.
    """
    compiler = c_compiler()
    target = folder / f"{name}.so"
    with tempfile.TemporaryDirectory(dir=folder) as tmp, atomic_path(target) as so:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        c_file = Path(gen.generate(tmp + os.sep))
        if extra_c:
            c_file.write_text(c_file.read_text() + extra_c)
        size = c_file.stat().st_size / 1e6
        cmd = [compiler, "-O1", "-shared", "-fPIC", "-o", str(so), str(c_file), "-lm"]
        what = f"{name} ({size:.1f} MB of generated C, with {Path(compiler).name})"
        with building(what, folder, announce=size > 0.5, quiet=0.0):  # a compile: always
            result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise BuildError(f"compiling {name} failed: {result.stderr.strip()[:500]}")
    return target


def load_compiled(
    functions: dict[str, ca.Function], folder: Path, name: str
) -> tuple[dict[str, ca.Function], bool]:
    """The compiled versions of ``functions`` and whether they had to be compiled now.

    The shared library ``folder/name.so`` is compiled once and reused after.

    Raises:
        BuildError: It could not be compiled or loaded.
    """
    so = folder / f"{name}.so"
    compiled_now = not so.exists()
    if compiled_now:
        compile_library(list(functions.values()), folder, name)
    try:
        return {k: ca.external(f.name(), str(so)) for k, f in functions.items()}, compiled_now
    except RuntimeError as e:
        raise BuildError(f"could not load the compiled library {so}: {e}") from e
