"""nonholo: a JAX differentiable, vectorised simulator of nonholonomic wheeled mobile robots.

Importing nonholo enables float64 in JAX (``jax_enable_x64``) unless the environment variable
``JAX_ENABLE_X64`` is set, in which case the user's choice stands. On Linux with glibc it also
keeps freed host memory in the process for XLA's next call (`keep_freed_memory`; the
environment variable ``NONHOLO_MALLOC=default`` keeps glibc's defaults).
"""

import importlib.metadata
import os

from ._malloc import keep_freed_memory as keep_freed_memory

# Before jax and numpy load: their threads take the allocator's settings when they start.
keep_freed_memory()

import jax  # noqa: E402

if "JAX_ENABLE_X64" not in os.environ:
    jax.config.update("jax_enable_x64", True)

from .geometry import PRECISE as PRECISE  # noqa: E402
from .geometry import GeometrySolution as GeometrySolution  # noqa: E402
from .geometry import SolverSettings as SolverSettings  # noqa: E402
from .geometry import solve_geometry as solve_geometry  # noqa: E402
from .geometry import solve_time_domain as solve_time_domain  # noqa: E402
from .motion import Motion as Motion  # noqa: E402
from .motion import simulate as simulate  # noqa: E402
from .paths import AbstractSegment as AbstractSegment  # noqa: E402
from .paths import Arc as Arc  # noqa: E402
from .paths import Bloss as Bloss  # noqa: E402
from .paths import Clothoid as Clothoid  # noqa: E402
from .paths import Line as Line  # noqa: E402
from .paths import Path as Path  # noqa: E402
from .paths import paper_path as paper_path  # noqa: E402
from .profiles import AbstractProfile as AbstractProfile  # noqa: E402
from .profiles import KnotProfile as KnotProfile  # noqa: E402
from .profiles import TimeScaledProfile as TimeScaledProfile  # noqa: E402
from .profiles import TrapezoidProfile as TrapezoidProfile  # noqa: E402
from .profiles import paper_profile as paper_profile  # noqa: E402
from .robots import AbstractRobot as AbstractRobot  # noqa: E402
from .robots import ThreeWheelRobot as ThreeWheelRobot  # noqa: E402
from .robots import TwoWheelRobot as TwoWheelRobot  # noqa: E402
from .robots import pioneer_2dx as pioneer_2dx  # noqa: E402
from .robots import robocar_c80 as robocar_c80  # noqa: E402
from .robots import robot_preset as robot_preset  # noqa: E402
from .scenario import Scenario as Scenario  # noqa: E402
from .scenario import paper_scenario as paper_scenario  # noqa: E402

try:
    __version__ = importlib.metadata.version("nonholo")
except importlib.metadata.PackageNotFoundError:  # pragma: no cover - not installed
    __version__ = "0.0.0"
