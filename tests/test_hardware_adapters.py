"""The hardware examples' adapters, on fake SDKs shaped like the real ones.

The fakes copy the names, arguments and return shapes of pylibfranka 0.21
(its ``_pylibfranka.pyi``) and dynamixel-sdk 4.1 (its Python sources): a
``readOnce`` that returns ``(RobotState, Duration)``, a ``Torques`` of seven
values with ``motion_finished``; ``write1ByteTxRx`` returning
``(result, error)``, ``read4ByteTxRx`` returning ``(value, result, error)``,
``GroupSyncRead.getData`` decoding little-endian bytes as unsigned. The
Dynamixel fake keeps each motor's control table as bytes, and refuses to
change the operating mode with the torque on, as the motors do.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from ilc_pin.errors import IlcPinError
from ilc_pin.hardware import Robot

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent


def load_example(name: str, monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    """examples/hardware/<name>.py as a module (its dataclasses need it in sys.modules)."""
    spec = importlib.util.spec_from_file_location(
        f"hardware_example_{name}", ROOT / "examples" / "hardware" / f"{name}.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------- pylibfranka


class Duration:
    def __init__(self, seconds: float):
        self._seconds = seconds

    def to_sec(self) -> float:
        return self._seconds


class RobotState:
    def __init__(self, t: float, q: list[float], dq: list[float], wrench: list[float]):
        self.time = Duration(t)
        self.q, self.dq = q, dq
        self.K_F_ext_hat_K = wrench  # the robot's push on the environment, in K
        self.O_F_ext_hat_K = [9.0] * 6  # in the base frame: not what the adapter reports


class Torques:
    def __init__(self, tau_J: list[float]):
        assert isinstance(tau_J, list) and len(tau_J) == 7  # pybind11's FixedSize(7)
        self.tau_J = [float(v) for v in tau_J]
        self.motion_finished = False


class ControlException(RuntimeError):
    pass


class NetworkException(RuntimeError):
    pass


class FrankaException(Exception):
    pass


class RealtimeConfig:
    kEnforce = "kEnforce"
    kIgnore = "kIgnore"


class ActiveTorqueControl:
    def __init__(self, states: list[tuple[RobotState, Duration]]):
        self.states = states
        self.written: list[Torques] = []
        self.finished = False

    def readOnce(self) -> tuple[RobotState, Duration]:
        if not self.states:
            raise ControlException("libfranka: Move command aborted: motion aborted by reflex!")
        return self.states.pop(0)

    def writeOnce(self, command: Torques) -> None:
        assert isinstance(command, Torques)
        if self.finished:
            raise ControlException("writeOnce must not be called after the motion has finished.")
        self.finished = command.motion_finished
        self.written.append(command)


class FrankaArm:
    """pylibfranka.Robot: connects in its constructor."""

    refuse: Exception | None = None

    def __init__(self, robot_ip_address: str, realtime_config: str = RealtimeConfig.kEnforce):
        if FrankaArm.refuse is not None:
            raise FrankaArm.refuse
        self.ip, self.realtime_config = robot_ip_address, realtime_config
        self.stopped = 0
        self.control: ActiveTorqueControl | None = None
        q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
        wrench = [1.0, -2.0, 3.0, 0.1, -0.2, 0.3]
        self.states = [
            (RobotState(10.0 + 1e-3 * k, q, [0.01 * k] * 7, wrench), Duration(1e-3 * (1 + k % 2)))
            for k in range(3)
        ]

    def start_torque_control(self) -> ActiveTorqueControl:
        self.control = ActiveTorqueControl(list(self.states))
        return self.control

    def stop(self) -> None:
        self.stopped += 1


@pytest.fixture
def franka(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    sdk = ModuleType("pylibfranka")
    for cls in (Duration, RobotState, Torques, ControlException, NetworkException):
        setattr(sdk, cls.__name__, cls)
    sdk.FrankaException = FrankaException  # type: ignore[attr-defined]
    sdk.RealtimeConfig = RealtimeConfig  # type: ignore[attr-defined]
    sdk.Robot = FrankaArm  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "pylibfranka", sdk)
    monkeypatch.setattr(FrankaArm, "refuse", None)
    return load_example("franka", monkeypatch)


def test_franka_adapter_is_a_robot_at_1khz_paced_with_gravity(franka: ModuleType) -> None:
    robot = franka.FrankaRobot("172.16.0.2")
    assert isinstance(robot, Robot)
    assert (robot.rate, robot.paced, robot.adds_gravity) == (1000.0, True, True)
    assert robot.wrench_frame == "panda_hand_tcp"
    assert (robot.robot.ip, robot.robot.realtime_config) == ("172.16.0.2", "kEnforce")
    assert franka.FrankaRobot("h", realtime=False).robot.realtime_config == "kIgnore"


def test_franka_measurements_torques_and_finish(franka: ModuleType) -> None:
    robot = franka.FrankaRobot("172.16.0.2")
    first = robot.start()
    state = robot.robot.states[0][0]
    assert first.t == 10.0 and first.period is None and first.force is None
    assert first.q == pytest.approx(state.q) and first.dq == pytest.approx(state.dq)
    # libfranka: positive is the robot's push on the environment; the arm feels the opposite
    assert first.wrench == pytest.approx([-1.0, 2.0, -3.0, -0.1, 0.2, -0.3])
    tau = np.linspace(-3.0, 3.0, 7)
    robot.write(tau)
    second = robot.read()
    assert second.t == pytest.approx(10.001) and second.period == 2e-3  # Duration.to_sec()
    assert second.dq == pytest.approx([0.01] * 7)
    robot.write(tau + 0.5)
    control = robot.robot.control
    assert [c.tau_J for c in control.written] == [tau.tolist(), (tau + 0.5).tolist()]
    assert not any(c.motion_finished for c in control.written)
    robot.stop()  # finishes with the last torques: no jump for the reflex to catch
    assert (
        control.written[-1].motion_finished
        and control.written[-1].tau_J == control.written[1].tau_J
    )
    robot.stop()
    assert len(control.written) == 3 and robot.robot.stopped == 0
    with pytest.raises(IlcPinError, match=r"not in torque control: call start\(\) first"):
        robot.read()


def test_franka_faults_stop_the_robot_in_one_line(franka: ModuleType) -> None:
    robot = franka.FrankaRobot("172.16.0.2")
    robot.start()
    robot.read()
    robot.read()
    with pytest.raises(IlcPinError, match="the Franka stopped: .*aborted by reflex") as error:
        robot.read()  # the fake's motion ends in a reflex after its states
    assert "\n" not in str(error.value) and robot.robot.stopped == 1
    robot.start()
    with pytest.raises(IlcPinError, match="7 finite numbers") as error:
        robot.write(np.full(7, np.nan))
    assert "\n" not in str(error.value) and robot.robot.stopped == 2
    assert robot.robot.control.written == []  # nothing non-finite reached the robot
    FrankaArm.refuse = NetworkException("libfranka: Connection to FCI refused.")
    with pytest.raises(IlcPinError, match="cannot connect to the Franka at 10.0.0.1: .*FCI"):
        franka.FrankaRobot("10.0.0.1")


# ---------------------------------------------------------------- dynamixel-sdk

COMM_SUCCESS, COMM_RX_TIMEOUT = 0, -3001
ERRNUM_ACCESS = 7


class Bus:
    """The motors on the wire: a control table of bytes per ID, and a log of writes."""

    def __init__(self, ids: list[int]):
        self.tables = {i: bytearray(147) for i in ids}
        self.log: list[tuple[int, int, int]] = []
        self.silent: set[int] = set()
        for table in self.tables.values():
            table[38:40] = (1193).to_bytes(2, "little")  # XM430 Current Limit
            table[11] = 3  # shipped in position control
            table[64] = 1  # torque on

    def set(self, dxl_id: int, address: int, value: int, size: int) -> None:
        self.tables[dxl_id][address : address + size] = value.to_bytes(size, "little", signed=True)

    def get(self, dxl_id: int, address: int, size: int, signed: bool = True) -> int:
        return int.from_bytes(
            self.tables[dxl_id][address : address + size], "little", signed=signed
        )


class PortHandler:
    def __init__(self, port_name: str):
        self.port_name = port_name
        self.is_open = False
        self.baudrate = 1_000_000

    def openPort(self) -> bool:
        self.is_open = True
        return True

    def setBaudRate(self, baudrate: int) -> bool:
        self.baudrate = baudrate
        return True

    def closePort(self) -> None:
        self.is_open = False

    def getPortName(self) -> str:
        return self.port_name


class Protocol2PacketHandler:
    def __init__(self, bus: Bus):
        self.bus = bus

    def getProtocolVersion(self) -> float:
        return 2.0

    def getTxRxResult(self, result: int) -> str:
        return "[TxRxResult] There is no status packet!" if result == COMM_RX_TIMEOUT else ""

    def getRxPacketError(self, error: int) -> str:
        if error == ERRNUM_ACCESS:
            return "[RxPacketError] Writing or Reading is not available to target address!"
        return ""

    def _write(self, port: PortHandler, dxl_id: int, address: int, data: int, size: int) -> tuple:
        assert port.is_open
        if dxl_id in self.bus.silent:
            return COMM_RX_TIMEOUT, 0
        if address == 11 and self.bus.tables[dxl_id][64]:  # EEPROM is locked with the torque on
            return COMM_SUCCESS, ERRNUM_ACCESS
        self.bus.set(dxl_id, address, data, size)
        self.bus.log.append((dxl_id, address, data))
        return COMM_SUCCESS, 0

    def write1ByteTxRx(self, port: PortHandler, dxl_id: int, address: int, data: int) -> tuple:
        return self._write(port, dxl_id, address, data, 1)

    def write2ByteTxRx(self, port: PortHandler, dxl_id: int, address: int, data: int) -> tuple:
        return self._write(port, dxl_id, address, data, 2)

    def write4ByteTxRx(self, port: PortHandler, dxl_id: int, address: int, data: int) -> tuple:
        return self._write(port, dxl_id, address, data, 4)

    def read2ByteTxRx(self, port: PortHandler, dxl_id: int, address: int) -> tuple:
        return self.bus.get(dxl_id, address, 2, signed=False), COMM_SUCCESS, 0

    def read4ByteTxRx(self, port: PortHandler, dxl_id: int, address: int) -> tuple:
        return self.bus.get(dxl_id, address, 4, signed=False), COMM_SUCCESS, 0


class GroupSyncRead:
    def __init__(
        self, port: PortHandler, ph: Protocol2PacketHandler, start_address: int, data_length: int
    ):
        self.port, self.ph = port, ph
        self.start_address, self.data_length = start_address, data_length
        self.data_dict: dict[int, bytes] = {}
        self.last_result = False

    def addParam(self, dxl_id: int) -> bool:
        self.data_dict[dxl_id] = b""
        return True

    def txRxPacket(self) -> int:
        assert self.port.is_open
        bus = self.ph.bus
        if bus.silent & set(self.data_dict):
            self.last_result = False
            return COMM_RX_TIMEOUT
        for dxl_id in self.data_dict:
            end = self.start_address + self.data_length
            self.data_dict[dxl_id] = bytes(bus.tables[dxl_id][self.start_address : end])
        self.last_result = True
        return COMM_SUCCESS

    def isAvailable(self, dxl_id: int, address: int, data_length: int) -> bool:
        inside = (
            self.start_address <= address <= self.start_address + self.data_length - data_length
        )
        return self.last_result and dxl_id in self.data_dict and inside

    def getData(self, dxl_id: int, address: int, data_length: int) -> int:
        if not self.isAvailable(dxl_id, address, data_length):
            return 0
        start = address - self.start_address
        return int.from_bytes(self.data_dict[dxl_id][start : start + data_length], "little")


class GroupSyncWrite:
    def __init__(
        self, port: PortHandler, ph: Protocol2PacketHandler, start_address: int, data_length: int
    ):
        self.port, self.ph = port, ph
        self.start_address, self.data_length = start_address, data_length
        self.data_dict: dict[int, list[int]] = {}

    def addParam(self, dxl_id: int, data: list[int]) -> bool:
        if dxl_id in self.data_dict or len(data) > self.data_length:
            return False
        assert all(0 <= b <= 255 for b in data)  # bytes, as DXL_LOBYTE and DXL_HIBYTE give
        self.data_dict[dxl_id] = data
        return True

    def clearParam(self) -> None:
        self.data_dict.clear()

    def txPacket(self) -> int:
        assert self.port.is_open
        for dxl_id, data in self.data_dict.items():
            table = self.ph.bus.tables[dxl_id]
            table[self.start_address : self.start_address + self.data_length] = bytes(data)
        return COMM_SUCCESS


IDS = [11, 12, 13, 14]


@pytest.fixture
def dynamixel(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    bus = Bus(IDS)
    sdk = ModuleType("dynamixel_sdk")
    sdk.COMM_SUCCESS = COMM_SUCCESS  # type: ignore[attr-defined]
    sdk.PortHandler = PortHandler  # type: ignore[attr-defined]

    def packet_handler(protocol_version: float) -> Protocol2PacketHandler:
        assert protocol_version == 2.0  # the X series speaks protocol 2.0
        return Protocol2PacketHandler(bus)

    sdk.PacketHandler = packet_handler  # type: ignore[attr-defined]
    sdk.GroupSyncRead = GroupSyncRead  # type: ignore[attr-defined]
    sdk.GroupSyncWrite = GroupSyncWrite  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "dynamixel_sdk", sdk)
    module = load_example("dynamixel", monkeypatch)
    module.bus = bus  # type: ignore[attr-defined]
    return module


def test_dynamixel_adapter_is_an_unpaced_robot_without_gravity(dynamixel: ModuleType) -> None:
    robot = dynamixel.DynamixelRobot(IDS, rate=500)
    assert isinstance(robot, Robot)
    assert (robot.rate, robot.paced, robot.adds_gravity, robot.wrench_frame) == (
        500.0,
        False,
        False,
        None,
    )
    with pytest.raises(IlcPinError, match="rate must be 100 to 1000 Hz"):
        dynamixel.DynamixelRobot(IDS, rate=2000)
    with pytest.raises(IlcPinError, match="motor must be one of"):
        dynamixel.DynamixelRobot(IDS, motor="XL430-W250")  # no current control
    with pytest.raises(IlcPinError, match=r"direction must be 4 values of \+1 or -1"):
        dynamixel.DynamixelRobot(IDS, direction=[1, 1, 0.5, 1])


def test_dynamixel_start_enters_current_control_torque_off_first(dynamixel: ModuleType) -> None:
    bus = dynamixel.bus
    robot = dynamixel.DynamixelRobot(IDS, port="/dev/ttyACM0", baudrate=4_000_000)
    robot.start()
    assert robot._port.is_open and robot._port.baudrate == 4_000_000
    for dxl_id in IDS:
        assert [(a, v) for i, a, v in bus.log if i == dxl_id] == [
            (64, 0),  # torque off: the operating mode is in EEPROM
            (11, 0),  # current control
            (102, 0),  # zero goal current before the torque comes on
            (64, 1),
        ]
    assert robot.current_limit.tolist() == [1193] * 4


def test_dynamixel_ticks_become_radians_and_units_radians_per_second(
    dynamixel: ModuleType,
) -> None:
    bus = dynamixel.bus
    for dxl_id, ticks, velocity in zip(
        IDS, [2048, 3072, 1024, -2048], [0, 10, -10, 1], strict=True
    ):
        bus.set(dxl_id, 132, ticks, 4)
        bus.set(dxl_id, 128, velocity, 4)
    force = np.array([0.5, -1.0])
    robot = dynamixel.DynamixelRobot(
        IDS, direction=[1, 1, -1, 1], offset=[0, 0, 0, 0.25], force=lambda: force
    )
    m = robot.start()
    rpm = 2 * np.pi / 60  # [rad/s] per rpm
    assert m.q == pytest.approx([0.0, np.pi / 2, np.pi / 2, -2 * np.pi + 0.25])
    assert m.dq == pytest.approx([0.0, 2.29 * rpm, 2.29 * rpm, 0.229 * rpm])
    assert m.force == pytest.approx(force) and m.wrench is None and m.period is None
    bus.set(14, 132, 2048 + 1, 4)
    later = robot.read()
    assert later.q[3] == pytest.approx(0.25 + np.deg2rad(0.087890625)) and later.t >= m.t
    plain = dynamixel.DynamixelRobot(IDS, task_dim=2)
    plain.start()
    assert plain.read().force.tolist() == [0.0, 0.0]


def test_dynamixel_torque_becomes_goal_current_clipped_at_the_limit(
    dynamixel: ModuleType,
) -> None:
    bus = dynamixel.bus
    robot = dynamixel.DynamixelRobot(
        IDS, direction=[1, -1, 1, 1], torque_constant=[1.78, 1.78, 1.78, 2.0]
    )
    robot.start()
    robot.write(np.array([1.0, 1.0, 50.0, -0.5]))
    # 1 N·m / 1.78 N·m/A = 0.5618 A = 208.8 units of 2.69 mA; the limit is 1193 units (3.2 A)
    goal = [bus.get(i, 102, 2) for i in IDS]
    assert goal == [209, -209, 1193, round(-0.25 / 2.69e-3)]
    assert robot.goal_currents(np.array([0.0, 0.0, -50.0, 0.0])).tolist() == [0, 0, -1193, 0]
    default = dynamixel.DynamixelRobot(IDS)  # XM430-W350: 4.1 N·m at 2.3 A
    assert default.torque_constant == pytest.approx([4.1 / 2.3] * 4)
    default.current_limit = robot.current_limit
    assert default.goal_currents(np.full(4, 1.0)).tolist() == [round(2.3 / 4.1 / 2.69e-3)] * 4


def test_dynamixel_stop_holds_in_position_control_and_closes(dynamixel: ModuleType) -> None:
    bus = dynamixel.bus
    robot = dynamixel.DynamixelRobot(IDS)
    robot.start()
    for dxl_id, ticks in zip(IDS, [1000, 2000, 3000, 4000], strict=True):
        bus.set(dxl_id, 132, ticks, 4)
    bus.log.clear()
    robot.stop()
    for dxl_id, ticks in zip(IDS, [1000, 2000, 3000, 4000], strict=True):
        assert [(a, v) for i, a, v in bus.log if i == dxl_id] == [
            (64, 0),
            (11, 3),  # position control
            (116, ticks),  # goal: where it is
            (64, 1),
        ]
    assert not robot._port.is_open
    robot.stop()  # already stopped: nothing on the bus
    with pytest.raises(IlcPinError, match=r"bus is not open: call start\(\) first"):
        robot.write(np.zeros(4))


def test_dynamixel_bus_faults_are_the_sdks_words_in_one_line(dynamixel: ModuleType) -> None:
    bus = dynamixel.bus
    robot = dynamixel.DynamixelRobot(IDS)
    robot.start()
    bus.silent.add(13)
    with pytest.raises(IlcPinError, match="sync read failed: .*no status packet") as error:
        robot.read()
    assert "\n" not in str(error.value)
    with pytest.raises(IlcPinError, match="4 finite numbers.*stopping failed: Dynamixel 13"):
        robot.write(np.array([0.0, np.inf, 0.0, 0.0]))
    assert not robot._port.is_open  # closed even though motor 13 did not answer
    bus.silent = {11}  # unplugged before the start
    with pytest.raises(IlcPinError, match="Dynamixel 11, address 64: .*no status packet"):
        dynamixel.DynamixelRobot(IDS).start()


# ---------------------------------------------------------------- missing SDKs


@pytest.mark.parametrize(
    ("example", "sdk", "extra", "build"),
    [
        ("franka", "pylibfranka", "franka", lambda m: m.FrankaRobot("172.16.0.2")),
        ("dynamixel", "dynamixel_sdk", "dynamixel", lambda m: m.DynamixelRobot(IDS)),
    ],
)
def test_a_missing_sdk_names_the_extra_in_one_line(
    monkeypatch: pytest.MonkeyPatch, example: str, sdk: str, extra: str, build: Any
) -> None:
    monkeypatch.setitem(sys.modules, sdk, None)  # import of it fails, installed or not
    module = load_example(example, monkeypatch)  # the example imports without its SDK
    with pytest.raises(IlcPinError) as error:
        build(module)
    message = str(error.value)
    assert message.endswith(f"pip install 'ilc-pin[{extra}]'") and "\n" not in message
    assert error.value.__cause__ is None and error.value.__suppress_context__
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    assert extras[extra] == [sdk.replace("_", "-")]
