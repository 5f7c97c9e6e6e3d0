"""Running the controller on a robot: the robot boundary, the paced trial, the stand-in robot.

Beside :mod:`ilc_pin.sim`: a trial run on a robot instead of a simulated
plant, handing back the same :class:`~ilc_pin.sim.rollout.Rollout`.
"""

from .loop import run_trial
from .robot import Measurement, Robot
from .simulated import PlantTiming, SimulatedRobot

__all__ = ["Measurement", "PlantTiming", "Robot", "SimulatedRobot", "run_trial"]
