"""Platform model: actuator array, force field and body dynamics (paper eqs. 15-22)."""

from .actuators import ActuatorArray
from .bodies import Body, DragMass, Overdamped, PointMass, discrete_step
from .fields import ForceField, Model, MonopoleField, build_model

__all__ = [
    "ActuatorArray",
    "Body",
    "DragMass",
    "Overdamped",
    "ForceField",
    "Model",
    "MonopoleField",
    "PointMass",
    "build_model",
    "discrete_step",
]
