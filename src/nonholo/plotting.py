"""Figures of runs, sweeps and envelopes (matplotlib, Agg backend)."""

from ._files.figures import envelope_figures as envelope_figures
from ._files.figures import fastest_figure as fastest_figure
from ._files.figures import kinematics_figure as kinematics_figure
from ._files.figures import loads_figure as loads_figure
from ._files.figures import path_figure as path_figure
from ._files.figures import run_figures as run_figures
from ._files.figures import save as save
from ._files.figures import slip_figure as slip_figure
from ._files.figures import sweep_figures as sweep_figures
from ._files.figures import torque_figure as torque_figure

__all__ = [
    "envelope_figures",
    "fastest_figure",
    "kinematics_figure",
    "loads_figure",
    "path_figure",
    "run_figures",
    "save",
    "slip_figure",
    "sweep_figures",
    "torque_figure",
]
