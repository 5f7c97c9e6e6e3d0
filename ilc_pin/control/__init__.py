"""The adaptive impedance controller (paper §IV): target impedance, law, composite learning."""

from .controller import AdaptiveImpedanceController
from .excitation import Excitation
from .gains import ControllerGains
from .impedance import TargetImpedance
from .state import ControllerState

__all__ = [
    "AdaptiveImpedanceController",
    "ControllerGains",
    "ControllerState",
    "Excitation",
    "TargetImpedance",
]
