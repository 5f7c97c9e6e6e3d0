"""ROS 2 bags (MCAP) of trials run elsewhere: joint states and the measured wrench.

Read with the ``mcap-ros2-support`` package (the ``ros`` extra). A bag holds
``sensor_msgs/JointState`` messages (the arm's joints, by name) and
``geometry_msgs/WrenchStamped`` messages (the force in the world-aligned task
axes); the wrench is interpolated to the joint states' stamps, and the task
position comes from the arm's kinematics (:mod:`ilc_pin.experiment.logs`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError

WRENCH_FIELDS = ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z")
"""The wrench's components, in the order of the task coordinates (``xy``, ``xyz``, ``pose``)."""


def read_bag(
    path: Path, joint_names: list[str], m: int, joint_topic: str, wrench_topic: str
) -> dict[str, np.ndarray]:
    """The columns ``t, q_j, dq_j, f_k`` of a bag (see :mod:`ilc_pin.experiment.logs`).

    Args:
        path: The ``.mcap`` file.
        joint_names: The arm's joints, in its order.
        m: Task coordinates: the first ``m`` of :data:`WRENCH_FIELDS` are the task force.
        joint_topic: The topic of the ``sensor_msgs/JointState`` messages.
        wrench_topic: The topic of the ``geometry_msgs/WrenchStamped`` messages.

    Raises:
        InputError: The package is missing, a topic holds no message, or a joint is not named.
    """
    try:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
    except ImportError:
        raise InputError(
            "reading a ROS 2 bag needs the mcap-ros2-support package: pip install 'ilc-pin[ros]'"
        ) from None
    joints: list[tuple[float, dict[str, float], dict[str, float]]] = []
    wrenches: list[tuple[float, list[float]]] = []
    try:
        with open(path, "rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            messages = list(reader.iter_decoded_messages(topics=[joint_topic, wrench_topic]))
        for _, channel, _, msg in messages:
            stamp = _seconds(msg.header.stamp)
            if channel.topic == joint_topic:
                joints.append(
                    (stamp, dict(zip(msg.name, msg.position, strict=False)),
                     dict(zip(msg.name, msg.velocity, strict=False)))
                )  # fmt: skip
            else:
                w = msg.wrench
                parts = (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)
                wrenches.append((stamp, [float(v) for v in parts]))
    except Exception as e:  # noqa: BLE001 - the reader's own errors: one line
        raise InputError(f"{path}: not a readable ROS 2 bag ({type(e).__name__}: {e})") from None
    for topic, found in ((joint_topic, joints), (wrench_topic, wrenches)):
        if not found:
            raise InputError(f"{path}: no message on {topic} (--joint-topic, --wrench-topic)")
    missing = [n for n in joint_names if n not in joints[0][1] or n not in joints[0][2]]
    if missing:
        raise InputError(f"{path}: the joint states on {joint_topic} do not name {missing}")
    t = np.array([stamp for stamp, _, _ in joints])
    columns = {"t": t}
    for j, name in enumerate(joint_names):
        columns[f"q_{j + 1}"] = np.array([q[name] for _, q, _ in joints])
        columns[f"dq_{j + 1}"] = np.array([dq[name] for _, _, dq in joints])
    wt = np.array([stamp for stamp, _ in wrenches])
    wf = np.array([values for _, values in wrenches])
    for k in range(m):
        columns[f"f_{k + 1}"] = np.interp(t, wt, wf[:, k])
    return columns


def _seconds(stamp: Any) -> float:
    """A ``builtin_interfaces/Time`` in seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)
