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
# # 01: Reproducing the paper's simulations
#
# **Question.** Do this project's models, with the paper's parameters (Table 1 for the
# Robocar C80, documented assumptions for the Pioneer 2-DX) and its reconstructed scenario,
# reproduce the curves of the paper's Figs. 5-8 and the values its text reports?
#
# **Equations.** The sensor point E is kept on the guide path. For the three-wheeled robot
# (rear axle midpoint A, steering axis at distance $l$, sensor at $k$ ahead of the steered
# wheel), with $\delta = \theta_p(s) - \gamma - \varphi$:
#
# $$\dot\gamma = \frac{v \tan\varphi}{l},\qquad
#   \dot s = \frac{v}{\cos\varphi\cos\delta},\qquad
#   \dot\varphi = \frac{v\tan\delta}{k\cos\varphi} - \frac{v\tan\varphi}{l},$$
#
# wheel speeds $(v \mp \dot\gamma\, l_2)/r$ and $v / (r\cos\varphi)$. For the two-wheeled
# robot, with $\theta = \theta_p(s) - \gamma$: $\dot s = v/\cos\theta$,
# $\dot\gamma = v\tan\theta / l_1$. The moments come from Lagrange's equations with
# multipliers for the no-slip constraints $A(q)\,\dot q = 0$,
#
# $$\frac{d}{dt}\frac{\partial T}{\partial \dot q} - \frac{\partial T}{\partial q}
#   = Q + A(q)^\top \lambda ,$$
#
# solved at every sample for the drive and steering moments and the multipliers (the ground
# forces); the motor side is the moment over the gear ratio, $M_{NS} = M_n / i_N$. The
# no-slip limit of each wheel contact is $\mu N$ with its static normal load $N$.

# %%
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import nonholo as nh
from nonholo import plotting, run, run_dataset

nh.use_compilation_cache()  # compiled programs kept on disk: a second run reads them back

start = time.perf_counter()
t = jnp.linspace(0.0, 40.0, 4001)  # the paper's 40 s run at dt = 10 ms
scenario = nh.paper_scenario()
runs = {}
for kind in ("three_wheel", "two_wheel"):
    robot = nh.robot_preset(kind)
    result = eqx.filter_jit(run)(robot, scenario, t, nh.PRECISE)
    runs[kind] = (robot, result, run_dataset(result, robot, "paper"))
    print(kind, nh.STATUS[int(result.summary.status)])
print(f"solved both robots in {time.perf_counter() - start:.1f} s (compile included)")

# %% [markdown]
# ## Fig. 5: the guide path and the traces of the robot's points

# %%
c80, res3, ds3 = runs["three_wheel"]
p2dx, res2, ds2 = runs["two_wheel"]
plotting.path_figure(ds3, scenario.path, c80)

# %% [markdown]
# ## Figs. 6 and 7: kinematics of the three- and the two-wheeled robot

# %%
plotting.kinematics_figure(ds3, c80)

# %%
plotting.kinematics_figure(ds2, p2dx)

# %% [markdown]
# ## Fig. 8: drive motor torque, multipliers and friction against the limits $\mu N$

# %%
plotting.loads_figure(ds3, c80)

# %% [markdown]
# ## This project's values against the paper's
#
# Each value is read off the run above at the instants the paper names. A few remarks on
# how to read the table:
#
# - The two-wheeled robot's sensor distance $l_1$ is not given in the paper; it was chosen
#   so that the frame-rate plateau on the first arc matches, so that row is a fit rather
#   than a prediction.
# - The paper's printed equations contain slips (a transposed ratio in one inertia term, a
#   sign and misplaced moments in the equations of motion, $\tan\gamma$ printed for
#   $\tan\varphi$); the models here were derived afresh, not copied from the print.
# - The paper's text gives 0.324 rad/s for the frame rate on the second arc, but its own
#   wheel speeds imply about 0.344 rad/s, which is what these models give.
# - The paper's peak friction forces (971 N and 808 N) cannot be obtained from its own
#   parameters with any consistent model, so they are not in the table and nothing is tuned
#   to them.


# %%
def at(ds, name, t0, t1, how="max"):
    sel = ds[name].sel(t=slice(t0, t1)).values
    return float({"max": np.max, "min": np.min, "mean": np.mean}[how](sel))


rows = [
    ("wheel speed on S1 at 0.5 m/s [rad/s]", 3.33, at(ds3, "omega_2", 5.2, 5.8, "mean")),
    ("wheel speed on S2 at 1.0 m/s [rad/s]", 6.66, at(ds3, "omega_2", 21.8, 22.2, "mean")),
    ("peak frame rate on A1 [rad/s]", 0.263, at(ds3, "gamma_dot", 6.0, 18.0)),
    ("peak steering angle on A1 [rad]", 0.353, at(ds3, "phi", 6.0, 18.0)),
    ("two-wheeled: frame-rate plateau on A1 [rad/s]", 0.251, at(ds2, "gamma_dot", 10.0, 14.0,
                                                                "mean")),
    ("M_NS accelerating 0 -> 0.5 m/s [N m]", 3.74, at(ds3, "drive_motor_torque", 0.5, 4.5,
                                                       "mean")),
    ("M_NS at constant speed on a straight [N m]", 3.39, at(ds3, "drive_motor_torque", 5.2, 5.8,
                                                             "mean")),
    ("M_NS accelerating 0.5 -> 1.0 m/s [N m]", 3.97, at(ds3, "drive_motor_torque", 18.6, 21.4)),
    ("M_NS braking [N m]", 2.92, at(ds3, "drive_motor_torque", 30.5, 37.0, "mean")),
    ("friction limit mu N on 2z = 2 + 3 [N]", 1024.2,
     float(ds3.friction_limit_2[0] + ds3.friction_limit_3[0])),
    ("friction limit mu N on wheel 4 [N]", 1008.5, float(ds3.friction_limit_4[0])),
]
print(f"{'quantity':48s} {'paper':>9s} {'here':>9s} {'diff':>7s}")
for name, paper, here in rows:
    print(f"{name:48s} {paper:9.4g} {here:9.4g} {100 * (here / paper - 1):+6.1f}%")
print(f"\nnotebook ran in {time.perf_counter() - start:.1f} s")
