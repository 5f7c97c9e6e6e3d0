"""The boundary between ilc-pin and a robot: time-stamped measurements in, torques out.

A :class:`Robot` is whatever moves the joints: a real arm through its SDK
(pylibfranka, the Dynamixel SDK, ...), or the stand-in
:class:`~ilc_pin.hardware.simulated.SimulatedRobot`. It knows nothing of the
control law, and the controller knows nothing of the transport: as in
ros2_control, ``read`` and ``write`` are the only calls that touch the bus.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """One time-stamped sample of a robot's state.

    Attributes:
        t: The robot's time stamp of the sample [s] (its own clock; must increase).
        q: Joint positions [rad or m], (n,).
        dq: Joint velocities [rad/s or m/s], (n,).
        wrench: A 6-D force/torque sensor reading ``[f_x, f_y, f_z, m_x, m_y, m_z]``
            [N, N·m] of the force the environment applies to the arm, in the
            frame the robot names as ``wrench_frame``; None if the robot gives
            ``force`` instead, or has no sensor.
        force: The task force [N] (and [N·m] for pose tasks) already in the
            task's coordinates, (m,); None if the robot gives ``wrench``.
        period: The robot's measured period since its previous sample [s]
            (libfranka's ``duration``); None: the difference of time stamps.
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    wrench: np.ndarray | None = None
    force: np.ndarray | None = None
    period: float | None = None


@runtime_checkable
class Robot(Protocol):
    """A torque-controlled arm: read time-stamped measurements, write joint torques.

    Attributes:
        rate: The control rate the robot expects [Hz] (Franka 1000, UR 500).
        paced: True when :meth:`read` blocks until the robot's next cycle (the
            robot paces the loop, as libfranka does); False when it returns the
            latest sample at once and the caller paces the loop by the clock.
        wrench_frame: The URDF frame a wrench is measured in, or None when the
            robot reports ``force`` in task coordinates (or nothing).
        adds_gravity: Whether the robot adds its own gravity compensation to
            every commanded torque (libfranka does): the controller must then
            run with ``gravity = "robot"``.
    """

    rate: float
    paced: bool
    wrench_frame: str | None
    adds_gravity: bool

    def start(self) -> Measurement:
        """Enter torque control; the first measurement.

        Raises:
            IlcPinError: The robot cannot start (not connected, in a fault), in one line.
        """
        ...

    def read(self) -> Measurement:
        """The next measurement (blocking until the robot's next cycle if ``paced``)."""
        ...

    def write(self, tau: np.ndarray) -> None:
        """Command joint torques [N·m], (n,), held until the next write.

        Raises:
            IlcPinError: The robot refused the command (say a torque-rate
                violation), naming the reason; the robot is then stopped.
        """
        ...

    def stop(self) -> None:
        """Leave torque control; the robot holds itself (brakes or its own controller)."""
        ...
