"""Trials run elsewhere: ``ilc-pin trials`` driving a robot that ilc-pin did not write.

The robot here is written in this file alone: the paper's target impedance
(eq. 44, ``M_D ẍ + C_D ẋ + G_D (x − x_r) = f``) integrated by a hand RK4 at
2 kHz, in the paper's divergent field (eq. 45, ``f = K_s (r₀ − r) n̂``), logged
at about 500 Hz with jitter. It reads only ``next/reference.csv`` and
``next/trial.json`` and writes a CSV log; ilc-pin reads only the log.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from ilc_pin.app.cli import main
from ilc_pin.cost import CostParts
from ilc_pin.environments.base import Environment
from ilc_pin.environments.free import NoEnvironment
from ilc_pin.errors import InputError
from ilc_pin.experiment.logs import read_log
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import TrialRunner, make_learner, trial_learner
from ilc_pin.learning import TrialOutcome, learn
from ilc_pin.learning.safety import SafetyRule
from ilc_pin.learning.sequential import OneTrialLearner

M_D, C_D, G_D = 0.1, 0.5, 0.6  # eq. (44): Ξ = 3, Ω = 2
K_S, R_0, CENTRE = 100.0, 0.3, np.array([-0.1, 0.25])  # eq. (45) at K_s = 100 N/m
OPTIMUM = 0.35274
"""paper-s1-ks100's optimum V on the ideal plant, as docs/learning.md quotes it (a grid over θ
refined by Nelder–Mead, ``bench/bench_impedance.py``)."""


def field(x: np.ndarray) -> np.ndarray:
    """The divergent field at ``x`` [m] → [N], pushing out from the centre inside r₀."""
    d = x - CENTRE
    r = float(np.hypot(*d))
    return K_S * (R_0 - r) * d / r if 0.0 < r <= R_0 else np.zeros(2)


class Robot:
    """An impedance-controlled robot of its own: hand RK4 at 2 kHz, a log at ~500 Hz.

    Args:
        seed: Of the jitter of its log's sample times.
    """

    STEP = 1 / 2000

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def run(self, folder: Path, log: Path) -> float:
        """Run the trial ``folder/next`` asks for, write its CSV log; returns its own V."""
        trial = json.loads((folder / "next" / "trial.json").read_text())
        table = np.loadtxt(folder / "next" / "reference.csv", delimiter=",", skiprows=1)
        steps = int(round(trial["duration"] / self.STEP))
        half = np.arange(2 * steps + 1) * self.STEP / 2
        x_r = np.column_stack([np.interp(half, table[:, 0], table[:, j]) for j in (1, 2)])

        def rate(k: int, s: np.ndarray) -> np.ndarray:  # k: the half step
            x, v = s[:2], s[2:]
            return np.concatenate([v, (field(x) - C_D * v - G_D * (x - x_r[k])) / M_D])

        s = np.zeros(4)
        times, states = [0.0], [s]
        next_log = self._interval()
        for i in range(steps):
            k1 = rate(2 * i, s)
            k2 = rate(2 * i + 1, s + self.STEP / 2 * k1)
            k3 = rate(2 * i + 1, s + self.STEP / 2 * k2)
            k4 = rate(2 * i + 2, s + self.STEP * k3)
            s = s + self.STEP / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t = (i + 1) * self.STEP
            if t >= next_log or i == steps - 1:
                times.append(t)
                states.append(s)
                next_log = t + self._interval()
        t, x = np.array(times), np.array(states)[:, :2]
        f = np.array([field(p) for p in x])
        np.savetxt(log, np.column_stack([t, x, f]), delimiter=",", header="t,x_1,x_2,f_1,f_2",
                   comments="")  # fmt: skip
        x_t = np.column_stack([np.zeros_like(t), 0.5 * t**2 / 16])  # eq. (43)
        return float(np.trapezoid(np.sum((x - x_t) ** 2, 1) + np.sum(f**2, 1), t))  # Q = R = 1

    def _interval(self) -> float:
        return 0.002 * (1 + 0.2 * self.rng.uniform(-1, 1))


def summary_of(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


def test_an_outside_robot_learns_paper_s1_in_ten_trials(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Through ``ilc-pin trials``: the best V within 3 % of the optimum, each V within 1 %."""
    run, robot = tmp_path / "run", Robot()
    assert main(["trials", "start", "paper-s1-ks100", "--out", str(run),
                 "--set", "learning.trials=10"]) == 0  # fmt: skip
    for k in range(1, 11):
        own = robot.run(run, tmp_path / f"log{k}.csv")
        options = [] if k == 10 else ["--no-plots"]
        assert main(["trials", "tell", str(run), str(tmp_path / f"log{k}.csv"), *options]) == 0
        row = summary_of(run)["trials"][-1]
        assert row["trial"] == k and row["status"] == "ok"
        assert row["V"] == pytest.approx(own, rel=0.01)  # the robot's own V
        assert "resampled from" in row["resampled"]
        assert row["predicted"]["V"] is not None
    printed = capsys.readouterr().out
    assert "pred. V" in printed and "the log was resampled from" in printed
    summary = summary_of(run)
    assert summary["finished"] and summary["trials_used"] == 10
    assert summary["best"]["V"] <= 1.03 * OPTIMUM
    assert json.loads((run / "next" / "trial.json").read_text())["finished"]
    assert not (run / "next" / "reference.csv").exists()
    assert (run / "learning.png").is_file() and (run / "viewer.html").is_file()
    assert main(["trials", "status", str(run)]) == 0
    assert "finished" in capsys.readouterr().out
    assert main(["run", "--resume", str(run)]) == 2  # not a folder for simulated trials
    assert "ilc-pin trials tell" in capsys.readouterr().err


def bad_logs(good: Path, folder: Path) -> dict[str, tuple[Path, list[str]]]:
    """Logs of trial 1 that must be refused, each with its extra options."""
    text = good.read_text().splitlines()
    table = np.loadtxt(good, delimiter=",", skiprows=1)

    def write(name: str, header: str, rows: np.ndarray, comment: str = "") -> Path:
        path = folder / name
        np.savetxt(path, rows, delimiter=",", header=header, comments="")
        if comment:
            path.write_text(comment + "\n" + path.read_text())
        return path

    nan = table.copy()
    nan[len(nan) // 2, 2] = np.nan
    ms = table.copy()
    ms[:, 0] *= 1000
    huge = table.copy()
    huge[len(huge) // 2, 3] = 1e300  # f_1: overflowed V, and a trial was spent on it
    spike = table.copy()
    spike[len(spike) // 3, 4] = -2e6  # f_2: no sensor's reading
    holed = np.delete(table, np.s_[100:200], axis=0)  # 0.2 s without a sample
    return {
        "two samples": (write("two_rows.csv", text[0], table[[0, -1]]), []),
        "a gap": (write("gap.csv", text[0], holed), []),
        "1e300 N": (write("huge.csv", text[0], huge), []),
        "2e6 N": (write("spike.csv", text[0], spike), []),
        "NaN": (write("nan.csv", text[0], nan), []),
        "missing column": (write("missing.csv", "t,x_1,x_2,f_1", table[:, :4]), []),
        "ms for s": (write("ms.csv", text[0], ms), []),
        "wrong trial (option)": (good, ["--trial", "2"]),
        "wrong trial (log)": (write("two.csv", text[0], table, "# trial: 2"), []),
    }


SAID = {
    "two samples": "4 s between samples 1 and 2",
    "a gap": "at most 0.025 s between samples (40 Hz)",
    "1e300 N": "f is 1e+300 N at sample",
    "2e6 N": "f is -2e+06 N at sample",  # signed, as logged
    "ms for s": "milliseconds for seconds?",
}
"""What the refusal of some of :func:`bad_logs` says."""


def test_bad_logs_are_refused_in_one_line_and_change_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, robot = tmp_path / "run", Robot(seed=1)
    assert main(["trials", "start", "paper-s1-ks100", "--out", str(run)]) == 0
    good = tmp_path / "good.csv"
    robot.run(run, good)
    files = ["summary.json", "next/trial.json", "next/reference.csv"]
    before = {name: (run / name).read_bytes() for name in files}
    capsys.readouterr()
    for what, (log, options) in bad_logs(good, tmp_path).items():
        assert main(["trials", "tell", str(run), str(log), *options]) == 2, what
        err = capsys.readouterr().err.strip()
        assert err.startswith("ilc-pin: error: ") and "\n" not in err, (what, err)
        assert SAID.get(what, "") in err, (what, err)
        assert {name: (run / name).read_bytes() for name in files} == before, what
        assert not list((run / "trials").iterdir()), what
    assert main(["trials", "tell", str(run), str(good), "--trial", "1", "--no-plots"]) == 0
    late = tmp_path / "late.csv"  # one more sample 0.2 s past the end: cut, not a gap
    table = np.loadtxt(good, delimiter=",", skiprows=1)
    extra = table[-1].copy()
    extra[0] += 0.2
    np.savetxt(late, np.vstack([table, extra]), delimiter=",", header=good.read_text().split()[0],
               comments="")  # fmt: skip
    from ilc_pin.experiment.elsewhere import open_run

    assert read_log(late, open_run(run).setup).t[-1] == pytest.approx(table[-1, 0] + 0.2)
    told = {name: (run / name).read_bytes() for name in files}
    capsys.readouterr()
    assert main(["trials", "tell", str(run), str(good), "--no-plots"]) == 2  # a retried tell
    err = capsys.readouterr().err
    assert "holds trial 1's measurements" in err and "was a tell retried?" in err, err
    assert {name: (run / name).read_bytes() for name in files} == told
    robot.run(run, tmp_path / "second.csv")  # and the run goes on
    assert main(["trials", "tell", str(run), str(tmp_path / "second.csv"), "--no-plots"]) == 0
    assert [row["trial"] for row in summary_of(run)["trials"]] == [1, 2]
    assert json.loads((run / "next" / "trial.json").read_text())["trial"] == 3


def test_a_log_of_joints_or_an_npz_gives_the_trial_of_the_task_log(tmp_path: Path) -> None:
    """``t,q,dq,f`` (x from the arm's kinematics) and NPZ give the V of ``t,x,f``."""
    setup = build(Scenario.load("paper-s1-ks100"))
    t = np.linspace(0.0, 4.0, 1601)
    q = setup.q0 + np.column_stack([0.05 * np.sin(t), -0.04 * t * (4 - t) / 4])
    dq = np.gradient(q, t, axis=0)
    x = np.array([setup.arm.task_position(row) for row in q]) - setup.origin
    f = np.array([field(p) for p in x])
    np.savetxt(tmp_path / "q.csv", np.column_stack([t, q, dq, f]), delimiter=",",
               header="t,q_1,q_2,dq_1,dq_2,f_1,f_2", comments="")  # fmt: skip
    np.savetxt(
        tmp_path / "x.csv",
        np.column_stack([f, t, x]),
        delimiter=",",
        header="f_1,f_2,t,x_1,x_2",
        comments="",
    )  # fmt: skip  (any column order)
    np.savez(tmp_path / "x.npz", t=t, x=x, f=f, trial=4)
    theta = np.array([0.4, 0.3])
    values = []
    for name in ("q.csv", "x.csv", "x.npz"):
        log = read_log(tmp_path / name, setup)
        values.append(TrialOutcome.from_measurements(setup, theta, log.t, log.x, log.f).value)
    assert values[1] == values[2] == pytest.approx(values[0], rel=1e-12)
    assert read_log(tmp_path / "x.npz", setup).trial == 4
    assert read_log(tmp_path / "q.csv", setup).q is not None


def test_one_trial_learner_asks_for_probes_one_at_a_time_and_says_why() -> None:
    """Without predictions the trust region probes: one trial per proposal all the same."""
    scenario = Scenario.load("paper-s1-ks100").with_overrides(
        **{"learning.plant": "ideal", "learning.predict": False}
    )
    setup = build(scenario)
    learner = OneTrialLearner(make_learner(setup))
    runner = TrialRunner(setup, "ideal")
    notes, shapes = [], []

    def trial(theta: np.ndarray) -> TrialOutcome:
        notes.append(learner.note)
        return runner(theta)

    propose = learner.propose

    def recorded() -> np.ndarray:
        proposal = propose()
        shapes.append(proposal.shape)
        return proposal

    learner.propose = recorded  # type: ignore[method-assign]
    history = learn(learner, trial, 5)
    assert len(history.outcomes) == 5 and set(shapes) == {(1, 2)}
    assert "2 trials at once" in notes[2] and "finite-difference probes" in notes[2]
    assert history.best_so_far[-1] < history.values[0]


def test_the_safety_rule_shrinks_a_risky_step_towards_the_best() -> None:
    """V = 1 + 10 |θ|², peak = 5 |θ| N: from the best θ = 0 (V = 1) towards θ = [1, 0]."""

    def forecast(thetas: np.ndarray, environment: Environment) -> np.ndarray:
        norm = np.linalg.norm(thetas, axis=1)
        return np.column_stack([1 + 10 * norm**2, 5 * norm])

    best, step, nowhere = (
        TrialOutcome(np.zeros(2), CostParts(1.0, 0.0)),
        np.array([1.0, 0.0]),
        NoEnvironment(2),
    )
    theta, predicted = SafetyRule(forecast).check(step, best, nowhere)
    assert theta is not None and theta[0] == 0.25 and predicted.value == 1.625  # ≤ 2 × 1
    assert "max_cost_ratio" in predicted.note and predicted.shrink == 0.25
    theta, predicted = SafetyRule(forecast, max_force=0.5).check(step, best, nowhere)
    assert theta is not None and theta[0] == 0.0625 and "max_force" in predicted.note
    theta, predicted = SafetyRule(forecast, max_force=1e-3).check(step, best, nowhere)
    assert theta is None and "no step" in predicted.note
    theta, predicted = SafetyRule(forecast).check(np.array([0.1, 0.0]), best, nowhere)
    assert theta is not None and theta[0] == 0.1 and predicted.note == ""  # V = 1.1: kept

    def overestimates_the_best(thetas: np.ndarray, environment: Environment) -> np.ndarray:
        norm = np.linalg.norm(thetas, axis=1)  # predicts 5 at the best (measured 1), 0.05 at 0.1
        return np.column_stack([5.0 - 495.0 * norm**2, 5 * norm])

    theta, predicted = SafetyRule(overestimates_the_best).check(np.array([0.1, 0.0]), best, nowhere)
    assert theta is not None and predicted.value == pytest.approx(0.01, rel=1e-12)
    # 1 + (0.05 − 5) < 0, and no V is: anchored by the ratio instead, 0.05 × 1 / 5 (it was 0)


def test_the_python_api_runs_a_loop_of_its_own() -> None:
    """``trial_learner`` and ``TrialOutcome.from_measurements``: propose, measure, tell."""
    setup = build(Scenario.load("paper-s1-ks100"))
    learner = trial_learner(setup)
    robot_setup = build(
        Scenario.load("paper-s1-ks100").with_overrides(**{"learning.plant": "ideal"})
    )
    runner = TrialRunner(robot_setup, "ideal")
    for _ in range(4):
        theta = learner.propose()[0]
        measured = runner(theta).rollout
        assert measured is not None
        outcome = TrialOutcome.from_measurements(
            setup, theta, measured.t, measured.x, measured.f_ext
        )
        assert outcome.value == pytest.approx(measured.cost(setup.cost).total, rel=1e-9)
        learner.tell([outcome])
    assert learner.best is not None and learner.best.value < 0.5


def test_the_tutorial_runs(capsys: pytest.CaptureFixture[str]) -> None:
    """docs/tutorial_trials.md's loop: six trials of the simulated arm, told by measurements."""
    text = (Path(__file__).resolve().parent.parent / "docs" / "tutorial_trials.md").read_text()
    (block,) = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    namespace: dict = {}
    exec(compile(block, "tutorial_trials.md", "exec"), namespace)
    assert namespace["learner"].best.value < 0.36  # from V = 0.45 (the optimum is 0.3527)
    assert "trial 6: V = " in capsys.readouterr().out


HEADER = """std_msgs/Header header
"""
DEPENDENCIES = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
JOINT_STATE = HEADER + "string[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
WRENCH = """================================================================================
MSG: geometry_msgs/Wrench
geometry_msgs/Vector3 force
geometry_msgs/Vector3 torque
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""


def test_a_ros2_bag_gives_the_trial_of_its_joint_log(tmp_path: Path) -> None:
    """JointState at 250 Hz, WrenchStamped at 333 Hz, stamped in ROS time: the V of the CSV."""
    writer_module = pytest.importorskip("mcap_ros2.writer")
    setup = build(Scenario.load("paper-s1-ks100"))
    t = np.linspace(0.0, 4.0, 1001)
    q = setup.q0 + np.column_stack([0.05 * np.sin(t), -0.04 * t * (4 - t) / 4])
    dq = np.gradient(q, t, axis=0)
    x = np.array([setup.arm.task_position(row) for row in q]) - setup.origin
    t_w = np.linspace(0.0, 4.0, 1333)
    x_w = np.column_stack([np.interp(t_w, t, column) for column in x.T])
    f_w = np.array([field(p) for p in x_w])
    start = 1.7e9  # a ROS clock

    def stamp(s: float) -> dict:
        return {"sec": int(start + s), "nanosec": int(round((start + s) % 1 * 1e9))}

    with open(tmp_path / "trial.mcap", "wb") as stream:
        writer = writer_module.Writer(stream)
        joints = writer.register_msgdef("sensor_msgs/JointState", JOINT_STATE + DEPENDENCIES)
        wrench = writer.register_msgdef(
            "geometry_msgs/WrenchStamped",
            HEADER + "geometry_msgs/Wrench wrench\n" + DEPENDENCIES + WRENCH,
        )
        for k, s in enumerate(t):
            message = {"header": {"stamp": stamp(s), "frame_id": ""},
                       "name": setup.arm.joint_names, "position": q[k].tolist(),
                       "velocity": dq[k].tolist(), "effort": []}  # fmt: skip
            writer.write_message("/joint_states", joints, message, int((start + s) * 1e9))
        for k, s in enumerate(t_w):
            force, torque = {"x": f_w[k, 0], "y": f_w[k, 1], "z": 0.0}, {"x": 0, "y": 0, "z": 0}
            message = {"header": {"stamp": stamp(s), "frame_id": "world"},
                       "wrench": {"force": force, "torque": torque}}  # fmt: skip
            writer.write_message("/wrench", wrench, message, int((start + s) * 1e9))
        writer.finish()
    theta = np.array([0.4, 0.3])
    bag = read_log(
        tmp_path / "trial.mcap", setup, joint_topic="/joint_states", wrench_topic="/wrench"
    )
    from_bag = TrialOutcome.from_measurements(setup, theta, bag.t, bag.x, bag.f, **bag.joints)
    f = np.array([field(p) for p in x])
    direct = TrialOutcome.from_measurements(setup, theta, t, x, f)
    assert from_bag.value == pytest.approx(direct.value, rel=1e-3)
    with pytest.raises(InputError, match="no message on /wrist"):
        read_log(tmp_path / "trial.mcap", setup, joint_topic="/joint_states", wrench_topic="/wrist")


def test_an_interrupted_tell_is_repaired_by_status(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Trial 1 recorded but next/ still of trial 1: tell refuses, status rewrites next/."""
    run, robot = tmp_path / "run", Robot(seed=2)
    assert main(["trials", "start", "paper-s1-ks100", "--out", str(run)]) == 0
    robot.run(run, tmp_path / "one.csv")
    old = {name: (run / "next" / name).read_bytes() for name in ("trial.json", "reference.csv")}
    assert main(["trials", "tell", str(run), str(tmp_path / "one.csv"), "--no-plots"]) == 0
    for name, content in old.items():  # as if the tell had stopped before writing next/
        (run / "next" / name).write_bytes(content)
    capsys.readouterr()
    assert main(["trials", "tell", str(run), str(tmp_path / "one.csv")]) == 2
    assert "interrupted" in capsys.readouterr().err
    assert main(["trials", "status", str(run)]) == 0
    assert "rewritten" in capsys.readouterr().out
    assert json.loads((run / "next" / "trial.json").read_text())["trial"] == 2
    wanted = {name: (run / "next" / name).read_bytes() for name in ("trial.json", "reference.csv")}
    for deleted in ("next/reference.csv", "next/trial.json", "next"):  # by hand
        shutil.rmtree(run / deleted) if deleted == "next" else (run / deleted).unlink()
        assert main(["trials", "tell", str(run), str(tmp_path / "one.csv")]) == 2
        assert "missing; ilc-pin trials status" in capsys.readouterr().err, deleted
        assert main(["trials", "status", str(run)]) == 0
        assert "missing; rewritten" in capsys.readouterr().out, deleted
        assert {n: (run / "next" / n).read_bytes() for n in wanted} == wanted, deleted
    robot.run(run, tmp_path / "two.csv")
    assert main(["trials", "tell", str(run), str(tmp_path / "two.csv"), "--no-plots"]) == 0


def test_a_run_without_a_told_trial_whose_next_was_deleted_is_still_one_of_trials_elsewhere(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Its status said it was a run of simulated trials, and run --resume ran 20 into it."""
    run = tmp_path / "run"
    assert main(["trials", "start", "paper-s1-ks100", "--out", str(run)]) == 0
    wanted = {name: (run / "next" / name).read_bytes() for name in ("trial.json", "reference.csv")}
    shutil.rmtree(run / "next")
    capsys.readouterr()
    assert main(["run", "--resume", str(run)]) == 2
    assert "holds trials run elsewhere" in capsys.readouterr().err
    assert main(["trials", "status", str(run)]) == 0
    assert "missing; rewritten" in capsys.readouterr().out
    assert {n: (run / "next" / n).read_bytes() for n in wanted} == wanted
    assert json.loads((run / "summary.json").read_text())["trials_used"] == 0
