"""Results on disk: a run's time series as an xarray dataset (netCDF via h5netcdf)."""

from __future__ import annotations

from pathlib import Path as FsPath

import numpy as np
import xarray as xr

from . import __version__
from .motion import Motion


def motion_dataset(motion: Motion, robot, scenario_name: str, loads=None) -> xr.Dataset:
    """A `Motion` (and its `Loads`, if given) as a dataset on dimension ``t`` (s); units and
    descriptions in each variable's attrs."""
    t = np.asarray(motion.t)
    data = {}
    series = dict(motion.series())
    if loads is not None:
        series.update(loads.series())
    for name, (values, units, long_name) in series.items():
        data[name] = xr.Variable("t", np.asarray(values), {"units": units, "long_name": long_name})
    ds = xr.Dataset(data, coords={"t": xr.Variable("t", t, {"units": "s", "long_name": "time"})})
    params = {f"param_{k}": float(np.asarray(v)) for k, v in _parameters(robot).items()}
    ds.attrs.update(
        robot=robot.kind,
        scenario=scenario_name,
        ok=int(bool(motion.ok)),
        solver_steps=int(np.asarray(motion.num_steps)),
        nonholo_version=__version__,
        **params,
    )
    return ds


def _parameters(robot) -> dict:
    import dataclasses

    return {f.name: getattr(robot, f.name) for f in dataclasses.fields(robot)}


def write_dataset(ds: xr.Dataset, path: FsPath) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    ds.to_netcdf(tmp, engine="h5netcdf")
    tmp.replace(path)  # never leave a half-written file under the final name
