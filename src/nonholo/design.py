"""Design optimisation: robot and profile parameters chosen to minimise a metric under
slip, tip and motor constraints, checked by a fresh run; and design for time: the
parameters that minimise the travel time of the fastest slip-safe profile under motor torque
and speed limits (`optimise_travel_time`)."""

from ._analyses.design import DesignProblem as DesignProblem
from ._analyses.design import DesignResult as DesignResult
from ._analyses.design import TimeDesignResult as TimeDesignResult
from ._analyses.design import check as check
from ._analyses.design import constraint_names as constraint_names
from ._analyses.design import optimise as optimise
from ._analyses.design import optimise_travel_time as optimise_travel_time
from ._analyses.design import speed_actuators as speed_actuators

__all__ = [
    "DesignProblem",
    "DesignResult",
    "TimeDesignResult",
    "check",
    "constraint_names",
    "optimise",
    "optimise_travel_time",
    "speed_actuators",
]
