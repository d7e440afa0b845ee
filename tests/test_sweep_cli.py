"""`nonholo sweep`, `export` and `plot` with a fake plan and evaluator (`sweep_fakes`):
exit codes and messages, kill and resume (subprocess), Ctrl-C, 2 forced host devices, and
dask (a LocalCluster of 2 workers) against the local run."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr
from typer.testing import CliRunner

import sweep_fakes as fakes
from nonholo import cli
from nonholo._files.store import SweepStore, open_results, prepare_store, store_path
from nonholo._runners import executors, runner
from nonholo._runners.runner import run_sweep

TESTS = Path(__file__).resolve().parent
SRC = TESTS.parent / "src"
FAKES = TESTS / "sweep_fakes.py"
CHUNKS = 15  # the default fake config: 60 runs in chunks of 4


def _env(tmp_path, log, **extra):
    env = dict(os.environ)
    env.pop("EQX_ON_ERROR", None)
    env.update(
        PYTHONPATH=os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")]),
        FAKE_SWEEP_LOG=str(log),
        NONHOLO_CACHE_DIR=str(tmp_path / "cache"),
        **extra,
    )
    return env


def _command(cfg, out, *args):
    return [sys.executable, str(FAKES), "sweep", str(cfg), "--out", str(out), *args]


def _evaluated(log: Path) -> list[int]:
    lines = log.read_text().splitlines() if log.exists() else []
    return [int(line.split()[1]) for line in lines if line.startswith("evaluate ")]


def _done(out) -> np.ndarray:
    try:
        return np.asarray(zarr.open_array(store_path(out) / "_manifest" / "done", mode="r")[:]) == 1
    except Exception:  # not created yet
        return np.zeros(0, bool)


def _wait_for_done(proc, out, at_least, timeout=120.0):
    deadline = time.monotonic() + timeout
    while _done(out).sum() < at_least:
        assert proc.poll() is None, f"the sweep ended early: {proc.communicate()}"
        assert time.monotonic() < deadline, "no chunk finished in time"
        time.sleep(0.05)


def _reference(tmp_path, cfg):
    """The uninterrupted run of ``cfg``, in this process, with the local executor."""
    plan = fakes.load_plan(cfg)
    evaluator = fakes.FakeEvaluator(plan)
    store, _ = prepare_store(tmp_path / "reference", plan, evaluator)
    job = executors.SweepJob(plan.source, plan.config_sha256, store.path, fakes.backend())
    run_sweep(job, store, evaluator, executors.LocalExecutor(), progress=False)
    return _load(tmp_path / "reference")


def _load(out):
    ds = open_results(out, decode=False).load()
    # the attributes two runs of a config differ in: when (and, resumed, how) each was written
    del ds.attrs["created"], ds.attrs["history"]
    return ds


@pytest.fixture
def invoke(monkeypatch):
    """`nonholo ...` in this process with the fake backend (and no process-wide JAX setup)."""
    monkeypatch.setattr(executors, "BACKEND", fakes.backend())
    monkeypatch.setattr(runner, "configure_jax", lambda cache_dir: None)

    def run(*args):
        result = CliRunner().invoke(cli.app, [str(a) for a in args])
        assert "Traceback" not in result.output, result.output
        return result

    return run


def test_sigkill_then_the_same_command_resumes(tmp_path, invoke):
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    out = tmp_path / "out"
    log1, log2 = tmp_path / "first.log", tmp_path / "second.log"
    proc = subprocess.Popen(
        _command(cfg, out, "--no-figures", "--no-progress"),
        env=_env(tmp_path, log1, FAKE_SWEEP_SLEEP="0.6"),  # room under load
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        _wait_for_done(proc, out, at_least=2)
    finally:
        proc.kill()
        proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    finished = set(np.flatnonzero(_done(out)).tolist())
    assert 2 <= len(finished) < CHUNKS, finished

    second = subprocess.run(
        _command(cfg, out, "--no-progress"),
        env=_env(tmp_path, log2),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert second.returncode == 0, second.stderr
    assert f"resuming: {len(finished)} of {CHUNKS} chunks" in second.stderr
    again = _evaluated(log2)
    assert finished.isdisjoint(again), f"finished chunks computed again: {finished & set(again)}"
    assert sorted(finished | set(again)) == list(range(CHUNKS))
    assert len(again) == len(set(again))
    xr.testing.assert_identical(_load(out), _reference(tmp_path, cfg))
    assert (out / "slip_ratio.png").is_file() and (out / "torque.png").is_file()
    # sweep mode: equinox's checks as NaN (so the compilation cache takes the programs)
    assert "eqx=nan env=nan" in log2.read_text()
    assert (tmp_path / "cache").is_dir()

    fakes.write_config(cfg, extra="# changed\n")
    refused = invoke("sweep", cfg, "--out", out, "--no-progress")
    assert refused.exit_code == 2
    assert "another config" in refused.output and "--fresh" in refused.output
    fresh = invoke("sweep", cfg, "--out", out, "--no-progress", "--no-figures", "--fresh")
    assert fresh.exit_code == 0, fresh.output
    assert SweepStore.open(store_path(out)).done().all()


#: Runs a script with Python's KeyboardInterrupt handler on SIGINT, whatever it inherited.
_WITH_SIGINT = ("import os, runpy, signal, sys; signal.signal(signal.SIGINT, "
                "signal.default_int_handler); sys.argv = sys.argv[1:]; "
                "sys.path.insert(0, os.path.dirname(sys.argv[0])); "
                "runpy.run_path(sys.argv[0], run_name='__main__')")  # fmt: skip


def test_ctrl_c_leaves_the_finished_chunks(tmp_path):
    """SIGINT (Ctrl-C) mid-sweep: exit 130 with a word on resuming, the finished chunks
    kept. The child installs Python's SIGINT handler itself: a process started
    with SIGINT ignored (a background job of a non-interactive shell, as some CI runners
    start the suite) passes the ignore on, Python then installs no KeyboardInterrupt, and
    the sweep runs to its end (this made the test fail in fresh-clone runs only)."""
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    out = tmp_path / "out"
    command = _command(cfg, out, "--no-progress")
    proc = subprocess.Popen(
        [command[0], "-c", _WITH_SIGINT, *command[1:]],
        env=_env(tmp_path, tmp_path / "log", FAKE_SWEEP_SLEEP="1.0"),  # room under load
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_done(proc, out, at_least=1)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr and "run the same command to resume" in stderr
    assert "Traceback" not in stderr
    done = _done(out)
    assert 1 <= done.sum() < CHUNKS
    plan = fakes.load_plan(cfg)
    evaluator = fakes.FakeEvaluator(plan)
    with pytest.warns(UserWarning, match="chunks computed"):
        ds = open_results(out, decode=False)
    want = fakes.expected(plan)["num_steps"].reshape(-1)
    got = ds.num_steps.values.reshape(-1)
    for i in np.flatnonzero(done):
        runs = evaluator.chunk_runs(i)
        np.testing.assert_array_equal(got[runs], want[runs], err_msg=f"chunk {i}")
    assert not (out / "slip_ratio.png").exists()


def test_two_forced_host_devices_shard_each_chunk_and_equal_the_local_run(tmp_path):
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    out, log = tmp_path / "out", tmp_path / "log"
    flags = "--xla_force_host_platform_device_count=2"
    proc = subprocess.run(
        _command(cfg, out, "--no-progress", "--no-figures", "--no-cache"),
        env=_env(tmp_path, log, XLA_FLAGS=flags),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    sharded = [ln for ln in log.read_text().splitlines() if ln.startswith("sharded")]
    assert len(sharded) == CHUNKS and all(ln.endswith("devices=2") for ln in sharded)
    assert "devices=2" in next(
        ln for ln in log.read_text().splitlines() if ln.startswith("compile")
    )
    xr.testing.assert_identical(_load(out), _reference(tmp_path, cfg))


def test_dask_local_cluster_equals_the_local_run(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    log = tmp_path / "log"
    monkeypatch.setenv("FAKE_SWEEP_LOG", str(log))
    monkeypatch.setenv("FAKE_SWEEP_SLEEP", "0.05")
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    plan = fakes.load_plan(cfg)
    evaluator = fakes.FakeEvaluator(plan)
    store, _ = prepare_store(tmp_path / "out", plan, evaluator)
    job = executors.SweepJob(cfg.resolve(), plan.config_sha256, store.path, fakes.backend())
    report = run_sweep(job, store, evaluator, executors.DaskExecutor(workers=2), progress=False)
    assert report.complete and report.chunks_computed == CHUNKS
    assert report.failed == 3 and report.slipping == int(fakes.expected(plan)["slips"].sum())
    compiled = {ln.split()[1] for ln in log.read_text().splitlines() if ln.startswith("compile")}
    assert compiled and f"pid={os.getpid()}" not in compiled  # computed in the workers
    assert all("eqx=nan" in ln for ln in log.read_text().splitlines() if ln.startswith("compile"))
    assert sorted(_evaluated(log)) == list(range(CHUNKS))
    xr.testing.assert_identical(_load(tmp_path / "out"), _reference(tmp_path, cfg))


def test_dask_running_scheduler_and_a_repeated_task(tmp_path, monkeypatch):
    """`--scheduler ADDRESS`: the chunks run on a cluster started elsewhere (here a
    LocalCluster of this test); submitting a finished chunk's task again rewrites the same
    values, so the dataset still equals the local run's."""
    distributed = pytest.importorskip("distributed")
    import logging

    log = tmp_path / "log"
    monkeypatch.setenv("FAKE_SWEEP_LOG", str(log))
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    plan = fakes.load_plan(cfg)
    evaluator = fakes.FakeEvaluator(plan)
    store, _ = prepare_store(tmp_path / "out", plan, evaluator)
    job = executors.SweepJob(cfg.resolve(), plan.config_sha256, store.path, fakes.backend())
    env = {"EQX_ON_ERROR": "nan", "FAKE_SWEEP_LOG": str(log)}
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=logging.ERROR,
                                  env=env) as cluster:  # fmt: skip
        dask = executors.DaskExecutor(scheduler=cluster.scheduler_address)
        report = run_sweep(job, store, evaluator, dask, progress=False)
        assert report.complete and report.chunks_computed == CHUNKS
        with distributed.Client(cluster) as client:
            again = client.submit(executors.dask_task, job, 3, "nonholo-repeat", pure=False)
            assert again.result().index == 3
    assert sorted(_evaluated(log)) == sorted([*range(CHUNKS), 3])
    xr.testing.assert_identical(_load(tmp_path / "out"), _reference(tmp_path, cfg))


def test_chunks_at_once_give_the_same_dataset(tmp_path, invoke):
    """``--threads``: one chunk at a time or three at once, the store equals the default
    run's (two at once); ``--threads 0`` is refused."""
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    reference = _reference(tmp_path, cfg)
    for threads in (1, 3):
        out = tmp_path / f"threads{threads}"
        result = invoke("sweep", cfg, "--out", out, "--threads", threads, "--no-progress",
                        "--no-figures")  # fmt: skip
        assert result.exit_code == 0, result.output
        xr.testing.assert_identical(_load(out), reference)
    bad = invoke("sweep", cfg, "--out", tmp_path / "bad", "--threads", 0)
    assert bad.exit_code == 2 and "--threads must be >= 1, got 0" in bad.output
    assert not (tmp_path / "bad").exists()


def test_out_naming_an_existing_file_exits_2(tmp_path, invoke):
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    (tmp_path / "taken").write_text("not a folder")
    result = invoke("sweep", cfg, "--out", tmp_path / "taken")
    assert result.exit_code == 2
    assert "--out" in result.output and "existing file" in result.output


def test_bad_config_exits_2_naming_the_key(tmp_path, invoke):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[sweep]\nmode = "grid"\nchunks = 4\n')
    result = invoke("sweep", cfg, "--out", tmp_path / "out")
    assert result.exit_code == 2
    assert "sweep.chunks" in result.output
    assert not (tmp_path / "out").exists()
    missing = invoke("sweep", tmp_path / "nope.toml", "--out", tmp_path / "out")
    assert missing.exit_code == 2 and "no such file" in missing.output


def test_printed_paths_and_messages_keep_their_brackets_and_lines(tmp_path, invoke):
    """Output goes through rich, which takes [words] for markup and wraps at 80 columns
    where stdout is no terminal: the store's path comes out as one line, as it is, and an
    error keeps the TOML table it names."""
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    out = tmp_path / ("run[1]_" + "x" * 90)  # a bracket and longer than a line
    result = invoke("sweep", cfg, "--out", out, "--no-progress", "--no-figures")
    assert result.exit_code == 0, result.output
    assert str(store_path(out)) in result.stdout.splitlines(), result.stdout
    bad = tmp_path / "no_envelope.toml"
    bad.write_text(SMALL_CONFIG)
    failed = CliRunner().invoke(cli.app, ["envelope", str(bad), "--out", str(tmp_path / "e")])
    assert failed.exit_code == 2, failed.output
    assert "[envelope]" in failed.output, failed.output


def test_dry_run_prints_the_plan_and_computes_nothing(tmp_path, invoke, monkeypatch):
    monkeypatch.setenv("FAKE_SWEEP_LOG", str(tmp_path / "log"))
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    result = invoke("sweep", cfg, "--out", tmp_path / "out", "--dry-run")
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    for words in ("runs 60", "geometries 5 distinct", "chunks 15 of 4 runs", "per chunk", "new"):
        assert words in text, words
    assert not (tmp_path / "out").exists() and not (tmp_path / "log").exists()


def test_export_and_plot_from_the_store(tmp_path, invoke):
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    out = tmp_path / "out"
    assert invoke("sweep", cfg, "--out", out, "--no-progress", "--no-figures").exit_code == 0
    exported = invoke("export", out, "--to", tmp_path / "r.nc")
    assert exported.exit_code == 0, exported.output
    with xr.open_dataset(tmp_path / "r.nc", engine="h5netcdf") as nc:
        assert nc.sizes == {"R1": 5, "speed_scale": 4, "mu": 3}
    plotted = invoke("plot", out, "--x", "mu", "--y", "R1")
    assert plotted.exit_code == 0, plotted.output
    assert (out / "slip_ratio.png").stat().st_size > 10_000
    assert (out / "torque.png").stat().st_size > 10_000
    unknown = invoke("plot", out, "--x", "nope")
    assert unknown.exit_code == 2 and "not a sweep axis" in unknown.output
    nothing = invoke("export", tmp_path / "empty", "--to", tmp_path / "e.nc")
    assert nothing.exit_code == 2 and "no results store" in nothing.output


REAL_CONFIG = """
[robot]
kind = "three_wheel"
preset = "robocar_c80"
[scenario]
preset = "paper"
[sampling]
dt = 0.2
[solver]
rtol = 1e-6
atol = 1e-6
[sweep]
mode = "grid"
chunk = 8
[[axes]]
param = "path.segments.1.radius"
label = "R1"
values = [1.5, 3.0, 5.0]
[[axes]]
param = "profile.speed_scale"
label = "speed_scale"
values = [0.8, 1.6]
[[axes]]
param = "robot.mu"
label = "mu"
values = [0.2, 0.5]
[outputs]
series = ["v_A", "drive_motor_torque"]
series_runs = 3
"""


def _series(out):
    return xr.open_dataset(out / "series.nc", engine="h5netcdf").load()


def _real_sweep(tmp_path, name, *args, config=REAL_CONFIG, **env):
    cfg = tmp_path / "real.toml"  # one path (the datasets' config_source): runs in turn
    cfg.write_text(config)
    out = tmp_path / name
    proc = subprocess.run(
        [sys.executable, "-m", "nonholo.cli", "sweep", str(cfg), "--out", str(out), *args],
        env=_env(tmp_path, tmp_path / "unused.log", **env),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "series.nc").is_file() and "series.nc" in proc.stdout.replace("\n", "")
    return _load(out)


@pytest.mark.heavy
def test_real_kernel_dask_equals_local(tmp_path):
    """The real kernel in two dask workers (each traces or reads the program, compiles and
    writes its chunks) against the local run. Heavy, not slow: CI's 30 minutes leave no room
    for its ~70 s; `test_dask_local_cluster_equals_the_local_run` (fake kernel, default
    suite) checks the executor itself."""
    pytest.importorskip("distributed")
    local = _real_sweep(tmp_path, "local", "--no-progress")
    assert (local.status.values == 0).all()
    dask = _real_sweep(tmp_path, "dask", "--no-progress", "--executor", "dask")
    xr.testing.assert_identical(dask, local)


@pytest.mark.heavy
def test_real_kernel_two_forced_host_devices_equal_local(tmp_path):
    """(Heavy: two real-kernel sweeps, 1.5-3 min, beyond CI's 30 minutes; the fake-kernel
    two-device test runs in the default suite.)
    Chunks sharded over two host devices: the same statuses, flags and labels, and the
    same numbers to the solve's tolerance (each device compiles the chunk for half the
    batch, and XLA vectorises another batch width differently in the last bits, which the
    run's discrete choices follow: below). This hung
    before the runs lost their LAPACK calls (`nonholo._model.linalg`).
    The sharded run's chunks hold one geometry each (``chunk = 6``: 3 evaluations of 2
    friction values), which two devices cannot split evenly: the run axis is padded.
    Both runs also write the `[outputs] series` of three evenly spread runs (their values
    against solo runs: test_sweep_compute.py)."""
    local = _real_sweep(tmp_path, "local", "--no-progress", "--no-figures", "--no-cache")
    flags = "--xla_force_host_platform_device_count=2"
    odd = REAL_CONFIG.replace("chunk = 8", "chunk = 6")
    two = _real_sweep(tmp_path, "two", "--no-progress", "--no-figures", "--no-cache",
                      config=odd, XLA_FLAGS=flags)  # fmt: skip
    config = ("config", "config_sha256", "chunk", "num_chunks", "chunks_total", "chunks_done",
              "history")  # fmt: skip
    drop = lambda attrs: {k: v for k, v in attrs.items() if k not in config}

    def strip(ds):
        ds = ds.copy()
        ds.attrs = drop(ds.attrs)
        return ds

    assert "chunk = 6" in two.attrs["config"] and two.attrs["chunks_total"] == 3
    assert drop(two.attrs) == drop(local.attrs) and set(two.data_vars) == set(local.data_vars)
    diffs = {}
    for name, var in local.data_vars.items():
        if np.issubdtype(var.dtype, np.floating):
            a, b = two[name].values, var.values
            np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
            rel = np.abs(a - b) / np.maximum(np.abs(b), 1e-300)
            diffs[name] = float(np.max(np.where(np.isnan(b), 0.0, rel)))
        else:
            np.testing.assert_array_equal(two[name].values, var.values, err_msg=name)
    print(", ".join(f"{k} {v:.1e}" for k, v in diffs.items()))
    # Not to rounding: the two batch widths round differently in the last bits, and the
    # discrete choices of a run follow them (the summary rule's layer cuts: the regularised
    # fraction moves by 3.6e-8; where Brent's search stops). So the integrals and peaks agree
    # to what this config's solve (rtol 1e-6) knows them, not better: measured 3.6e-9 (the
    # RMS steering motor torque), 1.6e-10 (peak steering moment), 9.8e-8 (binding_s_E: the
    # instant of a nearly flat peak). A run computed in another's slot or a padded run kept
    # would be off by O(1).
    tol = dict.fromkeys(diffs, 1e-6)
    bad = {k: f"{v:.2e} > {tol[k]:g}" for k, v in diffs.items() if not v <= tol[k]}
    assert not bad, f"relative differences {bad}"
    xr.testing.assert_identical(strip(two.coords.to_dataset()), strip(local.coords.to_dataset()))
    series = _series(tmp_path / "local")
    assert series.sizes["series_run"] == 3 and list(series.run_index.values) == [0, 6, 11]
    assert set(series.data_vars) == {"v_A", "drive_motor_torque", "status"}
    assert series.drive_motor_torque.attrs["units"] == "N m"
    np.testing.assert_array_equal(series.R1.values, [1.5, 3.0, 5.0])
    peak = local.peak_drive_motor_torque.values.reshape(-1)[series.run_index.values]
    assert np.all(np.max(np.abs(series.drive_motor_torque.values), axis=1) <= peak * (1 + 1e-12))
    # The series: the same runs, their geometries solved in batches of other widths, equal
    # to the solve's tolerance (rtol 1e-6) as above: v_A to rounding (2e-16, it does not
    # depend on the solve), the drive motor moment (from second derivatives of the dense
    # solution) within 4.9e-7 of each run's largest (measured; 2.4e-6 N m).
    other = _series(tmp_path / "two")
    xr.testing.assert_identical(strip(other.coords.to_dataset()), strip(series.coords.to_dataset()))
    assert strip(other).attrs == strip(series).attrs and set(other) == set(series)
    for name in ("v_A", "drive_motor_torque"):
        a, b = other[name].values, series[name].values
        err = float(np.max(np.abs(a - b) / np.max(np.abs(b), axis=1, keepdims=True)))
        print(name, err)
        assert other[name].attrs == series[name].attrs
        assert err <= 1e-5, f"{name}: {err:.2e} of the run's largest value"
    np.testing.assert_array_equal(other.status.values, series.status.values)


SMALL_CONFIG = """[robot]
kind = "three_wheel"
preset = "robocar_c80"
[scenario]
preset = "paper"
[sampling]
dt = 0.1
[solver]
rtol = 1e-8
atol = 1e-8
[sweep]
mode = "grid"
[[axes]]
param = "path.segments.1.radius"
start = 1.5
stop = 5.0
num = 6
[[axes]]
param = "robot.mu"
values = [0.2, 0.5]
"""


@pytest.mark.parametrize(
    "mistake, old, new, key",
    [
        ("unknown key", "[sweep]", "[sweep]\nchunks = 5", "sweep.chunks"),
        ("wrong type", "num = 6", 'num = "six"', "axes.0.num"),
        ("nan", "start = 1.5", "start = nan", "axes.0.start"),
        ("inf", "stop = 5.0", "stop = inf", "axes.0.stop"),
        ("empty axis", "values = [0.2, 0.5]", "values = []", "axes.1.values"),
        ("negative radius", "start = 1.5", "start = -1.5", "path.segments.1.radius"),
        ("unknown parameter", "robot.mu", "robot.muu", "axes.1.param"),
        ("zip lengths", 'mode = "grid"', 'mode = "zip"', "zip axes need equal lengths"),
        ("dt", "dt = 0.1", "dt = 0.0", "sampling.dt"),
        (
            "unknown robot",
            'kind = "three_wheel"',
            'kind = "four_wheel"',  # was unfilled
            "robot.kind: unknown robot 'four_wheel'; accepted: three_wheel, two_wheel",
        ),
    ],
)
def test_bad_real_config_exits_2_naming_the_key(tmp_path, monkeypatch, mistake, old, new, key):
    monkeypatch.setattr(runner, "configure_jax", lambda cache_dir: None)
    assert old in SMALL_CONFIG
    cfg = tmp_path / "bad.toml"
    cfg.write_text(SMALL_CONFIG.replace(old, new, 1))
    result = CliRunner().invoke(cli.app, ["sweep", str(cfg), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, (mistake, result.output)
    assert key in " ".join(result.output.split()), (mistake, result.output)
    assert "Traceback" not in result.output
    assert not (tmp_path / "o").exists()


def test_real_config_dry_run(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "configure_jax", lambda cache_dir: None)
    cfg = tmp_path / "ok.toml"
    cfg.write_text(SMALL_CONFIG)
    result = CliRunner().invoke(
        cli.app, ["sweep", str(cfg), "--out", str(tmp_path / "o"), "--dry-run"]
    )
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "runs 12" in text and "geometries 6 distinct" in text, text
    assert not (tmp_path / "o").exists()


def test_post_variables_are_written_once_after_the_chunks(tmp_path, invoke, monkeypatch):
    """A store with post variables (``[outputs] fastest``'s): created at their fill values,
    `write_post` fills them in full and marks them done, `open_results` lists them after the
    chunk variables, decoded; a rerun of the complete store does not compute them again."""
    cfg = fakes.write_config(tmp_path / "sweep.toml")
    plan = fakes.load_plan(cfg)
    evaluator = fakes.FakeEvaluator(plan)
    evaluator.post_variables = {
        "fastest_travel_time": fakes.VariableInfo(np.float64, "s", "travel time"),
        "fastest_status": fakes.VariableInfo(np.int8, "1", "status",
                                             {"flag_values": [0, 1],
                                              "flag_meanings": "found not_reached"}),
    }  # fmt: skip
    store, _ = prepare_store(tmp_path / "out", plan, evaluator)
    assert store.post_variables == ("fastest_travel_time", "fastest_status")
    assert not store.post_done()
    job = executors.SweepJob(plan.source, plan.config_sha256, store.path, fakes.backend())
    run_sweep(job, store, evaluator, executors.LocalExecutor(), progress=False)
    assert not store.post_done()  # the chunks do not write them
    with pytest.raises(ValueError, match="expected"):
        store.write_post({"fastest_travel_time": np.zeros(plan.shape)})
    T = np.arange(np.prod(plan.shape), dtype=float).reshape(plan.shape)
    st = (T % 2).astype(np.int8)
    store.write_post({"fastest_travel_time": T, "fastest_status": st})
    reopened = SweepStore.open(store.path, mode="r")
    assert reopened.post_done()
    ds = open_results(tmp_path / "out")
    assert list(ds.data_vars)[-2:] == ["fastest_travel_time", "fastest_status"]
    np.testing.assert_array_equal(ds.fastest_travel_time.values, T)
    assert set(np.unique(ds.fastest_status.values)) == {"found", "not_reached"}
    from nonholo import plotting

    written = plotting.sweep_figures(ds, tmp_path)  # T* against the first non-profile axis
    assert tmp_path / "fastest_travel_time.png" in written
