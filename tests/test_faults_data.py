"""Fault injection on results folders: nothing lost, nothing mixed, one line for every fault.

Disk full (a small tmpfs where the machine allows one, and a patched writer
everywhere), SIGKILL in the middle of writing the summary, concurrent
writers, foreign and edited folders. Each test is a row of
``docs/reliability.md``.
"""

from __future__ import annotations

import copy
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_reliability import _toml

from ilc_pin.app.cli import _default_folder, main
from ilc_pin.errors import IlcPinError, ResultsError, StorageError
from ilc_pin.experiment.results import claim_folder, load_results, summary_hash, verify_folder
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.sim.rollout import Rollout

TRIALS = 4


def _scenario(trials: int = TRIALS) -> Scenario:
    return Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": trials})


def _config(tmp_path: Path, trials: int = TRIALS) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(_toml(_scenario(trials).data))
    return path


def _cli_run(tmp_path: Path, folder: Path) -> list[str]:
    """``ilc-pin run`` of the test scenario into ``folder``, as its own process.

    Without figures or viewer: they come after the last summary, and these
    tests are about the trials and the summary (test_figures.py has the figures).
    """
    config = str(_config(tmp_path))
    return [sys.executable, "-m", "ilc_pin", "run", "--config", config, "--out", str(folder)] + [
        "--no-viewer-html",
        "--no-plots",
    ]


def _one_line(capsys, argv: list[str], *fragments: str) -> str:
    assert main(argv) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    notes = [line for line in lines[:-1] if not line.startswith("ilc-pin: built")]
    err = lines[-1]  # first-build notes of a fresh cache may come before it
    assert err.startswith("ilc-pin: error: ") and not notes, lines
    for fragment in fragments:
        assert fragment in err, err
    return err


def _rows(summary: dict) -> list[dict]:
    """The trial table without the files' hashes (a zip file records when it was written)."""
    return [{k: v for k, v in row.items() if k != "file_sha256"} for row in summary["trials"]]


def _strict(path: Path) -> dict:
    def refuse(name: str) -> None:
        raise AssertionError(f"{path} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def unbroken(tmp_path_factory) -> dict:
    """The summary of an uninterrupted run, to compare interrupted ones against."""
    folder = tmp_path_factory.mktemp("unbroken") / "run"
    return run(_scenario(), folder, workers=1).summary


# --------------------------------------------------------------- ownership


def test_a_folder_that_is_not_a_results_folder_is_never_written(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "mine"
    (folder / "trials").mkdir(parents=True)
    precious = {"notes.txt": b"do not lose me", "trials/001.npz": b"my own data"}
    for name, data in precious.items():
        (folder / name).write_bytes(data)
    stamps = {name: (folder / name).stat().st_mtime_ns for name in precious}
    _one_line(
        capsys,
        ["run", "--config", str(_config(tmp_path)), "--out", str(folder)],
        "is not empty and holds no ilc-pin run",
        "notes.txt",
    )
    for name, data in precious.items():
        assert (folder / name).read_bytes() == data
        assert (folder / name).stat().st_mtime_ns == stamps[name]
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt", "trials"]


def test_a_folder_left_by_a_run_killed_at_its_first_write_is_taken_again(tmp_path: Path) -> None:
    """A sweep killed while a run wrote its first summary left only that file's temporary."""
    folder = tmp_path / "killed"
    folder.mkdir()
    fd, name = tempfile.mkstemp(dir=folder, prefix=".summary.json.", suffix=".tmp")  # as left
    os.write(fd, b'{"scenario": {"na')
    os.close(fd)
    done = subprocess.run(_cli_run(tmp_path, folder), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert json.loads((folder / "summary.json").read_text())["trials"]  # the run, whole
    other = tmp_path / "other"
    other.mkdir()
    (other / ".notes.tmp").write_text("someone's")  # not a temporary file of ours: refused
    refused = subprocess.run(_cli_run(tmp_path, other), capture_output=True, text=True)
    assert refused.returncode == 2 and "holds no ilc-pin run (.notes.tmp)" in refused.stderr
    assert (other / ".notes.tmp").read_text() == "someone's"


def test_out_that_is_a_file_is_one_line(tmp_path: Path, capsys) -> None:
    target = tmp_path / "file"
    target.write_text("x")
    _one_line(
        capsys, ["run", "--config", str(_config(tmp_path)), "--out", str(target)], "is a file"
    )
    assert target.read_text() == "x"


def test_a_refused_run_leaves_no_folder(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "new"
    _one_line(
        capsys,
        [
            "run",
            "--config",
            str(_config(tmp_path)),
            "--out",
            str(folder),
            "--set",
            "impedance.C_D=0.1",
        ],
    )
    assert not folder.exists()


def test_default_folders_stay_inside_results(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    for name in ("../../etc/evil", "/abs/path", "..", "a/b\\c", "\x00x", ".hidden"):
        folder = _default_folder(name)
        assert folder.parent == Path("results") and folder.name not in ("", ".", ".."), name
        assert "/" not in folder.name and "\\" not in folder.name and "\x00" not in folder.name


def test_stray_and_changed_trial_files(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    result = run(_scenario(2), folder, workers=1)
    shutil.copy(folder / "trials" / "001.npz", folder / "trials" / "005.npz")  # a stray
    _, summary, rollouts = load_results(folder)
    assert len(rollouts) == 2 == len(summary["trials"])  # the stray is not read
    assert [r.meta["theta"] for r in rollouts] == [r.meta["theta"] for r in result.rollouts]
    shutil.copy(folder / "trials" / "001.npz", folder / "trials" / "002.npz")  # a changed one
    with pytest.raises(ResultsError, match=r"002.npz was changed after the run wrote it"):
        load_results(folder)
    (folder / "trials" / "002.npz").unlink()
    with pytest.raises(ResultsError, match=r"002.npz is missing"):
        load_results(folder)


@pytest.mark.parametrize(
    "edit",
    [
        lambda s: s["config"]["environment"].update(stiffness=500.0),
        lambda s: s["config"]["learning"].update(trials=40),
        lambda s: s.pop("summary_sha256"),
        lambda s: s["trials"].extend(s["trials"] * 5),
        lambda s: s["trials"][0].update(V=1e-9),
        lambda s: s.update(best="trial 1"),
    ],
    ids=["stiffness", "more-trials", "no-hash", "rows-beyond-the-budget", "a-better-V", "shape"],
)
def test_resume_of_an_edited_summary_is_refused(tmp_path: Path, capsys, edit) -> None:
    folder = tmp_path / "run"
    run(_scenario(3), folder, workers=1)
    summary = json.loads((folder / "summary.json").read_text())
    summary["finished"] = False
    summary["trials"] = summary["trials"][:2]
    edit(summary)
    (folder / "summary.json").write_text(json.dumps(summary))
    before = sorted(p.name for p in (folder / "trials").iterdir())
    err = _one_line(capsys, ["run", "--resume", str(folder)])
    assert "summary.json" in err and ("was changed" in err or "not a summary ilc-pin wrote" in err)
    assert sorted(p.name for p in (folder / "trials").iterdir()) == before


# ------------------------------------------------------------- concurrency


def test_a_held_folder_is_refused_to_another_process(tmp_path: Path) -> None:
    folder = tmp_path / "busy"
    with claim_folder(folder):
        done = subprocess.run(
            _cli_run(tmp_path, folder),
            capture_output=True,
            text=True,
            timeout=600,
        )
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0
    assert "is being written by an ilc-pin run (process" in done.stderr
    assert not folder.exists()  # the refused run wrote nothing; the holder created nothing


@pytest.mark.parametrize("written", [["trials/001.npz"], ["trials/001.npz", "summary.json"]])
def test_a_folder_half_written_by_another_process_is_named_as_being_written(
    tmp_path: Path, written: list[str]
) -> None:
    """The state a second run met in CI: the first had its trials/ folder but no summary yet."""
    folder = tmp_path / "busy"
    with claim_folder(folder):
        for name in written:
            (folder / name).parent.mkdir(exist_ok=True)
            (folder / name).write_bytes(b"")
        done = subprocess.run(_cli_run(tmp_path, folder), capture_output=True, text=True)
        assert sorted(str(p.relative_to(folder)) for p in folder.rglob("*.*")) == sorted(
            written + [".ilc-pin.lock"]
        )  # the refused run wrote nothing
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0
    assert "is being written by an ilc-pin run (process" in done.stderr, done.stderr
    # once its holder is gone, the same folder is refused for what it holds
    refused = subprocess.run(_cli_run(tmp_path, folder), capture_output=True, text=True)
    assert refused.returncode == 2
    assert ("already holds a run" if "summary.json" in written else "holds no ilc-pin run") in (
        refused.stderr
    )


def test_two_runs_into_one_folder_at_once_never_interleave(tmp_path: Path, unbroken) -> None:
    folder = tmp_path / "shared"
    command = _cli_run(tmp_path, folder)
    runs = [
        subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outputs = [p.communicate(timeout=600) for p in runs]
    codes = sorted(p.returncode for p in runs)
    assert codes == [0, 2], outputs
    refused = next(err for p, (_, err) in zip(runs, outputs, strict=True) if p.returncode == 2)
    assert "being written by an ilc-pin run (process" in refused or "already holds a run" in refused
    # never "holds no ilc-pin run": the folder the other run is writing is named as being written
    summary = _strict(folder / "summary.json")
    verify_folder(folder, summary)
    assert _rows(summary) == _rows(unbroken) and summary["finished"]


# ------------------------------------------------------------- disk full


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EDQUOT])
def test_disk_full_keeps_the_finished_trials_and_resume_completes(
    tmp_path: Path, monkeypatch, unbroken, code: int
) -> None:
    """A write that fails as a full disk, a read-only filesystem, a permission or a quota would."""
    folder = tmp_path / "run"
    real_save = Rollout.save
    calls = {"n": 0}

    def full_disk(self: Rollout, path):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(code, os.strerror(code), str(path))
        return real_save(self, path)

    monkeypatch.setattr(Rollout, "save", full_disk)
    with pytest.raises(StorageError) as error:
        run(_scenario(), folder, workers=1)
    message = str(error.value)
    assert os.strerror(code) in message and "the 2 trials before it are kept" in message
    assert f"--resume {folder}" in message and "\n" not in message
    kept = _strict(folder / "summary.json")
    assert kept["trials_used"] == 2 and _rows(kept) == _rows(unbroken)[:2]
    monkeypatch.setattr(Rollout, "save", real_save)
    resumed = run(_scenario(), folder, resume=True, workers=1).summary
    assert _rows(resumed) == _rows(unbroken) and resumed["best"] == unbroken["best"]


def test_a_full_filesystem_is_one_line_and_loses_nothing(tmp_path: Path, unbroken) -> None:
    """A real full disk: a tmpfs too small for the whole run (needs root to mount)."""
    mount = tmp_path / "small"
    mount.mkdir()
    reference = run(_scenario(1), tmp_path / "reference", workers=1).folder
    trial_size = (reference / "trials" / "001.npz").stat().st_size
    size = int(2.5 * trial_size) + 16 * 1024
    if (
        os.geteuid() != 0
        or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount)], capture_output=True
        ).returncode
    ):
        pytest.skip("cannot mount a tmpfs here")
    try:
        folder = mount / "run"
        done = subprocess.run(
            _cli_run(tmp_path, folder),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert done.returncode == 2, done.stderr
        line = done.stderr.strip().splitlines()[-1]
        assert line.startswith("ilc-pin: error: ") and "No space left on device" in line, line
        summary = _strict(folder / "summary.json")
        verify_folder(folder, summary)
        kept = summary["trials_used"]
        assert 0 <= kept < TRIALS and _rows(summary) == _rows(unbroken)[:kept]
        assert not [p for p in folder.rglob("*.tmp")]  # nothing half-written left behind
    finally:
        subprocess.run(["umount", str(mount)], check=False)


# ---------------------------------------------------------------- SIGKILL


def test_sigkill_while_the_summary_is_being_written(tmp_path: Path, unbroken) -> None:
    """The process dies between writing a new summary and renaming it into place."""
    folder = tmp_path / "run"
    marker = tmp_path / "in-the-middle"
    script = f"""
import os, sys, time
from pathlib import Path
import ilc_pin.atomic as atomic
real = os.replace
def slow(src, dst):
    if str(dst).endswith("summary.json") and "trial\\": 2" in Path(src).read_text():
        Path({str(marker)!r}).write_text("now")
        time.sleep(60)
    real(src, dst)
atomic.os.replace = slow
from ilc_pin.app.cli import main
sys.exit(main(["run", "--config", {str(_config(tmp_path))!r}, "--out", {str(folder)!r},
               "--no-viewer-html", "--no-plots"]))
"""
    process = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 300
    while not marker.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert marker.exists(), "the run never reached its second summary"
    os.kill(process.pid, signal.SIGKILL)
    process.wait(timeout=60)
    kept = _strict(folder / "summary.json")  # the previous summary, whole
    assert kept["trials_used"] == 1
    assert main(["run", "--resume", str(folder), "--no-viewer-html", "--no-plots"]) == 0
    final = _strict(folder / "summary.json")
    assert _rows(final) == _rows(unbroken) and final["best"] == unbroken["best"]


# ------------------------------------------------------------------ writes


def test_view_html_into_a_folder_is_one_line_and_leaves_nothing(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "run"
    run(_scenario(1), folder, workers=1)
    target = tmp_path / "pages"
    target.mkdir()
    _one_line(capsys, ["view", str(folder), "--html", str(target)], "is a folder")
    assert list(target.iterdir()) == [] and not list(tmp_path.glob(".*.tmp"))


def test_summaries_are_strict_json_when_numbers_are_not_finite(tmp_path: Path) -> None:
    from ilc_pin.atomic import write_json

    path = write_json(tmp_path / "s.json", {"V": float("nan"), "x": [1.0, float("inf")]})
    assert _strict(path) == {"V": None, "x": [1.0, None]}


def test_view_html_into_a_missing_folder_is_one_line(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "run"
    run(_scenario(1), folder, workers=1)
    _one_line(
        capsys,
        ["view", str(folder), "--html", str(tmp_path / "no" / "such" / "page.html")],
        "cannot read or write",
        "No such file or directory",
    )


# ----------------------------------------------------------- command line


def test_a_reader_that_leaves_early_is_a_quiet_exit() -> None:
    done = subprocess.run(
        f"{sys.executable} -m ilc_pin scenarios | head -1",
        shell=True,
        capture_output=True,
        text=True,
        timeout=120,
        executable="/bin/bash",
    )
    assert len(done.stdout.splitlines()) == 1 and done.stderr == ""
    # `true` has left long before ilc-pin has started: every write meets a closed pipe
    closed = subprocess.run(
        ["/bin/bash", "-c", f"set -o pipefail; {sys.executable} -m ilc_pin scenarios | true"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert closed.returncode == 141 and closed.stderr == ""  # 128 + SIGPIPE, like any Unix tool


# ------------------------------------------------------------------- fuzz

_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=6,
)


@pytest.fixture(scope="module")
def finished_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("fuzz") / "run"
    run(_scenario(2), folder, workers=1)
    return folder


def _paths(data, prefix=()):
    yield prefix
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _paths(v, (*prefix, i))


@settings(
    max_examples=150, derandomize=True, deadline=None, suppress_health_check=list(HealthCheck)
)
@given(data=st.data())
def test_fuzzed_summaries_are_read_or_refused_in_one_line(finished_folder: Path, data) -> None:
    """Any value anywhere in a summary, its hash recomputed as a forger would: read or refused."""
    original = json.loads((finished_folder / "summary.json").read_text())
    summary = copy.deepcopy(original)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p in _paths(summary) if p]
        path = data.draw(st.sampled_from(paths))
        parent = summary
        for key in path[:-1]:
            parent = parent[key]
        if data.draw(st.booleans()):
            parent[path[-1]] = data.draw(_JSON)
        elif isinstance(parent, dict):
            del parent[path[-1]]
    if isinstance(summary, dict) and data.draw(st.booleans()):
        summary["summary_sha256"] = summary_hash(summary)
    folder = finished_folder.parent / "fuzzed"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(finished_folder, folder)
    (folder / "summary.json").write_text(json.dumps(summary))
    try:
        load_results(folder)
    except IlcPinError as e:
        assert "\n" not in str(e)


@pytest.mark.parametrize(
    "argv",
    [["run", "--out", ""], ["run", "--resume", " "], ["run", "--config", ""], ["info", ""]]
    + [["view", ""]],
)
def test_an_empty_value_is_refused_not_read_as_not_given(tmp_path: Path, capsys, argv) -> None:
    """`--resume ""` used to start a new run, `--config ""` the default scenario."""
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(tmp_path)
        _one_line(capsys, argv, "is empty")
        assert list(tmp_path.iterdir()) == []
