"""Simulated trials: the rollout record, the checks, the engines, the ideal plant."""

from .engines import ENGINES, register_engine, simulate
from .ideal import integrate_ideal, simulate_ideal
from .rollout import Rollout
from .trial import Trial

__all__ = [
    "ENGINES",
    "Rollout",
    "Trial",
    "integrate_ideal",
    "register_engine",
    "simulate",
    "simulate_ideal",
]
