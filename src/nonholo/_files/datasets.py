"""Results on disk: a run's time series as an xarray dataset (netCDF via h5netcdf), with
the CF attributes of `conventions`."""

from __future__ import annotations

from pathlib import Path as FsPath

import jax
import numpy as np
import xarray as xr

from .._evaluation.runs import run_record, series_info, summary_from_record
from .._evaluation.sampling import RANK_GRID
from .._model.motion import Motion
from .conventions import global_attrs

#: CF flag attributes of the time series that are flags (their units are "1").
SERIES_FLAGS = {
    "sign_regularised": {"flag_values": [0, 1], "flag_meanings": "not_regularised regularised"},
}


def series_attrs(name: str, units: str, long_name: str) -> dict:
    """A time series' variable attributes: units, description, CF flags where a flag."""
    return {"units": units, "long_name": long_name, **SERIES_FLAGS.get(name, {})}


def _title(robot, scenario_name: str) -> str:
    return f"nonholo time series of one run: {robot.kind} on {scenario_name}"


def motion_dataset(motion: Motion, robot, scenario_name: str, loads=None) -> xr.Dataset:
    """A `Motion` (and its `Loads`, if given) as a dataset on dimension ``t`` (s); units and
    descriptions in each variable's attrs, the CF globals (`conventions.global_attrs`)."""
    series = dict(motion.series())
    if loads is not None:
        series.update(loads.series())
    values = {name: v for name, (v, _, _) in series.items()}
    info = {name: (units, what) for name, (_, units, what) in series.items()}
    return _dataset(np.asarray(motion.t), values, info, robot, scenario_name,
                    bool(motion.ok), int(np.asarray(motion.num_steps)))  # fmt: skip


def _dataset(t, values: dict, info: dict, robot, scenario_name: str, ok: bool,
             steps: int) -> xr.Dataset:  # fmt: skip
    data = {name: xr.Variable("t", np.asarray(values[name]), series_attrs(name, *info[name]))
            for name in info}  # fmt: skip
    ds = xr.Dataset(data, coords={"t": xr.Variable("t", t, {"units": "s", "long_name": "time"})})
    params = {f"param_{k}": v if isinstance(v, str) else float(np.asarray(v))
              for k, v in _parameters(robot).items()}  # fmt: skip
    ds.attrs.update(global_attrs(_title(robot, scenario_name), "motion_dataset"))
    ds.attrs.update(robot=robot.kind, scenario=scenario_name, ok=int(ok), solver_steps=steps,
                    **params)  # fmt: skip
    return ds


def _parameters(robot) -> dict:
    import dataclasses

    return {f.name: getattr(robot, f.name) for f in dataclasses.fields(robot)}


def write_dataset(ds: xr.Dataset, path: FsPath) -> None:
    """Write ``ds`` to the netCDF-4 file ``path`` (h5netcdf), atomically. Its attributes
    are written as they are: nonholo's datasets carry the CF ones (`conventions`)."""
    path = FsPath(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    ds.to_netcdf(tmp, engine="h5netcdf")
    tmp.replace(path)  # never leave a half-written file under the final name


def run_dataset(run, robot, scenario_name: str, with_events: bool = False) -> xr.Dataset:
    """A `nonholo.Run` as a dataset on dimension ``t``: the user's grid, or with
    ``with_events`` the grid and both one-sided values of every event merged in time order
    (variable ``sample_kind``: 0 left limit, 1 grid, 2 right limit). The run's summary
    (peaks, energy, status) goes into the attributes."""
    return record_dataset(jax.device_get(run_record(run)), robot, scenario_name, with_events)


def record_dataset(record: dict, robot, scenario_name: str,
                   with_events: bool = False) -> xr.Dataset:  # fmt: skip
    """`run_dataset` from a run's `nonholo._evaluation.runs.run_record` (host arrays), without
    the model: what ``nonholo simulate`` writes from the program it keeps on disk."""
    record = {k: np.asarray(v) for k, v in record.items()}
    kind = record["sample_kind"]
    keep = record["valid"] & (True if with_events else kind == RANK_GRID)
    info = series_info(robot)
    values = {name: record[name][keep] for name in info}
    summary = summary_from_record(record, robot)
    ds = _dataset(record["t"][keep], values, info, robot, scenario_name,
                  bool(record["motion_ok"]), int(summary.num_steps))  # fmt: skip
    if with_events:
        ds["sample_kind"] = xr.Variable("t", kind[keep].astype(np.int8), {
            "units": "1", "long_name": "sample kind", "flag_values": [0, 1, 2],
            "flag_meanings": "left_limit grid right_limit"})  # fmt: skip
    ds.attrs.update(global_attrs(_title(robot, scenario_name), "run_dataset"))
    ds.attrs.update(summary_attrs(summary, robot))
    return ds


def summary_attrs(summary, robot) -> dict:
    """A run's `Summary` as flat netCDF attributes (``summary_<name>[_<part>]``)."""
    from .._evaluation.runs import STATUS

    out = {"summary_status": STATUS[int(summary.status)]}
    for j, w in enumerate(robot.wheel_contacts):
        out[f"summary_peak_slip_ratio_{w}"] = float(summary.peak_slip_ratio[j])
        out[f"summary_peak_slip_time_{w}"] = float(summary.peak_slip_time[j])
    for i, a in enumerate(robot.actuators):
        out[f"summary_peak_{a.series}"] = float(summary.peak_torque[i])
        if a.motor_series is not None:
            out[f"summary_rms_{a.motor_series}"] = float(summary.rms_motor_torque[i])
    out["summary_peak_drive_motor_torque"] = float(summary.peak_drive_motor_torque)
    out["summary_energy"] = float(summary.energy)
    out["summary_peak_power"] = float(summary.peak_power)
    out["summary_tip_margin"] = float(summary.tip_margin)
    lifted = [w for j, w in enumerate(robot.wheel_contacts) if bool(summary.lifted[j])]
    out["summary_lifted_wheels"] = " ".join(lifted) if lifted else "none"
    out["summary_regularised_fraction"] = float(summary.regularised_fraction)
    return out


def slip_report(run, robot) -> list[str]:
    """One line per wheel that lifts off (its normal load reaches zero: from when, the
    smallest load, and where) or, on the ground, exceeds its friction limit (from when: the
    first sample, grid or event, with slip ratio >= 1; its peak, and where)."""
    return record_slip_report(jax.device_get(run_record(run)), robot)


def record_slip_report(record: dict, robot) -> list[str]:
    """`slip_report` from a run's `nonholo._evaluation.runs.run_record` (host arrays)."""
    s = summary_from_record(record, robot)
    lines = []
    static = np.asarray(robot.normal_loads())
    t = np.asarray(record["t"])
    valid = np.asarray(record["valid"])
    for j, w in enumerate(robot.wheel_contacts):
        normal = np.asarray(record[f"normal_load_{w}"])
        ratio = np.asarray(record[f"slip_ratio_{w}"])
        if bool(s.lifted[j]):
            off = valid & (normal <= 0.0)
            first = float(t[off].min()) if off.any() else float(s.min_load_time[j])
            low = float(s.min_load_ratio[j]) * float(static[j])
            lines.append(
                f"wheel {w} lifts off (normal load <= 0) from t = {first:.3f} s (smallest "
                f"normal load {low:.4g} N at t = {float(s.min_load_time[j]):.3f} s): the "
                "model's assumptions (every wheel on the ground, rolling without slip) no "
                "longer hold; its slip ratio is reported as inf"
            )
            continue
        peak = float(s.peak_slip_ratio[j])
        if not peak >= 1.0:
            continue
        over = valid & (ratio >= 1.0)
        first = float(t[over].min()) if over.any() else float(s.peak_slip_time[j])
        lines.append(
            f"wheel {w} exceeds its friction limit mu N from t = {first:.3f} s (peak slip ratio "
            f"{peak:.3g} at t = {float(s.peak_slip_time[j]):.3f} s, s_E = "
            f"{float(s.peak_slip_s_E[j]):.3f} m): the no-slip model no longer describes the run"
        )
    return lines
