"""The factored evaluation of sweeps: each run equals the same run computed alone (with its
friction coefficient applied to the robot, not rescaled), results do not change when the
sampling step halves, and an infeasible member of a chunk is flagged without disturbing its
chunk-mates."""

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import assert_close
from nonholo._evaluation.runs import INFEASIBLE, OK, run
from nonholo._files.sweep_file import sweep_from_dict
from nonholo._model.params import apply
from nonholo._runners.compute import (
    ARENA_HEAP_MAX,
    CPU_EVALUATION_GROUP,
    Budget,
    Evaluator,
    Footprint,
    Widths,
    layout,
)
from nonholo._runners.executors import evaluate_chunks

run_jit = eqx.filter_jit(run)


def _grid(dt):
    return {
        "robot": {"kind": "three_wheel", "preset": "robocar_c80"},
        "scenario": {"preset": "paper"},
        "sampling": {"dt": dt},
        "solver": {"rtol": 1e-9, "atol": 1e-9},
        "sweep": {"mode": "grid", "chunk": 12},
        "axes": [
            {"param": "path.segments.1.radius", "label": "R1", "values": [1.8, 3.5]},
            {"param": "profile.speed_scale", "label": "c", "values": [0.8, 1.7]},
            {"param": "robot.m1", "label": "m1", "values": [700.0, 1200.0]},
            {"param": "robot.mu", "label": "mu", "values": [0.15, 0.3, 0.6]},
        ],
    }


def _paper_inline(S3=8.0, extra=None):
    """The paper's scenario as an inline [scenario] table, its last line ``S3`` long (m),
    and with ``extra`` one more line after it."""
    segments = [
        {"kind": "line", "length": 1.75},
        {"kind": "arc", "radius": 2.0, "angle_deg": 90.0, "turn": "left"},
        {"kind": "line", "length": 6.439},
        {"kind": "arc", "radius": 3.0, "angle_deg": 90.0, "turn": "right"},
        {"kind": "line", "length": S3},
    ] + ([{"kind": "line", "length": extra}] if extra is not None else [])
    return {
        "path": {"segments": segments},
        "profile": {"kind": "knots", "t": [0.0, 5.0, 18.5, 21.5, 30.0, 37.5, 40.0],
                    "v": [0.0, 0.5, 0.5, 1.0, 1.0, 0.0, 0.0]},
    }  # fmt: skip


def _all(ev):
    out = {}
    for i in range(ev.num_chunks):
        idx = ev.chunk_runs(i)
        for k, v in ev.evaluate(i).items():
            out.setdefault(k, np.zeros((ev.plan.num_runs,) + v.shape[1:], v.dtype))[idx] = v
    return out


@pytest.fixture(scope="module")
def grid_results():
    ev = Evaluator(sweep_from_dict(_grid(0.2)))
    assert ev.num_geometries == 2 and ev.num_chunks >= 2  # two radii; chunks of 4 x 3 runs
    return ev, _all(ev)


SUMMARY = {  # result variable -> (Summary field, index or None)
    "peak_slip_ratio_2": ("peak_slip_ratio", 0),
    "peak_slip_ratio_3": ("peak_slip_ratio", 1),
    "peak_slip_ratio_4": ("peak_slip_ratio", 2),
    "peak_drive_torque": ("peak_drive_torque", None),
    "peak_steer_torque": ("peak_torque", 1),
    "rms_drive_motor_torque": ("rms_drive_motor_torque", None),
    "energy": ("energy", None),
    "peak_power": ("peak_power", None),
    "travel_time": ("travel_time", None),
}


def test_chunks_computed_at_once_equal_chunks_one_after_the_other(grid_results):
    """Two or three chunks in flight (the local executor's threads) give every chunk's
    results bit for bit, in the order asked for."""
    ev, _ = grid_results
    order = list(range(ev.num_chunks))[::-1] * 2
    alone = {i: ev.evaluate(i) for i in set(order)}
    for threads in (2, 3):
        got = list(evaluate_chunks(ev, order, threads=threads))
        assert [i for i, _, _ in got] == order
        for i, results, seconds in got:
            assert seconds > 0.0
            for k, v in alone[i].items():
                np.testing.assert_array_equal(results[k], v, err_msg=f"{k} of chunk {i}")
    with pytest.raises(ValueError, match="threads must be >= 1"):
        next(evaluate_chunks(ev, order, threads=0))


def test_every_run_equals_its_solo_run(grid_results):
    """Runs of the sweep against `run` of the same robot and scenario on the same instants
    (solo: the friction coefficient applied to the robot; the sweep computes each geometry's
    loads once and rescales the slip ratios by mu_0 / mu). The five runs take every value of
    every axis, each friction coefficient among them, so this also checks the friction
    axis."""
    ev, res = grid_results
    plan = ev.plan
    values = plan.run_values()
    runs = [0, 5, 10, 17, 23]  # (R1, c, m1, mu) indices 0000, 0012, 0111, 1012, 1112
    for p, v in values.items():
        assert set(v[runs]) == set(v), f"the solo runs miss a value of {p}"
    for r in runs:
        robot, sc = apply(plan.robot, plan.scenario,
                          {p: jnp.asarray(v[r]) for p, v in values.items()})  # fmt: skip
        t = jnp.linspace(0.0, sc.profile.duration, ev.num_samples)
        s = run_jit(robot, sc, t, plan.settings).summary
        assert int(res["status"][r]) == OK == int(s.status)
        for name, (field, i) in SUMMARY.items():
            solo = np.asarray(getattr(s, field))
            solo = solo[i] if i is not None else solo
            assert_close(res[name][r], solo, rtol=1e-6, name=f"run {r}: {name}", unit="SI")
        binding = int(np.argmax(np.asarray(s.peak_slip_ratio)))
        assert int(res["binding_wheel"][r]) == binding
        assert bool(res["slips"][r]) == bool(np.max(np.asarray(s.peak_slip_ratio)) >= 1)


@pytest.mark.heavy  # a second program (another sample count) and, dealt apart, the grid's
# own (~3 min); tests/test_sampling.py checks the same invariance of single runs by default
def test_results_do_not_change_when_dt_halves(grid_results):
    ev, res = grid_results
    fine = _all(Evaluator(sweep_from_dict(_grid(0.1))))
    for name in ("peak_slip_ratio", "peak_drive_torque", "peak_steer_torque", "energy",
                 "peak_power", "binding_time"):  # fmt: skip
        assert_close(res[name], fine[name], rtol=1e-6, name=f"{name}, dt 0.2 vs 0.1 s",
                     unit="SI")  # fmt: skip


def test_distinct_geometries_solved_together_and_evaluated_in_groups():
    """Where each geometry has a single run, a chunk solves its geometries together and
    evaluates them two at a time, one group after another: the same results as evaluating
    the whole chunk at once (measured 3e-14 relative on two_wheel_design.toml) and as the
    solo runs."""
    cfg = {
        "robot": {"kind": "two_wheel", "preset": "pioneer_2dx"},
        "scenario": {"preset": "paper"},
        "sampling": {"dt": 0.5},
        "solver": {"rtol": 1e-8, "atol": 1e-8, "max_steps": 256},
        "sweep": {"mode": "grid"},
        "axes": [{"param": "path.segments.1.radius", "label": "R1",
                  "values": [1.0, 1.7, 2.6, 4.0]}],
    }  # fmt: skip
    plan = sweep_from_dict(cfg)
    ev = Evaluator(plan, Budget.for_device(_Device("cpu")))
    assert (ev.num_chunks, ev.g_c, ev.g_e) == (1, 4, 2)
    grouped = ev.evaluate(0)
    gv, evv, mu, _, _ = ev._inputs(0)
    at_once = ev._build(grouped=False)(gv, evv, mu, ev._base_leaves())
    for name, values in grouped.items():
        whole = np.asarray(at_once[name]).reshape(values.shape)
        if values.dtype.kind == "f":
            assert_close(values, whole, rtol=1e-12, name=name, unit="SI")
        else:
            np.testing.assert_array_equal(values, whole, err_msg=name)
    assert list(grouped["status"]) == [OK] * 4
    for r in (0, 3):
        robot, sc = apply(plan.robot, plan.scenario, {"path.segments.1.radius": jnp.asarray(
            plan.run_values()["path.segments.1.radius"][r])})  # fmt: skip
        t = jnp.linspace(0.0, sc.profile.duration, ev.num_samples)
        s = run_jit(robot, sc, t, plan.settings).summary
        assert_close(grouped["energy"][r], s.energy, rtol=1e-6, name=f"run {r}: energy",
                     unit="J")  # fmt: skip
        assert_close(grouped["peak_slip_ratio"][r], jnp.max(s.peak_slip_ratio), rtol=1e-6,
                     name=f"run {r}: peak slip ratio", unit="1")  # fmt: skip

    # A budget that holds one geometry: four chunks of one, the same results: flags and step
    # counts exactly, numbers far inside the solver's tolerance (1e-8). A solve alone and one
    # vmapped over four round differently; a small difference of large terms (an RMS motor
    # torque of 1.8e-3 N m) keeps that at up to 2.3e-12 N m, 1.3e-9 relative (measured).
    small = Budget(ev.footprint.bytes(Widths(1, 1, 1)), grouped=True)
    narrow = Evaluator(plan, small)
    assert (narrow.num_chunks, narrow.g_c, narrow.g_e, narrow.e_c) == (4, 1, 1, 1)
    assert narrow.estimated_bytes <= small.bytes < ev.estimated_bytes
    one_by_one = _all(narrow)
    for name, values in grouped.items():
        if values.dtype.kind == "f":
            assert_close(one_by_one[name], values, rtol=1e-9, atol=1e-10, name=f"{name}, budgets",
                         unit="SI")  # fmt: skip
        else:
            np.testing.assert_array_equal(one_by_one[name], values, err_msg=name)


class _Device:
    """A stand-in for a JAX device: its platform and what ``memory_stats()`` returns."""

    def __init__(self, platform, stats=None):
        self.platform, self._stats = platform, stats

    def memory_stats(self):
        return self._stats


def test_the_budget_follows_the_device():
    """CPU: glibc's arena heap (64 MiB on 64-bit), evaluated in groups; a device that reports
    its memory: that limit shared by the chunks in flight, half of it kept free, no groups; a
    device that reports nothing: the CPU's figure, no groups."""
    assert ARENA_HEAP_MAX == 2 * 4 * 2**20 * 8  # 2 * DEFAULT_MMAP_THRESHOLD_MAX, LP64
    assert Budget.for_device(_Device("cpu")) == Budget(ARENA_HEAP_MAX, True, "cpu")
    gpu = _Device("gpu", {"bytes_limit": 60 * 2**30, "bytes_in_use": 2**30})
    assert Budget.for_device(gpu, in_flight=2) == Budget(15 * 2**30, False, "gpu")
    assert Budget.for_device(gpu, in_flight=3) == Budget(10 * 2**30, False, "gpu")
    assert Budget.for_device(_Device("gpu", None)) == Budget(ARENA_HEAP_MAX, False, "gpu")


MIB = 2**20
CPU = Budget(ARENA_HEAP_MAX, grouped=True)
GPU = Budget(15 * 2**30, grouped=False)


@pytest.mark.parametrize("budget", [CPU, GPU, Budget(8 * MIB, True), Budget(3 * MIB, False)])
@pytest.mark.parametrize("footprint", [
    Footprint(1_835_008, 1_230_336, 410_112),  # radius_speed_friction: a speed family
    Footprint(230_272, 0, 3_280_896),  # two_wheel_design: runs on their own
    Footprint(14_680_960, 0, 1_642_496),  # 16,384 steps, 401 instants
    Footprint(70 * MIB, 0, 1_000),  # one geometry alone over the CPU's budget
])  # fmt: skip
@pytest.mark.parametrize("G, E, K, chunk", [
    (25, 20, 20, 4096), (100, 100, 100, 10_000), (4096, 1, 1, 4096), (12, 1, 8, 96),
    (7, 3, 1, 2), (1, 500, 2, 300), (3, 1, 1, 3), (33, 1, 4, 100_000),
])  # fmt: skip
def test_the_widths_stay_within_the_budget_and_the_chunk(G, E, K, chunk, footprint, budget):
    """`layout` (no compile): a chunk's estimated temporaries stay within the budget (or it
    holds one geometry and one variant), its runs within the user's chunk (at least one
    evaluation with its friction values), groups divide the geometries, and no chunk is left
    mostly padding."""
    w = layout(G, E, K, chunk, footprint, budget)
    g_c, g_e, e_c = w
    assert 1 <= g_e <= g_c <= G and 1 <= e_c <= E and g_c % g_e == 0, w
    assert g_c * e_c * K <= max(chunk, K), w
    assert footprint.bytes(w) <= budget.bytes or w == (1, 1, 1), (w, footprint.bytes(w))
    if g_e < g_c:  # groups only on a CPU, of single runs, at most the group width
        assert budget.grouped and E == 1 and g_e <= CPU_EVALUATION_GROUP and g_c >= 2 * g_e
    # evened out: less padding than one run (one group) per chunk
    grouped = g_e < g_c
    chunks_g, chunks_e = math.ceil(G / g_c), math.ceil(E / e_c)
    assert chunks_g * g_c - G < chunks_g * (g_e if grouped else 1), w
    assert chunks_e * e_c - E < chunks_e, w
    # and not needlessly narrow: one more group (or geometry) would not fit, or not save a chunk
    if E == 1 or e_c == E:
        step = g_e if grouped else 1
        wider = Widths(g_c + step, g_e if grouped else g_c + step, e_c)
        fits = (wider.g_c <= G and wider.g_c * e_c * K <= max(chunk, K)
                and footprint.bytes(wider) <= budget.bytes // (2 if grouped else 1))  # fmt: skip
        assert not (fits and math.ceil(G / wider.g_c) < chunks_g), (w, wider)


def test_the_shipped_sweeps_widths_on_a_cpu():
    """The widths of sweeps/*.toml under the CPU budget (no compile): every chunk within
    glibc's arena heap by the estimate."""
    from pathlib import Path

    from nonholo._files.sweep_file import load_sweep

    sweeps = Path(__file__).resolve().parents[1] / "sweeps"
    expected = {  # (g_c, g_e, e_c), chunks
        "radius_speed_friction": ((9, 9, 20), 3),
        "clothoid_path": ((9, 9, 20), 3),
        "two_wheel_design": ((64, 2, 1), 64),
        "three_wheel_design": ((64, 2, 1), 64),
        "paper": ((1, 1, 1), 1),
        "million": ((1, 1, 100), 100),
        "notebook_small": ((4, 4, 4), 1),
    }
    for name, (widths, chunks) in expected.items():
        ev = Evaluator(load_sweep(sweeps / f"{name}.toml"), CPU)
        assert ((ev.g_c, ev.g_e, ev.e_c), ev.num_chunks) == (widths, chunks), name
        assert ev.estimated_bytes <= ARENA_HEAP_MAX, name


def test_the_clothoid_path_runs_the_quick_starts_program():
    """sweeps/clothoid_path.toml (seven segments with clothoids, the middle arc's radius as
    its geometry axis) has the quick start's program key (no compile): what sweeps/README.md
    and the file itself promise."""
    from pathlib import Path

    from nonholo._files.sweep_file import load_sweep

    sweeps = Path(__file__).resolve().parents[1] / "sweeps"
    quick = Evaluator(load_sweep(sweeps / "radius_speed_friction.toml"), CPU)
    clothoid = Evaluator(load_sweep(sweeps / "clothoid_path.toml"), CPU)
    assert len(clothoid.plan.scenario.path.segments) == 7 != 5
    assert clothoid.program_key() == quick.program_key()


@pytest.mark.slow  # a sweep of its own (~2 min); tests/test_status.py checks single runs
def test_an_infeasible_member_is_flagged_and_its_chunk_mates_are_unharmed():
    """zip mode over the radius of a half circle: R = 0.25 m is too tight for the C80 (its
    steady steering would need sin(phi) > 1) and stops early as infeasible; the other runs of
    the same chunk equal their solo runs, and the infeasible run takes at most twice the ODE
    steps of a feasible one (so it cannot stall its chunk, whose members step in lockstep;
    the landed core ran such a run into max_steps, 16,384)."""
    cfg = {
        "robot": {"kind": "three_wheel", "preset": "robocar_c80"},
        "scenario": {
            "path": {
                "segments": [
                    {"kind": "line", "length": 2.0},
                    {"kind": "arc", "radius": 2.0, "angle_deg": 180.0, "turn": "left"},
                    {"kind": "line", "length": 5.0},
                ]
            },
            "profile": {"kind": "knots", "t": [0.0, 2.0, 20.0], "v": [0.0, 0.5, 0.5]},
        },  # fmt: skip
        "sampling": {"dt": 0.2},
        "solver": {"rtol": 1e-8, "atol": 1e-8},
        "sweep": {"mode": "zip", "chunk": 4},
        "axes": [{"param": "path.segments.1.radius", "label": "R", "values": [2.0, 0.25, 3.0]}],
    }
    plan = sweep_from_dict(cfg)
    ev = Evaluator(plan)
    assert ev.num_chunks == 1
    res = _all(ev)
    assert list(res["status"]) == [OK, INFEASIBLE, OK]
    assert np.isnan(res["peak_slip_ratio"][1]) and np.isnan(res["energy"][1])
    # measured: 79 steps against 55 and 42 (the stop is located by a root find)
    assert res["num_steps"][1] <= 2 * max(res["num_steps"][0], res["num_steps"][2]), res[
        "num_steps"
    ]
    for r in (0, 2):
        robot, sc = apply(plan.robot, plan.scenario, {"path.segments.1.radius": jnp.asarray(
            plan.run_values()["path.segments.1.radius"][r])})  # fmt: skip
        t = jnp.linspace(0.0, sc.profile.duration, ev.num_samples)
        s = run_jit(robot, sc, t, plan.settings).summary
        assert_close(res["energy"][r], s.energy, rtol=1e-6, name=f"run {r}: energy", unit="J")
        assert_close(res["peak_slip_ratio"][r], jnp.max(s.peak_slip_ratio), rtol=1e-6,
                     name=f"run {r}: peak slip ratio", unit="1")  # fmt: skip


def test_series_of_evenly_spread_runs_equal_their_solo_runs(grid_results):
    """`[outputs] series`: the series of the chosen runs are those of the same runs computed
    alone on the same instants, labelled with their axis values; a series' largest |value|
    on the grid never exceeds the sweep's refined peak of that run."""
    from nonholo._runners.series import series_dataset, series_indices

    ev, res = grid_results
    plan = dataclasses.replace(ev.plan, series=("v_A", "drive_torque", "slip_ratio_4"),
                               series_runs=3)  # fmt: skip
    ds = series_dataset(plan, ev.num_samples)
    idx = series_indices(plan.num_runs, 3)
    np.testing.assert_array_equal(idx, [0, plan.num_runs // 2, plan.num_runs - 1])
    np.testing.assert_array_equal(ds.run_index.values, idx)
    assert ds.sizes == {"series_run": 3, "sample": ev.num_samples}
    assert ds.drive_torque.attrs["units"] == "N m" and (ds.status.values == OK).all()
    values = plan.run_values()
    for j, r in enumerate(idx):
        for a in plan.axes:
            assert ds[a.label].values[j] == values[a.param][r]
        robot, sc = apply(plan.robot, plan.scenario,
                          {p: jnp.asarray(v[r]) for p, v in values.items()})  # fmt: skip
        t = jnp.linspace(0.0, sc.profile.duration, ev.num_samples)
        motion, loads = run_jit(robot, sc, t, plan.settings).grid()
        np.testing.assert_array_equal(ds.t.values[j], np.asarray(motion.t))
        np.testing.assert_array_equal(ds.v_A.values[j], np.asarray(motion.v_A))
        # The series come from the kept run program, which takes the path as a padded table
        # (8 rows for these 5 segments): the same formulas, summed and fused in another order,
        # 4e-16 relative apart (measured).
        assert_close(ds.drive_torque.values[j], np.asarray(loads.drive), rtol=1e-14,
                     atol=1e-12, name="drive moment series", unit="N m")  # fmt: skip
        peak = np.max(np.abs(ds.drive_torque.values[j]))
        assert peak <= res["peak_drive_torque"][r] * (1 + 1e-12)
        assert np.max(ds.slip_ratio_4.values[j]) <= res["peak_slip_ratio_4"][r] * (1 + 1e-12)


def _compiles(call):
    """``call()`` and the programs it compiled after a persistent-cache miss that took as
    long as the cache keeps (this session's threshold, conftest: 1 s), by name. A cache hit
    records no miss, however long reading it takes; the small programs that miss and
    compile in a fraction of the threshold (not kept) are not counted. Counted in this
    process, which runs one test at a time (the cache folder is shared with the other
    worker, so its entries are not a measure)."""
    import os

    import jax

    threshold = float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1"))
    missed, compiled = [], []

    def on_event(event, **kw):
        if event == "/jax/compilation_cache/cache_misses":
            missed.append(True)

    def on_duration(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration" and missed:
            missed.clear()
            if duration >= threshold:
                compiled.append(kw.get("fun_name", "?"))

    jax.monitoring.register_event_listener(on_event)
    jax.monitoring.register_event_duration_secs_listener(on_duration)
    try:
        out = call()
    finally:
        jax.monitoring.unregister_event_listener(on_event)
        jax.monitoring.unregister_event_duration_listener(on_duration)
    return out, compiled


def test_the_traced_program_is_kept_in_the_cache_and_read_back(grid_results):
    """With JAX's persistent cache on (as in this test session), the traced chunk function is
    exported next to it; a second evaluator of the same sweep reads it without tracing and
    gives the same numbers, one whose base robot, scenario and tolerances differ in value
    reads it too, and so does one with another path and another geometry axis; the key is the
    same in another process, and a file that does not load is traced and written again."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    import jax

    ev, _ = grid_results
    first = ev.evaluate(0)
    assert ev.program_source in ("traced, exported to the cache", "read from the cache")
    key = ev.program_key()
    path = Path(jax.config.jax_compilation_cache_dir) / "nonholo-programs" / f"{key}.jaxexport"
    assert path.is_file()

    again = Evaluator(sweep_from_dict(_grid(0.2)))
    assert again.program_key() == key
    out = again.evaluate(0)
    assert again.program_source == "read from the cache"
    for name, values in first.items():
        np.testing.assert_array_equal(out[name], values, err_msg=name)

    # Values of the base robot and scenario are inputs of the program: a config that changes
    # them alone (a preset override, a segment's length, tolerances) reads the same program
    # and compiles nothing new, and its numbers are its own (against solo runs).
    changed = _grid(0.2)
    changed["robot"]["overrides"] = {"m4": 55.0}
    changed["scenario"] = _paper_inline(S3=9.0)
    changed["solver"] = {"rtol": 1e-10, "atol": 1e-9}
    other = Evaluator(sweep_from_dict(changed))
    assert other.program_key() == key
    res, compiled = _compiles(lambda: other.evaluate(0))
    assert other.program_source == "read from the cache"
    assert compiled == []  # no program compiled: the chunk program is a persistent-cache hit
    assert not np.allclose(res["energy"], first["energy"], rtol=1e-6, atol=0.0)
    plan = other.plan
    values = plan.run_values()
    for r in other.chunk_runs(0)[[0, -1]]:
        robot, sc = apply(plan.robot, plan.scenario,
                          {p: jnp.asarray(v[r]) for p, v in values.items()})  # fmt: skip
        t = jnp.linspace(0.0, sc.profile.duration, other.num_samples)
        s = run_jit(robot, sc, t, plan.settings).summary
        i = list(other.chunk_runs(0)).index(r)
        for name, (field, k) in SUMMARY.items():
            solo = np.asarray(getattr(s, field))
            solo = solo[k] if k is not None else solo
            assert_close(res[name][i], solo, rtol=1e-6, name=f"run {r}: {name}", unit="SI")
    # A path of another structure (one segment more) and another geometry axis: the path
    # comes in as a table of rows (as many for paths of up to eight segments), the geometry
    # axes are applied before the program, so it is the same program again.
    longer = _grid(0.2)
    longer["scenario"] = _paper_inline(S3=4.0, extra=4.0)
    longer["axes"][0] = {"param": "path.segments.3.radius", "label": "R2", "values": [2.5, 4.0]}
    other = Evaluator(sweep_from_dict(longer))
    assert other.program_key() == key
    res, compiled = _compiles(lambda: other.evaluate(0))
    assert other.program_source == "read from the cache" and compiled == []
    plan = other.plan
    values = plan.run_values()
    r = other.chunk_runs(0)[-1]
    robot, sc = apply(plan.robot, plan.scenario, {p: jnp.asarray(v[r]) for p, v in values.items()})
    t = jnp.linspace(0.0, sc.profile.duration, other.num_samples)
    s = run_jit(robot, sc, t, plan.settings).summary
    for name, (field, k) in SUMMARY.items():
        solo = np.asarray(getattr(s, field))
        solo = solo[k] if k is not None else solo
        # This run's steering moment peaks where the steering rate turns through zero, inside
        # the smooth sign's narrow band (a near-kink): the sweep's search without the polish
        # stops 2.3e-6 below the solo run's peak there (measured; every other figure agrees
        # to 1e-14). A sampling matter, not the program's: the code before the path table
        # gave the same value.
        rtol = 1e-5 if name == "peak_steer_torque" else 1e-6
        assert_close(res[name][-1], solo, rtol=rtol, name=f"run {r}: {name}", unit="SI")
    # Another dt is the same program: summaries do not use the grid (`summary_points`).
    assert Evaluator(sweep_from_dict(_grid(0.1))).program_key() == key
    code = ("import json, sys; from nonholo._runners.compute import Evaluator; "
            "from nonholo._files.sweep_file import sweep_from_dict; "
            "print(Evaluator(sweep_from_dict(json.loads(sys.argv[1]))).program_key())")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(_grid(0.2))],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == key

    path.write_bytes(b"not a program")
    with pytest.MonkeyPatch.context() as mp:  # a read-only cache folder: computed all the same

        def refuse(self, data):
            raise OSError("read-only file system")

        mp.setattr(Path, "write_bytes", refuse)
        unwritable = Evaluator(sweep_from_dict(_grid(0.2)))
        out = unwritable.evaluate(0)
    assert unwritable.program_source == "traced (the cache folder is not writable)"
    np.testing.assert_array_equal(out["energy"], first["energy"])
    retraced = Evaluator(sweep_from_dict(_grid(0.2)))
    out = retraced.evaluate(0)
    assert retraced.program_source == "traced, exported to the cache"
    for name, values in first.items():
        np.testing.assert_array_equal(out[name], values, err_msg=name)
    assert path.stat().st_size > 1000


def test_the_estimated_memory_is_xlas_own_figure_within_a_third(grid_results):
    # The dry run's memory figure, a fitted model (`Evaluator.estimated_bytes`), against
    # XLA's account of the compiled chunk function's temporaries on a config it was not
    # fitted to (the fit: the shipped sweeps/ configs, within 15%).
    ev, _ = grid_results
    gv, evv, mu, _, _ = ev._inputs(0)
    compiled = ev._unsharded().lower(gv, evv, mu, ev._base_leaves()).compile()
    temp = compiled.memory_analysis().temp_size_in_bytes
    print(f"estimated {ev.estimated_bytes / 2**20:.1f} MiB, XLA {temp / 2**20:.1f} MiB")
    assert abs(ev.estimated_bytes / temp - 1) < 1 / 3


def test_a_kept_programs_key_holds_the_code_of_classes_outside_nonholo(tmp_path):
    """A program's key pins the code it holds: nonholo's by its source digest, a user's robot
    class by its own source file (editing that file makes another key), and a class without a
    source file (defined interactively) makes no key at all: such a program is traced each
    time, never read back with stale code. Host side only."""
    import importlib.util
    import sys

    import nonholo as nh
    from nonholo._programs import UNPINNED, cached_program, program_key, structure_key

    assert "@" not in structure_key(nh.robocar_c80()).split(";")[-1]  # nonholo's own: pinned

    def robot_from(source: str, name: str):
        path = tmp_path / f"{name}.py"
        path.write_text(source)
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module.Mine(x=1.0)

    text = "import equinox as eqx\nclass Mine(eqx.Module):\n    x: float\n"
    a = structure_key(robot_from(text, "user_robot_a"))
    b = structure_key(robot_from(text + "# edited\n", "user_robot_b"))
    assert a.split("@")[-1] != b.split("@")[-1] and len(a.split("@")[-1]) == 64
    assert program_key("p", a) != program_key("p", b) is not None

    namespace: dict = {}
    exec(text, namespace)  # a class with no source file
    key = structure_key(namespace["Mine"](x=1.0))
    assert UNPINNED in key and program_key("p", key) is None
    fn, source = cached_program(lambda x: x + 1.0, (jnp.ones(2),), None)
    assert "not kept" in source or source == "traced"
