"""File conventions of what nonholo writes, checked on real files: the sweep store
(OUT/results.zarr, fake evaluator: no JAX compile) opens without a warning (consolidated
metadata, kept fresh through creation, resume, attribute updates and the end of a sweep),
and the store, its netCDF export and `write_dataset` files carry the CF attributes: units
and long_name on every variable and coordinate, flags with flag_values / flag_meanings, and
the globals Conventions, title and history."""

import dataclasses
import json
import re
import warnings

import diffrax as dfx
import numpy as np
import pytest
import xarray as xr
import zarr

import sweep_fakes as fakes
from nonholo._files.conventions import VERSION_KEYS, append_history, versions
from nonholo._files.datasets import motion_dataset, write_dataset
from nonholo._files.store import (
    StoreError,
    SweepStore,
    export_netcdf,
    open_results,
    prepare_store,
    store_path,
)
from nonholo._runners import executors
from nonholo._runners.runner import run_sweep

HISTORY_LINE = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ nonholo (\S+) (\S.*)")
NONHOLO = versions()["nonholo_version"]
ZIP_AXES = {
    "R1": ("path.segments.1.radius", "m", "geometry", [1.5, 2.0, 3.0, 4.0, 5.0]),
    "mu": ("robot.mu", "1", "limit", [0.3, 0.4, 0.5, 0.6, 0.7]),
}


def _prepared(tmp_path, name="out", **config):
    plan = fakes.load_plan(fakes.write_config(tmp_path / f"{name}.toml", **config))
    evaluator = fakes.FakeEvaluator(plan)
    store, resumed = prepare_store(tmp_path / name, plan, evaluator)
    return plan, evaluator, store, resumed


def _run(plan, evaluator, store):
    job = executors.SweepJob(plan.source, plan.config_sha256, store.path, fakes.backend())
    report = run_sweep(job, store, evaluator, executors.LocalExecutor(), progress=False)
    assert report.complete and not report.interrupted
    return report


def _sweep(tmp_path, name="out", **config):
    plan, evaluator, store, _ = _prepared(tmp_path, name, **config)
    _run(plan, evaluator, store)
    return plan, tmp_path / name


def _open_strictly(path, **kwargs):
    """``xr.open_zarr`` with every warning an error."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return xr.open_zarr(path, **kwargs)


def _root(out) -> dict:
    return json.loads((store_path(out) / "zarr.json").read_text())


def _consolidated_names(out) -> set[str]:
    meta = _root(out).get("consolidated_metadata") or {}
    return set(meta.get("metadata") or {})


def _history(attrs) -> list[tuple[str, str]]:
    """``(version, writer)`` of each history line (each must be well formed)."""
    lines = str(attrs["history"]).split("\n")
    parsed = [HISTORY_LINE.fullmatch(line) for line in lines]
    assert all(parsed), f"history lines not '<ISO-8601 UTC> nonholo <version> <writer>': {lines}"
    return [m.groups() for m in parsed]


def assert_cf(ds: xr.Dataset, where: str) -> None:
    """Every variable and coordinate with units and long_name, flags with matching
    flag_values / flag_meanings, and the CF globals."""
    problems = []
    for name, var in ds.variables.items():
        for key in ("units", "long_name"):
            value = var.attrs.get(key)
            if not (isinstance(value, str) and value.strip()):
                problems.append(f"{name}: no {key}")
        if "flag_values" in var.attrs or "flag_meanings" in var.attrs:
            codes = np.atleast_1d(var.attrs.get("flag_values", []))
            meanings = str(var.attrs.get("flag_meanings", "")).split()
            if len(codes) != len(meanings) or not meanings:
                problems.append(f"{name}: {len(codes)} flag_values, {len(meanings)} meanings")
            if var.attrs.get("units") != "1":
                problems.append(f"{name}: a flag with units {var.attrs.get('units')!r}")
    assert not problems, f"{where}: {problems}"
    assert ds.attrs.get("Conventions") == "CF-1.10", where
    title = ds.attrs.get("title")
    assert isinstance(title, str) and title.strip() and "\n" not in title, (where, title)
    assert _history(ds.attrs), where
    for key in VERSION_KEYS:
        assert ds.attrs.get(key), (where, key)


@pytest.mark.parametrize("mode", ["grid", "zip"])
def test_finished_store_opens_without_warning_and_follows_cf(tmp_path, mode):
    axes = ZIP_AXES if mode == "zip" else None
    plan, out = _sweep(tmp_path, mode=mode, axes=axes)
    ds = _open_strictly(store_path(out))
    assert set(ds.data_vars) == set(fakes.FakeEvaluator.variables)
    assert_cf(ds, f"results.zarr ({mode})")
    # the consolidated copy is complete: read alone it gives the same dataset
    xr.testing.assert_identical(_open_strictly(store_path(out), consolidated=True), ds)
    assert _history(ds.attrs) == [(NONHOLO, "sweep")]
    assert ds.attrs["title"] == "nonholo sweep: fake_robot on fake"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = open_results(out)
    assert got.attrs["Conventions"] == "CF-1.10"
    if mode == "zip":
        assert ds.run.attrs["units"] == "1" and ds.run.attrs["long_name"] == "run index"


def test_store_opened_mid_run_opens_and_sees_the_written_chunks(tmp_path):
    plan, evaluator, store, _ = _prepared(tmp_path)
    assert "peak_slip_ratio" in _consolidated_names(tmp_path / "out")  # from its creation
    executors.compute_chunk(evaluator, store, 2)
    ds = _open_strictly(store_path(tmp_path / "out"))
    flat = ds.peak_slip_ratio.values.reshape(-1)
    runs = evaluator.chunk_runs(2)
    want = fakes.expected(plan)["peak_slip_ratio"].reshape(-1)
    np.testing.assert_array_equal(flat[runs], want[runs])
    assert np.isnan(np.delete(flat, runs)).all()
    assert_cf(ds, "results.zarr (mid-run)")
    with pytest.warns(UserWarning, match="1 of 15 chunks computed"):  # nonholo's own note
        open_results(tmp_path / "out")


def test_resume_records_its_history_and_keeps_the_store_consolidated(tmp_path):
    plan, evaluator, store, _ = _prepared(tmp_path)
    for i in (0, 1, 2):
        executors.compute_chunk(evaluator, store, i)
    again, resumed = prepare_store(tmp_path / "out", plan, evaluator)
    assert resumed == 3
    _run(plan, evaluator, again)
    ds = _open_strictly(store_path(tmp_path / "out"))
    history = _history(ds.attrs)
    assert [w for _, w in history] == ["sweep", "sweep (resumed, 3 of 15 chunks on disk)"]
    assert again.attrs["history"] == ds.attrs["history"]
    assert_cf(ds, "results.zarr (resumed)")


def test_resuming_a_store_of_an_earlier_nonholo_brings_it_up_to_date(tmp_path):
    """A store without consolidated metadata, Conventions and history (as nonholo wrote
    them before): resuming it writes them."""
    plan, evaluator, store, _ = _prepared(tmp_path)
    executors.compute_chunk(evaluator, store, 0)
    meta = store_path(tmp_path / "out") / "zarr.json"
    doc = json.loads(meta.read_text())
    for key in ("Conventions", "history"):
        del doc["attributes"][key]
    del doc["consolidated_metadata"]
    meta.write_text(json.dumps(doc))
    _, resumed = prepare_store(tmp_path / "out", plan, evaluator)
    assert resumed == 1
    ds = _open_strictly(store_path(tmp_path / "out"))
    assert ds.attrs["Conventions"] == "CF-1.10"
    assert _history(ds.attrs) == [(NONHOLO, "sweep (resumed, 1 of 15 chunks on disk)")]


def test_a_sweep_restores_missing_consolidated_metadata(tmp_path):
    """As a store written before consolidation (or whose copy was lost): the end of the
    sweep writes it."""
    plan, evaluator, store, _ = _prepared(tmp_path)
    meta = store_path(tmp_path / "out") / "zarr.json"
    doc = json.loads(meta.read_text())
    del doc["consolidated_metadata"]
    meta.write_text(json.dumps(doc))
    with pytest.warns(RuntimeWarning, match="consolidated metadata"):
        xr.open_zarr(store_path(tmp_path / "out"))  # the warning this is all about
    _run(plan, evaluator, store)
    assert set(fakes.FakeEvaluator.variables) <= _consolidated_names(tmp_path / "out")
    _open_strictly(store_path(tmp_path / "out"))


def test_updated_attributes_reach_the_consolidated_store(tmp_path):
    plan, out = _sweep(tmp_path)
    store = SweepStore.open(store_path(out))
    store.update_attrs({"history": append_history(store.attrs["history"], "test"), "note": 1})
    assert store.attrs["note"] == 1
    ds = _open_strictly(store_path(out), consolidated=True)
    assert ds.attrs["note"] == 1 and [w for _, w in _history(ds.attrs)] == ["sweep", "test"]
    assert set(fakes.FakeEvaluator.variables) <= _consolidated_names(out)


def test_unsafe_consolidated_metadata_is_refused(tmp_path):
    """A reader using the consolidated copy never reads the arrays' own zarr.json: the copy
    is checked as they are."""
    plan, out = _sweep(tmp_path)
    meta = store_path(out) / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["consolidated_metadata"]["metadata"]["peak_slip_ratio"]["data_type"] = "object"
    meta.write_text(json.dumps(doc))
    with pytest.raises(StoreError, match="consolidated metadata of 'peak_slip_ratio'.*object"):
        open_results(out)
    doc["consolidated_metadata"]["kind"] = "elsewhere"
    meta.write_text(json.dumps(doc))
    with pytest.raises(StoreError, match="only kind 'inline'"):
        open_results(out)


def test_exported_netcdf_follows_cf_and_extends_the_history(tmp_path):
    plan, out = _sweep(tmp_path, mode="zip", axes=ZIP_AXES)
    stored = _open_strictly(store_path(out))
    nc = export_netcdf(out, tmp_path / "r.nc")
    with xr.open_dataset(nc, engine="h5netcdf") as got:
        assert_cf(got, "export_netcdf")
        assert got.attrs["title"] == stored.attrs["title"]
        assert got.attrs["history"].startswith(stored.attrs["history"] + "\n")
        assert [w for _, w in _history(got.attrs)] == ["sweep", "export"]
        for key in VERSION_KEYS:  # the versions that computed the data
            assert got.attrs[key] == stored.attrs[key]
        assert got.status.attrs["flag_meanings"] == fakes.STATUS["flag_meanings"]


def _motion(robot, n=4):
    """A `Motion` of ``robot``'s type from numpy arrays (no solve, no compile)."""
    from nonholo._model.motion import Motion

    kind = type(robot)
    nq, nw, npt = len(kind.coordinate_names), len(kind.wheels), len(kind.point_names)
    z = lambda *shape: np.zeros((n, *shape))
    return Motion(t=np.linspace(0.0, 1.0, n), sigma=z(), v_A=z(), a_A=z(), s_E=z(),
                  s_E_d=z(), q=z(nq), qd=z(nq), qdd=z(nq), omega=z(nw), points=z(npt, 2),
                  result=dfx.RESULTS.successful, num_steps=np.int32(3), ok=np.bool_(True),
                  robot_type=kind)  # fmt: skip


def _loads(robot, n=4):
    """`Loads` of ``robot``'s type from numpy arrays (no solve)."""
    import lineax as lx

    from nonholo._model.loads import Loads

    kind = type(robot)
    nu, nw = len(kind.actuators), len(kind.contacts)
    z = lambda *shape: np.zeros((n, *shape))
    return Loads(t=np.linspace(0.0, 1.0, n), u=z(nu), u_motor=z(nu), lam=z(2),
                 friction=z(nw, 2), normal_load=np.ones((n, nw)), normal_load_static=np.ones(nw),
                 friction_limit=np.ones((n, nw)), drive=z(), drive_motor=z(), power=z(),
                 energy=z(), regularised=np.array([False, True, False, False]),
                 result=lx.RESULTS.successful, ok=np.bool_(True), robot_type=kind)  # fmt: skip


def test_write_dataset_netcdf_of_a_motion_follows_cf(tmp_path):
    import nonholo as nh

    robot = nh.robot_preset("two_wheel")
    ds = motion_dataset(_motion(robot), robot, "paper", _loads(robot))
    path = tmp_path / "timeseries.nc"
    write_dataset(ds, path)
    with xr.open_dataset(path, engine="h5netcdf") as got:
        assert_cf(got, "timeseries.nc")
        assert _history(got.attrs) == [(NONHOLO, "motion_dataset")]
        assert got.attrs["title"] == "nonholo time series of one run: two_wheel on paper"
        assert set(got.data_vars) == set(ds.data_vars) and {"v_A", "drive_torque"} <= set(got)
        flag = got.sign_regularised
        assert list(flag.attrs["flag_values"]) == [0, 1] and list(flag.values) == [0, 1, 0, 0]


def test_series_netcdf_follows_cf(tmp_path, monkeypatch):
    """``OUT/series.nc`` as `write_series` writes it, its runs made up (a record in place of
    the solver's: the attributes do not depend on the values)."""
    import nonholo as nh
    from nonholo._runners import series

    robot = nh.robot_preset("two_wheel")
    axes = {k: fakes.AXES[k] for k in ("R1", "mu")}
    plan = dataclasses.replace(
        fakes.load_plan(fakes.write_config(tmp_path / "s.toml", axes=axes)),
        robot=robot, duration=1.0, series=("v_A", "drive_torque", "sign_regularised"),
        series_runs=3,
    )  # fmt: skip
    from nonholo._evaluation.sampling import RANK_GRID

    # A run's record (`run_record`) as the kept program returns it: the grid samples and one
    # event slot that is not used.
    record = {"t": np.array([0.0, 0.3, 0.6, 1.0, 1.0]), "valid": np.array([1, 1, 1, 1, 0], bool),
              "sample_kind": np.array([RANK_GRID] * 4 + [3]), "summary.status": np.int8(0),
              "v_A": np.zeros(5), "drive_torque": np.ones(5),
              "sign_regularised": np.array([0, 1, 0, 0, 1], np.int8)}  # fmt: skip
    monkeypatch.setattr(series, "apply", lambda robot, scenario, values: (robot, scenario))
    monkeypatch.setattr(series, "recorded_run", lambda *args: (record, "traced"))
    path = series.write_series(plan, 4, tmp_path)
    with xr.open_dataset(path, engine="h5netcdf") as got:
        assert_cf(got, "series.nc")
        assert got.sizes == {"series_run": 3, "sample": 4}
        assert list(got.sign_regularised.values[0]) == [0, 1, 0, 0]
        assert set(got.coords) == {"run_index", "t", "R1", "mu"}
        assert got.R1.attrs["units"] == "m" and got.status.attrs["units"] == "1"
        assert _history(got.attrs) == [(NONHOLO, "sweep")]
        assert "3 runs" in got.attrs["title"]


def test_envelope_dataset_follows_cf(tmp_path):
    """The envelope's dataset (results made up: the attributes do not depend on them),
    written by `write_dataset`."""
    import nonholo as nh
    from nonholo._runners.envelope_grid import ENVELOPE_DEFAULTS, envelope_dataset

    robot = nh.robot_preset("two_wheel")
    axes = {k: fakes.AXES[k] for k in ("R1", "mu")}
    cfg = fakes.write_config(tmp_path / "e.toml", axes=axes)
    plan = dataclasses.replace(fakes.load_plan(cfg), robot=robot)
    n = plan.num_runs
    ints = ("status", "binding_wheel", "binding_component", "iterations", "binding_cause")
    names = ("v_star", "v_A_peak", "binding_s_E", "binding_time", "tip_margin", *ints)
    results = {k: np.zeros(n, np.int8 if k in ints else float) for k in names}
    ds = envelope_dataset(plan, dict(ENVELOPE_DEFAULTS), results)
    assert_cf(ds, "envelope dataset")
    assert _history(ds.attrs) == [(NONHOLO, "envelope")]
    write_dataset(ds, tmp_path / "envelope.nc")
    with xr.open_dataset(tmp_path / "envelope.nc", engine="h5netcdf") as got:
        assert_cf(got, "envelope.nc")
        assert got.R1.attrs["long_name"] == "path.segments.1.radius"


def test_history_lines_append_oldest_first():
    one = append_history(None, "sweep")
    two = append_history(one, "export")
    assert two.split("\n")[0] == one
    assert [w for _, w in _history({"history": two})] == ["sweep", "export"]
    assert append_history("", "x").count("\n") == 0


def test_the_zarr_group_is_read_from_its_own_metadata(tmp_path):
    """nonholo reads the nodes' own zarr.json: a stale consolidated copy cannot hide an
    array from the store's writer."""
    plan, out = _sweep(tmp_path)
    meta = store_path(out) / "zarr.json"
    doc = json.loads(meta.read_text())
    del doc["consolidated_metadata"]["metadata"]["num_steps"]
    meta.write_text(json.dumps(doc))
    assert "num_steps" not in zarr.open_group(store_path(out), mode="r")  # the stale copy
    np.testing.assert_array_equal(
        SweepStore.open(store_path(out), mode="r").read("num_steps"),
        fakes.expected(plan)["num_steps"],
    )
