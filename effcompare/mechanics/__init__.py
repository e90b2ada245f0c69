"""Loader mechanics shared by every architecture: actuator force in, articulation motion out.

The mechanics turn the joint torque that an architecture's actuator makes into motion and do
nothing else; the architecture decides how the torque is made and what it costs.
"""

from .base import Inputs, Mechanics
from .geometry import actuator_kinematics
from .standstill import Standstill
from .switching import Switching
from .travelling import Travelling
from .union import Union

MODELS = {"one_dof": Standstill(), "three_dof": Travelling(), "switching": Switching()}
UNION = Union()  # mechanics compare by class and attributes (base.py): any Union() shares its programs

__all__ = [
    "Inputs",
    "Mechanics",
    "Standstill",
    "Switching",
    "Travelling",
    "Union",
    "MODELS",
    "UNION",
    "actuator_kinematics",
]
