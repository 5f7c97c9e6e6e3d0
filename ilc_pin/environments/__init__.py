"""Environments: force fields and contacts on the end effector, the sensor, a type registry."""

from .base import Environment
from .callable import CallableEnvironment
from .coerce import as_environment
from .divergent_field import DivergentField
from .free import NoEnvironment
from .registry import ENVIRONMENT_TYPES, environment_type, register_environment
from .sensor import ForceSensor
from .shapes import Ball, Box, Plane, Shape
from .soft_body import SoftBody
from .wall import Wall

__all__ = [
    "ENVIRONMENT_TYPES",
    "Ball",
    "Box",
    "CallableEnvironment",
    "DivergentField",
    "Environment",
    "ForceSensor",
    "NoEnvironment",
    "Plane",
    "Shape",
    "SoftBody",
    "Wall",
    "as_environment",
    "environment_type",
    "register_environment",
]
