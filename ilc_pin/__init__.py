"""ilc-pin: adaptive impedance control with reference-trajectory learning for any URDF arm."""

from .errors import (
    FrameNotFound,
    IlcPinError,
    JointNotFound,
    ParameterError,
    RobotNotFound,
    TaskError,
    UnsupportedJoint,
    URDFError,
)
from .robot import TASK_DIMENSIONS, Arm, OperationalSpace

__version__ = "0.1.0"

__all__ = [
    "TASK_DIMENSIONS",
    "Arm",
    "FrameNotFound",
    "IlcPinError",
    "JointNotFound",
    "OperationalSpace",
    "ParameterError",
    "RobotNotFound",
    "TaskError",
    "URDFError",
    "UnsupportedJoint",
    "__version__",
]
