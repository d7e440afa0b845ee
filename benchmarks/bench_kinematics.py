#!/usr/bin/env python
"""Timing benchmark: batched JAX kinematics (nonholo.simulate under jax.vmap) against a
Python loop of scipy.integrate.solve_ivp on the same model at the same tolerance.

Workload: the three-wheeled robot (``robocar_c80``) along the paper path with N distinct
(R1, R2, speed factor) combinations, R1 ~ U[1.5, 4] m, R2 ~ U[2, 5] m, speed factor
~ U[0.5, 1.5] scaling the speeds of the paper profile (knot times kept), sampled at
ts = linspace(0, 40, 401) s (``--samples``) with a fixed seed. Each run produces the full
kinematics: the geometry ODE in the distance sigma travelled by A, then per sample v, a,
sigma, the generalised coordinates q, their first and second time derivatives, wheel speeds
and the points A, E and wheel 4.

- JAX: ``eqx.filter_jit(jax.vmap(nh.simulate ...))`` with diffrax Dopri8 and a PID
  controller; all N runs in one call by default, or in fixed-size chunks (``--chunk``; the
  last chunk is padded so that nothing recompiles). The compile time (trace + lower + XLA
  compile, timed through the AOT ``.lower().compile()`` API) is reported apart from the
  first execution; the run time is the median of ``--repeats`` further calls over all N
  runs, each ended with ``block_until_ready``.
- scipy: ``solve_ivp(method="DOP853")`` at the same rtol/atol, one run at a time, with the
  vector field written in plain numpy/math (path heading of the paper path in closed
  form), and the same per-sample outputs computed in numpy (rates = f(y) v,
  accelerations = (J_f f)(y) v^2 + f(y) a, wheel speeds, points). Only a subset of the runs
  (``--scipy-runs``, median of ``--scipy-repeats`` passes) is timed and runs/s is
  extrapolated; the same subset is checked against JAX (max abs differences of gamma,
  phi, their rates, phi_ddot and the wheel speeds), and the first 4 runs of both against
  a scipy DOP853 solve at rtol = atol = 1e-12 (each solver's own error).

Run: ``python benchmarks/bench_kinematics.py [--n 4096] [--chunk N] [--rtol 1e-8] [--samples 401]``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import resource
import statistics
import time

import numpy as np


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _cores() -> str:
    logical = os.cpu_count()
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        usable = logical
    return f"{usable} usable / {logical} logical"


def _peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # Linux: KiB


# ----------------------------------------------------------------------------------------
# Parameters of the workload
# ----------------------------------------------------------------------------------------
T_KNOTS = np.array([0.0, 5.0, 18.5, 21.5, 30.0, 37.5, 40.0])
V_KNOTS = np.array([0.0, 0.5, 0.5, 1.0, 1.0, 0.0, 0.0])
TS = np.linspace(0.0, 40.0, 401)
S1, S2, S3 = 1.75, 6.439, 8.0


def sample_parameters(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    R1 = rng.uniform(1.5, 4.0, n)
    R2 = rng.uniform(2.0, 5.0, n)
    fac = rng.uniform(0.5, 1.5, n)
    return R1, R2, fac


# ----------------------------------------------------------------------------------------
# scipy reference: the same model in plain numpy
# ----------------------------------------------------------------------------------------
def pwl_profile(t_knots, v_knots, t):
    """v, a, sigma of a piecewise-linear speed profile at times t (held constant outside)."""
    t = np.asarray(t, dtype=float)
    dt = np.diff(t_knots)
    slope = np.diff(v_knots) / dt
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (v_knots[:-1] + v_knots[1:]) * dt)])
    idx = np.clip(np.searchsorted(t_knots, t, side="right") - 1, 0, len(t_knots) - 2)
    tau = np.clip(t - t_knots[idx], 0.0, dt[idx])
    v = v_knots[idx] + slope[idx] * tau
    a = np.where((t >= t_knots[0]) & (t < t_knots[-1]), slope[idx], 0.0)
    sigma = cum[idx] + v_knots[idx] * tau + 0.5 * slope[idx] * tau**2
    sigma = np.where(t > t_knots[-1], cum[-1] + v_knots[-1] * (t - t_knots[-1]), sigma)
    v = np.where(t > t_knots[-1], v_knots[-1], v)
    return v, a, sigma


class PaperPathHeading:
    """Heading and curvature of the paper path (line S1, left arc R1 90 deg, line S2, right
    arc R2 90 deg, line S3) as functions of the arc length s; constant beyond the ends."""

    def __init__(self, R1: float, R2: float):
        q = 0.5 * math.pi
        self.R1, self.R2 = R1, R2
        self.b1 = S1
        self.b2 = S1 + R1 * q
        self.b3 = self.b2 + S2
        self.b4 = self.b3 + R2 * q

    def heading(self, s: float) -> float:
        if s < self.b1:
            return 0.0
        if s < self.b2:
            return (s - self.b1) / self.R1
        if s < self.b3:
            return 0.5 * math.pi
        if s < self.b4:
            return 0.5 * math.pi - (s - self.b3) / self.R2
        return 0.0

    def curvature(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s)
        k = np.zeros_like(s)
        k = np.where((s >= self.b1) & (s < self.b2), 1.0 / self.R1, k)
        k = np.where((s >= self.b3) & (s < self.b4), -1.0 / self.R2, k)
        return k

    def heading_array(self, s: np.ndarray) -> np.ndarray:
        return np.array([self.heading(float(x)) for x in np.ravel(s)]).reshape(np.shape(s))


def make_rhs(l: float, k: float, r: float, path: PaperPathHeading):
    """dy/dsigma for y = [s_E, x_A, y_A, gamma, alpha_4, psi, phi] (three-wheel robot)."""
    heading = path.heading
    inv_r = 1.0 / r

    def rhs(sigma, y):
        s, gamma, phi = y[0], y[3], y[6]
        delta = heading(s) - gamma - phi
        cos_phi = math.cos(phi)
        tan_phi = math.tan(phi)
        gamma_s = tan_phi / l
        return np.array(
            [
                1.0 / (cos_phi * math.cos(delta)),
                math.cos(gamma),
                math.sin(gamma),
                gamma_s,
                inv_r / cos_phi,
                inv_r,
                math.tan(delta) / (k * cos_phi) - gamma_s,
            ]
        )

    return rhs


def scipy_run(robot_p: dict, R1: float, R2: float, fac: float, rtol: float, atol: float):
    """One run of the numpy/scipy reference: the same outputs as nonholo.simulate."""
    from scipy.integrate import solve_ivp

    l, k, r, l2 = robot_p["l"], robot_p["k"], robot_p["r"], robot_p["l2"]
    path = PaperPathHeading(R1, R2)
    rhs = make_rhs(l, k, r, path)
    v, a, sigma = pwl_profile(T_KNOTS, V_KNOTS * fac, TS)
    # solve_ivp wants strictly increasing t_eval: the profile rests at the start/end, so
    # integrate to the distinct distances and map back.
    sig_u, inverse = np.unique(sigma, return_inverse=True)
    y0 = np.array([0.0, -(l + k), 0.0, 0.0, 0.0, 0.0, 0.0])
    t1 = max(sig_u[-1], 1e-6)
    sol = solve_ivp(rhs, (0.0, t1), y0, method="DOP853", t_eval=sig_u, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    y = sol.y.T[inverse]  # (n, 7)
    s, gamma, phi = y[:, 0], y[:, 3], y[:, 6]
    # First derivatives in sigma, f(y), vectorised over samples.
    theta = path.heading_array(s)
    delta = theta - gamma - phi
    cp, tp, cd, td = np.cos(phi), np.tan(phi), np.cos(delta), np.tan(delta)
    gs = tp / l
    ones = np.ones_like(s)
    f = np.stack(
        [
            1.0 / (cp * cd),
            np.cos(gamma),
            np.sin(gamma),
            gs,
            1.0 / (r * cp),
            ones / r,
            td / (k * cp) - gs,
        ],
        axis=1,
    )
    # Second derivatives in sigma, (J_f f)(y).
    phi_s, gam_s, s_s = f[:, 6], f[:, 3], f[:, 0]
    delta_s = path.curvature(s) * s_s - gam_s - phi_s
    sec2p, sec2d = 1.0 / cp**2, 1.0 / cd**2
    f2 = np.stack(
        [
            f[:, 0] * (tp * phi_s + td * delta_s),
            -np.sin(gamma) * gam_s,
            np.cos(gamma) * gam_s,
            sec2p * phi_s / l,
            tp / cp * phi_s / r,
            0.0 * ones,
            sec2d * delta_s / (k * cp) + td * tp / cp * phi_s / k - sec2p * phi_s / l,
        ],
        axis=1,
    )
    zd = f * v[:, None]
    zdd = f2 * v[:, None] ** 2 + f * a[:, None]
    q, qd, qdd = y[:, 1:], zd[:, 1:], zdd[:, 1:]
    ratio = l2 / r
    omega = np.stack([qd[:, 4] - ratio * qd[:, 2], qd[:, 4] + ratio * qd[:, 2], qd[:, 3]], axis=1)
    p_A = q[:, 0:2]
    p_S = p_A + l * np.stack([np.cos(q[:, 2]), np.sin(q[:, 2])], axis=1)
    p_E = p_S + k * np.stack([np.cos(q[:, 2] + q[:, 5]), np.sin(q[:, 2] + q[:, 5])], axis=1)
    out = dict(
        t=TS,
        sigma=sigma,
        v_A=v,
        a_A=a,
        s_E=s,
        s_E_d=zd[:, 0],
        q=q,
        qd=qd,
        qdd=qdd,
        omega=omega,
        p_A=p_A,
        p_E=p_E,
        p_4=p_S,
    )
    return out, sol.nfev


# ----------------------------------------------------------------------------------------
# main
# ----------------------------------------------------------------------------------------
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=4096, help="number of runs (default 4096)")
    ap.add_argument(
        "--chunk", type=int, default=None, help="JAX batch size; default: all N in one call"
    )
    ap.add_argument("--rtol", type=float, default=1e-8, help="rtol = atol for both (1e-8)")
    ap.add_argument("--repeats", type=int, default=3, help="timed JAX calls after the first")
    ap.add_argument("--scipy-runs", type=int, default=64, help="scipy runs timed (64)")
    ap.add_argument(
        "--scipy-repeats", type=int, default=3, help="passes over the scipy subset (median)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples", type=int, default=401,
                    help="samples per run on 0 .. 40 s (401; a time series at 10 ms: 4001)")
    args = ap.parse_args()
    if args.samples < 2:
        ap.error("--samples must be at least 2")
    global TS
    TS = np.linspace(0.0, 40.0, args.samples)
    if min(args.n, args.repeats, args.scipy_runs, args.scipy_repeats) < 1 or (
        args.chunk is not None and args.chunk < 1
    ):
        ap.error("--n, --chunk, --repeats, --scipy-runs and --scipy-repeats must be positive")

    import diffrax
    import equinox as eqx
    import jax
    import scipy

    import nonholo as nh

    rtol = atol = args.rtol
    n = args.n
    chunk = n if args.chunk is None else min(args.chunk, n)
    n_chunks = -(-n // chunk)
    n_scipy = min(args.scipy_runs, n)

    print("== bench_kinematics: geometry + motion, paper path, three-wheel robot (robocar_c80)")
    print(
        f"machine : {_cpu_model()}, {_cores()} cores, {platform.machine()}, "
        f"Linux {platform.release()}"
    )
    print(
        f"software: python {platform.python_version()}, jax {jax.__version__} "
        f"({jax.default_backend()}, {jax.devices()[0].device_kind}), diffrax "
        f"{diffrax.__version__}, equinox {eqx.__version__}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}, x64={jax.config.jax_enable_x64}"
    )
    print(
        f"workload: N={n} runs, R1~U[1.5,4] m, R2~U[2,5] m, speed factor~U[0.5,1.5] "
        f"(seed {args.seed}); {TS.size} samples on 0..40 s; rtol=atol={rtol:g}"
    )
    print(
        f"JAX     : diffrax Dopri8 + PIDController, jit(vmap(simulate)), "
        f"{n_chunks} chunk(s) of {chunk}" + (" (last one padded)" if n % chunk else "")
    )
    print(
        f"scipy   : solve_ivp DOP853, Python loop, {n_scipy} of {n} runs timed, runs/s extrapolated"
    )
    print()

    robot = nh.robocar_c80()
    settings = nh.SolverSettings(rtol=rtol, atol=atol)
    R1, R2, fac = sample_parameters(n, args.seed)

    def one_run(robot, ts, settings, r1, r2, f):
        profile = nh.KnotProfile(t=T_KNOTS, v=V_KNOTS * f)
        scenario = nh.Scenario(nh.paper_path(R1=r1, R2=r2), profile)
        return nh.simulate(robot, scenario, ts, settings)

    @eqx.filter_jit
    def batch(robot, ts, settings, r1, r2, f):
        vrun = jax.vmap(one_run, in_axes=(None, None, None, 0, 0, 0))
        return vrun(robot, ts, settings, r1, r2, f)

    # Chunks of fixed size; the tail is padded with copies of the first run's parameters.
    pad = n_chunks * chunk - n
    P = [np.concatenate([x, np.full(pad, x[0])]).reshape(n_chunks, chunk) for x in (R1, R2, fac)]
    ts_j = jax.numpy.asarray(TS)
    chunks = [tuple(jax.numpy.asarray(p[i]) for p in P) for i in range(n_chunks)]

    def run_all():
        outs = []
        for c in chunks:
            outs.append(batch(robot, ts_j, settings, *c))
        jax.block_until_ready(outs)
        return outs

    # First call, split with the AOT API: trace + lower, XLA compile (one chunk shape), then
    # the first execution of all chunks through the ordinary jitted call (which hits the
    # compilation cache: compare its time with the steady run time below).
    t0 = time.perf_counter()
    lowered = batch.lower(robot, ts_j, settings, *chunks[0])
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    outs = run_all()
    t3 = time.perf_counter()
    trace_s, compile_s, first_run_s = t1 - t0, t2 - t1, t3 - t2
    first_call = t3 - t0

    times = []
    for _ in range(args.repeats):
        s = time.perf_counter()
        outs = run_all()
        times.append(time.perf_counter() - s)
    run_s = statistics.median(times)

    ok = np.concatenate([np.asarray(o.ok) for o in outs])[:n]
    steps = np.concatenate([np.asarray(o.num_steps) for o in outs])[:n]
    gamma_j = np.concatenate([np.asarray(o.coord("gamma")) for o in outs])[:n]
    phi_j = np.concatenate([np.asarray(o.coord("phi")) for o in outs])[:n]
    gd_j = np.concatenate([np.asarray(o.rate("gamma")) for o in outs])[:n]
    pd_j = np.concatenate([np.asarray(o.rate("phi")) for o in outs])[:n]
    pdd_j = np.concatenate([np.asarray(o.accel("phi")) for o in outs])[:n]
    om_j = np.concatenate([np.asarray(o.omega) for o in outs])[:n]
    del outs

    # scipy loop over the first n_scipy runs.
    rp = {name: float(getattr(robot, name)) for name in ("l", "k", "r", "l2")}
    scipy_run(rp, R1[0], R2[0], fac[0], rtol, atol)  # warm-up (imports)
    scipy_times = []
    for _ in range(args.scipy_repeats):
        ref, nfev = [], []
        s = time.perf_counter()
        for i in range(n_scipy):
            out, nf = scipy_run(rp, R1[i], R2[i], fac[i], rtol, atol)
            ref.append(out)
            nfev.append(nf)
        scipy_times.append(time.perf_counter() - s)
    scipy_s = statistics.median(scipy_times)  # one pass over the n_scipy runs

    # Each solver's own error on a few runs, against scipy DOP853 at rtol = atol = 1e-12.
    n_tight = min(4, n_scipy)
    tight = [scipy_run(rp, R1[i], R2[i], fac[i], 1e-12, 1e-12)[0] for i in range(n_tight)]
    iq = {name: i for i, name in enumerate(robot.coordinate_names)}
    cols = [iq["gamma"], iq["phi"]]
    tq = np.stack([t["q"][:, cols] for t in tight])
    err_jax = float(np.max(np.abs(np.stack([gamma_j[:n_tight], phi_j[:n_tight]], -1) - tq)))
    err_sci = float(np.max(np.abs(np.stack([r["q"][:, cols] for r in ref[:n_tight]]) - tq)))

    def maxdiff(jax_arr, key, col=None):
        ref_arr = np.stack([r[key] if col is None else r[key][:, col] for r in ref])
        return float(np.max(np.abs(jax_arr[:n_scipy] - ref_arr)))

    d_gamma = maxdiff(gamma_j, "q", iq["gamma"])
    d_phi = maxdiff(phi_j, "q", iq["phi"])
    d_gd = maxdiff(gd_j, "qd", iq["gamma"])
    d_pd = maxdiff(pd_j, "qd", iq["phi"])
    d_pdd = maxdiff(pdd_j, "qdd", iq["phi"])
    d_om = float(np.max(np.abs(om_j[:n_scipy] - np.stack([r["omega"] for r in ref]))))

    jax_rps = n / run_s
    scipy_rps = n_scipy / scipy_s
    w = 44
    print(f"{'':{w}s} {'JAX vmap':>14s} {'scipy loop':>14s}")
    print(f"{'runs timed':{w}s} {n:>14d} {n_scipy:>14d}")
    print(f"{'first call, total [s]':{w}s} {first_call:>14.2f} {'-':>14s}")
    print(f"{'  trace + lower [s]':{w}s} {trace_s:>14.2f} {'-':>14s}")
    print(f"{'  XLA compile [s]':{w}s} {compile_s:>14.2f} {'-':>14s}")
    print(f"{'  first execution, all N [s]':{w}s} {first_run_s:>14.3f} {'-':>14s}")
    print(
        f"{'compile time (trace + lower + compile) [s]':{w}s} {trace_s + compile_s:>14.2f} "
        f"{'-':>14s}"
    )
    print(
        f"{f'run time, all N (median of {args.repeats}) [s]':{w}s} {run_s:>14.3f} "
        f"{scipy_s / n_scipy * n:>14.1f}  (scipy: extrapolated, median of "
        f"{args.scipy_repeats} passes)"
    )
    print(f"{'  individual JAX repeats [s]':{w}s} {' '.join(f'{x:.3f}' for x in times)}")
    print(
        f"{f'  individual scipy passes, {n_scipy} runs [s]':{w}s} "
        f"{' '.join(f'{x:.3f}' for x in scipy_times)}"
    )
    print(f"{'time per run [ms]':{w}s} {1e3 * run_s / n:>14.3f} {1e3 * scipy_s / n_scipy:>14.2f}")
    print(f"{'runs per second':{w}s} {jax_rps:>14.1f} {scipy_rps:>14.1f}")
    print(f"{'speed-up JAX / scipy':{w}s} {jax_rps / scipy_rps:>14.1f}x")
    print(
        f"{'JAX solver steps per run, mean / max':{w}s} "
        f"{f'{steps.mean():.1f} / {steps.max()}':>14s} {'-':>14s}"
    )
    print(
        f"{'scipy RHS evaluations per run, mean / max':{w}s} {'-':>14s} "
        f"{f'{np.mean(nfev):.0f} / {np.max(nfev)}':>14s}"
    )
    print(f"{'all runs ok':{w}s} {str(bool(ok.all())):>14s} {'True':>14s}")
    if not ok.all():
        bad = np.flatnonzero(~ok)
        print(f"  JAX runs NOT ok: {bad.size}; first ones (index: R1, R2, factor, steps):")
        for i in bad[:5]:
            print(f"    {i}: {R1[i]!r}, {R2[i]!r}, {fac[i]!r}, {steps[i]}")
    print(f"{'peak RSS of the process [GiB]':{w}s} {_peak_rss_gib():>14.2f}")
    print()
    print(
        f"agreement JAX vs scipy over the {n_scipy} scipy runs x {TS.size} samples "
        f"(max abs difference):"
    )
    print(
        f"  gamma {d_gamma:.2e} rad   phi {d_phi:.2e} rad   gamma_dot {d_gd:.2e} rad/s   "
        f"phi_dot {d_pd:.2e} rad/s"
    )
    print(f"  phi_ddot {d_pdd:.2e} rad/s^2   omega (wheels 2,3,4) {d_om:.2e} rad/s")
    print(
        f"each solver's own error, max |gamma, phi| over runs 0..{n_tight - 1} vs scipy "
        f"DOP853 at rtol=atol=1e-12:"
    )
    print(f"  JAX {err_jax:.2e} rad   scipy {err_sci:.2e} rad")
    print()
    print("notes: compile time covers one chunk shape (every chunk has the same shape), and the")
    print("       run time excludes it. JAX (XLA CPU) may use every core; the scipy loop is")
    print("       single-threaded Python. Under vmap all runs of a chunk step in lockstep until")
    print("       the slowest is done (max steps). Both produce the same per-sample outputs")
    print("       (v, a, sigma, s_E, q, qd, qdd, wheel speeds, points A/E/4) at "
          f"{TS.size} samples.")


if __name__ == "__main__":
    main()
