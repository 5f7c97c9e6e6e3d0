"""Hostile inputs and faults, round 3: links and records, files that never end, streams, limits.

Each test is a row of ``docs/reliability.md``. Runs are of the ideal plant
(a trial takes milliseconds), in this process where that is enough.
"""

from __future__ import annotations

import errno
import io
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

import ilc_pin
from ilc_pin.app.cli import main
from ilc_pin.app.streams import MIN_ADDRESS_SPACE, Stdout, printable
from ilc_pin.app.sweep import Sweep
from ilc_pin.app.sweep_runs import run_sweep
from ilc_pin.atomic import file_hash
from ilc_pin.errors import ResultsError
from ilc_pin.experiment.folders import LOCK, FolderLock, check_output, holder_of
from ilc_pin.experiment.inputs import input_hashes
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.symbolic import cache
from ilc_pin.symbolic.regressors import Regressors

IDEAL = ["--plant", "ideal", "--no-plots", "--no-viewer-html"]


def _run(folder: Path, trials: int = 2) -> Path:
    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"learning.plant": "ideal", "learning.trials": trials}
    )
    run(scenario, folder, workers=1)
    return folder


def _err_line(capsys) -> str:
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("ilc-pin: error: "), lines
    return lines[0]


def test_a_sweep_never_writes_a_run_through_a_link_planted_as_its_folder(tmp_path: Path) -> None:
    """A link in place of one run's folder of a sweep killed before it: refused, nothing written."""
    sweep = Sweep.load("paper-s1")
    folder = tmp_path / "sweep"
    folder.mkdir()
    (folder / "sweep.json").write_text(json.dumps(sweep.definition))
    (folder / "runs").mkdir()
    outside = tmp_path / "outside"
    outside.mkdir()
    label = next(iter(sweep.iter_points())).label
    (folder / "runs" / label).symlink_to(outside)
    with pytest.raises(ResultsError, match="is a symbolic link"):
        run_sweep(sweep, folder, workers=1, plots=False, viewer=False)
    assert list(outside.iterdir()) == [] and not (folder / LOCK).exists()


def test_a_file_that_never_ends_or_blocks_is_never_read_past_its_size(tmp_path: Path) -> None:
    """A pipe (its open would wait for a writer), /proc/self/pagemap (size 0, endless), a limit."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    clock = time.monotonic()
    with pytest.raises(OSError) as error:
        file_hash(fifo)
    assert error.value.errno == errno.EINVAL and "not a regular file" in str(error.value)
    (tmp_path / "empty").touch()
    assert file_hash("/proc/self/pagemap") == file_hash(tmp_path / "empty")  # to its size, 0
    assert time.monotonic() - clock < 30  # it returned: neither blocked nor read without end
    big = tmp_path / "big.stl"
    with open(big, "wb") as f:
        f.truncate(3 * 2**30)  # sparse: 3 GiB that take no disk
    with pytest.raises(OSError) as error:
        file_hash(big, limit=2**20)
    assert error.value.errno == errno.EFBIG


@pytest.mark.skipif(not os.access("/proc/kmsg", os.R_OK), reason="/proc/kmsg is root's")
def test_a_urdf_scenario_or_log_that_blocks_its_reader_is_one_line(tmp_path: Path) -> None:
    """/proc/kmsg, a 'regular' file of size 0 whose read waits for the kernel's next message."""
    (tmp_path / "kmsg.csv").symlink_to("/proc/kmsg")
    code = f"""
from ilc_pin.experiment.files import read_toml
from ilc_pin.experiment.logs import read_log
from ilc_pin.model.arm import Arm
for read in (lambda: Arm.load("/proc/kmsg", "ee", "xy"), lambda: read_toml("/proc/kmsg"),
             lambda: read_log({str(tmp_path / "kmsg.csv")!r}, None)):
    try:
        print(read())
    except Exception as e:
        print(type(e).__name__, e)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    said = done.stdout.splitlines()  # kmsg blocks when no message waits, else it has some
    for line in said:
        assert "its size is not known (a /proc or /sys file)" in line or any(
            empty in line for empty in ("the file is empty", "{}", "an empty log")
        ), said
    assert said[0].startswith("URDFError /proc/kmsg") and "kmsg.csv" in said[2], said


def test_a_file_whose_size_is_not_known_is_refused_not_read_as_empty(tmp_path: Path) -> None:
    """/proc/self/status states a size of 0 but holds text: it was read as an empty URDF."""
    from ilc_pin.errors import ConfigError, URDFError
    from ilc_pin.experiment.files import read_toml

    with pytest.raises(URDFError, match=r"size is not known \(a /proc or /sys file\)"):
        ilc_pin.Arm.from_urdf("/proc/self/status")
    with pytest.raises(ConfigError, match=r"size is not known.*file\)$"):
        read_toml("/proc/self/status")
    (tmp_path / "empty.toml").touch()  # a file that is empty is one
    assert read_toml(tmp_path / "empty.toml") == {}


def test_a_lock_file_planted_as_a_pipe_a_link_or_a_folder_is_named_never_waited_on(
    tmp_path: Path, capsys
) -> None:
    """A FIFO in the lock's place hung every command into the folder (its open waited)."""
    from ilc_pin.errors import StorageError
    from ilc_pin.experiment.folders import held_elsewhere

    folder = _run(tmp_path / "run")
    capsys.readouterr()  # the run's own notes (a first build of the ideal plant's code)
    lock = folder / LOCK
    link = lambda p: p.symlink_to(tmp_path)  # noqa: E731
    for plant, kind in ((os.mkfifo, "a pipe, a device or a socket"), (link, "a symbolic link"),
                        (os.mkdir, "a folder")):  # fmt: skip
        plant(lock)
        assert not held_elsewhere(lock)  # returned at once: not a lock held
        with pytest.raises(StorageError, match=f"is {kind}, not ilc-pin's lock file"):
            FolderLock(lock).acquire()
        argv = ["run", "--resume", str(folder), "--trials", "3", *IDEAL[2:]]
        if plant is os.mkfifo:  # in a process of its own: a hang fails the test, not the suite
            done = subprocess.run([sys.executable, "-m", "ilc_pin", *argv], capture_output=True,
                                  text=True, timeout=120)  # fmt: skip
            code, said = done.returncode, done.stderr
        else:
            code, said = main(argv), _err_line(capsys)
        assert code == 2 and f"is {kind}, not ilc-pin's lock file" in said
        lock.rmdir() if kind == "a folder" else lock.unlink()
    assert json.loads((folder / "summary.json").read_text())["trials_used"] == 2


def test_a_log_that_is_a_pipe_is_named_as_one(tmp_path: Path) -> None:
    from ilc_pin.errors import InputError
    from ilc_pin.experiment.logs import read_log

    os.mkfifo(tmp_path / "trial.csv")
    for path, said in ((tmp_path / "trial.csv", "not a regular file (a pipe, a device"),
                       (tmp_path / "none.csv", "no such log file")):  # fmt: skip
        with pytest.raises(InputError, match=re.escape(said)):
            read_log(path, None)  # type: ignore[arg-type]


def test_a_mesh_that_never_ends_is_not_read_for_the_runs_inputs(tmp_path: Path) -> None:
    """A URDF naming file:///proc/self/pagemap and a 40 GB sparse mesh as its meshes."""
    shipped = Path(__file__).resolve().parent.parent / "urdf" / "two_link_planar.urdf"
    with open(tmp_path / "huge.stl", "wb") as f:
        f.truncate(40 * 2**30)
    meshes = "".join(
        f'<visual><geometry><mesh filename="{name}"/></geometry></visual>'
        for name in ("file:///proc/self/pagemap", "huge.stl")
    )
    urdf = tmp_path / "arm.urdf"
    text = shipped.read_text().replace('<link name="link1">', f'<link name="link1">{meshes}', 1)
    urdf.write_text(text)
    scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"arm.urdf": str(urdf)})
    clock = time.monotonic()
    hashes = input_hashes(scenario)
    assert time.monotonic() - clock < 10
    assert str(urdf) in hashes and str(tmp_path / "huge.stl") not in hashes  # over 256 MiB
    empty = "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"  # SHA-256 of b""
    assert hashes["/proc/self/pagemap"] == empty


def test_a_trial_file_that_is_a_pipe_is_one_line_for_view_and_resume(tmp_path: Path, capsys):
    folder = _run(tmp_path / "run")
    capsys.readouterr()  # the run's own notes (a first build of the ideal plant's code)
    trial = folder / "trials" / "001.npz"
    trial.unlink()
    os.mkfifo(trial)
    for argv in (["view", str(folder), "--html", str(tmp_path / "v.html")],
                 ["run", "--resume", str(folder), "--trials", "3", *IDEAL[2:]]):  # fmt: skip
        assert main(argv) == 2
        line = _err_line(capsys)
        assert f"{trial} cannot be read: not a regular file" in line, line


def test_records_of_runs_and_sweeps_are_never_an_output_folder(tmp_path: Path, capsys) -> None:
    """export --c, sweep --out and run --out inside trials/, next/, a stopped sweep's runs/, or
    through a link to one of them: refused in one line, nothing written."""
    folder = _run(tmp_path / "run")
    capsys.readouterr()  # the run's own notes (a first build of the ideal plant's code)
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "sweep.json").write_text(json.dumps(Sweep.load("paper-s1").definition))
    (sweep / "runs").mkdir()
    (tmp_path / "link").symlink_to(folder / "trials")
    sweep_file = Path(__file__).resolve().parent.parent / "ilc_pin" / "sweeps" / "paper-s1.toml"
    targets = [folder / "next", folder / "trials" / "x", sweep / "runs" / "new", tmp_path / "link"]
    for target in targets:
        for argv in (["export", "--c", str(target)],
                     ["sweep", str(sweep_file), "--out", str(target), "--workers", "1",
                      "--no-plots", "--no-viewer-html"],
                     ["run", "--out", str(target / "r"), *IDEAL]):  # fmt: skip
            assert main(argv) == 2, argv
            assert "is inside the records of the" in _err_line(capsys), argv
    assert sorted(p.name for p in (folder / "trials").iterdir()) == ["001.npz", "002.npz"]
    assert list((sweep / "runs").iterdir()) == [] and not (folder / "next").exists()
    shutil.rmtree(folder / "trials")  # a run whose trials were deleted is a run still
    assert main(["export", "--c", str(folder / "trials" / "x")]) == 2
    assert "is inside the records of the" in _err_line(capsys)
    assert not (folder / "trials").exists()
    project = tmp_path / "project"  # a summary.json that is not a run's makes no run
    project.mkdir()
    (project / "summary.json").write_text('{"format": "my table", "scenario": 1}')
    check_output(project / "trials" / "view.html", "the page")


def test_a_second_export_into_a_folder_being_written_is_refused(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "c"
    folder.mkdir()
    for what in ("export", "run"):  # the refusal names what holds the folder
        holder = FolderLock(folder / LOCK, what)
        assert holder.acquire()
        try:
            assert main(["export", "--c", str(folder)]) == 2
            said = f"is being written by an ilc-pin {what} (process {os.getpid()})"
            assert said in _err_line(capsys)
            assert sorted(p.name for p in folder.iterdir()) == [LOCK]
        finally:
            holder.release()
    assert main(["export", "--c", str(folder)]) == 0  # free again: written, no lock left
    names = sorted(p.name for p in folder.iterdir())
    assert "ilc_controller.c" in names and LOCK not in names
    for planted in ("rm -rf 99\n", "run\x1b[2J 12\n", "x" * 100):  # nothing but a holder's own
        (tmp_path / "lock").write_text(planted)
        assert holder_of(tmp_path / "lock") == "an ilc-pin command"


@pytest.mark.parametrize("stderr", ["/dev/full", "read-only"])
def test_a_stderr_that_cannot_be_written_never_stops_a_run(tmp_path: Path, stderr: str) -> None:
    folder = tmp_path / "run"
    command = [sys.executable, "-m", "ilc_pin", "run", "--trials", "2", "--out", str(folder),
               *IDEAL]  # fmt: skip
    with open(os.devnull if stderr == "read-only" else stderr, "r" if stderr == "read-only"
              else "w") as err:  # fmt: skip
        done = subprocess.run(command, stdout=subprocess.PIPE, stderr=err, timeout=300)
    assert done.returncode == 0 and b"results in" in done.stdout
    assert json.loads((folder / "summary.json").read_text())["trials_used"] == 2


def test_a_name_with_a_newline_cannot_split_or_forge_a_line(tmp_path: Path) -> None:
    shipped = Path(__file__).resolve().parent.parent / "urdf" / "two_link_planar.urdf"
    urdf = tmp_path / "arm.urdf"
    forged = "joint2&#10;ilc-pin: error: FAKE&#13;&#x202e;"
    urdf.write_text(shipped.read_text().replace('<joint name="joint2"', f'<joint name="{forged}"'))
    done = subprocess.run(
        [sys.executable, "-m", "ilc_pin", "info", str(urdf), "--task", "xy", "--ee-frame", "no"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert "joint2\\nilc-pin: error: FAKE\\r\\u202e" in lines[0], lines[0]
    assert printable("a\tb\u200b c é") == "a\\tb\\u200b c é"  # tab, zero width; letters kept


def test_names_on_stdout_cannot_move_the_cursor_or_forge_a_line(tmp_path: Path) -> None:
    """A URDF's joint name with a carriage return, a bidi override and a line break, in info."""
    shipped = Path(__file__).resolve().parent.parent / "urdf" / "two_link_planar.urdf"
    urdf = tmp_path / "arm.urdf"
    forged = 'name="joint2&#13;&#x202e;&#10;F"'
    urdf.write_text(shipped.read_text().replace('name="joint2"', forged))
    command = [sys.executable, "-m", "ilc_pin", "info", "--task", "xy"]
    plain = subprocess.run([*command, str(shipped)], capture_output=True, text=True, timeout=300)
    done = subprocess.run([*command, str(urdf)], capture_output=True, text=True, timeout=300)
    assert plain.returncode == 0 and done.returncode == 0, done.stderr
    assert "\r" not in done.stdout and "\u202e" not in done.stdout
    assert len(done.stdout.splitlines()) == len(plain.stdout.splitlines())
    assert "joint2\\r\\u202e\\nF" in done.stdout, done.stdout
    written = io.StringIO()
    Stdout(written).write("a\x1b[2Jb\rc\u202e\td\n")  # anything printed: ANSI, CR, bidi
    assert written.getvalue() == "a\\x1b[2Jb\\rc\\u202e\td\n"


@pytest.mark.parametrize(
    ("argv", "said"),
    [(["run", "--workers", "0"], "run: argument --workers: must be at least 1, got 0"),
     (["run", "--trials", "1e3"], "run: argument --trials: invalid int value: '1e3'"),
     (["bogus"], "argument command: invalid choice: 'bogus'")],
)  # fmt: skip
def test_a_bad_argument_is_one_line_not_the_usage(argv: list[str], said: str, capsys) -> None:
    with pytest.raises(SystemExit) as code:
        main(argv)
    assert code.value.code == 2
    line = _err_line(capsys)
    assert said in line and "--help" in line and "usage" not in line


def test_a_damaged_manifest_is_said_once_for_its_folder(tmp_path: Path, monkeypatch) -> None:
    """Every file of the folder is then unlisted: one line for them all, not one per file."""
    from ilc_pin.model.arm import Arm

    arm = Arm.from_robot("two_link_planar", "ee", "xy")
    folder = Regressors.for_arm(arm, backend="vm", cache_dir=tmp_path).folder
    files = set(json.loads((folder / cache.MANIFEST).read_text()))
    assert len(files) > 1
    (folder / cache.MANIFEST).write_text('{"x')
    monkeypatch.setattr(cache, "_unlisted", set())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        again = Regressors.for_arm(arm, backend="vm", cache_dir=tmp_path)
    said = [str(w.message) for w in caught if "cache file" in str(w.message)]
    assert len(said) == 1 and "is not in the cache's manifest" in said[0], said
    assert "other files missing from it are rebuilt" in said[0]
    assert not again.from_cache
    assert set(json.loads((folder / cache.MANIFEST).read_text())) == files  # all rebuilt


def test_a_memory_limit_too_small_to_start_is_one_line(tmp_path: Path) -> None:
    """Below it OpenBLAS spun forever, deaf to SIGTERM, or the import crashed (exit 3)."""
    small = 400 * 2**20

    def limited() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (small, resource.RLIM_INFINITY))

    done = subprocess.run(
        [sys.executable, "-m", "ilc_pin", "run", "--out", str(tmp_path / "r"), *IDEAL],
        capture_output=True, text=True, timeout=120, preexec_fn=limited,
    )  # fmt: skip
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "may use 400 MiB (ulimit -v)" in done.stderr
    assert f"{MIN_ADDRESS_SPACE // 2**20} MiB" in done.stderr and not (tmp_path / "r").exists()


def test_a_finger_that_mimics_an_arm_joint_points_at_the_frame_option(tmp_path: Path) -> None:
    """The default frame stops before joint2, which the finger follows: the line says what to do."""
    shipped = Path(__file__).resolve().parent.parent / "urdf" / "two_link_planar.urdf"
    finger = (
        '<link name="finger"><inertial><mass value="0.05"/><inertia ixx="1e-5" iyy="1e-5" '
        'izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial></link><joint name="finger_joint" '
        'type="prismatic"><parent link="link2"/><child link="finger"/><origin xyz="0.5 0 0"/>'
        '<axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="10" velocity="0.1"/>'
        '<mimic joint="joint2"/></joint></robot>'
    )
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(shipped.read_text().replace("</robot>", finger))
    base = [sys.executable, "-m", "ilc_pin", "info", str(urdf), "--task", "xy", "--backend", "vm"]
    done = subprocess.run(base, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "the chain to 'link1' has only 1 joints" in done.stderr
    assert "--ee-frame" in done.stderr and "mimic joint follows" in done.stderr
    given = subprocess.run([*base, "--ee-frame", "ee"], capture_output=True, text=True, timeout=300)
    assert given.returncode == 0, given.stderr


def test_a_cache_file_that_is_a_pipe_or_a_device_is_rebuilt_never_read(tmp_path: Path) -> None:
    """A FIFO hung the load; a link to /dev/zero was read until memory ran out."""
    from ilc_pin.model.arm import Arm

    arm = Arm.from_robot("two_link_planar", "ee", "xy")
    folder = Regressors.for_arm(arm, backend="vm", cache_dir=tmp_path).folder
    base = folder / "base.npz"
    for plant in ("fifo", "zero"):
        base.unlink()
        os.mkfifo(base) if plant == "fifo" else base.symlink_to("/dev/zero")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            again = Regressors.for_arm(arm, backend="vm", cache_dir=tmp_path)
        said = [str(w.message) for w in caught if "cache file" in str(w.message)]
        assert any("is not a regular file" in m for m in said), said
        assert not again.from_cache and base.is_file() and not base.is_symlink()  # rebuilt


def test_a_stopped_sweeps_run_is_not_resumed_by_hand_and_a_damaged_sweep_record_is_one_line(
    tmp_path: Path, capsys
) -> None:
    """``run --resume SWEEP/runs/X`` added trials, and the sweep failed that point ever after."""
    sweep = Sweep.load("paper-s1")
    folder = tmp_path / "sweep"
    folder.mkdir()
    (folder / "sweep.json").write_text(json.dumps(sweep.definition))
    point = folder / "runs" / next(iter(sweep.iter_points())).label
    running = FolderLock(folder / LOCK)  # the sweep makes its runs while it holds its lock
    assert running.acquire()
    _run(point)
    running.release()
    before = (point / "summary.json").read_bytes()
    assert main(["run", "--resume", str(point), "--trials", "4"]) == 2
    assert "is inside the records of the sweep" in _err_line(capsys)
    assert (point / "summary.json").read_bytes() == before
    for damage in (b"garbage", b"{"):
        (folder / "sweep.json").write_bytes(damage)
        with pytest.raises(ResultsError, match="cannot be read as a sweep's record"):
            run_sweep(sweep, folder, workers=1, plots=False, viewer=False)


def test_a_scenario_name_and_a_config_file_together_are_refused(tmp_path: Path, capsys) -> None:
    config = Path(__file__).resolve().parent.parent / "ilc_pin" / "scenarios" / "paper-s1-ks10.toml"
    argv = ["run", "paper-s1-ks500", "--config", str(config), "--out", str(tmp_path / "r"), *IDEAL]
    assert main(argv) == 2
    assert "or --config FILE" in _err_line(capsys) and not (tmp_path / "r").exists()
