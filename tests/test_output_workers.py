"""Figures and viewer.html written by processes made ready during the run: the same files."""

from __future__ import annotations

import itertools
import shutil
import uuid
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ilc_pin.app.output_workers import COST, drawn_beside, shares
from ilc_pin.app.outputs import JOBS, write_outputs
from ilc_pin.experiment.run import RunResult, run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_figure_names_are_the_outputs_written() -> None:
    from ilc_pin.app.figures import FIGURES

    assert JOBS == (*FIGURES, "viewer.html")
    assert set(COST) == set(JOBS)


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_shares_hand_out_every_output_once_and_balance_the_cost(workers: int) -> None:
    split = shares(list(JOBS), workers)
    assert sorted(j for share in split for j in share) == sorted(JOBS)
    loads = [sum(COST[j] for j in share) for share in split]
    assert len(split) == workers
    assert max(loads) - min(loads) <= max(COST.values())  # no share above another by a whole job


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


def _same_outputs(folder: Path, reference: Path, written: list[Path]) -> None:
    names = [p.name for p in written]
    assert names == list(JOBS)  # the arm plant has every figure
    for name in names:
        if name.endswith(".png"):
            a = np.asarray(Image.open(folder / name))
            b = np.asarray(Image.open(reference / name))
            assert a.shape == b.shape and np.array_equal(a, b), name
        else:
            assert (folder / name).read_bytes() == (reference / name).read_bytes()


def test_workers_write_what_the_run_process_writes(
    finished: tuple[RunResult, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    result, reference = finished
    numbered_uuids(monkeypatch)
    with drawn_beside(result.setup) as outputs:
        (worker,) = outputs.workers  # this machine has the cores
        assert len(worker.shares) == 2
        folder = tmp_path / "run"
        shutil.copytree(result.folder, folder)
        written = outputs.write(RunResult(folder, result.history, result.summary, result.setup))
    _same_outputs(folder, reference, written)
    assert all(not w.process.is_alive() for w in outputs.workers)


def test_a_dead_worker_costs_time_not_files(
    finished: tuple[RunResult, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    result, reference = finished
    numbered_uuids(monkeypatch)
    with drawn_beside(result.setup, plots=False) as outputs:
        (victim,) = outputs.workers
        victim.process.kill()
        victim.process.join()
        folder = tmp_path / "run"
        shutil.copytree(result.folder, folder)
        written = outputs.write(RunResult(folder, result.history, result.summary, result.setup))
    assert written == [folder / "viewer.html"]  # written here instead
    assert written[0].read_bytes() == (reference / "viewer.html").read_bytes()
