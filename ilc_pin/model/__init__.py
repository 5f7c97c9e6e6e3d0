"""The arm model: loading a URDF, kinematics, dynamics, inertial parameters, operational space."""

from typing import TYPE_CHECKING

from ..lazy import lazy_exports

if TYPE_CHECKING:
    from .arm import Arm
    from .operational_space import OperationalSpace
    from .structure import TASK_DIMENSIONS

__all__ = ["TASK_DIMENSIONS", "Arm", "OperationalSpace"]

__getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "Arm": ".arm",
        "OperationalSpace": ".operational_space",
        "TASK_DIMENSIONS": ".structure",
    },
)
