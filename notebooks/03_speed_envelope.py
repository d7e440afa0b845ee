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
# # 03: The slip-safe speed envelope and the fastest slip-safe profile
#
# **Question.** How fast can the Robocar C80 drive the paper's path on a floor of friction
# $\mu$ without any wheel slipping, as the first arc's radius $R_1$ changes; which wheel
# binds; and how much faster than the scaled paper profile is the fastest profile that never
# slips?
#
# **Equations.** Playing the paper's profile $c$ times as fast, $v_c(t) = c\,v(ct)$, leaves
# the path and the samples' distances unchanged and multiplies $\dot q$ by $c$ and $\ddot q$
# by $c^2$, so each sample's friction vector and normal load are affine in $x = c^2$:
# $F_w = F_0 + x F_1$, $N_w = N_0 + x N_1$. The wheel slips where
#
# $$q(x) = |F_0 + x F_1|^2 - \mu^2 (N_0 + x N_1)^2$$
#
# crosses zero upwards; the envelope $v^* = \sqrt{x^*}$ takes the first such root over all
# samples and wheels (the closed form; $\mu$ enters only $q$, so a whole friction axis costs
# one set of coefficients). The fastest profile lets the speed vary freely along the
# distance $\sigma$ of A: with $u = v^2$ and $a = \tfrac12\,du/d\sigma$ the loads are affine
# in $(u, a)$, each wheel's condition $|F_w| \le \mu N_w$ is a cone, and a backward and a
# forward pass over a grid in $\sigma$ give the time-optimal profile under the
# maximum-velocity curve $u_{max}(\sigma)$.

# %%
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import nonholo as nh
from nonholo import run, solve_path_geometry, speed_family
from nonholo.envelope import ENVELOPE_STATUS, affine_loads, closed_form_envelope
from nonholo.fastest import fastest_profile
from nonholo.params import apply

nh.use_compilation_cache()  # compiled programs kept on disk: a second run reads them back

start = time.perf_counter()
settings = nh.SolverSettings(rtol=1e-10, atol=1e-10)
robot0, paper = nh.robocar_c80(), nh.paper_scenario()
t = jnp.linspace(0.0, paper.profile.duration, 401)  # 0.1 s at scale 1
radii = jnp.linspace(1.0, 5.0, 9)
mus = jnp.linspace(0.1, 0.8, 8)


@jax.jit
def envelope_grid(radii, mus):
    def per_radius(radius):
        robot, sc = apply(robot0, paper, {"path.segments.1.radius": radius})
        end = sc.profile.distance(sc.profile.duration) * (1 + 1e-12)
        geometry = solve_path_geometry(robot, sc.path, end, settings)
        affine = affine_loads(robot, speed_family(robot, sc, geometry, t))
        return jax.vmap(lambda mu: closed_form_envelope(affine, mu, 0.05, 5.0))(mus)

    return jax.lax.map(per_radius, radii)


cf = envelope_grid(radii, mus)
v_star = np.asarray(cf.v_star)
print(f"{v_star.size} envelopes ({radii.size} geometry solves) in "
      f"{time.perf_counter() - start:.1f} s (compile included)")
print("statuses:", {ENVELOPE_STATUS[k]: int(np.sum(np.asarray(cf.status) == k))
                    for k in np.unique(np.asarray(cf.status))})

# %% [markdown]
# $v^*$ against the friction coefficient, one line per radius. Friction scales the limit and
# the resistances stay, so $v^*$ grows a little slower than $\sqrt{\mu}$; a tighter first
# arc lowers it once that arc's steady turn, rather than the start from rest, binds. At
# $\mu$ = 0.1 there is no safe speed at all (slips_at_lower, blank): wheel 4's rolling
# resistance alone, which its friction must balance, needs 0.67 of its limit at $\mu$ = 0.2.

# %%
fig, ax = plt.subplots(1, 2, figsize=(11, 4))
for i in range(0, radii.size, 2):
    ax[0].plot(np.asarray(mus), v_star[i], marker="o", label=f"R1 = {float(radii[i]):.1f} m")
ax[0].set_xlabel("friction coefficient mu")
ax[0].set_ylabel("v* (speed scale)")
ax[0].legend()
ax[0].grid(alpha=0.3)
wheel = np.asarray(cf.wheel)
contacts = robot0.wheel_contacts
im = ax[1].pcolormesh(np.asarray(mus), np.asarray(radii), v_star, shading="nearest")
for i in range(radii.size):
    for j in range(mus.size):
        ax[1].text(float(mus[j]), float(radii[i]), contacts[wheel[i, j]], ha="center",
                   va="center", fontsize=7, color="w")  # fmt: skip
ax[1].set_xlabel("friction coefficient mu")
ax[1].set_ylabel("first arc radius R1 [m]")
ax[1].set_title("v*, binding wheel marked")
fig.colorbar(im, ax=ax[1], label="v*")
fig.tight_layout()

# %% [markdown]
# The fastest slip-safe profile at the paper's point ($R_1$ = 2 m, $\mu$ = 0.2), against the
# time-scaled paper profile at $v^*$, both checked by a fresh run of the full model (peaks
# refined between samples).

# %%
fp = fastest_profile(robot0, paper, settings)
fast = eqx.tree_at(lambda s: s.profile, paper, fp.profile)
T = float(fp.travel_time)
res_fast = jax.jit(run)(robot0, fast, jnp.linspace(0.0, T, 2001), settings)
i2 = int(np.argmin(np.abs(np.asarray(radii) - 2.0)))
j2 = int(np.argmin(np.abs(np.asarray(mus) - 0.2)))
c_star = float(v_star[i2, j2])
print(f"v* = {c_star:.6f}: the scaled paper profile takes 40 s / v* = {40.0 / c_star:.2f} s")
print(f"fastest profile: {T:.2f} s, peak slip ratio in a fresh run "
      f"{float(jnp.max(res_fast.summary.peak_slip_ratio)):.5f}")

fig, ax = plt.subplots(figsize=(9, 4))
sig = np.asarray(fp.sigma)
ax.plot(sig, np.minimum(np.asarray(fp.v_max), 5.0), ":", label="maximum-velocity curve")
ax.plot(sig, np.asarray(fp.profile.v), label=f"fastest profile ({T:.1f} s)")
tp = np.linspace(0.0, 40.0 / c_star, 800)
vp, _, sp = jax.vmap(nh.TimeScaledProfile(paper.profile, c_star).evaluate)(jnp.asarray(tp))
ax.plot(np.asarray(sp), np.asarray(vp), label=f"paper profile x {c_star:.3f} ({40 / c_star:.1f} s)")
ax.set_xlabel("distance travelled by A, sigma [m]")
ax.set_ylabel("v_A [m/s]")
ax.legend()
ax.grid(alpha=0.3)
print(f"notebook done in {time.perf_counter() - start:.1f} s")
