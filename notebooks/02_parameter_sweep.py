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
# # 02: A parameter sweep and its slip map
#
# **Question.** Over which combinations of the first arc's radius $R_1$, the speed scale
# $c$ and the friction coefficient $\mu$ does the Robocar C80 keep every wheel below its
# friction limit on the paper's path?
#
# **Equations.** A speed scale plays the paper's profile $c$ times as fast,
# $v_c(t) = c\,v(ct)$, the same distances in $1/c$ of the time. The slip ratio of a wheel
# contact is its resultant friction over the limit,
#
# $$\rho_w = \frac{\sqrt{F_{\mathrm{circ}}^2 + F_{\mathrm{trans}}^2}}{\mu N_w},$$
#
# the wheel slips where $\rho_w \ge 1$. The loads do not depend on $\mu$, so a friction axis
# only rescales the ratio, $\rho(\mu) = \rho(\mu_0)\,\mu_0/\mu$, and each radius needs one
# solve of the kinematic ODE, shared by every speed scale. The sweep is the small config
# `sweeps/notebook_small.toml` (48 runs, 4 geometries).

# %%
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from nonholo import plotting
from nonholo.sweep import open_results

start = time.perf_counter()
config = Path("..") / "sweeps" / "notebook_small.toml"
if not config.is_file():  # run from the repository root
    config = Path("sweeps") / "notebook_small.toml"
out = Path(tempfile.mkdtemp(prefix="nonholo-nb02-"))
proc = subprocess.run(
    [sys.executable, "-m", "nonholo.cli", "sweep", str(config), "--out", str(out),
     "--no-figures", "--no-progress"],  # the command keeps its program in the cache
    capture_output=True, text=True, check=True,
)  # fmt: skip
print(proc.stderr[-600:])
print(f"sweep done in {time.perf_counter() - start:.1f} s")

# %%
ds = open_results(out)
ds

# %% [markdown]
# The peak slip ratio over the radius and the friction coefficient (speed scale at its
# middle value), with the slip boundary $\rho = 1$:

# %%
plotting.slip_figure(ds)

# %% [markdown]
# And over the radius and the speed scale at $\mu = 0.2$ (the paper's value):

# %%
plotting.slip_figure(ds.sel(mu=0.2), x="R1", y="speed_scale")

# %% [markdown]
# Which wheel binds, and the largest speed scale in the sweep that keeps every wheel below
# its limit, per radius and friction coefficient:

# %%
safe = ds.peak_slip_ratio.where(ds.peak_slip_ratio < 1.0)
largest = ds.speed_scale.where(safe.notnull()).max("speed_scale")
print(largest.to_pandas())
print(ds.binding_wheel.sel(mu=0.2).to_pandas())
print(f"\nnotebook ran in {time.perf_counter() - start:.1f} s")
