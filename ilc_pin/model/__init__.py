"""The arm model: loading a URDF, kinematics, dynamics, inertial parameters, operational space."""

from .arm import Arm
from .operational_space import OperationalSpace
from .structure import TASK_DIMENSIONS

__all__ = ["TASK_DIMENSIONS", "Arm", "OperationalSpace"]
