"""Dotted parameter names (``robot.<field>``, ``path.segments.<i>.<field>``,
``profile.<field>``): which exist, their units and kinds, their current values, and a robot
and scenario with new values applied."""

from ._model.params import SPEED_SCALE as SPEED_SCALE
from ._model.params import Kind as Kind
from ._model.params import apply as apply
from ._model.params import check_values as check_values
from ._model.params import classify as classify
from ._model.params import current_value as current_value
from ._model.params import parameter_names as parameter_names
from ._model.params import robot_fields as robot_fields
from ._model.params import units as units
from ._model.params import validate_names as validate_names

__all__ = [
    "Kind",
    "SPEED_SCALE",
    "apply",
    "check_values",
    "classify",
    "current_value",
    "parameter_names",
    "robot_fields",
    "units",
    "validate_names",
]
