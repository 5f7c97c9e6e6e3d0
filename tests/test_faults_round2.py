"""Hostile inputs and faults, round 2: a run tied to its inputs, outputs that stay in place.

Each test is a row of ``docs/reliability.md``. The runs are of the ideal
plant (a trial takes milliseconds), in this process where that is enough.
"""

from __future__ import annotations

import hashlib
import importlib.util
import io
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import ilc_pin
from ilc_pin.app.arm_geometry import ArmGeometry
from ilc_pin.app.cli import main
from ilc_pin.app.figures_canvas import new_figure
from ilc_pin.app.figures_common import save
from ilc_pin.app.sweep import Sweep
from ilc_pin.app.sweep_runs import run_sweep
from ilc_pin.atomic import write_text
from ilc_pin.errors import ConfigError, InputError, ResultsError, URDFError
from ilc_pin.experiment import limits
from ilc_pin.experiment.folders import FolderLock
from ilc_pin.experiment.logs import read_log
from ilc_pin.experiment.results import LOCK, claim_folder, read_summary
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.sim import rollout as rollout_module
from ilc_pin.sim.rollout import Rollout
from ilc_pin.symbolic.cache import cache_folder, default_cache_dir
from ilc_pin.symbolic.regressors import Regressors

SHIPPED = Path(ilc_pin.__file__).resolve().parent.parent / "urdf" / "two_link_planar.urdf"
MESH = '<visual><geometry><mesh filename="part.stl"/></geometry></visual>'


def _arm_files(tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the two-link arm whose first link draws a mesh, and that mesh."""
    urdf = tmp_path / "arm" / "arm.urdf"
    urdf.parent.mkdir()
    text = SHIPPED.read_text()
    urdf.write_text(text.replace('<link name="link1">', f'<link name="link1">{MESH}', 1))
    mesh = urdf.parent / "part.stl"
    mesh.write_bytes(b"solid part\nendsolid part\n")
    return urdf, mesh


def _scenario(urdf: Path | None = None, trials: int = 2) -> Scenario:
    overrides: dict = {"learning.plant": "ideal", "learning.trials": trials}
    if urdf is not None:
        overrides["arm.urdf"] = str(urdf)
    return Scenario.load("paper-s1-ks100").with_overrides(**overrides)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _err_line(capsys) -> str:
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("ilc-pin: error: "), lines
    return lines[0]


def test_resume_refuses_a_changed_urdf_or_mesh_and_honours_more_trials(tmp_path: Path) -> None:
    urdf, mesh = _arm_files(tmp_path)
    folder = tmp_path / "run"
    run(_scenario(urdf), folder)
    inputs = read_summary(folder)["inputs"]
    assert inputs[str(urdf)] == _sha(urdf) and inputs[str(mesh)] == _sha(mesh)  # hashlib's own
    before = (folder / "summary.json").read_bytes()
    for path, edit in ((mesh, b"solid other\n"), (urdf, SHIPPED.read_bytes())):
        kept = path.read_bytes()
        path.write_bytes(edit)
        with pytest.raises(ResultsError, match=f"{path} was changed since the run"):
            run(_scenario(urdf, trials=3), folder, resume=True)
        assert (folder / "summary.json").read_bytes() == before  # nothing written
        path.write_bytes(kept)
    mesh.unlink()
    with pytest.raises(ResultsError, match=f"{mesh} is gone"):
        run(_scenario(urdf, trials=3), folder, resume=True)
    mesh.write_bytes(b"solid part\nendsolid part\n")
    resumed = run(_scenario(urdf, trials=3), folder, resume=True)
    whole = run(_scenario(urdf, trials=3), tmp_path / "whole")  # one run of the same budget
    assert resumed.summary["trials_used"] == 3
    assert [r["theta"] for r in resumed.summary["trials"]] == [
        r["theta"] for r in whole.summary["trials"]
    ]
    with pytest.raises(ResultsError, match="already has 3 trials"):
        run(_scenario(urdf, trials=2), folder, resume=True)


def test_an_environment_type_of_the_users_own_file_is_an_input(tmp_path: Path, monkeypatch):
    module = tmp_path / "my_field.py"
    module.write_text(
        "from ilc_pin.environments import DivergentField, register_environment\n\n\n"
        "@register_environment('round2_field')\nclass Field(DivergentField):\n    pass\n"
    )
    spec = importlib.util.spec_from_file_location("round2_field", module)
    assert spec is not None and spec.loader is not None
    imported = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "round2_field", imported)  # as an import of it would
    spec.loader.exec_module(imported)
    scenario = _scenario(trials=1).with_overrides(**{"environment.type": "round2_field"})
    folder = tmp_path / "run"
    run(scenario, folder)
    assert read_summary(folder)["inputs"][str(module)] == _sha(module)
    module.write_text(module.read_text() + "# another field\n")
    with pytest.raises(ResultsError, match=f"{module} was changed since the run"):
        run(scenario.with_overrides(**{"learning.trials": 2}), folder, resume=True)


def test_resume_refuses_the_options_it_cannot_honour(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "run"
    assert main(["run", "--plant", "ideal", "--trials", "1", "--out", str(folder),
                 "--no-plots", "--no-viewer-html"]) == 0  # fmt: skip
    capsys.readouterr()
    before = (folder / "summary.json").read_bytes()
    refused = {
        "--set": ["--set", "cost.Q=2"],
        "--plant": ["--plant", "arm"],
        "--urdf": ["--urdf", str(SHIPPED)],
        "--out": ["--out", str(tmp_path / "elsewhere")],
        "a scenario name": ["paper-s1-ks10"],
        "--config": ["--config", "x.toml"],
    }
    for name, extra in refused.items():
        assert main(["run", "--resume", str(folder), "--trials", "2", *extra]) == 2
        assert f"so {name} cannot be honoured" in _err_line(capsys)
        assert (folder / "summary.json").read_bytes() == before
    assert not (tmp_path / "elsewhere").exists()
    inside = folder / "trials" / "mine"  # a new run among the records of this one
    assert main(["run", "--plant", "ideal", "--trials", "1", "--out", str(inside)]) == 2
    assert "is inside the records of the run in" in _err_line(capsys) and not inside.exists()
    assert main(["run", "--resume", str(folder), "--trials", "2", "--no-plots",
                 "--no-viewer-html"]) == 0  # fmt: skip
    assert read_summary(folder)["trials_used"] == 2


def test_view_never_writes_over_a_file_of_the_run(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "run"
    run(_scenario(), folder)
    (folder / "viewer.html").write_text("the run's page")
    (tmp_path / "link.html").symlink_to(folder / "summary.json")
    files = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    for option, target in (
        ("--html", folder / "summary.json"),
        ("--html", folder / "viewer.html"),
        ("--gif", folder / "trials" / "001.npz"),
        ("--gif", folder / "trials" / "new.gif"),
        ("--html", tmp_path / "link.html"),
    ):
        assert main(["view", str(folder), option, str(target)]) == 2
        assert "of the run in" in _err_line(capsys)
        assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == files


def test_resume_never_writes_through_a_planted_link(tmp_path: Path) -> None:
    folder, outside = tmp_path / "run", tmp_path / "outside"
    run(_scenario(trials=1), folder)
    shutil.move(folder / "trials", outside)
    (folder / "trials").symlink_to(outside)
    with pytest.raises(ResultsError, match="is a symbolic link"):
        run(_scenario(trials=2), folder, resume=True)
    assert sorted(p.name for p in outside.iterdir()) == ["001.npz"]
    victim = tmp_path / "victim.png"
    victim.write_bytes(b"not a figure")
    (folder / "learning.png").symlink_to(victim)  # a figure's name planted as a link
    save(new_figure(2, 2), folder / "learning.png")
    assert victim.read_bytes() == b"not a figure" and not (folder / "learning.png").is_symlink()
    assert (folder / "learning.png").read_bytes().startswith(b"\x89PNG")


def _two_link(gravity: tuple[float, float, float]) -> ilc_pin.Arm:
    return ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy", gravity=gravity)


def _rnea_error(reg: Regressors, arm: ilc_pin.Arm) -> float:
    q, dq, ddq = np.random.default_rng(5).uniform(-1, 1, (3, arm.nv))
    tau = pin.rnea(arm.model, arm.data, q, dq, ddq)
    return float(np.max(np.abs(reg.slotine_li(q, dq, dq, ddq) @ arm.inertial_parameters() - tau)))


def test_a_cache_folder_of_another_model_is_rebuilt_not_loaded(tmp_path: Path) -> None:
    ours, theirs = _two_link((0.0, -9.81, 0.0)), _two_link((0.0, 0.0, -9.81))
    foreign = Regressors.for_arm(theirs, backend="vm", cache_dir=tmp_path)
    assert _rnea_error(foreign, ours) > 1.0  # its functions are wrong for our arm
    folder = cache_folder(ours.model_hash(), tmp_path)
    shutil.rmtree(folder)
    shutil.copytree(foreign.folder, folder)  # the whole folder, manifest and all
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reg = Regressors.for_arm(ours, backend="vm", cache_dir=tmp_path)
    assert any("was built for another model" in str(w.message) for w in caught)
    assert not reg.from_cache and _rnea_error(reg, ours) < 1e-9
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # its own files now: loaded without a word
        assert Regressors.for_arm(ours, backend="vm", cache_dir=tmp_path).from_cache


def test_the_cache_root_never_lands_in_slash_and_follows_a_link(
    tmp_path: Path, monkeypatch
) -> None:
    import pwd

    monkeypatch.delenv("ILC_PIN_CACHE", raising=False)
    monkeypatch.setenv("HOME", "")
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # ignored, as the XDG rule says
    home = Path(pwd.getpwuid(os.getuid()).pw_dir)
    assert default_cache_dir() == home / ".cache" / "ilc-pin" != Path("/.cache/ilc-pin")
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    (tmp_path / "link").symlink_to(real)
    folder = cache_folder("abc", tmp_path / "link")
    assert folder.parent == real and folder.is_dir()
    planted = real / "planted"
    (tmp_path / "elsewhere").mkdir(mode=0o700)
    planted.symlink_to(tmp_path / "elsewhere")
    monkeypatch.setattr("ilc_pin.symbolic.cache.key_name", lambda key: "planted")
    with pytest.raises(ilc_pin.IlcPinError, match="is a symbolic link"):
        cache_folder("abc", real)


def test_every_input_has_a_size_limit_checked_before_it_is_read(
    tmp_path: Path, monkeypatch
) -> None:
    huge = tmp_path / "huge.urdf"
    with open(huge, "wb") as f:
        f.truncate(3 * 2**30)  # sparse: no disk, and read it would take 3 GiB
    with pytest.raises(URDFError, match="larger than 32 MiB") as info:
        ilc_pin.Arm.from_urdf(huge)
    assert "\n" not in str(info.value)
    folder = tmp_path / "run"
    result = run(_scenario(trials=1), folder)
    monkeypatch.setattr(rollout_module, "MAX_ROLLOUT_BYTES", 1000)
    with pytest.raises(ilc_pin.IlcPinError, match="of arrays, more than"):
        Rollout.load(folder / "trials" / "001.npz")
    with open(folder / "summary.json", "r+b") as f:
        f.truncate(limits.MAX_SUMMARY_BYTES + 1)
    with pytest.raises(ResultsError, match="larger than 64 MiB"):
        read_summary(folder)
    urdf, mesh = _arm_files(tmp_path)
    with open(mesh, "wb") as f:
        f.truncate(limits.MAX_MESH_BYTES + 1)
    with pytest.warns(UserWarning, match="larger than 256 MiB, the most the viewer reads"):
        assert ArmGeometry(ilc_pin.Arm.from_urdf(urdf, "ee", "xy")).skeleton
    log = tmp_path / "log.csv"
    with open(log, "wb") as f:
        f.truncate(limits.MAX_LOG_BYTES + 1)
    with pytest.raises(InputError, match="above the 256 MiB a trial's log may be"):
        read_log(log, result.setup)


def test_the_memory_budget_respects_the_process_limit() -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    status = Path("/proc/self/status").read_text()
    used = next(int(line.split()[1]) * 1024 for line in status.splitlines() if "VmSize" in line)
    try:
        resource.setrlimit(resource.RLIMIT_AS, (used + 2**30, hard))
        budget = limits.memory_budget()
        with pytest.raises(ConfigError, match="ulimit -v"):
            _scenario(trials=1).with_overrides(**{"task_trajectory.duration": 5000.0})
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    assert 0.3 * 2**30 < budget <= 0.5 * 2**30  # half of the 1 GiB left, less what grew since
    assert limits.memory_budget() > budget


def test_output_survives_any_encoding_a_closed_or_full_stdout(monkeypatch, capsys) -> None:
    ascii_out = io.TextIOWrapper(io.BytesIO(), encoding="ascii")
    monkeypatch.setattr(sys, "stdout", ascii_out)
    assert main(["scenarios"]) == 0
    ascii_out.flush()
    assert "\\xa7" in ascii_out.buffer.getvalue().decode("ascii")  # the paper's § as an escape
    monkeypatch.setattr(sys, "stdout", None)  # as Python sets it when descriptor 1 is closed
    assert main(["scenarios"]) == 2
    assert "standard output is closed" in _err_line(capsys)
    with open("/dev/full", "w") as full:
        monkeypatch.setattr(sys, "stdout", full)
        assert main(["scenarios"]) == 2
        assert "cannot write to standard output: No space left" in _err_line(capsys)

    out = io.StringIO()
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.setattr(sys, "stderr", None)  # closed: nothing can be said, the exit code tells
    assert main(["info", str(SHIPPED.parent / "missing.urdf")]) == 2
    assert out.getvalue() == "" and sys.stderr is None  # not said on stdout instead
    monkeypatch.undo()

    def out_of_memory(args) -> int:
        raise MemoryError

    monkeypatch.setattr(sys, "stdout", io.StringIO())
    monkeypatch.setattr("ilc_pin.app.cli._scenarios", out_of_memory)  # bound as the parser is made
    assert main(["scenarios"]) == 2
    assert "out of memory" in _err_line(capsys)


def _urdf_with(tmp_path: Path, old: str, new: str) -> Path:
    text = SHIPPED.read_text()
    assert old in text
    path = tmp_path / f"arm{len(list(tmp_path.iterdir()))}.urdf"
    path.write_text(text.replace(old, new, 1))
    return path


def test_degenerate_joints_dangling_mimics_and_huge_masses_name_the_element(tmp_path: Path) -> None:
    limit = 'lower="-3.14159" upper="3.14159"'
    cases = {
        (limit, 'lower="0.5" upper="0.5"'): "joint 'joint1' on the chain to 'ee' has lower limit",
        ('<axis xyz="0 0 1"/>', '<axis xyz="0 0 1"/><mimic joint="nope"/>'): "joint 'joint1' "
        "mimics 'nope', which is not a joint",
        ('<axis xyz="0 0 1"/>', '<axis xyz="0 0 1"/><mimic joint="joint1"/>'): "mimics itself",
        ('value="8.20"', 'value="1e308"'): "mass of 1e+308 kg, above",
        ('izz="4.33e-2"', 'izz="1e308"'): "izz of link 'link1' is 1e+308",
        ('<origin xyz="0.25 0 0"', '<origin xyz="1e300 0 0"'): "beyond 1e+06 m",
        ('<axis xyz="0 0 1"/>', '<axis xyz="0 0 1e308"/>'): "has axis '0 0 1e308'",
    }
    for (old, new), fragment in cases.items():
        path = _urdf_with(tmp_path, old, new)
        with warnings.catch_warnings(), np.errstate(all="raise"):
            warnings.simplefilter("error")  # no NumPy overflow warning before the error
            with pytest.raises(URDFError) as info:
                ilc_pin.Arm.from_urdf(path, "ee", "xy")
        message = str(info.value)
        assert fragment in message and "\n" not in message and message.startswith(f"{path}:")
    narrow = _urdf_with(tmp_path, limit, 'lower="0.5" upper="0.5001"')  # narrow, but it moves
    assert ilc_pin.Arm.from_urdf(narrow, "ee", "xy").nv == 2


def test_byte_order_marks_are_accepted_in_scenario_sweep_and_urdf_files(tmp_path: Path) -> None:
    shipped = Path(ilc_pin.__file__).resolve().parent
    for kind, source in (("scenario", "scenarios/paper-s1-ks100"), ("sweep", "sweeps/paper-s1")):
        marked = tmp_path / f"{kind}.toml"
        marked.write_bytes(b"\xef\xbb\xbf" + (shipped / f"{source}.toml").read_bytes())
        plain = tmp_path / f"{kind}-plain.toml"
        plain.write_bytes((shipped / f"{source}.toml").read_bytes())
        load = Scenario.load if kind == "scenario" else Sweep.load
        assert str(vars(load(marked))) == str(vars(load(plain)))  # as read without the mark
    wide = tmp_path / "utf16.toml"  # UTF-16 with its mark, as some Windows editors save
    wide.write_bytes((shipped / "scenarios/paper-s1-ks100.toml").read_text().encode("utf-16"))
    assert Scenario.load(wide).data == Scenario.load(tmp_path / "scenario-plain.toml").data
    urdf = tmp_path / "bom.urdf"
    urdf.write_bytes(b"\xef\xbb\xbf" + SHIPPED.read_bytes())
    assert ilc_pin.Arm.from_urdf(urdf, "ee", "xy").nv == 2


def test_an_engine_the_ideal_plant_would_ignore_is_refused() -> None:
    for engine in ("mujoco", "python", "compiled"):
        with pytest.raises(ConfigError, match=f"engine = '{engine}' chooses how the arm plant"):
            _scenario().with_overrides(**{"plant.engine": engine})
    arm = _scenario().with_overrides(**{"learning.plant": "arm", "plant.engine": "python"})
    assert arm.plant.engine == "python"
    with pytest.warns(UserWarning, match=r"\[plant\] friction, mass_scale apply to the arm"):
        _scenario().with_overrides(**{"plant.friction": 0.1, "plant.mass_scale": 1.1})


def test_a_second_sweep_into_a_folder_in_use_is_refused_in_one_line(tmp_path: Path) -> None:
    folder = tmp_path / "sweep"
    folder.mkdir()
    holder = FolderLock(folder / LOCK, "sweep")
    assert holder.acquire()
    sweep = Sweep.load("paper-s1")
    with pytest.raises(ResultsError, match=r"being written by an ilc-pin sweep \(process \d+\)"):
        run_sweep(sweep, folder, workers=1, plots=False, viewer=False)
    assert sorted(p.name for p in folder.iterdir()) == [LOCK]  # nothing of the second
    holder.release()
    assert not (folder / LOCK).exists()
    (folder / "sweep.json").write_text(json.dumps(sweep.definition))  # a sweep's folder
    (folder / "runs").symlink_to(tmp_path)  # whose runs/ is planted as a link
    with pytest.raises(ResultsError, match="is a symbolic link"):
        run_sweep(sweep, folder, workers=1, plots=False, viewer=False)
    (folder / "runs").unlink()
    assert not (folder / LOCK).exists()
    again = FolderLock(folder / LOCK)
    assert again.acquire() and not FolderLock(folder / LOCK).acquire()
    again.release()


def test_files_honour_the_umask_and_no_lock_file_is_left(tmp_path: Path) -> None:
    previous = os.umask(0o022)
    try:
        folder = tmp_path / "run"
        run(_scenario(trials=1), folder)
        page = write_text(folder / "viewer.html", "<html></html>")  # as the viewer writes it
        for path in (folder / "summary.json", folder / "trials" / "001.npz", page):
            assert path.stat().st_mode & 0o777 == 0o644, path
        assert (folder / "trials").stat().st_mode & 0o777 == 0o755
        os.umask(0o077)
        assert write_text(tmp_path / "private.txt", "x").stat().st_mode & 0o777 == 0o600
        os.umask(0o002)
        assert write_text(tmp_path / "group.txt", "x").stat().st_mode & 0o777 == 0o664
    finally:
        os.umask(previous)
    assert not (folder / LOCK).exists()
    with pytest.raises(RuntimeError), claim_folder(folder, resume=True):  # a run that fails
        assert (folder / LOCK).exists()
        raise RuntimeError("a failed trial")
    assert not (folder / LOCK).exists()


def test_a_run_killed_with_sigterm_keeps_its_trials_and_leaves_no_lock(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    command = [sys.executable, "-m", "ilc_pin", "run", "--plant", "ideal", "--learner", "paper",
               "--trials", "1000",
               "--out", str(folder), "--no-plots", "--no-viewer-html"]  # fmt: skip
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while _trials_recorded(folder) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    child.send_signal(signal.SIGTERM)
    _, err = child.communicate(timeout=60)
    assert child.returncode == 128 + signal.SIGTERM, err
    assert "ilc-pin: terminated (finished trials are kept; --resume continues)" in err
    assert not (folder / LOCK).exists()
    summary = read_summary(folder)
    assert 2 <= summary["trials_used"] < 1000 and not summary["finished"]
    assert json.loads((folder / "summary.json").read_text())["trials"][0]["trial"] == 1


def _trials_recorded(folder: Path) -> int:
    try:
        return len(json.loads((folder / "summary.json").read_text())["trials"])
    except (OSError, ValueError):
        return 0


def test_a_sigterm_while_a_c_call_s_arguments_are_converted_is_a_termination(
    monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """ctypes turns what a signal raises in ``from_param`` into an ``ArgumentError``.

    A SIGTERM that landed there (a compiled trial loop's NumPy arguments) was
    reported as "internal error: ArgumentError: argument 1: Terminated…", exit 3.
    """
    import ctypes
    import os

    from ilc_pin.app import cli

    class Signalled:
        @classmethod
        def from_param(cls, value: int) -> int:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(10**6):  # the handler runs between these bytecodes
                pass
            return value

    call = ctypes.CDLL(None).abs
    call.argtypes = [Signalled]
    monkeypatch.setattr(cli, "_run", lambda args: call(1))
    assert cli.main(["run", "--plant", "ideal", "--trials", "1"]) == 128 + signal.SIGTERM
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "ilc-pin: terminated (finished trials are kept; --resume continues)"
    )
