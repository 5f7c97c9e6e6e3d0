"""Parameter sweeps: the sweep file, the local and Dask backends, failures and resume."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import tomllib
from conftest import made_once

from ilc_pin.app.cli import main
from ilc_pin.app.sweep import Sweep, sweep_names
from ilc_pin.app.sweep_runs import METRICS, SweepResult, read_csv, run_sweep
from ilc_pin.errors import ConfigError, ResultsError

# 3 stiffnesses × 2 (Q, R) pairs = 6 runs, 2 ideal-plant trials each
SMALL = """
base = "paper-s1-ks100"
[set]
"learning.trials" = 2
"learning.plant" = "ideal"
[axes]
environment.stiffness = [10.0, 100.0, 500.0]
[zip]
"cost.Q" = [1.0, 100.0]
"cost.R" = [1.0, 0.5]
"""

# 6 runs of 2 ideal-plant trials; the third and fourth trials last 200 s instead of 4 s, a
# second or two of work each: a sweep can be killed while it runs them
KILLABLE = """
base = "paper-s1-ks100"
[set]
"learning.trials" = 2
"learning.plant" = "ideal"
[zip]
"environment.stiffness" = [10.0, 10.0, 100.0, 100.0, 500.0, 500.0]
"task_trajectory.duration" = [4.0, 4.0, 200.0, 200.0, 4.0, 4.0]
"""


@pytest.fixture(scope="module")
def small_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sweep") / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.fixture(scope="module")
def local_sweep(small_file: Path, tmp_path_factory):
    """The small sweep on a local pool of 2 processes, with plots (once for all workers)."""

    def sweep(out: Path) -> SweepResult:
        return run_sweep(Sweep.load(small_file), out, backend="local", workers=2, viewer=False)

    return made_once(tmp_path_factory, "local-sweep", sweep)


def test_points_are_the_product_of_axes_with_the_zipped_values(small_file: Path) -> None:
    sweep = Sweep.load(small_file)
    points = sweep.points()
    assert [p.values for p in points] == [
        {"environment.stiffness": k, "cost.Q": q, "cost.R": r}
        for k in (10.0, 100.0, 500.0)
        for q, r in ((1.0, 1.0), (100.0, 0.5))
    ]
    assert points[3].label == "003-stiffness=100-Q=100-R=0.5"
    scenario = sweep.scenario(points[3])
    assert scenario.data["environment"]["stiffness"] == 100.0
    assert scenario.data["cost"] == {"Q": 100.0, "R": 0.5}
    assert scenario.learning.trials == 2 and scenario.learning.plant == "ideal"
    assert scenario.name == "small/003-stiffness=100-Q=100-R=0.5"
    # the base scenario itself is untouched
    assert sweep.base.data["environment"]["stiffness"] == 100.0


def test_ranges_and_seed() -> None:
    sweep = Sweep.from_dict(
        {
            "name": "r",
            "base": "paper-s1-ks100",
            "set": {"arm.estimate_spread": 0.1},
            "axes": {
                "cost": {"R": {"start": 0.1, "stop": 100.0, "num": 4, "scale": "log"}},
                "impedance.G_D": {"start": 0.5, "stop": 1.0, "num": 3},
                "seed": [3, 4],
            },
        }
    )
    assert np.allclose(sweep.axes["cost.R"], [0.1, 1.0, 10.0, 100.0])
    assert np.allclose(sweep.axes["impedance.G_D"], [0.5, 0.75, 1.0])
    assert len(sweep.points()) == 4 * 3 * 2
    data = sweep.scenario(sweep.points()[1]).data
    assert data["arm"]["estimate_seed"] == 4 and "sensor" not in data
    noisy = Sweep.from_dict(
        {
            "base": "paper-s1-ks100",
            "name": "n",
            "set": {"sensor.noise_std": 0.1},
            "axes": {"seed": [7]},
        }
    )
    assert noisy.scenario(noisy.points()[0]).data["sensor"] == {"noise_std": 0.1, "seed": 7}


@pytest.mark.parametrize(
    ("fixed", "key", "warns"),
    [
        ({}, "seed", True),  # the paper's scenarios have nothing random
        ({"arm.estimate_spread": 0.1}, "seed", False),
        ({"sensor.noise_std": 0.1}, "seed", False),
        ({"sensor.noise_std": 0.1}, "arm.estimate_seed", True),  # the noise is the sensor's
        ({"arm.estimate_spread": 0.1}, "sensor.seed", True),
        ({"sensor.noise_std": 0.1}, "sensor.seed", False),
    ],
)
def test_a_seed_of_nothing_random_warns(fixed: dict, key: str, warns: bool) -> None:
    data = {"base": "paper-s1-ks100", "set": fixed, "axes": {key: [0, 1, 2]}}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        Sweep.from_dict(data)
    idle = [w for w in caught if "repeat the same runs" in str(w.message)]
    assert len(idle) == int(warns), [str(w.message) for w in caught]
    if warns:
        assert repr(key) in str(idle[0].message)


def test_shipped_sweeps_and_the_guide_sweep_vary_only_what_matters() -> None:
    readme = (Path(__file__).resolve().parent.parent / "docs" / "sweeps.md").read_text()
    example = re.search(r"```toml\n(base = .*?)```", readme, flags=re.S)
    assert example is not None and "seed" in example.group(1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Sweep.from_dict(tomllib.loads(example.group(1)))
        for name in sweep_names():
            Sweep.load(name)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"axes": {"environment.stifness": [1.0]}}, "did you mean environment.stiffness"),
        ({"axes": {"cost": {"Q": []}}}, "cost.Q: empty list"),
        ({"zip": {"cost.Q": [1.0, 2.0], "cost.R": [1.0]}}, "one length"),
        ({"axes": {"cost.Q": [1.0]}, "zip": {"cost.Q": [2.0]}}, "both [axes] and [zip]"),
        ({"axes": {"cost.R": {"start": 0, "stop": 1, "num": 3, "scale": "log"}}}, "log range"),
        (
            {"axes": {"learning.plant": ["arm", "moon"]}},
            "plant must be one of 'arm', 'ideal', got 'moon'",
        ),
        ({"axis": {}}, "unknown keys ['axis']"),
    ],
)
def test_bad_sweeps_are_refused_before_any_run(data: dict, message: str) -> None:
    with pytest.raises(ConfigError) as error:
        Sweep.from_dict({"name": "bad", "base": "paper-s1-ks100", **data})
    assert message in str(error.value)


def test_shipped_sweeps_load() -> None:
    assert {"paper-s1", "paper-s2"} <= set(sweep_names())
    s1, s2 = Sweep.load("paper-s1"), Sweep.load("paper-s2")
    assert s1.axes["environment.stiffness"] == [10.0, 30.0, 100.0, 300.0, 500.0]
    products = [p.values["cost.Q"] * p.values["cost.R"] for p in s2.points()]
    assert np.allclose(products, 100.0)


def test_local_sweep_writes_every_run_the_table_and_the_figure(local_sweep) -> None:
    out, result = local_sweep
    rows = read_csv(out / "sweep.csv")
    assert [int(r["run"]) for r in rows] == list(range(6)) and result.skipped == 0
    assert all(r["success"] == "True" for r in rows)
    for row in rows:
        summary = json.loads((out / row["folder"] / "summary.json").read_text())
        assert summary["finished"] and summary["trials_used"] == 2
        assert float(row["V"]) == summary["best"]["V"]
        assert np.isclose(float(row["V"]), float(row["tracking"]) + float(row["force"]))
    # physics: a stiffer field pushes harder, so the force part of V grows with K_s
    for q in ("1.0", "100.0"):
        force = [float(r["force"]) for r in rows if r["cost.Q"] == q]
        assert force[0] < force[1] < force[2]
    # every run's first trial is at the same θ₀ on the same plant: its tracking part
    # scales with Q and its force part with R
    first = [
        json.loads((out / r["folder"] / "summary.json").read_text())["trials"][0] for r in rows
    ]
    for light, heavy in zip(first[0::2], first[1::2], strict=True):
        assert np.isclose(heavy["tracking"], 100.0 * light["tracking"], rtol=1e-12)
        assert np.isclose(heavy["force"], 0.5 * light["force"], rtol=1e-12)
    assert (out / "sweep.png").stat().st_size > 20_000
    assert (out / rows[0]["folder"] / "trajectories.png").is_file()


def test_dask_local_cluster_gives_the_same_table(local_sweep, small_file: Path, tmp_path) -> None:
    out, _ = local_sweep
    result = run_sweep(
        Sweep.load(small_file),
        tmp_path / "dask",
        backend="dask",
        workers=2,
        plots=False,
        viewer=False,
    )
    assert len(result.rows) == 6 and not result.failed
    assert read_csv(tmp_path / "dask" / "sweep.csv") == read_csv(out / "sweep.csv")


def test_a_failed_run_is_recorded_and_the_sweep_goes_on(tmp_path: Path, capsys) -> None:
    sweep_file = tmp_path / "fails.toml"
    sweep_file.write_text(
        SMALL.split("[axes]")[0] + '[axes]\n"arm.q0" = [[1.0471975511965976, -2.0943951], [1.0]]\n'
    )
    code = main(
        [
            "sweep",
            str(sweep_file),
            "--out",
            str(tmp_path / "out"),
            "--workers",
            "1",
            "--no-plots",
            "--no-viewer-html",
        ]
    )
    assert code == 1
    rows = read_csv(tmp_path / "out" / "sweep.csv")
    assert [r["success"] for r in rows] == ["True", "False"]
    assert "q0 must have 2 entries" in rows[1]["error"]
    assert "ConfigError" in (tmp_path / "out" / rows[1]["folder"] / "error.txt").read_text()
    assert "failed: runs/001-q0=1" in capsys.readouterr().out


def test_a_folder_holding_another_sweep_is_refused(local_sweep, tmp_path: Path) -> None:
    out, _ = local_sweep
    other = Sweep.from_dict(
        {"name": "small", "base": "paper-s1-ks100", "axes": {"cost.Q": [1.0, 2.0]}}
    )
    with pytest.raises(ResultsError, match="holds another sweep"):
        run_sweep(other, out)


def _sweep_command(sweep_file: Path, out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "ilc_pin",
        "sweep",
        str(sweep_file),
        "--out",
        str(out),
        "--workers",
        "1",
        "--no-plots",
        "--no-viewer-html",
    ]


def test_killed_sweep_reruns_only_the_missing_runs(tmp_path: Path) -> None:
    """SIGKILL a sweep inside its third run; the rerun does the other four, and only those."""
    killable = tmp_path / "killable.toml"
    killable.write_text(KILLABLE)
    whole = tmp_path / "whole"
    run_sweep(Sweep.load(killable), whole, backend="local", workers=1, plots=False, viewer=False)
    out = tmp_path / "killed"
    process = subprocess.Popen(
        _sweep_command(killable, out),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 300
    while time.time() < deadline:  # the third run (a long one) has started
        if (out / "sweep.csv").is_file() and len(read_csv(out / "sweep.csv")) >= 2:
            break
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=60)
    finished = read_csv(out / "sweep.csv")
    assert len(finished) == 2
    stamps = {
        r["folder"]: (out / r["folder"] / "summary.json").stat().st_mtime_ns for r in finished
    }
    rerun = subprocess.run(
        _sweep_command(killable, out), capture_output=True, text=True, timeout=600
    )
    assert rerun.returncode == 0, rerun.stderr
    assert "2 of 6 runs already finished" in rerun.stdout
    for folder, stamp in stamps.items():
        assert (out / folder / "summary.json").stat().st_mtime_ns == stamp  # not redone
    columns = ["run", "environment.stiffness", "task_trajectory.duration", *METRICS, "folder"]
    pick = lambda rows: [{k: r[k] for k in columns} for r in rows]  # noqa: E731
    assert pick(read_csv(out / "sweep.csv")) == pick(read_csv(whole / "sweep.csv"))


def test_the_guide_sweep_file_is_a_valid_sweep() -> None:
    import re

    from ilc_pin.experiment.scenario import tomllib  # tomli before Python 3.11

    readme = (Path(__file__).resolve().parent.parent / "docs" / "sweeps.md").read_text()
    block = re.search(r"```toml\n(.*?)```", readme, flags=re.S)
    assert block is not None
    sweep = Sweep.from_dict({"name": "readme", **tomllib.loads(block.group(1))})
    assert len(sweep.points()) == 5 * 4 * 3
    assert sweep.base.learning.trials == 10


def test_cli_on_a_running_dask_scheduler(local_sweep, small_file: Path, tmp_path: Path) -> None:
    """``--scheduler ADDRESS``: the runs go to a cluster that was already up."""
    from distributed import LocalCluster

    whole, _ = local_sweep
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        code = main(
            [
                "sweep",
                str(small_file),
                "--out",
                str(tmp_path / "out"),
                "--backend",
                "dask",
                "--scheduler",
                cluster.scheduler_address,
                "--no-plots",
                "--no-viewer-html",
            ]
        )
        assert code == 0
        assert len(cluster.scheduler.workers) == 2  # the cluster outlives the sweep
    assert read_csv(tmp_path / "out" / "sweep.csv") == read_csv(whole / "sweep.csv")
