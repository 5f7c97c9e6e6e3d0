"""Shared fixtures: the arms every test runs on, a fresh cache per session, its compiler."""

from __future__ import annotations

import os
import pickle
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest
from filelock import FileLock

import ilc_pin

TEST_URDF = Path(__file__).parent / "urdf"
T = TypeVar("T")
PAPER_GRAVITY = (0.0, -9.81, 0.0)  # the paper's arm moves in a vertical plane


def run_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The temporary folder of this pytest run, shared by its parallel workers (pytest-xdist)."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if "PYTEST_XDIST_WORKER" in os.environ else root  # above each worker's own


def made_once(
    tmp_path_factory: pytest.TempPathFactory, name: str, make: Callable[[Path], T]
) -> tuple[Path, T]:
    """``make(folder)`` once per pytest run: its folder and (pickled) value, for every worker.

    A module-scoped fixture runs once in each parallel worker that runs one of
    its tests. For an expensive one (a whole sweep) the first worker makes it,
    under a lock; the others wait for it and read it back.
    """
    root = run_folder(tmp_path_factory)
    folder, value = root / name, root / f"{name}.pickle"
    with FileLock(str(root / f"{name}.lock")):
        if not value.exists():
            made = make(folder)
            value.write_bytes(pickle.dumps(made))
    return folder, pickle.loads(value.read_bytes())


@pytest.fixture(scope="session", autouse=True)
def fresh_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build every regressor from scratch once per test session.

    Parallel workers (pytest-xdist) share one folder: the cache's files are
    written atomically, so a worker reuses what another has built.
    """
    folder = run_folder(tmp_path_factory) / "ilc-pin-cache"
    folder.mkdir(exist_ok=True)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("ILC_PIN_CACHE", str(folder))
        yield folder


QUICK_COMPILE_ABOVE = 200_000
"""Generated C files larger than this [bytes] are compiled quickly in the tests.

The compiler's optimiser on the 1–2 MB closed loops (and the 0.2–0.8 MB
regressors and ticks) of the 5–7 joint arms is most of what their tests
cost: register allocation on one huge straight-line function. So a large
file is compiled by the Tiny C Compiler when there is one (``make test``
installs Debian's ``tcc``): fr3's 1.4 MB closed loop takes 0.05 s instead of
3.9 s at gcc ``-O0`` and 10.5 s at ``-O1``, and the eight learning arms of
``test_arms.py`` run their eight trials each in 28 s instead of 69 s, one
after the other. Without tcc, or for C that tcc refuses, gcc compiles it at
``-O0``. Either way it is the same C source, compiled without fast-math and,
on the baseline x86-64 target, without FMA contraction, so the numbers are
those of the ``-O1`` build bit for bit: the eight learning arms give
identical statuses and V, trial for trial, with tcc, gcc ``-O0`` and gcc
``-O1``. Every file of the paper's two-link arm (all below 200 kB), on which
most compiled-against-reference comparisons run, and the prediction kernel
keep the compiler and flags ilc-pin ships.
"""

_QUICK_CC = """#!/bin/sh
# Written by tests/conftest.py (quick_compiles): a large generated file is compiled quickly.
big=0
for a in "$@"; do
  case "$a" in
    *.c) if [ -f "$a" ] && [ "$(wc -c < "$a" | tr -d ' ')" -gt {limit} ]; then big=1; fi ;;
  esac
done
if [ "$big" = 1 ]; then
  for a in "$@"; do
    shift
    case "$a" in
      -O*) set -- "$@" -O0 ;;
      *) set -- "$@" "$a" ;;
    esac
  done
  # tcc first; C it cannot compile goes to the real compiler, whose errors are reported
  if [ -n "{tcc}" ] && "{tcc}" "$@" 2>/dev/null; then exit 0; fi
fi
exec "{compiler}" "$@"
"""


@pytest.fixture(scope="session", autouse=True)
def quick_compiles(tmp_path_factory: pytest.TempPathFactory):
    """``$CC`` for this session: the real compiler, but tcc or ``-O0`` for large files (see above).

    Subprocesses (the ``ilc-pin`` command runs) inherit it. Without a C
    compiler nothing changes: ilc-pin falls back to CasADi's virtual machine.
    ``ILC_PIN_TEST_SHIPPED_FLAGS=1`` compiles everything as ilc-pin ships it,
    large files with gcc ``-O1`` too.
    """
    from ilc_pin.errors import BuildError
    from ilc_pin.symbolic.cache import c_compiler

    try:
        compiler = c_compiler()
    except BuildError:
        compiler = None
    if compiler is None or os.environ.get("ILC_PIN_TEST_SHIPPED_FLAGS", "") not in ("", "0"):
        yield None
        return
    folder = tmp_path_factory.mktemp("cc")
    wrapper = folder / Path(compiler).name  # build messages still say "with gcc"
    tcc = shutil.which("tcc") or ""
    wrapper.write_text(_QUICK_CC.format(limit=QUICK_COMPILE_ABOVE, compiler=compiler, tcc=tcc))
    wrapper.chmod(0o755)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("CC", str(wrapper))
        yield wrapper


def load_arm(key: str) -> ilc_pin.Arm:
    """One of the arms the tests cover, by key."""
    if key == "two_link":
        return ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy", gravity=PAPER_GRAVITY)
    if key == "panda":
        return ilc_pin.Arm.from_robot("panda", "panda_hand", "xyz")
    if key == "ur5":
        return ilc_pin.Arm.from_robot("ur5", "tool0", "pose")
    if key == "prismatic_rpy":
        return ilc_pin.Arm.from_urdf(
            TEST_URDF / "prismatic_rpy.urdf", "tool", "xyz", gravity=(1.2, -0.7, -9.6)
        )
    raise KeyError(key)


ARMS = ["two_link", "panda", "ur5", "prismatic_rpy"]


@pytest.fixture(scope="session", params=ARMS)
def arm(request: pytest.FixtureRequest) -> ilc_pin.Arm:
    return load_arm(request.param)


@pytest.fixture(scope="session")
def two_link() -> ilc_pin.Arm:
    return load_arm("two_link")


def random_states(arm: ilc_pin.Arm, count: int = 20, seed: int = 7):
    """``count`` random (q, v, w, a) tuples within the joint limits."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = arm.random_configuration(rng)
        v, w, a = rng.normal(size=(3, arm.nv))
        yield q, v, w, a


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    """``max |a − b| / max(1, max |b|)``."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(1.0, np.abs(b).max()))


def two_link_closed_form(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
    """M, C, G of the paper's planar arm (Table 1), gravity −9.81 along y."""
    m1, m2, l1, l2, I1, I2 = 8.20, 8.50, 0.50, 0.40, 4.33e-2, 2.50e-2
    lc1, lc2, g = l1 / 2, l2 / 2, 9.81
    a1 = I1 + m1 * lc1**2 + I2 + m2 * (l1**2 + lc2**2)
    a2 = m2 * l1 * lc2
    a3 = I2 + m2 * lc2**2
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    M = np.array([[a1 + 2 * a2 * c2, a3 + a2 * c2], [a3 + a2 * c2, a3]])
    hh = -a2 * s2
    C = np.array([[hh * v[1], hh * (v[0] + v[1])], [-hh * v[0], 0.0]])
    G = np.array(
        [
            (m1 * lc1 + m2 * l1) * g * np.cos(q[0]) + m2 * lc2 * g * np.cos(q[0] + q[1]),
            m2 * lc2 * g * np.cos(q[0] + q[1]),
        ]
    )
    return M, C, G
