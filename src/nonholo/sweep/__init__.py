"""Parameter sweeps from config files (issue 6): the config schema and plan (`config`), the
dotted parameter names with what they change (`params`), the factored kernel (`compute`),
results on disk (`store`), the chunk loop (`runner`) and where chunks run (`executors`).
See sweeps/README.md for the file format."""

from .config import Axis as Axis
from .config import SweepPlan as SweepPlan
from .config import load_sweep as load_sweep
from .config import sweep_from_dict as sweep_from_dict
from .params import apply as apply
from .params import classify as classify
from .params import parameter_names as parameter_names
from .params import units as units
from .params import validate_names as validate_names
