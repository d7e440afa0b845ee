# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 04: Design sensitivities and small design optimisations
#
# **Question.** Which design parameters move the motor torques, the energy and the wheels'
# slip ratios most, per percent of change, for both robots on the paper's scenario? And can a
# gradient-based search shorten the Robocar C80's travel time while every wheel keeps a
# margin to slipping and the drive motor stays within its torque and speed limits? And which
# gear ratio gives the C80 the shortest time-optimal slip-safe run under those motor limits?
#
# **Equations.** For a metric $J$ and a parameter $\theta$, the gradient
# $\partial J / \partial \theta$ and the elasticity
#
# $$\varepsilon = \frac{\partial \ln J}{\partial \ln \theta}
#   = \frac{\theta}{J}\frac{\partial J}{\partial \theta},$$
#
# both by automatic differentiation through the whole run, the kinematic ODE solve included
# (`nonholo.sensitivities`; forward mode, one tangent per parameter). The design problems, in
# log variables $u = \ln(\theta/\theta_0)$ with a logarithmic barrier (`nonholo.design`):
#
# $$\min_u\; \frac{1}{K}\sum_k \frac{J_k(u)}{J_k(0)} - \mu_b \sum_i \ln\bigl(-g_i(u)\bigr),
#   \qquad g = \Bigl(\frac{\rho_w}{0.9} - 1,\; \frac{\tau_m}{\tau_{\max}} - 1,\;
#   \frac{i_N\,\omega_{\max}}{\omega_{m,\max}} - 1,\; \dots\Bigr) \le 0,$$
#
# with $J_k$ the objective (the travel time $T$ for the C80, the two wheel motors' RMS
# torques for the Pioneer), $\rho_w$ each wheel's peak slip ratio, $\tau_m$ each limited
# motor's peak torque, $i_N \omega_{\max}$ the largest drive motor speed, and box bounds.

# %%
import time

import matplotlib.pyplot as plt
import numpy as np

import nonholo as nh
from nonholo import design
from nonholo import sensitivities as sens
from nonholo.fastest import fastest_profile

nh.use_compilation_cache()  # compiled programs kept on disk: a second run reads them back

start = time.perf_counter()
settings = nh.SolverSettings(rtol=1e-8, atol=1e-8)
scenario = nh.paper_scenario()


def elasticity_plot(ds, title):
    """Grouped bars: one group per metric, one bar per parameter."""
    el = ds.elasticity.values
    fig, ax = plt.subplots(figsize=(8, 3.2))
    width = 0.8 / el.shape[1]
    for j, p in enumerate(ds.parameter.values):
        ax.bar(np.arange(el.shape[0]) + (j - (el.shape[1] - 1) / 2) * width, el[:, j],
               width, label=str(p))  # fmt: skip
    ax.set_xticks(np.arange(el.shape[0]), ds.metric.values, rotation=20, ha="right")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylabel("elasticity d ln J / d ln theta")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    return fig


# %% [markdown]
# ## Three-wheeled robot (Robocar C80)
#
# The wheel radius changes the geometry (the wheels' spin), so the Jacobian goes through the
# ODE solve; the others (mass, gear ratio, steering resistance, speed scale) do not.

# %%
c80 = nh.robocar_c80()
ds3 = sens.sensitivities(
    c80, scenario,
    ["peak_drive_motor_torque", "rms_drive_motor_torque", "peak_steer_torque", "energy",
     "peak_slip_ratio_2", "peak_slip_ratio_4"],
    ["robot.m1", "robot.i_N", "robot.r", "robot.M_o", "profile.speed_scale"],
    dt=0.2, settings=settings,
)  # fmt: skip
print(ds3.attrs)
elasticity_plot(ds3, "Robocar C80 on the paper's scenario")
ds3.elasticity.to_pandas().round(4)

# %% [markdown]
# Which parameter moves each metric most, per percent:


# %%
def strongest(ds):
    for m in ds.metric.values:
        el = ds.elasticity.sel(metric=m)
        p = str(el.parameter.values[int(np.nanargmax(np.abs(el.values)))])
        print(f"{m:26s} {p:22s} elasticity {float(el.sel(parameter=p)):+.3f}")


strongest(ds3)

# %% [markdown]
# ## Two-wheeled robot (Pioneer 2-DX)
#
# Here no parameter changes the geometry (body mass, position of its centre of gravity along
# the axis, gear ratio, yaw inertia, speed scale), so the geometry is solved once and only the
# dynamics are differentiated: a quicker compile. (Its track and wheel radius go through the
# solve like the C80's wheel radius: `nonholo.design` optimises them, see the end.)

# %%
p2dx = nh.pioneer_2dx()
ds2 = sens.sensitivities(
    p2dx, scenario,
    ["peak_motor_torque_2", "rms_motor_torque_2", "rms_motor_torque_3", "energy",
     "peak_slip_ratio_2", "peak_slip_ratio_4"],
    ["robot.m1", "robot.h", "robot.i_N", "robot.I_z1", "profile.speed_scale"],
    dt=0.2, settings=settings,
)  # fmt: skip
print(ds2.attrs)
elasticity_plot(ds2, "Pioneer 2-DX on the paper's scenario")
strongest(ds2)
ds2.elasticity.to_pandas().round(4)

# %% [markdown]
# ## Design 1: gear ratio, wheel radius and speed scale of the C80, for the travel time
#
# Limits: peak slip ratio 0.9 on every wheel, drive motor torque 4.5 N m, drive motor speed
# 480 rad/s (the paper's design runs at 3.97 N m and about 420 rad/s), and a wheel radius
# between 0.10 and 0.20 m (without a bound the search grows the wheels, whose larger radius
# lowers the motor speed, to beyond 0.35 m).


# %%
def report(problem, result):
    names = design.constraint_names(problem)
    print(f"{'':30s} {'start':>11s} {'optimum':>11s}")
    for p, a, b in zip(problem.params, result.theta0, result.theta, strict=True):
        print(f"{p:30s} {a:11.5g} {b:11.5g}")
    for m, a, b in zip(problem.objective, result.objective0, result.objective, strict=True):
        print(f"{m:30s} {a:11.5g} {b:11.5g}")
    for n, a, b in zip(names, result.g0, result.g, strict=True):
        print(f"g: {n:27s} {a:11.3g} {b:11.3g}")
    print(result.num_steps, "BFGS steps:", result.result)
    # A fresh run of the optimum, evaluated apart from the optimiser:
    J, T, g, ok = design.check(problem, result.theta)
    print(f"fresh run: objective {np.round(J, 6)}, travel time {T:.3f} s, run ok {ok}, "
          f"constraints met: {bool(np.all(g <= 0))}")
    fig, ax = plt.subplots(figsize=(8, 2.8))
    x = np.arange(len(names))
    ax.bar(x - 0.2, np.asarray(result.g0) + 1.0, 0.4, label="start")
    ax.bar(x + 0.2, np.asarray(result.g) + 1.0, 0.4, label="optimum")
    ax.axhline(1.0, color="r", lw=1.0, label="limit")
    ax.set_xticks(x, names, rotation=20, ha="right", fontsize=7)
    ax.set_ylabel("value / limit")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


problem3 = design.DesignProblem(
    c80, scenario, ("robot.i_N", "robot.r", "profile.speed_scale"),
    slip_limit=0.9, torque_limits={"drive_motor_torque": 4.5}, motor_speed_limit=480.0,
    dt=0.2, settings=settings, bounds={"robot.r": (0.10, 0.20)},
)  # fmt: skip
result3 = design.optimise(problem3, max_steps=15)
report(problem3, result3)

# %% [markdown]
# ## Design 2, for the Pioneer: track and wheel radius
#
# The same machinery optimises the two-wheeled robot's half track `robot.l2` and wheel
# radius `robot.r` for the mean of its wheel motors' RMS torques, under slip, motor torque and
# speed limits and bounds on the track (a smaller wheel needs less torque but spins the motor
# faster; a wider track lowers the wheel forces that turn the robot but speeds up the outer
# wheel on the arcs). It takes another half-minute to compile, so it is not run here:
# `report(problem2, design.optimise(problem2, max_steps=15))` runs it
# (tests/test_sensitivities.py checks its optimum with a fresh run).

# %%
problem2 = design.DesignProblem(
    p2dx, scenario, ("robot.l2", "robot.r"),
    slip_limit=0.9, torque_limits={"motor_torque_2": 0.006, "motor_torque_3": 0.006},
    motor_speed_limit=520.0, dt=0.2, settings=settings,
    objective=("rms_motor_torque_2", "rms_motor_torque_3"), bounds={"robot.l2": (0.12, 0.25)},
)  # fmt: skip
print(design.constraint_names(problem2))

# %% [markdown]
# ## Design 3, for time: the C80's gear ratio for its fastest slip-safe profile
#
# Design 1 shortens one given profile played faster. Here the profile is the fastest
# slip-safe one for each design (`nonholo.fastest`: every wheel within mu N, the drive motor
# within 4 N m and 800 rad/s, found by the search itself), and `design.optimise_travel_time`
# chooses the gear ratio $i_N$ that minimises its travel time $T^*$ with dT*/di_N by
# forward-mode differentiation through the search. A larger ratio accelerates harder under
# the torque limit; a smaller one reaches a higher top speed under the speed limit.

# %%
limits = dict(motor_torque_limits=[4.0, np.inf], motor_speed_limits=[800.0, np.inf])
best = design.optimise_travel_time(
    c80, scenario, ["robot.i_N"], {"robot.i_N": (40.0, 120.0)}, settings=settings, n=201,
    **limits,
)  # fmt: skip
print(f"{best.result} in {best.num_steps} steps: i_N {best.theta0[0]:.2f} -> "
      f"{best.theta[0]:.2f}, T* {best.travel_time0:.3f} s -> {best.travel_time:.3f} s")  # fmt: skip

# %% [markdown]
# T* against the gear ratio (each point a fresh search, one compiled program), with the
# optimiser's steps: the optimum is the kink where the speed limit takes over.

# %%
def travel_time(i_N):
    robot = nh.robocar_c80(i_N=float(i_N))
    return float(fastest_profile(robot, scenario, settings, n=201, **limits).travel_time)


ratios = np.linspace(56.0, 90.0, 18)
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot(ratios, [travel_time(i) for i in ratios], "-", label="T*(i_N)")
steps = np.array([(th[0], T) for th, T in best.history])
ax.plot(steps[:, 0], steps[:, 1], "o", ms=4, label="optimiser's steps")
ax.set_xlabel("gear ratio i_N")
ax.set_ylabel("T* (s)")
ax.legend()
plt.show()

# %%
print(f"notebook ran in {time.perf_counter() - start:.1f} s")
