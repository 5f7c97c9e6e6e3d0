"""The real-time trial loop (ilc_pin.hardware.loop) against fake robots, then the stand-in robot.

The fakes test the loop on its own (the tests on the stand-in robot test it
whole): a unit-mass plant per joint stepped on each write, stamped by the
wall clock, into which a test injects a NaN sample, a repeated time stamp or
a refusal at a chosen tick; and a controller that records what it is given.
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ilc_pin.app.cli import main
from ilc_pin.errors import ConfigError, IlcPinError, InputError
from ilc_pin.experiment.files import apply_overrides
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario, load_scenario
from ilc_pin.experiment.setup import build
from ilc_pin.hardware.loop import run_trial
from ilc_pin.hardware.robot import Measurement
from ilc_pin.sim.engines import simulate, wall_clock

RATE = 1000.0
HOLD = np.array([0.5, -0.5])
"""The fake controller's hold torque, told apart from any torque of its law."""


class FakeController:
    """The controller's interface to the loop: a PD law that refuses non-finite inputs."""

    n = m = 2
    r = 3
    dt = 1.0 / RATE
    estimate_radius = 1.0
    excitation = None
    joint_limits = (np.full(2, -1.0), np.full(2, 1.0))
    joint_names = ["j1", "j2"]

    def __init__(self, gravity: str = "command"):
        self.gains = SimpleNamespace(rate=RATE, gravity=gravity)
        self.psi = np.zeros(self.r)
        self.x = self.xdot = self.eps = np.zeros(self.m)
        self.s = self.tau = np.zeros(self.n)
        self.saturated = self.sensor_fault = False
        self.projected = 0
        self.periods: list[float | None] = []
        self.forces: list[np.ndarray] = []
        self.references: list[np.ndarray] = []
        self.started: dict = {}
        self.interrupt_at: int | None = None

    def prepare(self) -> None:
        assert not self.started, "compiled before the robot starts"

    def export_state(self) -> np.ndarray:
        return self.psi.copy()

    def load_state(self, state: np.ndarray) -> None:
        self.psi = state.copy()

    def start(self, q, dq, reference=None, t=0.0, duration=None, tau=None, **reset) -> None:
        self.started = {"q": q.copy(), "reference": reference, "duration": duration, **reset}

    def step(self, q, dq, f_ext, x_r=None, dt=None) -> np.ndarray:
        if np.shape(q) != (self.n,):
            raise InputError(f"q (joint positions) must have shape ({self.n},)")
        if not np.all(np.isfinite(q)):
            raise InputError("q (joint positions) is not finite")
        if len(self.periods) == self.interrupt_at:
            raise KeyboardInterrupt
        self.periods.append(dt)
        self.forces.append(np.array(f_ext))
        self.references.append(np.array(x_r))
        self.x, self.xdot = q.copy(), dq.copy()
        self.psi = self.psi + 1.0
        self.sensor_fault = not bool(np.all(np.isfinite(f_ext)))
        self.tau = -10.0 * (q - x_r) - 2.0 * dq
        return self.tau

    def hold(self, q, dq) -> np.ndarray:
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(dq))
        return HOLD.copy()


class FakeRobot:
    """Two unit masses, stepped by one period on each write, stamped by the wall clock.

    Args:
        paced: Block in read until the next period (as libfranka does).
        nan_at: Tick (writes so far) whose q is NaN.
        leave_at: Tick (writes so far) from which the first joint is at ``left`` (1.5, past its
            limit 1).
        stale_at: Ticks (writes so far) whose reads repeat the previous time stamp.
        fail_write_at: Write number at which the robot refuses (and stays refusing).
        fail_read_at: Tick whose read raises an OSError (once).
        wrench_frame: Report a wrench in this frame instead of a force.
    """

    rate = RATE
    adds_gravity = False

    def __init__(self, paced=False, nan_at=None, stale_at=(), fail_write_at=None,
                 fail_read_at=None, wrench_frame=None, leave_at=None):  # fmt: skip
        self.paced = paced
        self.wrench_frame = wrench_frame
        self.nan_at, self.stale_at, self.leave_at, self.left = nan_at, set(stale_at), leave_at, 1.5
        self.fail_write_at, self.fail_read_at = fail_write_at, fail_read_at
        self.q, self.dq = np.array([0.1, -0.2]), np.zeros(2)
        self.reads = 0
        self.writes: list[np.ndarray] = []
        self.write_times: list[float] = []
        self.calls: list[str] = []
        self.refusing = False
        self.t_last = 0.0

    def _sample(self) -> Measurement:
        t = time.perf_counter() - self.t_start
        if len(self.writes) in self.stale_at:  # every read of this tick repeats the last
            t = self.t_last
        self.t_last = t
        q = np.full(2, np.nan) if len(self.writes) == self.nan_at else self.q.copy()
        if self.leave_at is not None and len(self.writes) >= self.leave_at:
            q = np.array(self.left, dtype=float) if np.ndim(self.left) else q
            q[0] = q[0] if np.ndim(self.left) else self.left
        force = None if self.wrench_frame else np.array([1.0, 2.0])
        wrench = np.arange(6.0) if self.wrench_frame else None
        return Measurement(t, q, self.dq.copy(), wrench=wrench, force=force)

    def start(self) -> Measurement:
        self.calls.append("start")
        self.t_start = time.perf_counter()
        self.next_cycle = self.t_start + 1.0 / RATE
        return self._sample()

    def read(self) -> Measurement:
        self.reads += 1
        if len(self.writes) == self.fail_read_at:
            raise OSError("the connection dropped")
        if self.paced:
            while time.perf_counter() < self.next_cycle:
                pass
            self.next_cycle += 1.0 / RATE
        return self._sample()

    def write(self, tau: np.ndarray) -> None:
        if self.refusing or len(self.writes) == self.fail_write_at:
            self.refusing = True
            raise IlcPinError("torque rate 1e+04 N·m/s above the limit on joint 1")
        self.writes.append(np.array(tau))
        self.write_times.append(time.perf_counter())
        self.dq = self.dq + tau / RATE
        self.q = self.q + self.dq / RATE

    def stop(self) -> None:
        self.calls.append("stop")


def reference(t: float) -> np.ndarray:
    return np.array([0.1 + 0.01 * t, -0.2])


def trial(robot, controller=None, duration=0.2, **options):
    controller = controller or FakeController()
    return run_trial(robot, controller, reference, duration, hold_time=0.01, **options), controller


@pytest.mark.parametrize("paced", [False, True])
def test_a_trial_runs_every_tick_at_the_rate(paced: bool) -> None:
    robot = FakeRobot(paced=paced)
    scheduler = os.sched_getscheduler(0)
    rollout, controller = trial(robot, duration=0.5)
    assert os.sched_getscheduler(0) == scheduler and gc.isenabled()  # both given back
    assert isinstance(rollout.meta["fifo"], bool)
    assert rollout.status == "ok", rollout.reason
    assert len(rollout.t) == 501 == len(robot.writes)
    assert robot.calls == ["start", "stop"]
    # counted, not timed: the miss rate of a loaded machine is bench_realtime_trials.py's to measure
    assert 0 <= rollout.meta["deadline_misses"] < 250 and 0 <= rollout.meta["late_reads"] < 250
    gaps = np.diff(robot.write_times)
    assert abs(np.median(gaps) - 1e-3) < 1e-4
    elapsed = np.array(robot.write_times) - robot.write_times[0]
    assert np.all(elapsed >= np.arange(501) / RATE - 5e-4)  # no tick released before its slot
    if rollout.meta["deadline_misses"] == 0:  # every tick in its slot (a loaded machine misses)
        assert elapsed[-1] == pytest.approx(0.5, abs=1.1e-3)  # in the schedule's phase: no drift
    assert 0 < rollout.meta["loop_time_p999"] <= rollout.meta["loop_time_max"]
    assert controller.periods[0] is None  # the first step has no period before it
    assert abs(np.median(controller.periods[1:]) - 1e-3) < 1e-4  # the robot's, measured
    assert np.allclose(rollout.t, np.arange(501) / RATE, rtol=0, atol=1e-12)
    assert 0 <= rollout.meta["time_stamp_lag_max"] < 0.02
    assert np.allclose(rollout.x_r, [reference(k / RATE) for k in range(501)])
    assert np.allclose(rollout.tau, robot.writes)
    assert np.allclose(rollout.f_ext, [1.0, 2.0]) and np.allclose(rollout.f_measured, [1.0, 2.0])
    assert np.allclose(rollout.psi[:, 0], np.arange(1, 502))
    assert np.isnan(rollout.lyapunov).all() and rollout.meta["engine"] == "robot"
    assert controller.started["reference"] is None and controller.started["keep_estimate"]


def test_the_task_is_recorded_at_the_ticks_times() -> None:
    rollout, _ = trial(FakeRobot(), duration=0.05, task=lambda t: np.array([t, 2 * t]))
    assert np.allclose(rollout.x_t, np.c_[rollout.t, 2 * rollout.t])
    assert np.allclose(rollout.t, np.arange(51) / RATE, rtol=0, atol=1e-12)


def test_a_wrench_is_mapped_to_task_force_by_the_arm() -> None:
    seen = []

    class Arm:
        name, ee_frame, task = "fake", "ee", "xy"

        def wrench_to_task(self, q, wrench, frame):
            seen.append(frame)
            return wrench[:2] * 10

    rollout, _ = trial(FakeRobot(wrench_frame="sensor"), duration=0.01, arm=Arm())
    assert np.allclose(rollout.f_measured, [0.0, 10.0]) and set(seen) == {"sensor"}
    assert rollout.meta["arm"] == "fake"
    with pytest.raises(InputError, match="pass arm= to map it"):
        trial(FakeRobot(wrench_frame="sensor"), duration=0.01)


def test_a_nan_measurement_fails_the_trial_at_its_tick_after_holding_the_robot() -> None:
    robot = FakeRobot(nan_at=50)
    rollout, controller = trial(robot)
    assert rollout.status == "failed"
    assert rollout.reason == (
        "tick 50 (t = 0.050 s): q (joint positions) is not finite; the robot was held and stopped"
    )
    assert len(robot.writes) == 50 + 10  # ticks 0..49, then 10 ms of hold
    assert all(np.array_equal(w, HOLD) for w in robot.writes[50:])
    assert robot.calls == ["start", "stop"]
    assert len(rollout.t) == 51 and np.isnan(rollout.q[-1]).all()
    assert np.array_equal(rollout.tau[-1], HOLD)
    assert np.array_equal(controller.psi, np.zeros(3))  # a failed trial leaves the estimate


def test_a_joint_past_its_limits_fails_the_trial_as_in_a_simulated_one() -> None:
    """The stand-in robot's arm once ran on to q ≈ 1e45 rad before a NaN stopped the loop."""
    robot = FakeRobot(leave_at=50)
    rollout, controller = trial(robot)
    assert rollout.failed and len(controller.periods) == 50  # never stepped past the limit
    assert "tick 50 (t = 0.050 s): joint 'j1' left its limits: q = 1.5 not in [-1, 1]" in (
        rollout.reason
    )
    assert "the robot was held and stopped" in rollout.reason
    assert np.array_equal(robot.writes[50], HOLD) and robot.calls == ["start", "stop"]
    for q in ([0.1, -0.2, 0.3], [np.inf, 0.0]):  # another arm's measurement, an inf: refused
        odd = FakeRobot(leave_at=50)  # by the step, in its words, and the hold uses the last
        odd.left = q  # good measurement
        rollout, _ = trial(odd)
        assert rollout.failed and "left its limits" not in rollout.reason, rollout.reason
        assert np.array_equal(odd.writes[50], HOLD)
    grazing = FakeRobot(leave_at=50)
    grazing.left = 1.0015  # within the grace of 0.1 % of the range (2 mrad), as simulated
    rollout, _ = trial(grazing)
    assert not rollout.failed, rollout.reason


def test_a_robot_that_refuses_a_torque_fails_the_trial_and_is_stopped() -> None:
    robot = FakeRobot(fail_write_at=30)
    rollout, _ = trial(robot)
    assert rollout.status == "failed" and len(robot.writes) == 30
    assert rollout.reason == (
        "tick 30 (t = 0.030 s): torque rate 1e+04 N·m/s above the limit on joint 1; the robot "
        "was stopped"
    )
    assert robot.calls == ["start", "stop"] and len(rollout.t) == 31
    assert np.isnan(rollout.tau[-1]).all()  # no torque reached the robot at the failing tick


def test_a_failed_read_holds_the_robot_at_its_last_good_measurement() -> None:
    robot = FakeRobot(fail_read_at=20)
    rollout, _ = trial(robot)
    assert rollout.reason == (
        "tick 20 (t = 0.020 s): the connection dropped; the robot was held and stopped"
    )
    assert len(rollout.t) == 20 and all(np.array_equal(w, HOLD) for w in robot.writes[20:])
    assert robot.calls == ["start", "stop"]


def test_an_interrupt_holds_and_stops_the_robot_then_propagates() -> None:
    robot, controller = FakeRobot(), FakeController()
    controller.interrupt_at = 10
    with pytest.raises(KeyboardInterrupt):
        trial(robot, controller)
    assert all(np.array_equal(w, HOLD) for w in robot.writes[10:]) and len(robot.writes) == 20
    assert robot.calls == ["start", "stop"]


def test_a_stale_time_stamp_is_a_late_read_and_the_last_torque_is_written_again() -> None:
    robot = FakeRobot(stale_at={40, 41, 42})
    rollout, controller = trial(robot)
    assert rollout.status == "ok", rollout.reason
    assert rollout.meta["late_reads"] >= 3 and len(robot.writes) == 201
    assert len(controller.periods) == 201 - 3  # stale reads are not stepped
    assert all(np.array_equal(robot.writes[k], robot.writes[39]) for k in (40, 41, 42))
    assert controller.periods[40] == pytest.approx(4e-3, abs=5e-4)  # from tick 39's sample
    assert np.allclose(
        rollout.t, np.arange(201) / RATE, rtol=0, atol=1e-12
    )  # a stale tick keeps its row


def test_too_many_stale_reads_in_a_row_fail_the_trial() -> None:
    robot = FakeRobot(stale_at=range(40, 100))
    rollout, _ = trial(robot)
    assert rollout.reason == (
        "tick 49 (t = 0.049 s): the robot's time stamp did not advance for 10 reads; the robot "
        "was held and stopped"
    )
    assert rollout.meta["late_reads"] >= 10 and robot.calls == ["start", "stop"]


def test_a_robot_at_another_rate_or_with_its_own_gravity_is_refused_before_it_starts() -> None:
    robot = FakeRobot()
    robot.rate = 500.0
    with pytest.raises(InputError, match=r"robot runs at 500 Hz .* \[controller\] rate = 500"):
        trial(robot)
    robot = FakeRobot()
    robot.adds_gravity = True
    with pytest.raises(InputError, match="gravity = 'robot'"):
        trial(robot)
    assert robot.calls == []
    rollout, _ = trial(robot, FakeController(gravity="robot"), duration=0.01)
    assert rollout.status == "ok"


# ------------------------------------------------------------------ the stand-in robot


def short(name: str, **keys) -> Scenario:
    """A shipped scenario with a 0.5 s task (the reference and cost scale with it)."""
    data = apply_overrides(load_scenario(name), {"task_trajectory.duration": 0.5, **keys})
    return Scenario.from_dict(data)


def test_a_wall_pressing_trial_on_the_stand_in_robot_keeps_its_rate_limit() -> None:
    limit = 1000.0  # N·m/s, libfranka's
    s = build(short("panda-wall", **{"controller.torque_rate_limit": limit}))
    rollout = simulate(
        s.true_arm, s.controller(), s.environment, s.reference.at(s.theta0), s.task.duration,
        s.q0, task=s.task, sensor=s.sensor, engine="realtime",
    )  # fmt: skip
    assert rollout.status == "ok", rollout.reason
    assert rollout.meta["engine"] == "realtime" and len(rollout.t) == 501
    assert 0 <= rollout.meta["deadline_misses"] < len(rollout.t) / 2  # the rate: a benchmark's
    steps = np.abs(np.diff(np.vstack([np.zeros(7), rollout.tau]), axis=0))
    assert np.all(steps <= limit / RATE * (1 + 1e-9))  # every tick, the first from rest too


def test_a_realtime_run_records_each_trials_deadline_misses(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    args = ["run", "paper-experiment", "--realtime", "--set", "learning.trials=2",
            "--set", "task_trajectory.duration=0.5", "--out", str(out), "--no-plots",
            "--no-viewer-html"]  # fmt: skip
    assert main(args) == 0, capsys.readouterr().err
    assert "in real time" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["plant"]["engine"] == "realtime"
    rows = summary["trials"]
    assert len(rows) == 2 and {row["engine"] for row in rows} == {"realtime"}
    assert all(isinstance(row["deadline_misses"], int) for row in rows)
    assert all(0 <= row["deadline_misses"] < 250 for row in rows)  # counted; the rate is benched


def test_realtime_runs_refuse_parallel_trials_and_the_ideal_plant(tmp_path: Path, capsys) -> None:
    for extra, message in [
        (["--workers", "2"], "runs its trials by the wall clock, one after another"),
        (["--plant", "ideal"], "--realtime runs the arm plant"),
    ]:
        code = main(["run", "paper-experiment", "--realtime", *extra, "--out", str(tmp_path)])
        err = capsys.readouterr().err
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    with pytest.raises(ConfigError, match="leave out --workers"):
        run(short("paper-experiment", **{"plant.engine": "realtime"}), tmp_path, workers=2)
    assert wall_clock("realtime") and not wall_clock("compiled")


def test_the_real_controller_refuses_a_nan_measurement_and_holds_the_robot() -> None:
    s = build(short("paper-experiment"))
    controller = s.controller()
    psi = controller.psi.copy()
    robot = FakeRobot(nan_at=30)
    rollout = run_trial(robot, controller, lambda t: np.zeros(2), 0.1, hold_time=0.01)
    assert rollout.status == "failed" and rollout.reason.startswith("tick 30 (t = 0.030 s): ")
    assert "q (joint positions) must be finite" in rollout.reason
    assert rollout.reason.endswith("; the robot was held and stopped")
    assert len(robot.writes) == 40 and robot.calls == ["start", "stop"]
    assert all(np.all(np.isfinite(w)) for w in robot.writes)  # the hold, from the last good q
    assert np.array_equal(controller.psi, psi)  # the failed trial left the estimate


def test_a_torque_rate_violation_at_the_stand_in_robot_fails_the_trial_with_its_reason() -> None:
    """A controller without the limit against a robot that has one: libfranka's abort, named."""
    from ilc_pin.hardware.simulated import SimulatedRobot

    s = build(short("panda-wall"))  # the controller has no torque_rate_limit
    controller = s.controller()
    psi = controller.psi.copy()
    with SimulatedRobot.from_setup(s, torque_rate_limit=50.0) as robot:
        rollout = run_trial(robot, controller, s.reference.at(s.theta0), 0.2)
    assert rollout.status == "failed"
    assert "torque rate" in rollout.reason and "exceeds the limit 50 N·m/s" in rollout.reason
    assert rollout.reason.startswith("tick ") and "\n" not in rollout.reason
    assert np.array_equal(controller.psi, psi)  # a failed trial leaves the estimate as it was


def test_a_prepared_controller_starts_without_loading_anything() -> None:
    """In a fresh process, start after prepare imports no module (a first start imported SciPy's
    LAPACK, 0.2-0.4 s in which the stand-in robot's arm fell under zero torque)."""
    code = """
import sys
import numpy as np
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
setup = build(Scenario.load("panda-wall"))
controller = setup.controller()
controller.prepare()
before = set(sys.modules)
controller.start(setup.q0, np.zeros(controller.n), None)
print(sorted(set(sys.modules) - before))
"""
    for _ in range(2):  # the second with the compiled functions in the cache, loaded by prepare
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=600)  # fmt: skip
        assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]", done.stdout
