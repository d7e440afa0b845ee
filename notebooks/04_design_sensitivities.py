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
# # 04: Design sensitivities and a small design optimisation
#
# **Question.** Which design parameters move the motor torques, the energy and the wheels'
# slip ratios most, per percent of change, for both robots on the paper's scenario? And can
# a gradient-based search shorten the Robocar C80's travel time while every wheel keeps a
# margin to slipping and the drive motor stays within its torque and speed limits?
#
# **Equations.** For a metric $J$ and a parameter $\theta$, the gradient
# $\partial J / \partial \theta$ and the elasticity
#
# $$\varepsilon = \frac{\partial \ln J}{\partial \ln \theta}
#   = \frac{\theta}{J}\frac{\partial J}{\partial \theta},$$
#
# both by automatic differentiation through the whole run (the kinematic ODE solve
# included, `nonholo.sensitivities`). The design problem, in log variables
# $u = \ln(\theta/\theta_0)$ with a logarithmic barrier (`nonholo.design`):
#
# $$\min_u\; \frac{T(u)}{T_0} - \mu_b \sum_i \ln\bigl(-g_i(u)\bigr),\qquad
#   g = \Bigl(\frac{\rho_w}{0.9} - 1,\; \frac{\tau_{NS}}{\tau_{\max}} - 1,\;
#   \frac{i_N\,\omega_{\max}}{\omega_{m,\max}} - 1\Bigr) \le 0,$$
#
# with $T$ the travel time, $\rho_w$ each wheel's peak slip ratio, $\tau_{NS}$ the peak drive
# motor torque and $i_N \omega_{\max}$ the largest drive motor speed.

# %%
import time

import numpy as np

import nonholo as nh
from nonholo import design
from nonholo import sensitivities as sens

start = time.perf_counter()
settings = nh.SolverSettings(rtol=1e-8, atol=1e-8)
scenario = nh.paper_scenario()

# %% [markdown]
# ## Three-wheeled robot: dynamic parameters and the speed scale (forward mode)
#
# (Kinematic parameters such as the wheel radius go through the ODE solve in reverse mode:
# `nonholo sensitivities` or the design below, where r is a variable.)

# %%
c80 = nh.robocar_c80()
ds3 = sens.sensitivities(
    c80, scenario,
    ["peak_drive_motor_torque", "rms_drive_motor_torque", "energy", "peak_slip_ratio_2",
     "peak_slip_ratio_4"],
    ["robot.m1", "robot.i_N", "robot.I_z1", "robot.M_o", "profile.speed_scale"],
    dt=0.2, settings=settings,
)  # fmt: skip
print(ds3.attrs)
ds3.elasticity.to_pandas().round(4)

# %% [markdown]
# ## Two-wheeled robot: dynamic parameters and the speed scale (forward mode)
#
# No parameter here changes the geometry, so the geometry is solved once and the Jacobian is
# taken in forward mode.

# %%
p2dx = nh.pioneer_2dx()
ds2 = sens.sensitivities(
    p2dx, scenario,
    ["peak_motor_torque_2", "peak_motor_torque_3", "energy", "peak_slip_ratio_2",
     "peak_slip_ratio_3", "peak_slip_ratio_4"],
    ["robot.m1", "robot.h", "robot.i_N", "robot.I_z1", "profile.speed_scale"],
    dt=0.2, settings=settings,
)  # fmt: skip
print(ds2.attrs)
ds2.elasticity.to_pandas().round(4)

# %% [markdown]
# ## Design: gear ratio, wheel radius and speed scale of the C80
#
# Limits: peak slip ratio 0.9 on every wheel, drive motor torque 4.5 N m, drive motor speed
# 480 rad/s (the paper's design runs at 3.97 N m and about 420 rad/s).

# %%
problem = design.DesignProblem(
    c80, scenario, ("robot.i_N", "robot.r", "profile.speed_scale"),
    slip_limit=0.9, torque_limits={"drive_motor_torque": 4.5}, motor_speed_limit=480.0,
    dt=0.2, settings=settings,
)  # fmt: skip
result = design.optimise(problem, max_steps=15)
names = design.constraint_names(problem)
print(f"{'':24s} {'start':>10s} {'optimum':>10s}")
for p, a, b in zip(problem.params, result.theta0, result.theta, strict=True):
    print(f"{p:24s} {a:10.4g} {b:10.4g}")
print(f"{'travel time [s]':24s} {result.travel_time0:10.4g} {result.travel_time:10.4g}")
for n, a, b in zip(names, result.g0, result.g, strict=True):
    print(f"g: {n:21s} {a:10.3g} {b:10.3g}")
print(result.num_steps, "BFGS steps,", result.result)

# %% [markdown]
# A fresh run of the optimum, evaluated apart from the optimiser:

# %%
T, g, ok = design.check(problem, result.theta)
print(f"travel time {T:.3f} s, run ok {ok}, constraints met: {bool(np.all(g <= 0))}")
print(f"\nnotebook ran in {time.perf_counter() - start:.1f} s")
