"""Platform model: actuator array, force field and body dynamics (paper eqs. 15-22)."""

from .actuators import ActuatorArray
from .bodies import PointMass, discrete_step
from .fields import ForceField, Model, MonopoleField, build_model

__all__ = [
    "ActuatorArray",
    "ForceField",
    "Model",
    "MonopoleField",
    "PointMass",
    "build_model",
    "discrete_step",
]
