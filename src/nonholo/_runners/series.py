"""Full time series of a few runs of a sweep (``[outputs] series`` and ``series_runs``).

After the chunks, the runs at ``series_runs`` evenly spread indices (run order: C order of
the grid, or the ``run`` dimension) are computed alone, as `nonholo simulate` computes a
run (`nonholo.run` on the sweep's instants for that run: as many as the base run's
duration over ``dt``, spread over the run's own duration, by the program that
`programs.recorded_run` keeps: one for every series run and the next invocation), and the
named series of their grid samples go to ``OUT/series.nc`` (netCDF-4): dimensions
``series_run`` and ``sample``; ``t`` (s) per run and sample; per run its index in the sweep
(``run_index``), its axis values (coordinates named by the axes' labels) and its
``status``. The variables carry the units and descriptions of ``timeseries.nc``; the file
the CF globals (`conventions`).
"""

from __future__ import annotations

from pathlib import Path as FsPath

import jax.numpy as jnp
import numpy as np
import xarray as xr

from .._evaluation.runs import STATUS, series_info
from .._evaluation.sampling import RANK_GRID
from .._files.conventions import global_attrs
from .._files.datasets import series_attrs
from .._model.params import apply
from .compute import run_duration
from .programs import recorded_run

SERIES_FILE = "series.nc"


def series_indices(num_runs: int, count: int) -> np.ndarray:
    """``count`` run indices evenly spread over ``[0, num_runs - 1]``, first and last
    included, each once."""
    if count <= 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.round(np.linspace(0, num_runs - 1, count)).astype(np.int64))


def series_dataset(plan, num_samples: int) -> xr.Dataset:
    """The time series of `series_indices` runs of ``plan`` (a `SweepPlan`)."""
    idx = series_indices(plan.num_runs, plan.series_runs)
    values = plan.run_values()
    data: dict[str, list] = {name: [] for name in plan.series}
    meta: dict[str, tuple[str, str]] = {}
    times, status = [], []
    for r in idx:
        robot, scenario = apply(plan.robot, plan.scenario,
                                {p: jnp.asarray(v[r]) for p, v in values.items()})  # fmt: skip
        t = jnp.linspace(0.0, run_duration(plan, robot, scenario), num_samples)
        record, _ = recorded_run(robot, scenario, t, plan.settings)
        grid = record["valid"] & (record["sample_kind"] == RANK_GRID)
        info = series_info(robot)
        for name in plan.series:
            data[name].append(record[name][grid])
            meta[name] = info[name]
        times.append(record["t"][grid])
        status.append(int(record["summary.status"]))
    dims = ("series_run", "sample")
    ds = xr.Dataset(
        {name: xr.Variable(dims, np.stack(v), series_attrs(name, *meta[name]))
         for name, v in data.items()},
        coords={
            "run_index": ("series_run", idx, {"units": "1",
                                              "long_name": "index of the run in the sweep"}),
            "t": xr.Variable(dims, np.stack(times), {"units": "s", "long_name": "time"}),
        },
    )  # fmt: skip
    ds["status"] = xr.Variable("series_run", np.asarray(status, np.int8), {
        "units": "1", "long_name": "run status", "flag_values": list(range(len(STATUS))),
        "flag_meanings": " ".join(STATUS)})  # fmt: skip
    for a in plan.axes:
        ds = ds.assign_coords({a.label: ("series_run", values[a.param][idx],
                                         {"units": a.units, "long_name": a.param})})  # fmt: skip
    title = (f"nonholo sweep time series of {len(idx)} runs: {plan.robot_kind} on "
             f"{plan.scenario_name}")  # fmt: skip
    ds.attrs.update(global_attrs(title, "sweep"))
    ds.attrs.update(config_sha256=plan.config_sha256, robot=plan.robot_kind,
                    scenario=plan.scenario_name)  # fmt: skip
    return ds


def write_series(plan, num_samples: int, out_dir: FsPath) -> FsPath:
    """Compute `series_dataset` and write it to ``out_dir/series.nc`` (atomically)."""
    from .._files.datasets import write_dataset

    path = FsPath(out_dir) / SERIES_FILE
    write_dataset(series_dataset(plan, num_samples), path)
    return path
