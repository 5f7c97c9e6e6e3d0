"""The stand-in robot: the true arm in real time in its own process, with libfranka's checks.

Real physics and the real clock: each test starts a plant process (about
1 s to spawn) and runs it for at most half a second of wall time.
"""

from __future__ import annotations

import gc
import multiprocessing
import time
from collections.abc import Callable
from multiprocessing.shared_memory import SharedMemory

import numpy as np
import pytest

import ilc_pin
from ilc_pin.errors import HardwareFault
from ilc_pin.hardware.robot import Measurement, Robot
from ilc_pin.hardware.simulated import SimulatedRobot
from ilc_pin.integrators import rk4_step
from ilc_pin.sim.trial import interaction, plant_acceleration

URDF = "urdf/two_link_planar.urdf"
Q0 = np.array([np.pi / 3, -2 * np.pi / 3])
PANDA_Q0 = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])


def two_link(gravity: tuple[float, float, float] = (0.0, -9.81, 0.0)) -> ilc_pin.Arm:
    return ilc_pin.Arm.from_urdf(URDF, ee_frame="ee", task="xy", gravity=gravity)


def control_loop(
    robot: SimulatedRobot, seconds: float, torque: Callable[[Measurement], np.ndarray] | None
) -> list[Measurement]:
    """Start, then answer each sample with ``torque`` (None: no write) and wait for the next tick.

    As with libfranka, each sample, the first (tick 0) too, wants its answer
    before the next tick; the last one is answered as well.
    """
    samples = [robot.start()]
    begin, dt, steps = time.monotonic(), 1.0 / robot.rate, int(round(seconds * robot.rate))
    for k in range(1, steps + 2):
        if torque is not None:
            robot.write(torque(samples[-1]))
        if k <= steps:
            time.sleep(max(0.0, begin + k * dt - time.monotonic()))
            samples.append(robot.read())
    return samples


def offline(arm: ilc_pin.Arm, q: np.ndarray, dq: np.ndarray, periods: int) -> np.ndarray:
    """``q`` after each of ``periods`` periods of 1 ms under zero torque, (periods + 1, n)."""
    contact = interaction(arm.task_position_and_jacobian, lambda x, v, t: 0 * x, 0 * Q0)
    accel = plant_acceleration(arm.forward_dynamics, contact, np.zeros(arm.nv), np.zeros(arm.nv))
    path = [q]
    for k in range(periods):
        q, dq = rk4_step(accel, q, dq, k * 1e-3, 1e-3)
        path.append(q)
    return np.array(path)


def test_it_is_a_robot_and_holds_still_under_the_controllers_gravity_compensation() -> None:
    """Exact only if the first command lands in the first period (a miss there lets the arm
    sag for a period): at 50 Hz the loop has 20 ms for it, which a loaded machine still gives."""
    arm = two_link()
    with SimulatedRobot(arm, Q0, rate=50.0) as robot:
        assert isinstance(robot, Robot) and not robot.paced and robot.wrench_frame is None
        samples = control_loop(robot, 0.3, lambda m: arm.gravity_torque(m.q))
    assert samples[-1].t >= 0.28  # a missed command later on holds g(q0) as well
    assert np.abs(np.array([m.q for m in samples]) - Q0).max() < 1e-9
    assert np.abs(np.array([m.dq for m in samples])).max() < 1e-9


def test_the_panda_holds_still_under_its_own_gravity_compensation_and_fits_a_period() -> None:
    arm = ilc_pin.Arm.from_robot("panda", ee_frame="panda_hand", task="xyz")
    with SimulatedRobot(arm, PANDA_Q0, adds_gravity=True) as robot:
        samples = control_loop(robot, 0.3, lambda m: np.zeros(7))
        timing = robot.timing()
    assert np.abs(np.array([m.q for m in samples]) - PANDA_Q0).max() < 1e-9
    assert samples[-1].force == pytest.approx(np.zeros(3))
    assert timing.periods >= round(samples[-1].t * 1000)  # every period up to the last sample
    assert timing.mean_cost < 1e-3  # one period of the plant, in 1 ms


@pytest.fixture(scope="module")
def free_motion() -> tuple[ilc_pin.Arm, list[Measurement], float]:
    """A frictionless arm without gravity coasting for 0.5 s, no command written; wall time."""
    arm = two_link(gravity=(0.0, 0.0, 0.0))
    with SimulatedRobot(arm, Q0, dq0=np.array([2.0, -3.0])) as robot:
        samples = [robot.start()]
        begin = time.monotonic()
        time.sleep(0.5)
        samples.append(robot.read())
        wall = time.monotonic() - begin
    return arm, samples, wall


def test_a_free_arm_conserves_energy_and_follows_rk4_period_by_period(free_motion) -> None:
    arm, (first, last), _ = free_motion
    periods = int(round(last.t * 1000))
    assert last.q == pytest.approx(offline(arm, Q0, np.array([2.0, -3.0]), periods)[-1], abs=1e-12)

    def energy(m: Measurement) -> float:
        return float(0.5 * m.dq @ arm.mass_matrix(m.q) @ m.dq)

    assert energy(last) == pytest.approx(energy(first), rel=1e-8)  # RK4 at 1 ms: ~1e-11


def test_plant_time_follows_the_wall_clock(free_motion) -> None:
    _, (first, last), wall = free_motion
    assert (last.t - first.t) / wall == pytest.approx(1.0, rel=0.03)


@pytest.mark.parametrize(
    ("tau", "reason"),
    [
        (
            [0.0, 5.0],
            r"^torque rate 5000 N·m/s on joint joint2 exceeds the limit 1000 N·m/s at "
            r"t = 0\.\d{3} s \(the robot stopped, like libfranka's",
        ),
        ([200.0, 0.0], r"^torque 200 N·m on joint joint1 exceeds its effort limit 150 N·m at t = "),
    ],
)
def test_a_command_beyond_the_limits_faults_the_robot(tau: list[float], reason: str) -> None:
    arm = two_link()
    names = arm.joint_names
    assert names == ["joint1", "joint2"]
    with SimulatedRobot(arm, Q0, adds_gravity=True, torque_rate_limit=1000.0) as robot:
        robot.start()
        robot.write(np.zeros(2))
        time.sleep(0.01)
        with pytest.raises(HardwareFault, match=reason) as fault:
            robot.write(np.array(tau))
        assert "\n" not in str(fault.value)
        for call in (robot.read, lambda: robot.write(np.zeros(2)), robot.start):
            with pytest.raises(HardwareFault) as again:
                call()
            assert str(again.value) == str(fault.value)
    assert not multiprocessing.active_children()


def test_nothing_is_left_behind_after_an_exception_or_garbage_collection() -> None:
    arm = two_link()
    with (
        pytest.raises(RuntimeError, match="the controller failed"),
        SimulatedRobot(arm, Q0) as robot,
    ):
        robot.start()
        name = robot._run.shm.name  # type: ignore[union-attr]
        raise RuntimeError("the controller failed")
    assert not multiprocessing.active_children()
    with pytest.raises(FileNotFoundError):
        SharedMemory(name=name)
    forgotten = SimulatedRobot(arm, Q0)
    forgotten.start()
    del forgotten
    gc.collect()
    assert not multiprocessing.active_children()


def test_a_stopped_robot_resumes_at_rest_where_it_stopped_its_clock_gone_on() -> None:
    arm = two_link()
    with SimulatedRobot(arm, Q0, dq0=np.array([0.5, 0.0]), adds_gravity=True) as robot:
        robot.start()
        time.sleep(0.05)
        last = robot.read()
        robot.stop()
        with pytest.raises(ilc_pin.IlcPinError, match="not started"):
            robot.read()
        stopped = time.monotonic()
        time.sleep(0.05)
        first = robot.start()
        moved = robot.timing()
    assert not multiprocessing.active_children()
    assert first.t >= last.t + 0.05 - 1e-3 and time.monotonic() - stopped >= 0.05
    assert np.abs(first.q - Q0).max() > 1e-3 and first.dq == pytest.approx(np.zeros(2))
    assert moved.periods == 0  # a new run, its own timing


def test_the_sensor_noise_and_the_one_tick_delay() -> None:
    """A falling arm in free space: force = noise of the given std; q one period late."""
    arm = two_link()
    with SimulatedRobot(arm, Q0, noise_std=2.0, delay=True) as robot:
        samples = control_loop(robot, 0.3, None)
    ticks = {round(m.t * 1000): m for m in samples}  # one reading per tick
    force = np.array([m.force for m in ticks.values()])
    assert len(force) > 150  # most ticks read (a loaded machine skips some)
    assert force.std() == pytest.approx(2.0, rel=0.15)
    assert np.abs(force.mean(axis=0)).max() < 0.5
    path = offline(arm, Q0, np.zeros(2), max(ticks))
    for k, m in ticks.items():
        assert m.q == pytest.approx(path[max(k - 1, 0)], abs=1e-12)  # the state a period before
    assert np.abs(samples[-1].q - Q0).max() > 1e-2  # it does fall without compensation


def test_a_plant_too_slow_for_real_time_refuses_to_start_and_says_why() -> None:
    robot = SimulatedRobot(two_link(), Q0, substeps=200)
    with pytest.raises(HardwareFault, match=r"substeps = 200\): it cannot run in real time"):
        robot.start()
    assert not multiprocessing.active_children()


def test_a_scenarios_plant_as_a_robot() -> None:
    setup = ilc_pin.build(ilc_pin.Scenario.load("panda-wall"))
    with SimulatedRobot.from_setup(setup, adds_gravity=True) as robot:
        first = robot.start()
        assert robot.rate == setup.gains.rate and robot.spec.environment is setup.environment
    assert first.t == 0.0 and first.q == pytest.approx(setup.q0)
    at_rest = np.zeros(3)  # at the task origin, not moving
    assert first.force == pytest.approx(setup.environment.force(at_rest, at_rest, 0.0))
