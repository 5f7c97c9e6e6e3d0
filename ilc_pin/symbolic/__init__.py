"""CasADi over Pinocchio's parsed tree: kinematics, RNEA, ABA, regressors, generated code."""

from .regressors import BaseParameters, Regressors, regressors

__all__ = ["BaseParameters", "Regressors", "regressors"]
