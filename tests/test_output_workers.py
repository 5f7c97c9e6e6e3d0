"""Figures and viewer.html written by processes made ready during the run: the same files."""

from __future__ import annotations

import itertools
import os
import pickle
import shutil
import subprocess
import sys
import threading
import uuid
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ilc_pin import Arm
from ilc_pin.app import output_workers
from ilc_pin.app.arm_geometry import ArmGeometry
from ilc_pin.app.figures_time import estimation_frame
from ilc_pin.app.output_workers import COST, Outputs, drawn_beside
from ilc_pin.app.outputs import JOBS, write_outputs
from ilc_pin.experiment.run import RunResult, run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.sim.rollout import Rollout

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_figure_names_are_the_outputs_written() -> None:
    from ilc_pin.app.figures import FIGURES

    assert JOBS == (*FIGURES, "viewer.html")
    assert set(COST) == set(JOBS)


def test_processes_forked_from_one_queue_take_every_job_once() -> None:
    """Three processes (this one and two forks) race for seven jobs: each job is taken once."""
    queue = output_workers._Queue(list(JOBS))
    pipes = []
    for _ in range(2):
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child's coverage is not collected
            os.close(read)
            taken = []
            while (job := queue.take()) is not None:
                taken.append(job)
            os.write(write, pickle.dumps(taken))
            os._exit(0)
        os.close(write)
        pipes.append((pid, read))
    mine = []
    while (job := queue.take()) is not None:
        mine.append(job)
    taken = [mine]
    for pid, read in pipes:
        with os.fdopen(read, "rb") as f:
            taken.append(pickle.loads(f.read()))
        os.waitpid(pid, 0)
    assert sorted(j for t in taken for j in t) == sorted(JOBS)
    assert queue.take() is None


def numbered_uuids(monkeypatch: pytest.MonkeyPatch) -> None:
    """Meshcat names each object by ``uuid1()``: numbered from 0 instead, so pages compare.

    A forked worker inherits the count where it stood at the fork. The viewer
    is imported first: what it makes at import keeps its names.
    """
    import ilc_pin.app.viewer  # noqa: F401

    count = itertools.count()
    monkeypatch.setattr(uuid, "uuid1", lambda: uuid.UUID(int=next(count)))


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunResult, Path]:
    """A two-trial arm-plant run, and its outputs written in this process (the reference)."""
    root = tmp_path_factory.mktemp("outputs")
    scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": 2})
    result = run(scenario, root / "run", setup=build(scenario))
    reference = root / "reference"
    shutil.copytree(result.folder, reference)
    with pytest.MonkeyPatch.context() as monkeypatch:
        numbered_uuids(monkeypatch)
        write_outputs(RunResult(reference, result.history, result.summary, result.setup))
    return result, reference


def _same_outputs(folder: Path, written: list[Path], reference: Path) -> None:
    names = [p.name for p in written]
    assert names == list(JOBS)  # the arm plant has every figure
    for name in names:
        if name.endswith(".png"):
            a = np.asarray(Image.open(folder / name))
            b = np.asarray(Image.open(reference / name))
            assert a.shape == b.shape and np.array_equal(a, b), name
        else:
            assert (folder / name).read_bytes() == (reference / name).read_bytes()


def written_beside(
    result: RunResult,
    tmp_path: Path,
    inside: Callable[[Outputs, Path], None] = lambda outputs, folder: None,
    plots: bool = True,
    reads: bool = False,
) -> tuple[Path, list[Path]]:
    """A copy of the run's folder, and the outputs written into it by a worker made ready first.

    ``inside`` is called with the worker and the copy before the outputs are written; with
    ``reads``, the worker reads the trials in the copy as they are saved there.
    """
    folder = tmp_path / "run"
    with drawn_beside(result.setup, plots=plots, folder=folder if reads else None) as outputs:
        shutil.copytree(result.folder, folder)
        inside(outputs, folder)
        written = outputs.write(RunResult(folder, result.history, result.summary, result.setup))
    assert all(not w.process.is_alive() for w in outputs.workers)
    return folder, written


def test_workers_write_what_the_run_process_writes(
    finished: tuple[RunResult, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    result, reference = finished
    numbered_uuids(monkeypatch)

    def has_every_job(outputs: Outputs, folder: Path) -> None:
        (worker,) = outputs.workers  # this machine has the cores
        assert worker.jobs == list(JOBS)

    folder, written = written_beside(result, tmp_path, has_every_job)
    _same_outputs(folder, written, reference)


def test_a_dead_worker_costs_time_not_files(
    finished: tuple[RunResult, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    result, reference = finished
    numbered_uuids(monkeypatch)

    def killed(outputs: Outputs, folder: Path) -> None:
        (victim,) = outputs.workers
        victim.process.kill()
        victim.process.join()

    folder, written = written_beside(result, tmp_path, killed, plots=False)
    assert written == [folder / "viewer.html"]  # written here instead
    assert written[0].read_bytes() == (reference / "viewer.html").read_bytes()


def test_a_warm_up_that_gets_no_core_is_given_up_and_the_run_process_writes_everything(
    finished: tuple[RunResult, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The warm-up runs at the lowest priority, which it cannot leave: starved when the run ends
    (other processes hold the cores), it would hold the outputs for minutes. A warm-up that
    gets no CPU at all is given up within a few tenths of a second: the run's process writes
    every output, the same files, and says nothing (nothing failed)."""
    result, reference = finished
    numbered_uuids(monkeypatch)

    def starved(setup, jobs, wanted) -> str:  # the forked process's warm-up: never gets a core
        threading.Event().wait(60.0)
        return ""

    written_here: list[list[str]] = []
    write_jobs = output_workers.write_jobs

    def recorded(result: RunResult, jobs):
        written_here.append(list(jobs))  # in this process only: a fork records in its copy
        return write_jobs(result, jobs)

    monkeypatch.setattr(output_workers, "_warm_up", starved)
    monkeypatch.setattr(output_workers, "write_jobs", recorded)
    with warnings.catch_warnings(record=True) as heard:
        warnings.simplefilter("always")
        folder, written = written_beside(result, tmp_path)
    assert written_here == [list(JOBS)]
    assert not [str(w.message) for w in heard if "output process" in str(w.message)]
    _same_outputs(folder, written, reference)


def test_trials_saved_while_the_warm_up_goes_on_are_read_between_its_steps(
    finished: tuple[RunResult, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A warm-up still going when the run ends would leave every trial to be read then."""
    result, reference = finished
    numbered_uuids(monkeypatch)
    log, copied = tmp_path / "log", tmp_path / "copied"
    load = Rollout.load.__func__  # type: ignore[attr-defined]

    def logged(cls, path):  # the forked process inherits it: it logs what it reads, and when
        with open(log, "a") as f:
            f.write(f"read {Path(path).name}\n")
        return load(cls, path)

    def slow(setup, jobs, wanted) -> str:  # one step once both trials are saved, then a wait
        while not copied.exists():
            threading.Event().wait(0.01)
        wanted()
        with open(log, "a") as f:
            f.write("next step\n")
        while wanted():
            threading.Event().wait(0.01)
        return ""

    monkeypatch.setattr(Rollout, "load", classmethod(logged))
    monkeypatch.setattr(output_workers, "_warm_up", slow)
    folder, written = written_beside(
        result, tmp_path, lambda outputs, folder: copied.touch(), reads=True
    )
    assert log.read_text().splitlines() == ["read 001.npz", "read 002.npz", "next step"]
    _same_outputs(folder, written, reference)


def test_a_helper_that_dies_in_the_middle_costs_time_not_files(
    finished: tuple[RunResult, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The process that takes ``force.png`` dies there: the run's process writes what it lost."""
    result, reference = finished
    numbered_uuids(monkeypatch)
    write_share = output_workers._write_share

    def dies_at_force(result: RunResult, share: list[str]):
        if share == ["force.png"]:
            os._exit(1)
        return write_share(result, share)

    monkeypatch.setattr(output_workers, "_write_share", dies_at_force)  # the forks inherit it
    _same_outputs(*written_beside(result, tmp_path), reference)


def test_the_work_done_before_the_trials_end_is_the_work_done_after(tmp_path: Path) -> None:
    """The arm's geometry and the plant's base parameters, made once per arm and setup.

    A second use gives the same object, and warns again what loading warned
    (a mesh that is not there: a skeleton is drawn instead).
    """
    urdf = tmp_path / "arm.urdf"
    shipped = Path(__file__).resolve().parents[1] / "urdf" / "two_link_planar.urdf"
    mesh = '<visual><geometry><mesh filename="missing.stl"/></geometry></visual>'
    text = shipped.read_text().replace('<link name="link1">', f'<link name="link1">{mesh}', 1)
    urdf.write_text(text)
    arm = Arm.from_urdf(urdf, "ee", "xy")
    heard = []
    for _ in range(2):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            heard.append((ArmGeometry.of(arm), [str(w.message) for w in caught]))
    (first, said), (second, said_again) = heard
    assert second is first and first.skeleton
    assert len(said) == 1 and "drawing a skeleton" in said[0] and said_again == said

    setup = build(Scenario.load("paper-s1-ks100"))
    truth, adaptation = estimation_frame(setup)
    controller = setup.controller()
    assert np.array_equal(truth, controller.reg.base.project(setup.true_arm.inertial_parameters()))
    assert np.array_equal(adaptation, controller.adaptation)
    setup.controller = None  # a second call makes no controller
    assert estimation_frame(setup)[0] is truth


def test_trials_the_output_process_cannot_read_are_drawn_by_the_run_process(
    finished: tuple[RunResult, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """It reads the trials from their files: one gone, the run's process writes every output."""
    result, reference = finished
    numbered_uuids(monkeypatch)
    with pytest.warns(UserWarning, match="could not read the trials"):
        folder, written = written_beside(
            result, tmp_path, lambda outputs, folder: (folder / "trials" / "002.npz").unlink()
        )
    _same_outputs(folder, written, reference)


def test_a_trial_read_while_the_run_went_on_is_read_again_if_its_file_was_replaced(
    finished: tuple[RunResult, Path], tmp_path: Path
) -> None:
    """A resumed folder may hold another run's trial 2 until this run saves its own over it."""
    result, _ = finished
    folder = tmp_path / "run"
    shutil.copytree(result.folder, folder)
    first, second = (folder / "trials" / f"00{k}.npz" for k in (1, 2))
    stale = tmp_path / "stale.npz"
    shutil.copyfile(first, stale)
    os.replace(stale, second)  # trial 2's file holds trial 1 when it is first read
    trials = output_workers._Trials(folder)
    trials.new()
    assert sorted(trials.rollouts) == [0, 1]
    assert np.array_equal(trials.rollout(1).x, result.history.outcomes[0].rollout.x)
    fresh = tmp_path / "fresh.npz"
    result.history.outcomes[1].rollout.save(fresh)
    os.replace(fresh, second)  # the run saves its trial 2
    assert np.array_equal(trials.rollout(1).x, result.history.outcomes[1].rollout.x)
    assert trials.rollout(0) is trials.rollouts[0][1]  # unchanged: the one read before


def test_a_pipe_where_a_trial_file_goes_is_refused_not_waited_on(
    finished: tuple[RunResult, Path], tmp_path: Path
) -> None:
    """The output process reads trial files while the run goes on: a pipe there must not hang it.

    Run in a child with a time limit, so that a reader that waits fails the test.
    """
    result, _ = finished
    folder = tmp_path / "run"
    shutil.copytree(result.folder, folder)
    pipe = folder / "trials" / "002.npz"
    pipe.unlink()
    os.mkfifo(pipe)
    code = (
        "import sys; from pathlib import Path; from ilc_pin.app.output_workers import _Trials\n"
        "from ilc_pin.errors import IlcPinError\n"
        "trials = _Trials(Path(sys.argv[1])); trials.new(); print(sorted(trials.rollouts))\n"
        "try:\n    trials.rollout(1)\nexcept IlcPinError as e:\n    print(e)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, str(folder)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    read, refused = done.stdout.splitlines()
    assert read == "[0]"
    assert refused == (
        f"{pipe}: not a rollout file written by Rollout.save ([Errno 22] not a regular file "
        f"(a pipe, a device or a socket): '{pipe}')"
    )
