"""The fastest slip-safe speed profile along a path (a forward-backward pass over the
friction cones of every wheel)."""

from ._analyses.fastest import FastestProfile as FastestProfile
from ._analyses.fastest import FastestSolution as FastestSolution
from ._analyses.fastest import FastestStatus as FastestStatus
from ._analyses.fastest import cone_interval as cone_interval
from ._analyses.fastest import fastest_profile as fastest_profile
from ._analyses.fastest import fastest_solution as fastest_solution
from ._analyses.fastest import friction_cones as friction_cones
from ._analyses.fastest import linear_interval as linear_interval
from ._analyses.fastest import scenario_toml as scenario_toml

__all__ = [
    "FastestProfile",
    "FastestSolution",
    "FastestStatus",
    "cone_interval",
    "fastest_profile",
    "fastest_solution",
    "friction_cones",
    "linear_interval",
    "scenario_toml",
]
