"""Reference-trajectory learning (paper §III): outcomes, the trial loop, learners, surrogate."""

from .learner import Learner
from .loop import learn
from .outcome import LearningHistory, TrialOutcome, best_index, residual_vector
from .paper import PaperLearner
from .prediction import predicted_costs
from .safety import SafetyRule
from .sequential import OneTrialLearner
from .surrogate import LearnedEnvironment
from .trust_region import TrustRegionLearner

__all__ = [
    "LearnedEnvironment",
    "Learner",
    "LearningHistory",
    "OneTrialLearner",
    "PaperLearner",
    "SafetyRule",
    "TrialOutcome",
    "TrustRegionLearner",
    "best_index",
    "learn",
    "predicted_costs",
    "residual_vector",
]
