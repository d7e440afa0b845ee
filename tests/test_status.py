"""Failures are data: every result type says whether it is ok and why not, failed runs are
NaN, a path too tight for the robot stops early as infeasible, and a new tolerance does not
retrace."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import nonholo as nh
from nonholo._evaluation.runs import INFEASIBLE, OK, run
from nonholo._model.loads import loads

SETTINGS = nh.SolverSettings(rtol=1e-8, atol=1e-8)
T = jnp.linspace(0.0, 20.0, 201)
_run = eqx.filter_jit(run)


def _tight():
    """A half circle of R = 0.3 m: the C80 (l = 0.7 m, k = 0.3 m) cannot follow it (its
    steady steering angle would need sin(phi) = l / sqrt(R^2 - k^2) > 1)."""
    path = nh.Path([nh.Line(2.0), nh.Arc(0.3, np.pi, "left"), nh.Line(5.0)])
    return nh.Scenario(path, nh.KnotProfile([0.0, 2.0, 20.0], [0.0, 0.5, 0.5]))


def test_infeasible_path_stops_early_and_says_where():
    robot = nh.robocar_c80()
    r = _run(robot, _tight(), T, SETTINGS)
    s = r.summary
    assert int(s.status) == INFEASIBLE and not bool(s.ok)
    # It stops on the arc, a little after E enters it at s_E = 2 m, in a few hundred steps
    # (without the infeasibility event a solve runs 65,540 steps into max_steps there).
    assert 2.0 < float(s.stop_s_E) < 2.0 + 0.3 * np.pi, float(s.stop_s_E)
    assert int(s.num_steps) < 500, int(s.num_steps)
    assert np.all(np.isnan(np.asarray(s.peak_slip_ratio)))
    m = eqx.filter_jit(nh.simulate)(robot, _tight(), T, SETTINGS)
    assert not bool(m.ok) and np.all(np.isnan(np.asarray(m.q)))
    L = eqx.filter_jit(loads)(robot, m)
    assert not bool(L.ok) and np.all(np.isnan(np.asarray(L.u)))


def test_feasible_run_is_ok_with_finite_outputs():
    robot = nh.robocar_c80()
    # the tight case's path with a 2 m radius: the same program as the infeasible run's
    path = nh.Path([nh.Line(2.0), nh.Arc(2.0, np.pi, "left"), nh.Line(5.0)])
    sc = nh.Scenario(path, nh.KnotProfile([0.0, 2.0, 20.0], [0.0, 0.5, 0.5]))
    r = _run(robot, sc, T, SETTINGS)
    assert int(r.summary.status) == OK and bool(r.loads.ok) and bool(r.motion.ok)
    assert np.isnan(float(r.summary.stop_s_E))
    assert np.all(np.isfinite(np.asarray(r.summary.peak_slip_ratio)))


def test_the_default_step_budget_is_sized_from_the_path_and_its_end_is_reported():
    """`SolverSettings()` without max_steps gives each solve 64 steps per smooth piece; 21
    arcs of 1.5 m at rtol 1e-12 take 284 of their 1,408 (measured), and a budget below what a
    solve takes ends it as max_steps_reached, never as a truncated success."""
    import diffrax as dfx

    from nonholo._model.geometry import STEPS_PER_PIECE, solve_path_geometry

    path = nh.Path([nh.Arc(1.5, 0.6, "left" if i % 2 else "right") for i in range(20)]
                   + [nh.Line(1.0)])  # fmt: skip
    tight = nh.SolverSettings(rtol=1e-12, atol=1e-12)
    budget = tight.steps_for(path.num_pieces)
    assert budget == STEPS_PER_PIECE * 22 == 1408
    solve = eqx.filter_jit(solve_path_geometry)
    robot = nh.robocar_c80()
    geo = solve(robot, path, path.length, tight)
    assert geo.result == dfx.RESULTS.successful and bool(geo.feasible)
    steps = int(geo.num_steps)
    assert 100 < steps < budget // 3, steps
    short = nh.SolverSettings(rtol=1e-12, atol=1e-12, max_steps=steps // 2)
    assert short.steps_for(path.num_pieces) == steps // 2
    cut = solve(robot, path, path.length, short)
    assert cut.result == dfx.RESULTS.max_steps_reached


def test_new_tolerances_do_not_retrace():
    f = eqx.filter_jit(eqx.debug.assert_max_traces(nh.simulate, max_traces=1))
    robot, sc = nh.robocar_c80(), nh.paper_scenario()
    t = jnp.linspace(0.0, 10.0, 11)
    for tol in (1e-6, 1e-8, 1e-9):
        m = f(robot, sc, t, nh.SolverSettings(rtol=tol, atol=tol))
        assert bool(m.ok)


def test_use_compilation_cache_keeps_a_program_for_the_next_process(tmp_path):
    """`nh.use_compilation_cache(folder)` (what the notebooks call first): a program compiled
    in one process is read back from the folder by the next (a cache hit, no new entry)."""
    import subprocess
    import sys

    code = """if True:
        import sys
        import jax
        import equinox as eqx
        import nonholo as nh
        hits = []
        jax.monitoring.register_event_listener(
            lambda event, **kw: hits.append(event) if event.endswith("cache_hits") else None)
        folder = nh.use_compilation_cache(sys.argv[1])
        assert str(folder) == sys.argv[1], folder
        geo = eqx.filter_jit(nh.solve_path_geometry)(
            nh.robocar_c80(), nh.paper_path(), 20.0, nh.SolverSettings(rtol=1e-8, atol=1e-8))
        assert bool(geo.feasible)
        print(len(hits))
    """
    env = {k: v for k, v in __import__("os").environ.items()
           if k not in ("NONHOLO_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR")}  # fmt: skip
    out = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], env=env,
                              capture_output=True, text=True, timeout=300)  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        out.append((int(proc.stdout.split()[-1]), sorted(p.name for p in tmp_path.iterdir())))
    (hits0, files0), (hits1, files1) = out
    assert hits0 == 0 and files0, out  # compiled and kept
    assert hits1 >= 1 and files1 == files0, out  # read back, nothing new
