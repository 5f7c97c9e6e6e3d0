"""A Dynamixel X-series arm in current control as an ilc-pin :class:`~ilc_pin.hardware.Robot`.

For OpenMANIPULATOR-X and WidowX-class arms whose joints all have current
control (XM430, XM540; not XL430), over the Dynamixel SDK 4.1
(``pip install 'ilc-pin[dynamixel]'``) and protocol 2.0: a ``PortHandler``
on the U2D2's serial port, ``PacketHandler(2.0)``, one ``GroupSyncRead`` of
present velocity and position per cycle and one ``GroupSyncWrite`` of goal
currents.

The motors have no clock the loop can use and no force sensor: ``t`` is the
host's monotonic clock, ``period`` is None, and ``force`` is zeros (or what a
user callback reads, say from a load cell). ``read`` returns at once
(``paced = False``): :func:`~ilc_pin.hardware.run_trial` paces the loop.
Nothing adds gravity (``adds_gravity = False``): the controller's torques go
to the motors as they are, ``[controller] gravity = "command"``.

Joint ``i`` is ``q_i = direction_i · (ticks_i − 2048) · 2π/4096 + offset_i``
[rad]; ``direction`` and ``offset`` map the motors to the URDF's joints.

The rate is bounded by the bus, not the motors. At 1 Mbit/s the bytes of
one sync read and one sync write of four motors take about 1 ms on the wire,
but two delays usually dominate: the USB adapter's latency timer (16 ms by
default; set ``/sys/bus/usb-serial/devices/ttyUSB0/latency_timer`` to 1) and
each motor's Return Delay Time (address 9, 500 µs by default; set it to 0).
With both lowered, 200 Hz is comfortable; 1 kHz needs a higher baud rate.

Usage (needs a real arm; it moves):
    python examples/hardware/dynamixel.py SCENARIO.toml [--port /dev/ttyUSB0] [--ids 11 12 13 14]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import NoReturn

import numpy as np

from ilc_pin.errors import IlcPinError
from ilc_pin.hardware import Measurement


@dataclass(frozen=True)
class Motor:
    """A motor model's current unit and torque constant.

    Attributes:
        current_unit: One unit of Goal Current [A].
        torque_constant: Output torque per ampere [N·m/A]: stall torque over
            stall current at 12 V, from the ROBOTIS e-Manual. The real
            torque-current curve bends at high load; identify it on the arm
            for accurate torques.
    """

    current_unit: float
    torque_constant: float


MOTORS = {
    "XM430-W350": Motor(current_unit=2.69e-3, torque_constant=4.1 / 2.3),
    "XM430-W210": Motor(current_unit=2.69e-3, torque_constant=3.0 / 2.3),
    "XM540-W270": Motor(current_unit=2.69e-3, torque_constant=10.6 / 4.4),
}
"""The motor models the adapter knows, by name."""

# The X-series control table (protocol 2.0): address [bytes] and unit.
OPERATING_MODE = 11  # [1] 0 current control, 3 position control
CURRENT_LIMIT = 38  # [2] in Goal Current units
TORQUE_ENABLE = 64  # [1] 0 off, 1 on
GOAL_CURRENT = 102  # [2] signed, in the motor's current unit (Motor.current_unit)
GOAL_POSITION = 116  # [4] ticks
PRESENT_VELOCITY = 128  # [4] signed, 0.229 rpm
PRESENT_POSITION = 132  # [4] signed, 0.088° (2π/4096 rad), 2048 at the middle
CURRENT_CONTROL, POSITION_CONTROL = 0, 3
POSITION_UNIT = 2 * np.pi / 4096  # [rad] per tick
POSITION_ZERO = 2048  # ticks at 0 rad
VELOCITY_UNIT = 0.229 * 2 * np.pi / 60  # [rad/s] per unit


def _sdk() -> ModuleType:
    """The Dynamixel SDK, imported when an adapter is built (the package works without it)."""
    try:
        import dynamixel_sdk
    except ModuleNotFoundError as error:
        if error.name != "dynamixel_sdk":
            raise
        raise IlcPinError(
            "the Dynamixel adapter needs dynamixel-sdk: pip install 'ilc-pin[dynamixel]'"
        ) from None
    return dynamixel_sdk


def _signed(value: int, size: int) -> int:
    """The two's-complement value of ``size`` bytes read as unsigned."""
    return int.from_bytes(int(value).to_bytes(size, "little"), "little", signed=True)


class DynamixelRobot:
    """X-series Dynamixels in current control: torques in, positions and velocities out.

    Attributes:
        rate: The control rate [Hz], 100 to 1000.
        paced: False: :meth:`read` returns the latest sample at once.
        wrench_frame: None: the robot reports ``force`` in task coordinates.
        adds_gravity: False: the commanded torque is all the motors give.
        ids: The motors' IDs, one per joint, in the URDF's joint order.
        torque_constant: [N·m/A] per joint, (n,).
        current_unit: [A] per Goal Current unit per joint, (n,).
        current_limit: The motors' Current Limit, read at :meth:`start`
            [Goal Current units], (n,); commands are clipped to it.
    """

    paced: bool = False
    adds_gravity: bool = False

    def __init__(
        self,
        ids: Sequence[int],
        *,
        port: str = "/dev/ttyUSB0",
        baudrate: int = 1_000_000,
        rate: float = 200.0,
        motor: str | Sequence[str] = "XM430-W350",
        torque_constant: float | Sequence[float] | None = None,
        direction: Sequence[float] | None = None,
        offset: Sequence[float] | None = None,
        force: Callable[[], np.ndarray] | None = None,
        task_dim: int = 3,
    ):
        """Set the bus up (the port opens at :meth:`start`).

        Args:
            ids: The motors' IDs, one per joint (OpenMANIPULATOR-X: 11 to 14).
            port: The serial port of the U2D2.
            baudrate: The motors' baud rate [bit/s].
            rate: The control rate [Hz], 100 to 1000.
            motor: A name of :data:`MOTORS`, for every joint or one per joint.
            torque_constant: [N·m/A], scalar or (n,), instead of the models'.
            direction: +1 or -1 per joint: the URDF joint's sense against the
                motor's; default all +1.
            offset: The URDF joint angle at 2048 ticks [rad], (n,); default zeros.
            force: Called once per read: the task force [N], (task_dim,), the
                environment applies to the arm; None: zeros.
            task_dim: The length of the zero force reported without ``force``.

        Raises:
            IlcPinError: dynamixel-sdk is not installed, or an argument is out
                of range, in one line.
        """
        self._sdk = _sdk()
        if not 100.0 <= rate <= 1000.0:
            raise IlcPinError(f"Dynamixel rate must be 100 to 1000 Hz, got {rate}")
        self.rate = float(rate)
        self.wrench_frame: str | None = None
        self.ids = tuple(int(i) for i in ids)
        n = len(self.ids)
        models = [motor] * n if isinstance(motor, str) else list(motor)
        unknown = sorted(set(models) - set(MOTORS))
        if len(models) != n or unknown:
            raise IlcPinError(
                f"Dynamixel motor must be one of {sorted(MOTORS)} for all {n} joints "
                f"or one per joint, got {motor!r}"
            )
        self.current_unit = np.array([MOTORS[m].current_unit for m in models])
        kt = torque_constant
        if kt is None:
            kt = [MOTORS[m].torque_constant for m in models]
        self.torque_constant = np.broadcast_to(np.asarray(kt, dtype=float), (n,)).copy()
        self.direction = np.ones(n) if direction is None else np.asarray(direction, dtype=float)
        self.offset = np.zeros(n) if offset is None else np.asarray(offset, dtype=float)
        if self.direction.shape != (n,) or not np.all(np.abs(self.direction) == 1.0):
            raise IlcPinError(f"Dynamixel direction must be {n} values of +1 or -1")
        if self.offset.shape != (n,):
            raise IlcPinError(f"Dynamixel offset must be {n} angles [rad]")
        self._force = force
        self._task_dim = task_dim
        self._baudrate = baudrate
        self._port = self._sdk.PortHandler(port)
        self._packet = self._sdk.PacketHandler(2.0)
        # velocity and position are adjacent: one read of 8 bytes from 128 gives both
        self._reader = self._sdk.GroupSyncRead(self._port, self._packet, PRESENT_VELOCITY, 8)
        for dxl_id in self.ids:
            self._reader.addParam(dxl_id)
        self._writer = self._sdk.GroupSyncWrite(self._port, self._packet, GOAL_CURRENT, 2)
        self.current_limit = np.zeros(n, dtype=int)
        self._t0 = 0.0
        self._open = False

    def start(self) -> Measurement:
        """Open the port, switch every motor to current control at zero current.

        Raises:
            IlcPinError: The port cannot be opened or a motor does not answer.
        """
        name = self._port.getPortName()
        try:
            opened = self._port.openPort() and self._port.setBaudRate(self._baudrate)
        except OSError as error:
            raise IlcPinError(f"cannot open the Dynamixel port {name}: {error}") from None
        if not opened:
            raise IlcPinError(f"cannot open the Dynamixel port {name} at {self._baudrate} bit/s")
        self._open = True
        for dxl_id in self.ids:  # the operating mode can only change with the torque off
            self._write(dxl_id, TORQUE_ENABLE, 1, 0)
            self._write(dxl_id, OPERATING_MODE, 1, CURRENT_CONTROL)
        self.current_limit = np.array([self._read(i, CURRENT_LIMIT, 2) for i in self.ids])
        for dxl_id in self.ids:
            self._write(dxl_id, GOAL_CURRENT, 2, 0)
            self._write(dxl_id, TORQUE_ENABLE, 1, 1)
        self._t0 = time.monotonic()
        return self.read()

    def read(self) -> Measurement:
        """The motors' present positions and velocities, now.

        Raises:
            IlcPinError: Not started, or a motor did not answer the sync read.
        """
        self._started()
        result = self._reader.txRxPacket()
        if result != self._sdk.COMM_SUCCESS:
            raise IlcPinError(f"Dynamixel sync read failed: {self._packet.getTxRxResult(result)}")
        t = time.monotonic() - self._t0
        velocity, position = np.zeros(len(self.ids)), np.zeros(len(self.ids))
        for j, dxl_id in enumerate(self.ids):
            if not self._reader.isAvailable(dxl_id, PRESENT_VELOCITY, 8):
                raise IlcPinError(f"Dynamixel {dxl_id} sent no position and velocity")
            velocity[j] = _signed(self._reader.getData(dxl_id, PRESENT_VELOCITY, 4), 4)
            position[j] = _signed(self._reader.getData(dxl_id, PRESENT_POSITION, 4), 4)
        force = np.zeros(self._task_dim) if self._force is None else self._force()
        return Measurement(
            t=t,
            q=self.direction * (position - POSITION_ZERO) * POSITION_UNIT + self.offset,
            dq=self.direction * velocity * VELOCITY_UNIT,
            force=np.asarray(force, dtype=float),
        )

    def goal_currents(self, tau: np.ndarray) -> np.ndarray:
        """The Goal Current of joint torques [N·m], (n,): rounded, clipped to the Current Limit."""
        current = self.direction * np.asarray(tau, dtype=float) / self.torque_constant
        units = np.rint(current / self.current_unit).astype(int)
        return np.clip(units, -self.current_limit, self.current_limit)

    def write(self, tau: np.ndarray) -> None:
        """Command joint torques [N·m], (n,), as goal currents in one sync write.

        Raises:
            IlcPinError: Not started, torques not n finite numbers, or the
                write failed; the motors are then stopped (see :meth:`stop`).
        """
        self._started()
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (len(self.ids),) or not np.all(np.isfinite(tau)):
            self._fail(f"Dynamixel torques must be {len(self.ids)} finite numbers [N·m], got {tau}")
        self._writer.clearParam()
        for dxl_id, units in zip(self.ids, self.goal_currents(tau), strict=True):
            self._writer.addParam(dxl_id, list(int(units).to_bytes(2, "little", signed=True)))
        result = self._writer.txPacket()
        if result != self._sdk.COMM_SUCCESS:
            self._fail(f"Dynamixel sync write failed: {self._packet.getTxRxResult(result)}")

    def stop(self) -> None:
        """Hold every motor where it is in position control, and close the port.

        Switching mode needs the torque off: each joint is limp for the few
        milliseconds of its four packets. The goal is the present position
        read after the switch: changing the mode resets the motor's turn
        count, so the reading is within position control's one turn.

        Raises:
            IlcPinError: A motor did not answer (the port is closed anyway).
        """
        if not self._open:
            return
        try:
            for dxl_id in self.ids:
                self._write(dxl_id, TORQUE_ENABLE, 1, 0)
                self._write(dxl_id, OPERATING_MODE, 1, POSITION_CONTROL)
                self._write(dxl_id, GOAL_POSITION, 4, self._read(dxl_id, PRESENT_POSITION, 4))
                self._write(dxl_id, TORQUE_ENABLE, 1, 1)
        finally:
            self._port.closePort()
            self._open = False

    def _started(self) -> None:
        """Raise unless :meth:`start` opened the port."""
        if not self._open:
            raise IlcPinError("the Dynamixel bus is not open: call start() first")

    def _fail(self, message: str) -> NoReturn:
        """Stop the motors after a refused command, then report it."""
        try:
            self.stop()
        except IlcPinError as error:
            message += f" (and stopping failed: {error})"
        raise IlcPinError(message)

    def _write(self, dxl_id: int, address: int, size: int, value: int) -> None:
        """Write a 1-, 2- or 4-byte register and check the answer."""
        write = getattr(self._packet, f"write{size}ByteTxRx")
        self._check(dxl_id, address, *write(self._port, dxl_id, address, value))

    def _read(self, dxl_id: int, address: int, size: int) -> int:
        """Read a 2- or 4-byte register (as signed) and check the answer."""
        read = getattr(self._packet, f"read{size}ByteTxRx")
        value, result, error = read(self._port, dxl_id, address)
        self._check(dxl_id, address, result, error)
        return _signed(value, size)

    def _check(self, dxl_id: int, address: int, result: int, error: int) -> None:
        """Raise the SDK's own words for a failed exchange with a motor."""
        if result != self._sdk.COMM_SUCCESS:
            why = self._packet.getTxRxResult(result)
        elif error:
            why = self._packet.getRxPacketError(error)
        else:
            return
        raise IlcPinError(f"Dynamixel {dxl_id}, address {address}: {why}")


def main(argv: list[str] | None = None) -> None:
    """Run one trial of a scenario at its first θ on a real Dynamixel arm; prints its V.

    Needs a real arm: it moves. Keep its power switch at hand.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", help="a scenario for the arm's URDF")
    parser.add_argument("--port", default="/dev/ttyUSB0")
    parser.add_argument("--ids", type=int, nargs="+", default=[11, 12, 13, 14])
    parser.add_argument("--rate", type=float, default=200.0, help="control rate [Hz]")
    args = parser.parse_args(argv)

    from ilc_pin.experiment.scenario import Scenario
    from ilc_pin.experiment.setup import build
    from ilc_pin.hardware import run_trial
    from ilc_pin.learning.outcome import trial_outcome

    setup = build(Scenario.load(args.scenario))
    robot = DynamixelRobot(args.ids, port=args.port, rate=args.rate, task_dim=setup.arm.task_dim)
    reference = setup.reference.at(setup.theta0)
    rollout = run_trial(robot, setup.controller(), reference, setup.task.duration)
    outcome = trial_outcome(setup.theta0, rollout, setup.cost)
    print("failed: " + rollout.reason if outcome.cost is None else f"V = {outcome.cost.total:.6g}")


if __name__ == "__main__":
    main()
