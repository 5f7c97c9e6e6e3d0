"""ilc-pin: adaptive impedance control with reference-trajectory learning for any URDF arm.

The layers, bottom to top (each imports only from those below it):
:mod:`~ilc_pin.model` (the arm), :mod:`~ilc_pin.symbolic` (CasADi code and
its cache), :mod:`~ilc_pin.control` (the controller), :mod:`~ilc_pin.environments`,
:mod:`~ilc_pin.sim` (trials), :mod:`~ilc_pin.hardware` (trials on a robot),
:mod:`~ilc_pin.learning` (the learners),
:mod:`~ilc_pin.experiment` (scenarios, runs, results folders) and
:mod:`~ilc_pin.app` (command line, figures, viewer, sweeps). The names below
are the public API.
"""

from .control import (
    AdaptiveImpedanceController,
    ControllerGains,
    ControllerState,
    Excitation,
    TargetImpedance,
)
from .control.c_export import export_c
from .cost import Cost, CostParts
from .environments import (
    CallableEnvironment,
    DivergentField,
    Environment,
    ForceSensor,
    NoEnvironment,
    SoftBody,
    Wall,
    register_environment,
)
from .errors import (
    BuildError,
    ConfigError,
    FrameNotFound,
    HardwareFault,
    IlcPinError,
    InputError,
    JointNotFound,
    ModelError,
    ParameterError,
    ResultsError,
    RobotNotFound,
    StorageError,
    TaskError,
    UnstableGains,
    UnsupportedJoint,
    URDFError,
    ViewerError,
    WorkerError,
)
from .experiment import RunResult, Scenario, Setup, build, load_results, run, trial_learner
from .hardware import Measurement, Robot, SimulatedRobot
from .learning import (
    LearnedEnvironment,
    LearningHistory,
    OneTrialLearner,
    PaperLearner,
    SafetyRule,
    TrialOutcome,
    TrustRegionLearner,
    learn,
)
from .model import TASK_DIMENSIONS, Arm, OperationalSpace
from .sim import Rollout, Trial, register_engine, simulate, simulate_ideal
from .symbolic import BaseParameters, Regressors, regressors
from .trajectory import Bezier, PointToPoint, QuinticBlend, Reference
from .version import __version__

__all__ = [
    "TASK_DIMENSIONS",
    "AdaptiveImpedanceController",
    "Arm",
    "BaseParameters",
    "Bezier",
    "BuildError",
    "CallableEnvironment",
    "ConfigError",
    "ControllerGains",
    "ControllerState",
    "Cost",
    "CostParts",
    "DivergentField",
    "Environment",
    "Excitation",
    "ForceSensor",
    "FrameNotFound",
    "HardwareFault",
    "IlcPinError",
    "InputError",
    "JointNotFound",
    "LearnedEnvironment",
    "LearningHistory",
    "Measurement",
    "ModelError",
    "NoEnvironment",
    "OneTrialLearner",
    "OperationalSpace",
    "PaperLearner",
    "ParameterError",
    "PointToPoint",
    "QuinticBlend",
    "Reference",
    "Regressors",
    "ResultsError",
    "Robot",
    "StorageError",
    "RobotNotFound",
    "Rollout",
    "RunResult",
    "SafetyRule",
    "Scenario",
    "Setup",
    "SimulatedRobot",
    "SoftBody",
    "TargetImpedance",
    "TaskError",
    "Trial",
    "TrialOutcome",
    "TrustRegionLearner",
    "URDFError",
    "UnstableGains",
    "UnsupportedJoint",
    "ViewerError",
    "WorkerError",
    "Wall",
    "__version__",
    "build",
    "export_c",
    "learn",
    "load_results",
    "regressors",
    "register_engine",
    "register_environment",
    "run",
    "simulate",
    "simulate_ideal",
    "trial_learner",
]
