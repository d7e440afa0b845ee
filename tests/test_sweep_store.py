"""The sweep store (OUT/results.zarr) on its own, with a fake plan and evaluator
(`sweep_fakes`): round trips, partial stores, resume checks, safe opening, netCDF export."""

import json
import pickle
import shutil
import time

import numpy as np
import pytest
import xarray as xr

import sweep_fakes as fakes
from nonholo._files.store import (
    ChunkWriter,
    StoreError,
    SweepStore,
    check_store_safe,
    chunk_layout,
    export_netcdf,
    open_results,
    prepare_store,
    store_path,
)
from nonholo._runners import executors
from nonholo._runners.runner import run_sweep


def _sweep(tmp_path, name="out", **config):
    """A finished fake sweep: (plan, out folder)."""
    plan = fakes.load_plan(fakes.write_config(tmp_path / f"{name}.toml", **config))
    evaluator = fakes.FakeEvaluator(plan)
    out = tmp_path / name
    store, resumed = prepare_store(out, plan, evaluator)
    assert resumed == 0
    job = executors.SweepJob(plan.source, plan.config_sha256, store.path, fakes.backend())
    report = run_sweep(job, store, evaluator, executors.LocalExecutor(), progress=False)
    assert report.complete and not report.interrupted
    return plan, out


def test_grid_round_trip_equals_in_memory(tmp_path):
    plan, out = _sweep(tmp_path)
    ds = open_results(out, decode=False)
    want = fakes.expected(plan)
    assert ds.sizes == {"R1": 5, "speed_scale": 4, "mu": 3}
    for name, values in want.items():
        assert ds[name].dims == ("R1", "speed_scale", "mu"), name
        assert ds[name].dtype == values.dtype, name
        np.testing.assert_array_equal(ds[name].values, values, err_msg=name)
    for ax in plan.axes:
        np.testing.assert_array_equal(ds[ax.label].values, ax.values)
        assert ds[ax.label].attrs["units"] == ax.units
        assert ds[ax.label].attrs["param"] == ax.param
    assert ds.peak_drive_motor_torque.attrs["units"] == "N m"
    assert ds.attrs["config"] == plan.config_text
    assert ds.attrs["config_sha256"] == plan.config_sha256
    for key in ("nonholo_version", "jax_version", "diffrax_version", "created"):
        assert ds.attrs[key], key
    assert (ds.attrs["chunks_done"], ds.attrs["chunks_total"]) == (15, 15)
    assert np.isnan(ds.peak_slip_ratio.values).sum() == 3  # the fake's infeasible runs


def test_flags_decode_to_labels(tmp_path):
    plan, out = _sweep(tmp_path)
    ds = open_results(out)
    want = fakes.expected(plan)
    np.testing.assert_array_equal(
        ds.binding_wheel.values, np.array(["2", "3", "4"])[want["binding_wheel"]]
    )
    np.testing.assert_array_equal(ds.status.values == "infeasible", want["status"] == 1)
    assert set(np.unique(ds.status.values)) == {"ok", "infeasible"}
    assert ds.binding_wheel.attrs["categories"] == "2 3 4"
    assert "flag_values" not in ds.binding_wheel.attrs
    assert ds.sel(R1=3.0, speed_scale=1.0, mu=0.5).binding_wheel.item() == "2"


def test_zip_mode_has_a_run_dimension_with_parameter_coordinates(tmp_path):
    axes = {
        "R1": ("path.segments.1.radius", "m", "geometry", [1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]),
        "mu": ("robot.mu", "1", "limit", [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]),
    }
    plan, out = _sweep(tmp_path, mode="zip", axes=axes, chunk=3)
    ds = open_results(out, decode=False)
    assert ds.peak_slip_ratio.dims == ("run",)
    assert set(ds.coords) == {"run", "R1", "mu"}
    np.testing.assert_array_equal(ds.R1.values, axes["R1"][3])
    assert ds.R1.attrs["units"] == "m"
    for name, values in fakes.expected(plan).items():
        np.testing.assert_array_equal(ds[name].values, values, err_msg=name)


def test_partial_store_reads_fill_values_and_warns(tmp_path):
    plan = fakes.load_plan(fakes.write_config(tmp_path / "c.toml"))
    evaluator = fakes.FakeEvaluator(plan)
    store, _ = prepare_store(tmp_path / "out", plan, evaluator)
    executors.compute_chunk(evaluator, store, 2)
    with pytest.warns(UserWarning, match="1 of 15 chunks computed"):
        ds = open_results(tmp_path / "out")
    done = np.zeros(plan.num_runs, bool)
    done[evaluator.chunk_runs(2)] = True
    status = ds.status.values.reshape(-1)
    assert np.all(status[~done] == "not_computed")
    assert np.all(status[done] == "ok")
    assert np.all(np.isnan(ds.peak_slip_ratio.values.reshape(-1)[~done]))
    assert np.all(ds.num_steps.values.reshape(-1)[~done] == -1)
    with pytest.raises(StoreError, match="only 1 of 15 chunks"):
        export_netcdf(tmp_path / "out", tmp_path / "x.nc")


def test_resume_refuses_another_config_unless_fresh(tmp_path):
    plan, out = _sweep(tmp_path)
    changed = fakes.load_plan(fakes.write_config(tmp_path / "out.toml", chunk=5))
    with pytest.raises(StoreError, match="another config.*--fresh"):
        prepare_store(out, changed, fakes.FakeEvaluator(changed))
    store, resumed = prepare_store(out, changed, fakes.FakeEvaluator(changed), fresh=True)
    assert resumed == 0 and store.num_chunks == 12 and not store.done().any()
    same, _ = prepare_store(out, changed, fakes.FakeEvaluator(changed))
    assert same.num_chunks == 12


def test_resume_refuses_other_versions(tmp_path):
    plan, out = _sweep(tmp_path)
    meta = store_path(out) / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["attributes"]["jax_version"] = "0.0.1"
    meta.write_text(json.dumps(doc))
    with pytest.raises(StoreError, match="jax 0.0.1.*mix versions"):
        prepare_store(out, plan, fakes.FakeEvaluator(plan))


def test_out_naming_a_file_or_a_foreign_store_is_refused(tmp_path):
    plan = fakes.load_plan(fakes.write_config(tmp_path / "c.toml"))
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="existing file"):
        prepare_store(tmp_path / "file", plan, fakes.FakeEvaluator(plan))
    foreign = tmp_path / "foreign" / "results.zarr"
    foreign.mkdir(parents=True)
    (foreign / "zarr.json").write_text('{"zarr_format": 3, "node_type": "group"}')
    with pytest.raises(StoreError, match="not a nonholo sweep store"):
        prepare_store(tmp_path / "foreign", plan, fakes.FakeEvaluator(plan))


def test_store_interrupted_while_being_created_is_made_again(tmp_path):
    plan = fakes.load_plan(fakes.write_config(tmp_path / "c.toml"))
    evaluator = fakes.FakeEvaluator(plan)
    store, _ = prepare_store(tmp_path / "out", plan, evaluator)
    shutil.rmtree(store.path / "_manifest")  # as if killed before the manifest was made
    again, resumed = prepare_store(tmp_path / "out", plan, evaluator)
    assert resumed == 0 and again.num_chunks == 15


def test_chunks_must_cover_every_run_once(tmp_path):
    plan = fakes.load_plan(fakes.write_config(tmp_path / "c.toml"))
    evaluator = fakes.FakeEvaluator(plan)
    evaluator.chunk_runs = lambda i: np.arange(4)  # every chunk the same runs
    with pytest.raises(ValueError, match="cover each run once"):
        chunk_layout(evaluator, plan.num_runs)


def test_writer_batches_marks_after_data_and_reraises(tmp_path):
    plan = fakes.load_plan(fakes.write_config(tmp_path / "c.toml"))
    evaluator = fakes.FakeEvaluator(plan)
    store, _ = prepare_store(tmp_path / "out", plan, evaluator)
    written = []
    writer = ChunkWriter(store, runs_per_chunk=4, on_written=lambda i, n: written.append(i))
    for i in range(evaluator.num_chunks):
        writer.put(i, evaluator.chunk_runs(i), evaluator.evaluate(i))
    writer.close()
    assert sorted(written) == list(range(15)) and store.done().all()
    ds = open_results(tmp_path / "out", decode=False)
    np.testing.assert_array_equal(
        ds.peak_slip_ratio.values, fakes.expected(plan)["peak_slip_ratio"]
    )

    store2, _ = prepare_store(tmp_path / "out2", plan, evaluator)
    bad = ChunkWriter(store2, runs_per_chunk=4)
    bad.put(0, evaluator.chunk_runs(0), {"status": np.zeros(4, np.int8)})
    with pytest.raises(ValueError, match="missing"):
        bad.close()
    assert not store2.done().any()


def test_writer_gathers_the_chunks_of_one_interval(tmp_path, monkeypatch):
    plan = fakes.load_plan(fakes.write_config(tmp_path / "c.toml"))
    evaluator = fakes.FakeEvaluator(plan)
    store, _ = prepare_store(tmp_path / "out", plan, evaluator)
    writes = []
    write = store.write_chunk
    monkeypatch.setattr(store, "write_chunk", lambda runs, r: (writes.append(len(runs)),
                                                               write(runs, r)))  # fmt: skip
    writer = ChunkWriter(store, runs_per_chunk=4, interval=60.0)
    for i in range(evaluator.num_chunks):
        writer.put(i, evaluator.chunk_runs(i), evaluator.evaluate(i))
    time.sleep(0.3)
    assert not store.done().any()  # they wait for the interval (or for close)
    writer.close()
    assert store.done().all() and len(writes) == 1
    assert writes[0] == sum(len(evaluator.chunk_runs(i)) for i in range(evaluator.num_chunks))

    store2, _ = prepare_store(tmp_path / "out2", plan, evaluator)
    writer = ChunkWriter(store2, runs_per_chunk=4, interval=0.05)
    writer.put(0, evaluator.chunk_runs(0), evaluator.evaluate(0))
    deadline = time.monotonic() + 30
    while not store2.done()[0]:  # written once the interval is over, without close
        assert time.monotonic() < deadline, "the chunk was not written"
        time.sleep(0.01)
    writer.close()


def test_repeating_a_chunk_is_safe(tmp_path):
    plan, out = _sweep(tmp_path)
    before = open_results(out, decode=False).load()
    evaluator = fakes.FakeEvaluator(plan)
    executors.compute_chunk(evaluator, SweepStore.open(store_path(out)), 3)
    xr.testing.assert_identical(open_results(out, decode=False).load(), before)


def test_opening_a_store_executes_no_code(tmp_path, monkeypatch):
    plan, out = _sweep(tmp_path)

    def refuse(*args, **kwargs):
        raise AssertionError("unpickling while opening a store")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, refuse)
    ds = open_results(out).load()
    assert all(ds[v].dtype.kind in "biufU" for v in ds.variables)
    for meta in store_path(out).rglob("zarr.json"):
        doc = json.loads(meta.read_text())
        if doc["node_type"] == "array":
            assert doc["data_type"] in {"bool", "int8", "int32", "int64", "uint8", "float64"}


@pytest.mark.parametrize(
    "tamper, message",
    [
        (lambda d: d.update(data_type="object"), "data type 'object' refused"),
        (lambda d: d["codecs"].append({"name": "numcodecs.pickle"}), "codec 'numcodecs.pickle'"),
        (lambda d: d.update(zarr_format=2), "zarr_format 2"),
    ],
)
def test_unsafe_metadata_is_refused(tmp_path, tamper, message):
    plan, out = _sweep(tmp_path)
    meta = store_path(out) / "peak_slip_ratio" / "zarr.json"
    doc = json.loads(meta.read_text())
    tamper(doc)
    meta.write_text(json.dumps(doc))
    with pytest.raises(StoreError, match=message):
        open_results(out)


def test_format_2_metadata_is_refused(tmp_path):
    plan, out = _sweep(tmp_path)
    (store_path(out) / "peak_slip_ratio" / ".zarray").write_text("{}")
    with pytest.raises(StoreError, match="format 2"):
        check_store_safe(store_path(out))


def test_export_netcdf_round_trip(tmp_path):
    plan, out = _sweep(tmp_path)
    nc = export_netcdf(out, tmp_path / "r.nc")
    with xr.open_dataset(nc, engine="h5netcdf") as got:
        want = open_results(out, decode=False).load()
        for name in want.data_vars:
            np.testing.assert_array_equal(got[name].values, want[name].values, err_msg=name)
        assert got.binding_wheel.attrs["flag_meanings"] == "2 3 4"
        assert got.attrs["config_sha256"] == plan.config_sha256
        assert got.R1.attrs["units"] == "m"


@pytest.mark.parametrize(
    "mode, labels",
    [("grid", ("R1", "speed_scale", "mu")), ("grid", ("R1",)), ("zip", ("R1", "mu")),
     ("lhs", ("R1", "speed_scale", "mu"))],
)  # fmt: skip
def test_figures_draw_for_every_layout(tmp_path, mode, labels):
    from nonholo import plotting

    rng = np.random.default_rng(0)
    axes = {k: fakes.AXES[k] for k in labels}
    if mode != "grid":
        axes = {
            k: (p, u, kind, np.sort(rng.uniform(min(v), max(v), 12)).tolist())
            for k, (p, u, kind, v) in axes.items()
        }
    plan, out = _sweep(tmp_path, mode=mode, axes=axes)
    ds = open_results(out)
    written = plotting.sweep_figures(ds, out)
    assert [p.name for p in written] == ["slip_ratio.png", "torque.png"]
    assert all(p.stat().st_size > 10_000 for p in written)
    title = plotting.slip_figure(ds).axes[0].get_title()
    if len(labels) == 3 and mode == "grid":
        # the friction axis, where the slip boundary lies, goes on the y axis by default
        assert "over R1 and mu" in title and "middle value of speed_scale" in title


def test_cache_dir_precedence(monkeypatch, tmp_path):
    from nonholo._runners.runner import cache_dir

    for var in ("NONHOLO_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cache_dir() == tmp_path / ".cache" / "nonholo" / "jax"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "nonholo" / "jax"
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))
    assert cache_dir() == tmp_path / "jax"
    monkeypatch.setenv("NONHOLO_CACHE_DIR", str(tmp_path / "nh"))
    assert cache_dir() == tmp_path / "nh"
    assert cache_dir(tmp_path / "opt") == tmp_path / "opt"
    assert cache_dir(tmp_path / "opt", enabled=False) is None
