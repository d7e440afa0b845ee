#!/usr/bin/env python
"""Timing benchmark of a sweep config: the compiled chunk function over every chunk (after
compile), the whole runner with its store writes, peak RSS, and side by side a Python loop
of scipy.integrate.solve_ivp over a few of the config's runs.

- compute: `Evaluator(plan).compile()` (timed apart), then `evaluate(i)` for every chunk,
  ``--threads`` of them at once as the local executor computes them
  (`nonholo._runners.executors.evaluate_chunks`; each returns numpy arrays, so the device work
  is finished); median of ``--repeats``,
  with the process's user and system CPU seconds over the same passes (system time is
  mostly page faults: nonholo keeps freed memory, `nonholo.keep_freed_memory`;
  ``NONHOLO_MALLOC=default`` measures glibc's defaults).
- runner (``--store``): `nonholo._runners.runner.run_sweep` with the local executor into a
  fresh temporary store, the writes included, its compile time kept apart.
- command (``--command``): the whole ``nonholo sweep CONFIG --out TMP --no-progress`` in a
  fresh process, twice, with an empty cache folder (``NONHOLO_CACHE_DIR``): cold (traces and
  compiles, exports the program), then warm (reads the program, compile-cache hit); wall
  time of each process, imports, store writes and figures included.
- peak RSS: ``ru_maxrss`` of this process (imports, compile and compute included; run one
  config per process to compare configs).
- ``--xla-profile N``: instead of the above, where N chunks spend their time, by nonholo
  source function (`xla_profile.py`).
- scipy: ``bench_kinematics.scipy_run`` (DOP853 at the config's rtol/atol, the kinematics of
  the three-wheeled robot on the paper path at 401 instants) followed by its inverse
  dynamics at every instant in numpy (`three_wheel_loads`, checked against nonholo's on
  the same samples), for the first ``--scipy-runs`` runs, with R1 / R2 from
  ``path.segments.1.radius`` / ``path.segments.3.radius`` where swept; for two_wheel
  configs the kinematics alone (`_scipy_two_wheel_run`).

Run: ``python benchmarks/bench_sweep.py sweeps/radius_speed_friction.toml [--store]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("EQX_ON_ERROR", "nan")  # as `nonholo sweep` (before equinox loads)
import nonholo  # noqa: E402, I001

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # Linux: KiB


def three_wheel_loads(p: dict, q, qd, qdd):
    """Inverse dynamics of the three-wheeled robot at every sample, in numpy, written out
    from the model's equations (docs/models.md, three-wheeled dynamics) independently of
    nonholo's automatic differentiation: Lagrange's left side of the kinetic energy
    T = M/2 (x'^2 + y'^2) + K g' (-x' sin g + y' cos g) + J/2 g'^2 + I_z2 psi'^2
    + I_z2/2 alpha4'^2 + I_x4/2 (g' + phi')^2, with q = [x_A, y_A, gamma, alpha_4, psi,
    phi], equals the passive forces (rolling and steering resistance, smooth sign) plus
    M_n on psi, M_s on phi and A(q)^T lambda (the four no-slip constraints of wheels 2z and
    4). Returns u = (M_n, M_s) per sample (n, 2) and the slip ratios of 2z and 4 (n, 2):
    |ground force| / (mu N) with the static loads (no load transfer: ``h_z`` = 0)."""
    g_ = p["g"]
    M = p["m1"] + 2 * p["m2"] + p["m4"]
    K = p["m1"] * p["h"] + p["m4"] * p["l"]
    J = (p["I_z1"] + 2 * p["I_x2"] + 2 * p["I_z2"] * (p["l2"] / p["r"]) ** 2
         + p["m1"] * p["h"] ** 2 + 2 * p["m2"] * p["l2"] ** 2 + p["m4"] * p["l"] ** 2)  # fmt: skip
    N4 = g_ * (p["m4"] + p["m1"] * p["h"] / p["l"])
    N2z = g_ * (2 * p["m2"] + p["m1"] * (1 - p["h"] / p["l"]))
    gam, phi = q[:, 2], q[:, 5]
    gd, a4d, psid, phid = qd[:, 2], qd[:, 3], qd[:, 4], qd[:, 5]
    xdd, ydd, gdd, a4dd, psidd, phidd = qdd.T
    sg, cg = np.sin(gam), np.cos(gam)
    lhs = np.stack([
        M * xdd - K * (gdd * sg + gd**2 * cg),
        M * ydd + K * (gdd * cg - gd**2 * sg),
        K * (-xdd * sg + ydd * cg) + J * gdd + p["I_x4"] * (gdd + phidd),
        p["I_z2"] * a4dd,
        2 * p["I_z2"] * psidd,
        p["I_x4"] * (gdd + phidd),
    ], axis=1)  # fmt: skip
    sign = lambda x: np.tanh(x / p["sign_width"])
    zero = np.zeros_like(gam)
    passive = np.stack([zero, zero, zero, -N4 * p["f"] * sign(a4d),
                        -N2z * p["f"] * sign(psid), -p["M_o"] * sign(phid)], axis=1)  # fmt: skip
    one = np.ones_like(gam)
    r, l, c4, s4 = p["r"], p["l"], np.cos(gam + phi), np.sin(gam + phi)
    # columns: M_n (on psi), M_s (on phi), then A^T for lambda1..4
    cols = [
        [zero, zero, zero, zero, one, zero],
        [zero, zero, zero, zero, zero, one],
        [one, zero, zero, zero, -r * cg, zero],
        [zero, one, zero, zero, -r * sg, zero],
        [one, zero, -l * sg, -r * c4, zero, zero],
        [zero, one, l * cg, -r * s4, zero, zero],
    ]
    C = np.stack([np.stack(c, axis=1) for c in cols], axis=2)  # (n, 6 equations, 6 unknowns)
    x = np.linalg.solve(C, (lhs - passive)[:, :, None])[:, :, 0]
    u, lam = x[:, :2], x[:, 2:]
    ratio = np.stack([np.hypot(lam[:, 0], lam[:, 1]) / (p["mu"] * N2z),
                      np.hypot(lam[:, 2], lam[:, 3]) / (p["mu"] * N4)], axis=1)  # fmt: skip
    return u, ratio


def _check_three_wheel_loads(plan, p: dict, out: dict) -> float:
    """Largest difference (N m) between `three_wheel_loads` and nonholo's `loads_at` on
    the same samples (the reference's q, qd, qdd): the two inverse dynamics agree."""
    import jax

    from nonholo._model.loads import loads_at
    from nonholo._model.params import apply

    u_np, _ = three_wheel_loads(p, out["q"], out["qd"], out["qdd"])
    robot, _ = apply(plan.robot, plan.scenario, {f"robot.{f}": v for f, v in p.items()})
    one = lambda q, qd, qdd: loads_at(robot, q, qd, qdd)[0]
    u_nh = np.asarray(jax.jit(jax.vmap(one))(out["q"], out["qd"], out["qdd"]))
    return float(np.max(np.abs(u_np - u_nh)))


def _scipy_loop(plan, n: int) -> tuple[float, int, str] | None:
    """Seconds per run of the scipy reference over the plan's first ``n`` runs, the runs
    timed and what they compute (None where the reference does not apply, or ``n`` < 1).
    The three-wheeled reference computes the kinematics and, at every sample, the inverse
    dynamics with the peaks of |drive motor torque| and of the slip ratios
    (`three_wheel_loads`); the two-wheeled one the kinematics only."""
    if plan.scenario_name != "paper" or plan.robot_kind not in ("three_wheel", "two_wheel"):
        return None
    from bench_kinematics import scipy_run

    values = plan.run_values()
    R1 = values.get("path.segments.1.radius", np.full(plan.num_runs, 2.0))
    R2 = values.get("path.segments.3.radius", np.full(plan.num_runs, 3.0))
    three = plan.robot_kind == "three_wheel"
    fields = (("l", "k", "r", "l2", "h", "m1", "m2", "m4", "I_x2", "I_x4", "I_z1", "I_z2",
               "M_o", "f", "mu", "i_N", "g", "sign_width") if three else (
        "l1", "l2", "l", "r", "r2"))  # fmt: skip
    # a swept robot parameter takes the run's value
    per_run = {f: values.get(f"robot.{f}") for f in fields}
    base = {f: float(np.asarray(getattr(plan.robot, f))) for f in fields}
    one = scipy_run if three else _scipy_two_wheel_run
    rtol, atol = float(plan.settings.rtol), float(plan.settings.atol)
    n = min(n, plan.num_runs)
    if n < 1:
        return None
    start = time.perf_counter()
    for j in range(n):
        robot_p = {f: base[f] if per_run[f] is None else float(per_run[f][j]) for f in fields}
        if three:
            out, _ = one(robot_p, float(R1[j]), float(R2[j]), 1.0, rtol, atol)
            u, ratio = three_wheel_loads(robot_p, out["q"], out["qd"], out["qdd"])
            _peaks = (np.max(np.abs(u[:, 0])) / robot_p["i_N"], np.max(ratio, axis=0))
        else:
            one(robot_p, float(R1[j]), float(R2[j]), rtol, atol)
    per_run_s = (time.perf_counter() - start) / n
    if not three:
        return per_run_s, n, "kinematics only"
    worst = _check_three_wheel_loads(plan, robot_p, out)
    return (
        per_run_s,
        n,
        (
            f"kinematics + inverse dynamics at each sample; moments within "
            f"{worst:.1e} N m of nonholo's on the same samples"
        ),
    )


def _scipy_two_wheel_run(robot_p: dict, R1: float, R2: float, rtol: float, atol: float):
    """The two-wheeled robot's kinematics on the paper path with numpy/scipy: DOP853 in the
    distance of A on y = [s_E, x_A, y_A, gamma, phi_2, phi_3, phi_4] (E ahead of A by l1
    tracks the path: ds_E = dsigma / cos(theta), dgamma = tan(theta) / l1 dsigma with
    theta the path heading less gamma), sampled at the profile's instants with the rates.
    Kinematics only, like the three-wheeled reference."""
    from scipy.integrate import solve_ivp

    from bench_kinematics import T_KNOTS, TS, V_KNOTS, PaperPathHeading, pwl_profile

    l1, l2, l, r, r2 = (robot_p[k] for k in ("l1", "l2", "l", "r", "r2"))
    path = PaperPathHeading(R1, R2)

    def rhs(sigma, y):
        theta = path.heading(y[0]) - y[3]
        g = np.tan(theta) / l1
        return [1.0 / np.cos(theta), np.cos(y[3]), np.sin(y[3]), g, (1.0 - l2 * g) / r,
                (1.0 + l2 * g) / r, np.sqrt(1.0 + (l * g) ** 2) / r2]  # fmt: skip

    v, a, sigma = pwl_profile(T_KNOTS, V_KNOTS, TS)
    sig_u, inverse = np.unique(sigma, return_inverse=True)
    y0 = np.array([0.0, -l1, 0.0, 0.0, 0.0, 0.0, 0.0])
    sol = solve_ivp(rhs, (0.0, max(sig_u[-1], 1e-6)), y0, method="DOP853", t_eval=sig_u,
                    rtol=rtol, atol=atol)  # fmt: skip
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    y = sol.y.T[inverse]
    rates = np.array([rhs(0.0, yi) for yi in y]) * v[:, None]
    return y, rates


def _time_command(config: Path) -> None:
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NONHOLO_CACHE_DIR=str(Path(tmp) / "cache"))
        for label in ("cold", "warm"):
            out = Path(tmp) / label
            start = time.perf_counter()
            proc = subprocess.run(
                [sys.executable, "-m", "nonholo.cli", "sweep", str(config), "--out", str(out),
                 "--no-progress"], env=env, capture_output=True, text=True)  # fmt: skip
            wall = time.perf_counter() - start
            if proc.returncode != 0:
                print(f"command : {label} run failed (exit {proc.returncode}):\n{proc.stderr}")
                return
            lines = (proc.stdout + proc.stderr).splitlines()
            compile_line = next((ln.split("compile time", 1)[1].strip() for ln in lines
                                 if "compile time" in ln), "?")  # fmt: skip
            print(f"command : {label} {wall:.1f} s wall (compile {compile_line})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config", type=Path, help="a sweep config, e.g. sweeps/million.toml")
    ap.add_argument("--repeats", type=int, default=1, help="timed passes over all chunks")
    ap.add_argument(
        "--threads", type=int, default=None, help="chunks at once (default: the local executor's)"
    )
    ap.add_argument("--store", action="store_true", help="also time the runner with writes")
    ap.add_argument("--scipy-runs", type=int, default=5, help="runs of the scipy loop (5)")
    ap.add_argument(
        "--command",
        action="store_true",
        help="also time the whole command, cold and warm, in fresh processes",
    )
    ap.add_argument(
        "--xla-profile",
        type=int,
        metavar="N",
        default=0,
        help="only profile N chunks: time per nonholo function (xla_profile.py)",
    )
    args = ap.parse_args()

    import jax

    malloc_tuned = nonholo.keep_freed_memory()  # as the `nonholo` command does

    from nonholo._files.store import prepare_store
    from nonholo._files.sweep_file import load_sweep
    from nonholo._runners import executors
    from nonholo._runners.runner import run_sweep

    plan = load_sweep(args.config)
    evaluator = executors.BACKEND.evaluator(plan)
    cpu = next(
        (
            ln.split(":", 1)[1].strip()
            for ln in open("/proc/cpuinfo")
            if ln.startswith("model name")
        ),
        platform.processor(),
    )
    print(f"== bench_sweep: {args.config}")
    print(
        f"machine : {cpu}, {len(os.sched_getaffinity(0))} cores, {jax.device_count()} "
        f"device(s) {jax.default_backend()} ({jax.devices()[0].device_kind}); jax {jax.__version__}"
    )
    print(f"malloc  : {'freed memory kept (nonholo._malloc)' if malloc_tuned else 'defaults'}")
    print(
        f"workload: {plan.num_runs:,} runs ({plan.mode} {plan.shape}), "
        f"{evaluator.num_geometries:,} geometries, {evaluator.num_chunks} chunks of "
        f"{len(evaluator.chunk_runs(0)):,}, {getattr(evaluator, 'num_points', '?')} points per "
        f"run (the summary rule; the series' grid: {getattr(evaluator, 'num_samples', '?')})"
    )
    if args.xla_profile:
        from xla_profile import profile_chunks

        print(profile_chunks(evaluator, args.xla_profile))
        return
    threads = args.threads or executors.CHUNK_THREADS
    compile_s = evaluator.compile()
    print(f"compile : {compile_s:.2f} s")
    times, cpu = [], []
    for _ in range(max(args.repeats, 1)):
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        start = time.perf_counter()
        for _ in executors.evaluate_chunks(evaluator, range(evaluator.num_chunks), threads=threads):
            pass
        times.append(time.perf_counter() - start)
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu.append((r1.ru_utime - r0.ru_utime, r1.ru_stime - r0.ru_stime))
    run = statistics.median(times)
    user, system = (statistics.median(c[j] for c in cpu) for j in (0, 1))
    print(
        f"compute : {run:.3f} s, {threads} chunk(s) at once ({plan.num_runs / run:,.0f} runs/s; "
        f"{' '.join(f'{t:.3f}' for t in times)}); CPU user {user:.3f} s, system {system:.3f} s"
    )
    if args.store:
        with tempfile.TemporaryDirectory() as tmp:
            store, _ = prepare_store(Path(tmp) / "out", plan, evaluator)
            job = executors.SweepJob(args.config, plan.config_sha256, store.path)
            # compile() runs chunk 0 once more (warm); the report keeps it apart.
            local = executors.LocalExecutor(threads)
            report = run_sweep(job, store, evaluator, local, progress=False)
            print(
                f"runner  : {report.compute_s:.3f} s after compile, store writes included "
                f"({plan.num_runs / max(report.compute_s, 1e-9):,.0f} runs/s)"
            )
    print(f"peak RSS: {_peak_rss_gib():.2f} GiB")
    if args.command:
        _time_command(args.config)
    scipy = _scipy_loop(plan, args.scipy_runs)
    if args.scipy_runs < 1:
        print("scipy   : skipped (--scipy-runs 0)")
    elif scipy is None:
        print("scipy   : no reference for this robot / scenario")
    else:
        per_run, n, what = scipy
        print(
            f"scipy   : {per_run * 1e3:.1f} ms per run ({1 / per_run:,.1f} runs/s, {n} runs; "
            f"{what}): {plan.num_runs * per_run:,.0f} s extrapolated to the sweep"
        )


if __name__ == "__main__":
    main()
