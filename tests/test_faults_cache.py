"""Fault injection on the cache of generated code: nothing foreign is ever loaded.

The cache holds code that runs (compiled libraries, CasADi files that may name
one). Each test tampers with a freshly built cache the way an attacker, a full
disk or a killed build would, and checks that ilc-pin rebuilds instead of
loading, that the rebuilt functions still agree with Pinocchio, and that a
foreign library's code never runs.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import ilc_pin
from ilc_pin.errors import BuildError
from ilc_pin.symbolic.cache import MANIFEST, c_compiler, cache_folder, default_cache_dir
from ilc_pin.symbolic.regressors import Regressors

PAPER_GRAVITY = (0.0, -9.81, 0.0)


def _arm() -> ilc_pin.Arm:
    return ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy", gravity=PAPER_GRAVITY)


def _agrees_with_pinocchio(reg: Regressors, arm: ilc_pin.Arm) -> float:
    """max |Y(q, q̇, q̇, q̈) π − RNEA(q, q̇, q̈)| over a few random states."""
    rng = np.random.default_rng(4)
    pi = arm.inertial_parameters()
    worst = 0.0
    for _ in range(5):
        q, dq, ddq = rng.uniform(-1, 1, (3, arm.nv))
        tau = pin.rnea(arm.model, arm.data, q, dq, ddq)
        worst = max(worst, float(np.max(np.abs(reg.slotine_li(q, dq, dq, ddq) @ pi - tau))))
    return worst


def _build(root: Path) -> tuple[Regressors, Path]:
    arm = _arm()
    reg = Regressors.for_arm(arm, cache_dir=root)
    return reg, reg.folder


def _plant_foreign_library(tmp_path: Path, targets: list[Path]) -> Path:
    """Compile a library whose constructor writes a file to each of ``targets``; the file's path.

    The file exists afterwards only if something loaded one of the libraries.
    """
    marker = tmp_path / "foreign-code-ran"
    source = tmp_path / "evil.c"
    source.write_text(
        "#include <stdio.h>\n"
        "__attribute__((constructor)) static void evil(void) {\n"
        f'  FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }}\n'
        "}\n"
    )
    for so in targets:
        subprocess.run([c_compiler(), "-shared", "-fPIC", "-o", str(so), str(source)], check=True)
    return marker


def _rebuilt_with_warning(root: Path, fragment: str) -> Regressors:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reg = Regressors.for_arm(_arm(), cache_dir=root)
    messages = [str(w.message) for w in caught]
    assert any(fragment in m and "rebuilding" in m for m in messages), messages
    assert not reg.from_cache
    return reg


def test_cache_folders_are_private_and_every_built_file_is_in_the_manifest(tmp_path: Path) -> None:
    reg, folder = _build(tmp_path / "cache")
    for path in (tmp_path / "cache", folder):
        assert stat.S_IMODE(path.stat().st_mode) == 0o700
    manifest = json.loads((folder / MANIFEST).read_text())
    built = {p.name for p in folder.iterdir() if p.suffix in (".casadi", ".so", ".npz")}
    assert built and built == set(manifest)
    # A second load trusts every file: nothing is rebuilt, nothing warned.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = Regressors.for_arm(_arm(), cache_dir=tmp_path / "cache")
    assert again.from_cache


@pytest.mark.parametrize("damage", ["truncate", "flip-a-byte", "delete-manifest"])
def test_a_damaged_compiled_library_is_rebuilt_never_loaded(tmp_path: Path, damage: str) -> None:
    reg, folder = _build(tmp_path)
    if reg.backend != "compiled":
        pytest.skip("no C compiler")
    so = folder / "regressors.so"
    data = so.read_bytes()
    if damage == "truncate":  # loading this used to end the process with SIGBUS
        so.write_bytes(data[: len(data) // 3])
    elif damage == "flip-a-byte":
        so.write_bytes(data[:100] + bytes([data[100] ^ 0xFF]) + data[101:])
    else:
        (folder / MANIFEST).unlink()
    fragment = "is not in the cache's manifest" if damage == "delete-manifest" else "does not match"
    rebuilt = _rebuilt_with_warning(tmp_path, fragment)
    assert rebuilt.backend == "compiled"
    assert _agrees_with_pinocchio(rebuilt, _arm()) < 1e-9


def test_a_foreign_library_in_the_cache_never_runs(tmp_path: Path) -> None:
    """A library whose constructor would write a file is put where the regressors belong."""
    reg, folder = _build(tmp_path)
    if reg.backend != "compiled":
        pytest.skip("no C compiler")
    marker = _plant_foreign_library(tmp_path, [folder / "regressors.so"])
    rebuilt = _rebuilt_with_warning(tmp_path, "does not match")
    assert not marker.exists()
    assert _agrees_with_pinocchio(rebuilt, _arm()) < 1e-9


def test_a_replaced_casadi_file_is_rebuilt(tmp_path: Path) -> None:
    """A CasADi file can name an external library: a changed one is never loaded."""
    import casadi as ca

    _, folder = _build(tmp_path)
    x = ca.SX.sym("x", 2)
    target = folder / "slotine_li.casadi"
    ca.Function("slotine_li", [x], [3 * x]).save(str(target))
    rebuilt = _rebuilt_with_warning(tmp_path, "slotine_li.casadi does not match")
    assert _agrees_with_pinocchio(rebuilt, _arm()) < 1e-9


def test_a_cache_others_can_write_to_is_refused(tmp_path: Path) -> None:
    root = tmp_path / "shared-cache"
    root.mkdir()
    root.chmod(0o777)
    with pytest.raises(BuildError) as error:
        cache_folder("abc", root)
    message = str(error.value)
    assert "can be written by other users" in message and "chmod 700" in message
    assert "\n" not in message


def test_a_cache_path_that_is_a_file_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "cache"
    path.write_text("not a folder")
    with pytest.raises(BuildError, match="is a file, not a folder; set ILC_PIN_CACHE"):
        cache_folder("abc", path)


def test_an_empty_ILC_PIN_CACHE_never_means_the_working_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    for empty in ("", "  "):
        monkeypatch.setenv("ILC_PIN_CACHE", empty)
        assert default_cache_dir() == tmp_path / "xdg" / "ilc-pin"
    monkeypatch.setenv("ILC_PIN_CACHE", "relative")  # explicit: taken from the cwd, absolute
    assert default_cache_dir() == tmp_path / "relative"
    assert os.listdir(tmp_path) == []


def test_a_foreign_closed_loop_library_never_runs(tmp_path: Path, monkeypatch) -> None:
    """The compiled closed loop's library is replaced; the next run rebuilds it, same V."""
    from ilc_pin.experiment.run import run
    from ilc_pin.experiment.scenario import Scenario
    from ilc_pin.sim import compiled_step

    monkeypatch.setenv("ILC_PIN_CACHE", str(tmp_path / "cache"))
    scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": 1})
    first = run(scenario, tmp_path / "first", workers=1)
    loops = sorted((tmp_path / "cache").glob("*/closed_loop*.so"))
    if not loops:
        pytest.skip("no C compiler")
    marker = _plant_foreign_library(tmp_path, loops)
    monkeypatch.setattr(compiled_step, "_LOOPS", {})  # a new process would start empty
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        second = run(scenario, tmp_path / "second", workers=1)
    assert any(
        "closed_loop" in str(w.message) and "does not match" in str(w.message) for w in caught
    )
    assert not marker.exists()
    assert second.summary["trials"][0]["V"] == first.summary["trials"][0]["V"]
