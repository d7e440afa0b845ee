"""nonholo: a JAX differentiable, vectorised simulator of nonholonomic wheeled mobile robots.

The package is layered, each layer a private folder that imports only from the ones below:

    _model/       paths, speed profiles, robots, scenario, geometry in distance, motion,
                  Lagrange dynamics, wheel loads, forward dynamics, parameter names
    _evaluation/  sampling of a run, runs and their summaries, speed families
    _analyses/    slip-safe envelopes, the fastest profile, sensitivities, design
    _files/       scenario and sweep files, results stores, datasets, figures
    _runners/     the sweep program, executors, the sweep and envelope drivers
    cli.py        the ``nonholo`` command

and below them all ``_types``, ``_checks``, ``_errors``, ``_malloc`` and ``_programs`` (traced
programs kept in the persistent cache folder).

The public API is what this module lists (`__all__`) and the namespaces `nonholo.robots`,
`nonholo.params`, `nonholo.envelope`, `nonholo.fastest`, `nonholo.sensitivities`,
`nonholo.design`, `nonholo.sweep` and `nonholo.plotting`. Names load on first use, so that
``import nonholo`` imports nothing heavy (not even JAX) until a name is used.

Importing nonholo enables float64 in JAX (``jax_enable_x64``) unless the environment variable
``JAX_ENABLE_X64`` is set, in which case the user's choice stands. It does so without
importing JAX: where JAX is not imported yet, it sets ``JAX_ENABLE_X64=1``, which JAX reads
when it is imported (so arrays a script creates afterwards are float64, whether or not it
uses nonholo first; the variable is inherited by subprocesses); where JAX is imported already,
it updates JAX's configuration.

It also asks XLA's CPU backend for its loop emitters instead of its newer fusion emitters
(``--xla_cpu_use_fusion_emitters=false`` added to ``XLA_FLAGS``, which XLA reads when JAX
starts its first backend), unless ``XLA_FLAGS`` names that option already or JAX has started
its backends. The programs are the same to rounding (2e-13 relative on a run's peaks); XLA
compiles them in 50-66 % of the time (a C80 run on the paper path: 10.7 s against 16.2 s on
a 2-core CPU) with half the peak memory, and they run no slower (benchmarks/README.md).
It changes nothing else in the process; `keep_freed_memory` (which the ``nonholo`` command
calls) tunes glibc's malloc for XLA's CPU buffers.
"""

import importlib
import os
import sys

if "JAX_ENABLE_X64" not in os.environ:
    if "jax" in sys.modules:  # imported already: its configuration has been read
        sys.modules["jax"].config.update("jax_enable_x64", True)
    else:  # read by JAX when it is imported; importing JAX here would cost a second
        os.environ["JAX_ENABLE_X64"] = "1"


def _backends_started() -> bool:
    bridge = sys.modules.get("jax._src.xla_bridge")
    return bridge is not None and bridge.backends_are_initialized()


_XLA_FLAGS = os.environ.get("XLA_FLAGS", "")
if "xla_cpu_use_fusion_emitters" not in _XLA_FLAGS and not _backends_started():
    os.environ["XLA_FLAGS"] = (_XLA_FLAGS + " --xla_cpu_use_fusion_emitters=false").strip()

#: Each public name and the private module that defines it.
_API = {
    "nonholo._model.paths": (
        "AbstractSegment", "Arc", "Bloss", "Clothoid", "Line", "Path", "paper_path"),
    "nonholo._model.profiles": (
        "AbstractProfile", "KnotProfile", "TimeScaledProfile", "TrapezoidProfile",
        "paper_profile"),
    "nonholo._model.scenario": ("Scenario", "paper_scenario"),
    "nonholo._model.robots": (
        "AbstractRobot", "ThreeWheelRobot", "TwoWheelRobot", "pioneer_2dx", "robocar_c80",
        "robot_preset"),
    "nonholo._model.geometry": (
        "PRECISE", "Geometry", "GeometrySolution", "SolverSettings", "solve_geometry",
        "solve_path_geometry", "solve_time_domain"),
    "nonholo._model.motion": ("Motion", "simulate"),
    "nonholo._model.loads": ("Loads", "loads", "slip_ratio"),
    "nonholo._model.forward": ("ForwardRun", "simulate_forward"),
    "nonholo._evaluation.runs": (
        "STATUS", "Run", "SpeedFamily", "Summary", "run", "run_on_geometry", "run_scaled",
        "series_names", "speed_family"),
    "nonholo._errors": ("ConfigError",),
    "nonholo._files.scenario_file": ("LoadedScenario", "load_scenario", "scenario_from_dict"),
    "nonholo._files.datasets": ("motion_dataset", "run_dataset", "slip_report", "write_dataset"),
    "nonholo._malloc": ("keep_freed_memory",),
    "nonholo._runners.executors": ("use_compilation_cache",),
}  # fmt: skip
_WHERE = {name: module for module, names in _API.items() for name in names}
_NAMESPACES = ("cli", "design", "envelope", "fastest", "params", "plotting", "robots",
               "sensitivities", "sweep")  # fmt: skip

__all__ = sorted(_WHERE)


def _version() -> str:
    import importlib.metadata

    try:
        return importlib.metadata.version("nonholo")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - not installed
        return "0.0.0"


def __getattr__(name: str):
    if name == "__version__":
        value = _version()
    elif name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
    elif name in _NAMESPACES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module 'nonholo' has no attribute {name!r}")
    globals()[name] = value  # once loaded, a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__) | set(_NAMESPACES))
