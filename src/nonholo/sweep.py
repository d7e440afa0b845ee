"""Parameter sweeps from config files: load a plan, run it into a results store, open the
results, compute envelopes over its grid (sweeps/README.md). Parameter names: `nonholo.params`."""

from ._files.store import StoreError as StoreError
from ._files.store import export_netcdf as export_netcdf
from ._files.store import open_results as open_results
from ._files.store import prepare_store as prepare_store
from ._files.store import store_path as store_path
from ._files.sweep_file import Axis as Axis
from ._files.sweep_file import SweepPlan as SweepPlan
from ._files.sweep_file import load_sweep as load_sweep
from ._files.sweep_file import sweep_from_dict as sweep_from_dict
from ._runners.envelope_grid import compute_envelopes as compute_envelopes
from ._runners.envelope_grid import compute_fastest as compute_fastest
from ._runners.runner import SweepReport as SweepReport
from ._runners.runner import run_sweep as run_sweep
from ._runners.series import write_series as write_series

__all__ = [
    "Axis",
    "StoreError",
    "SweepPlan",
    "SweepReport",
    "compute_envelopes",
    "compute_fastest",
    "export_netcdf",
    "load_sweep",
    "open_results",
    "prepare_store",
    "run_sweep",
    "store_path",
    "sweep_from_dict",
    "write_series",
]
