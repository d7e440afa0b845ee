"""A scenario: the guide path of E and the speed profile of A."""

from __future__ import annotations

import equinox as eqx

from .paths import Path, PathTable, paper_path
from .profiles import AbstractProfile, paper_profile


class Scenario(eqx.Module):
    """Guide path of the sensor point E and speed profile of the axle midpoint A."""

    path: Path | PathTable
    profile: AbstractProfile

    def __check_init__(self):
        if not isinstance(self.path, Path | PathTable):
            raise ValueError(f"Scenario.path must be a Path, got {type(self.path).__name__}")
        if not isinstance(self.profile, AbstractProfile):
            raise ValueError(
                f"Scenario.profile must be a speed profile, got {type(self.profile).__name__}"
            )


def paper_scenario(R1=2.0, R2=3.0) -> Scenario:
    """The paper's scenario (docs/models.md): `paper_path` and `paper_profile`, 0 .. 40 s.
    The arc radii are arguments so that they can be swept (vmap) or differentiated."""
    return Scenario(paper_path(R1=R1, R2=R2), paper_profile())
