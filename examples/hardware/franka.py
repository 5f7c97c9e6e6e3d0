"""A Franka arm (Panda, FR3) as an ilc-pin :class:`~ilc_pin.hardware.Robot`, over pylibfranka.

Written against pylibfranka 0.21 (``pip install 'ilc-pin[franka]'``): a
``pylibfranka.Robot(ip, RealtimeConfig)`` enters torque control with
``start_torque_control()``, whose ``readOnce()`` blocks until the robot's
next 1 kHz cycle and returns ``(RobotState, Duration)``, and whose
``writeOnce(Torques)`` sends the cycle's torques.

What the adapter reports and expects:

* ``q``, ``dq``: ``RobotState.q``, ``RobotState.dq`` [rad, rad/s], (7,).
* ``t``: ``RobotState.time.to_sec()``, the robot's own clock [s].
* ``period``: the ``Duration`` ``readOnce`` returns, the time since the
  previous read [s]: 0.001, or a multiple of it when cycles were lost.
* ``wrench``: libfranka's estimate of the external wrench,
  ``K_F_ext_hat_K`` [N, N·m], (6,): at the stiffness frame K, in K's axes.
  K is the end-effector frame unless ``set_K`` moved it, and with the Franka
  Hand configured in Desk the end-effector frame is ``panda_hand_tcp`` of the
  Panda URDF (0.1034 m from the flange, turned -45° about z). libfranka's
  sign is "forces applied by the robot to the environment are positive": the
  adapter negates it, to the wrench the environment applies to the arm, as
  :class:`~ilc_pin.hardware.Measurement` asks.
* ``tau``: joint torques [N·m], (7,), *without* gravity: the robot adds its
  own gravity (and friction) compensation, hence ``adds_gravity = True`` and
  ``[controller] gravity = "robot"``.

libfranka's torque interface does not limit the torque rate: a command that
changes faster than 1000 N·m/s per joint (``kMaxTorqueRate``) stops the robot
with a ``controller_torque_discontinuity`` reflex. The controller must limit
it itself; a scenario for this robot has::

    [controller]
    gravity = "robot"
    torque_rate_limit = 1000.0

Usage (needs a real robot, FCI enabled in Desk, and a real-time kernel):
    python examples/hardware/franka.py ROBOT_IP SCENARIO.toml [--no-realtime]
"""

from __future__ import annotations

import argparse
import contextlib
from types import ModuleType
from typing import Any

import numpy as np

from ilc_pin.errors import IlcPinError
from ilc_pin.hardware import Measurement

JOINTS = 7


def _sdk() -> ModuleType:
    """Pylibfranka, imported when an adapter is built (the package works without it)."""
    try:
        import pylibfranka
    except ModuleNotFoundError as error:
        if error.name != "pylibfranka":
            raise
        raise IlcPinError(
            "the Franka adapter needs pylibfranka: pip install 'ilc-pin[franka]'"
        ) from None
    return pylibfranka


class FrankaRobot:
    """A Franka arm in libfranka's torque control: 1 kHz, paced by the robot.

    Attributes:
        rate: 1000 [Hz], libfranka's control rate.
        paced: True: ``readOnce`` blocks until the next cycle.
        wrench_frame: The URDF frame of the stiffness frame K, where the wrench
            is measured and in whose axes it is expressed.
        adds_gravity: True: the robot adds gravity compensation to every command.
        robot: The ``pylibfranka.Robot``, for settings made before :meth:`start`
            (``set_collision_behavior``, ``set_load``, ``set_EE``, ``set_K``).
    """

    rate: float = 1000.0
    paced: bool = True
    adds_gravity: bool = True

    def __init__(self, ip: str, *, wrench_frame: str = "panda_hand_tcp", realtime: bool = True):
        """Connect to the robot.

        Args:
            ip: The robot's address (the control box, as Desk shows it).
            wrench_frame: The URDF frame that matches the robot's stiffness
                frame K (``panda_hand_tcp`` with the Franka Hand and K left
                at the end effector).
            realtime: False to run without a real-time kernel
                (``RealtimeConfig.kIgnore``); expect lost cycles.

        Raises:
            IlcPinError: pylibfranka is not installed, or the robot cannot be
                reached (FCI not enabled, wrong address), in one line.
        """
        self._sdk = _sdk()
        self._errors = (RuntimeError, self._sdk.FrankaException)
        self.wrench_frame: str | None = wrench_frame
        config = self._sdk.RealtimeConfig
        try:
            self.robot = self._sdk.Robot(ip, config.kEnforce if realtime else config.kIgnore)
        except self._errors as error:
            raise IlcPinError(f"cannot connect to the Franka at {ip}: {error}") from None
        self._control: Any = None
        self._tau = np.zeros(JOINTS)

    def start(self) -> Measurement:
        """Enter torque control; the first measurement (``period`` None).

        Raises:
            IlcPinError: The robot refuses (a fault, the user stop pressed,
                another controller running), with libfranka's reason.
        """
        try:
            self._control = self.robot.start_torque_control()
            state, _ = self._control.readOnce()
        except self._errors as error:
            self._abort()
            raise IlcPinError(f"the Franka cannot enter torque control: {error}") from None
        self._tau = np.zeros(JOINTS)
        return self._measurement(state, None)

    def read(self) -> Measurement:
        """The next cycle's measurement; blocks until the robot sends it.

        Raises:
            IlcPinError: Not started, or the robot stopped the motion (a
                reflex, a lost connection), with libfranka's reason.
        """
        control = self._started()
        try:
            state, duration = control.readOnce()
        except self._errors as error:
            self._abort()
            raise IlcPinError(f"the Franka stopped: {error}") from None
        return self._measurement(state, duration.to_sec())

    def write(self, tau: np.ndarray) -> None:
        """Send the cycle's joint torques [N·m], (7,), gravity not included.

        Raises:
            IlcPinError: Not started, torques not seven finite numbers, or
                libfranka refused them; the robot is then stopped.
        """
        control = self._started()
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (JOINTS,) or not np.all(np.isfinite(tau)):
            self._abort()
            raise IlcPinError(
                f"Franka torques must be {JOINTS} finite numbers [N·m], got {tau.tolist()}; "
                "the robot is stopped"
            )
        try:
            control.writeOnce(self._sdk.Torques(tau.tolist()))
        except self._errors as error:
            self._abort()
            raise IlcPinError(f"the Franka refused the torques: {error}") from None
        self._tau = tau

    def stop(self) -> None:
        """Finish the motion with the last torques sent; the robot then holds itself.

        Finishing with the last command (``Torques.motion_finished``) rather
        than zeros keeps the torque continuous, as libfranka's own control
        loops finish. If the motion is already broken, libfranka's ``stop``
        ends it.
        """
        if self._control is None:
            return
        finish = self._sdk.Torques(self._tau.tolist())
        finish.motion_finished = True
        try:
            self._control.writeOnce(finish)
        except self._errors:
            self._abort()
        self._control = None

    def _started(self) -> Any:
        """The active torque control, if started."""
        if self._control is None:
            raise IlcPinError("the Franka is not in torque control: call start() first")
        return self._control

    def _abort(self) -> None:
        """Leave torque control after a fault (the fault itself is what is reported)."""
        self._control = None
        with contextlib.suppress(*self._errors):
            self.robot.stop()

    def _measurement(self, state: Any, period: float | None) -> Measurement:
        """A measurement of a ``RobotState``, the wrench turned to the environment's on the arm."""
        return Measurement(
            t=state.time.to_sec(),
            q=np.array(state.q, dtype=float),
            dq=np.array(state.dq, dtype=float),
            wrench=-np.array(state.K_F_ext_hat_K, dtype=float),
            period=period,
        )


def main(argv: list[str] | None = None) -> None:
    """Run one trial of a scenario at its first θ on a real Franka; prints the trial's V.

    Needs a real robot: the arm moves. Keep the user stop at hand.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ip", help="the robot's address")
    parser.add_argument("scenario", help="a Panda or FR3 scenario, e.g. panda-wall")
    parser.add_argument("--no-realtime", action="store_true", help="without a real-time kernel")
    args = parser.parse_args(argv)

    from ilc_pin.experiment.scenario import Scenario
    from ilc_pin.experiment.setup import build
    from ilc_pin.hardware import run_trial
    from ilc_pin.learning.outcome import trial_outcome

    franka = {"controller.gravity": "robot", "controller.torque_rate_limit": 1000.0}
    setup = build(Scenario.load(args.scenario).with_overrides(**franka))  # what libfranka asks
    robot = FrankaRobot(args.ip, realtime=not args.no_realtime)
    reference = setup.reference.at(setup.theta0)
    rollout = run_trial(robot, setup.controller(), reference, setup.task.duration, arm=setup.arm)
    outcome = trial_outcome(setup.theta0, rollout, setup.cost)
    print("failed: " + rollout.reason if outcome.cost is None else f"V = {outcome.cost.total:.6g}")


if __name__ == "__main__":
    main()
