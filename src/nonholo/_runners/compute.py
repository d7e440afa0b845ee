r"""The compute kernel of a sweep: the factored evaluation in fixed-size chunks.

Every axis is of one kind (`nonholo.params.classify`):

- geometry (path parameters, the robot's `kinematic_fields`): a new ODE solve;
- profile and dynamics: a new evaluation on the same solved geometry. Where the only profile
  axis is ``profile.speed_scale`` (and no fixed ``duration`` is set), every variant of a
  geometry sits at the same distances, and all of them share one `SpeedFamily`: the motion
  at scale 1 and each sample's inverted reaction matrix, so that a variant costs one
  matrix-vector product per sample (`nonholo.run_scaled`); otherwise each variant
  is a `run_on_geometry`;
- limit (``robot.mu``): no new computation at all; the loads do not depend on mu, so each
  slip ratio is rescaled, ratio(mu) = ratio(mu_0) mu_0 / mu.

In grid mode the runs form the product (geometries G) x (profile and dynamics variants E) x
(friction values K). A chunk is a rectangle of that product: ``g_c`` geometries times ``e_c``
variants (all K friction values broadcast), so each chunk solves ``g_c`` geometries and vmaps
``run_on_geometry`` over its variants, ``g_e`` geometries at a time (``g_e < g_c`` only where
each geometry has a single run, on a CPU). The widths follow from the chunk's estimated
memory and the device (`layout`, `Budget`). In zip and lhs modes each run carries its own
values; runs share one geometry if no geometry axis is swept, else each run solves its own.

One function is compiled per sweep (fixed chunk shapes; the last chunk is padded with
copies of its last run and the padding dropped), so no value retraces it. Where JAX's
persistent compilation cache is on (`executors.configure_jax`), the traced
function is also kept there as a serialized `jax.export` program, keyed by everything the
trace depends on (`Evaluator.program_key`): a second invocation of the same sweep skips
tracing (about 5 s of the paper's three-wheeled run) and its compile is a cache hit. Each run is
sampled on ``n`` instants from 0 to its own duration (the profile's, or the config's), with
``n`` fixed by the base run's duration and the config's ``dt`` (a run scaled in time by a
speed scale c is sampled at dt / c), plus the events (`sampling`); its summary equals
a solo `nonholo.run` on the same instants.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._evaluation.metrics import summary_metrics
from .._evaluation.runs import run_scaled, speed_family, summarise_on_geometry
from .._evaluation.sampling import num_points
from .._model.geometry import solve_path_geometry
from .._model.params import SPEED_SCALE, apply
from .._model.scenario import Scenario
from .programs import cached_program, path_rows, program_key, structure_key

KINDS = ("geometry", "profile", "dynamics", "limit")


# -- chunk widths ------------------------------------------------------------------------------
#: The largest heap of a thread's malloc arena in glibc on 64-bit systems: HEAP_MAX_SIZE =
#: 2 * DEFAULT_MMAP_THRESHOLD_MAX = 2 * 4 MiB * sizeof(long) (glibc, malloc/arena.c and
#: malloc/malloc.c). XLA:CPU allocates a call's temporaries as one block, which a thread's
#: arena reuses between calls only below this size (`nonholo._malloc`); a larger one is mapped
#: and zeroed again on every call. The same figure bounds a chunk on every CPU, so that a sweep
#: is cut into the same chunks on any of them.
ARENA_HEAP_MAX = 64 * 2**20
#: Bytes per point of the summary rule of a chunk's evaluation temporaries: a speed
#: family's share per geometry (its motion and inverted reaction matrices) and per run, or a
#: run evaluated on its own. Fitted, not derived: to XLA:CPU's `compiled.memory_analysis()`
#: of chunk functions (jax 0.10.2), less the dense solutions (`Footprint.solve`, whose model
#: the same figures confirm: a budget of 4,096 steps instead of 576 adds 3.18 MB against the
#: 3.15 MB estimated). Family: radius_speed_friction (20 runs per geometry), million (100)
#: and notebook_small (4), within 3% of each; tests/test_sweep_compute.py's small grid
#: (4 runs per geometry, not fitted) within 10%. Single runs: two_wheel_design (3,181 bytes
#: per point; the shipped config whose layout the figure decides); the paper's single
#: three-wheeled run takes 1,269, which this overestimates twice, on the safe side.
FITTED_FAMILY_GEOMETRY_BYTES = 700
FITTED_FAMILY_RUN_BYTES = 224
FITTED_RUN_BYTES = 3200
#: Runs evaluated together, on a CPU, where each geometry of a chunk has a single run.
#: Measured, not derived: two_wheel_design.toml on a 2-core x86-64 VM, 100 geometries solved
#: per chunk and evaluated 1, 2 or 5 at a time: 531, 592-638 and 524-582 runs/s. The
#: evaluation streams memory, so a wider group does not make it faster.
CPU_EVALUATION_GROUP = 2


class Footprint(NamedTuple):
    """A chunk's estimated temporaries, by part (bytes): `solve` per geometry solved (its dense
    solution), `geometry` per geometry evaluated (a speed family's shared part, else 0) and
    `run` per run evaluated; all friction values of a run ride on it at no cost."""

    solve: int
    geometry: int
    run: int

    def bytes(self, widths: Widths) -> int:
        """The temporaries of a chunk of these widths."""
        g_c, g_e, e_c = widths
        return g_c * self.solve + g_e * (self.geometry + e_c * self.run)


class Widths(NamedTuple):
    """A chunk: ``g_c`` geometries solved together and evaluated ``g_e`` at a time (one group
    after another), each with ``e_c`` of its profile / dynamics variants."""

    g_c: int
    g_e: int
    e_c: int


@dataclasses.dataclass(frozen=True)
class Budget:
    """What one chunk's temporaries may take on a device (`bytes`), and whether a chunk whose
    geometries have a single run each is evaluated in small groups (`grouped`). `for_device`:

    - CPU: `ARENA_HEAP_MAX`, grouped;
    - a device that reports its memory (``memory_stats()["bytes_limit"]``, e.g. a GPU): that
      limit shared by the chunks computed at once (the local executor's `CHUNK_THREADS`), with
      half of it left to the programs, the chunk's inputs and outputs and the estimate's error
      (the footprint is fitted on a CPU); not grouped (the batch is what keeps it busy);
    - any other device: the CPU's figure, not grouped."""

    bytes: int
    grouped: bool
    platform: str = "cpu"

    @classmethod
    def for_device(cls, device=None, in_flight: int | None = None) -> Budget:
        device = device if device is not None else jax.devices()[0]
        if device.platform == "cpu":
            return cls(ARENA_HEAP_MAX, True, "cpu")
        try:
            limit = int((device.memory_stats() or {}).get("bytes_limit", 0))
        except Exception:  # a backend without memory statistics
            limit = 0
        if limit <= 0:
            return cls(ARENA_HEAP_MAX, False, device.platform)
        if in_flight is None:
            from .executors import CHUNK_THREADS as in_flight
        return cls(limit // (2 * max(1, in_flight)), False, device.platform)


def _even(total: int, most: int, multiple: int = 1) -> int:
    """The width, at most ``most`` (a multiple of ``multiple``), that covers ``total`` in the
    fewest chunks with the least padding."""
    most = max(multiple, most // multiple * multiple)
    count = math.ceil(total / most)
    return min(most, math.ceil(math.ceil(total / count) / multiple) * multiple)


def layout(G: int, E: int, K: int, chunk: int, footprint: Footprint, budget: Budget) -> Widths:
    """The widths of a sweep's chunks, for G geometries with E profile / dynamics variants each
    and K friction values per run (`Evaluator`), from the user's ``chunk`` (runs), the
    chunk's estimated temporaries (`footprint`) and the device's `budget`.

    A chunk holds at most ``chunk // K`` evaluations (the friction values ride on each), and
    its temporaries at most ``budget.bytes`` (but always one geometry and one variant):

    - where a geometry with all its variants fits, as many such geometries as fit
      (``e_c = E``, ``g_e = g_c``); else one geometry, its variants in blocks as large as fit;
    - where each geometry has a single run (E == 1) and the budget is grouped (a CPU): the
      solves take half the budget (their dense solutions) and the evaluation the other half,
      `CPU_EVALUATION_GROUP` runs at a time, where that makes two groups or more: the solver's
      many small steps gain from a wide batch, the evaluation does not.

    Each width is then evened out: the fewest chunks its limit allows, as equal as they come
    (the last one padded). The widths change how runs are batched, not their results (beyond
    rounding)."""
    per_chunk = max(1, chunk // K)
    B = budget.bytes
    if E == 1 and budget.grouped:
        half = B // 2
        per_run = max(1, footprint.geometry + footprint.run)
        group = min(CPU_EVALUATION_GROUP, half // per_run)  # 0: a run does not fit half
        most = min(G, per_chunk, half // max(1, footprint.solve))
        if group >= 1 and most >= 2 * group:
            return Widths(_even(G, most, group), group, 1)
    one = footprint.solve + footprint.geometry + E * footprint.run  # a geometry, all variants
    if E <= per_chunk and one <= B:
        g = _even(G, max(1, min(G, per_chunk // E, B // one)))
        return Widths(g, g, E)
    room = (B - footprint.solve - footprint.geometry) // max(1, footprint.run)
    return Widths(1, 1, _even(E, max(1, min(E, per_chunk, room))))


class VariableInfo(NamedTuple):
    """A result variable: dtype, units, description and extra attributes (CF flags)."""

    dtype: str
    units: str
    long_name: str
    attrs: dict


def result_variables(robot) -> dict[str, VariableInfo]:
    """The per-run result variables of a sweep of ``robot``: its metric table
    (`metrics.summary_metrics`), every metric."""
    return {name: VariableInfo(m.dtype, m.units, m.long_name, m.attrs)
            for name, m in summary_metrics(robot).items()}  # fmt: skip


def _summary_outputs(robot, s, mu_ratio) -> dict:
    """Result variables of one run from its `Summary`; ``mu_ratio`` = mu_0 / mu."""
    return {name: m.extract(s, mu_ratio) for name, m in summary_metrics(robot).items()}


def run_duration(plan, robot, scenario):
    return plan.duration if plan.duration is not None else scenario.profile.duration


class Evaluator:
    """Chunks and the compiled chunk function of a sweep plan (`sweep_file`).

    - `num_chunks`, `chunk_runs(i)` (flat run indices, C order of ``plan.shape``),
      `evaluate(i)` (result arrays for those runs), `compile()` (seconds), `variables`
      (`result_variables`), `num_geometries` (distinct geometry solves of the whole sweep),
      `num_samples` (grid instants per run: the series' grid alone), `num_points` (points
      of the summary rule per run, `sampling.summary_points`), `estimated_bytes` (one
      chunk's temporaries).
    - ``budget``: the `Budget` the chunk widths are laid out for (default: this process's
      first JAX device, `Budget.for_device`).
    """

    def __init__(self, plan, budget: Budget | None = None):
        self.plan = plan
        robot = plan.robot
        self.variables = result_variables(robot)
        from .fastest_grid import post_variables

        #: Variables computed after the chunks, over the whole sweep (`fastest_grid`).
        self.post_variables = post_variables(plan)
        values = plan.run_values() if plan.axes else {}
        self._axes = list(plan.axes)
        by_kind = {k: [a for a in self._axes if a.kind == k] for k in KINDS}
        if plan.mode == "grid":
            self._geo_axes = by_kind["geometry"]
            self._var_axes = by_kind["profile"] + by_kind["dynamics"]
            self._mu_axes = by_kind["limit"]
            self.G = math.prod(len(a.values) for a in self._geo_axes)
            self.E = math.prod(len(a.values) for a in self._var_axes)
            self.K = math.prod(len(a.values) for a in self._mu_axes)
        else:
            R = plan.num_runs
            self._geo_axes = by_kind["geometry"]
            self._var_axes = by_kind["profile"] + by_kind["dynamics"] + by_kind["limit"]
            self._mu_axes = []
            self._runs = {a.param: np.asarray(values[a.param], float) for a in self._axes}
            self.G, self.E, self.K = (R, 1, 1) if self._geo_axes else (1, R, 1)
        # Variants that differ only in speed scale and dynamic parameters sit at the same
        # distances as the base run (each sampled over its own duration): they share one
        # `SpeedFamily` per geometry (`nonholo.run_scaled`).
        profile_axes = {a.param for a in self._axes if a.kind == "profile"}
        # (With one variant per geometry the family's inverse would serve a single run: a
        # direct solve per sample is cheaper.)
        self.uses_family = plan.duration is None and profile_axes <= {SPEED_SCALE} and self.E > 1
        self.num_samples = self._num_samples()
        #: Rows of the path table the program takes (`path_rows`).
        self.path_rows = path_rows(len(plan.scenario.path.segments))
        #: The step budget of each geometry solve (`SolverSettings.steps_for` of the table).
        self.steps_per_solve = plan.settings.steps_for(self.path_rows + 1)
        self.steps_from_path = plan.settings.max_steps is None  # the default budget
        #: Points of the summary rule per run (`sampling.summary_points`).
        self.num_points = num_points(plan.robot, plan.scenario, self.path_rows)
        #: The device's `Budget` and the chunk's `Footprint`, from which `layout` takes the
        #: widths: ``g_c`` geometries solved together in a chunk, evaluated ``g_e`` at a time,
        #: each with ``e_c`` variants.
        self.budget = budget if budget is not None else Budget.for_device()
        self.footprint = self._footprint()
        widths = layout(self.G, self.E, self.K, plan.chunk, self.footprint, self.budget)
        self.g_c, self.g_e, self.e_c = widths
        self._e_blocks = math.ceil(self.E / self.e_c)
        self.num_chunks = math.ceil(self.G / self.g_c) * self._e_blocks
        self.num_geometries = self.G
        self._mu0 = float(np.asarray(robot.mu))
        self._fn = None  # the traced chunk function (evaluated in groups)
        self._leaves = None  # the base profile's and settings' arrays
        self._geometry_arrays = None  # every geometry's robot and path table (`_geometries`)
        self._fn_sharded = None  # the traced chunk function for sharded calls
        self._program = None  # the unsharded one, from the exported-program cache if on
        #: Where the unsharded chunk function came from: "traced", "traced, exported to the
        #: cache" or "read from the cache" (no tracing).
        self.program_source: str | None = None
        self.estimated_bytes = self.footprint.bytes(widths)

    def _footprint(self) -> Footprint:
        """The chunk's temporaries by part: each geometry's dense solution (its step budget + 1
        steps of the solver's dense information, for Dopri8 its 14 stages and the step's two
        end states, in doubles), and per point of the summary rule the evaluation's `FITTED_*`
        bytes."""
        plan = self.plan
        solver = plan.settings.solver
        tableau = getattr(type(solver), "tableau", None)
        rows = len(tableau.c) + 1 + 2 if tableau is not None else 16  # Dopri8: 14 + 2
        solve = (self.steps_per_solve + 1) * rows * len(plan.robot.state_names) * 8
        n = self.num_points
        if self.uses_family:
            return Footprint(solve, n * FITTED_FAMILY_GEOMETRY_BYTES, n * FITTED_FAMILY_RUN_BYTES)
        return Footprint(solve, 0, n * FITTED_RUN_BYTES)

    # -- the index structure -----------------------------------------------------------------
    def _geo_values(self, g: np.ndarray) -> np.ndarray:
        if self.plan.mode != "grid":
            return np.stack([self._runs[a.param][g] for a in self._geo_axes], -1) if (
                self._geo_axes) else np.zeros((len(g), 0))  # fmt: skip
        idx = np.unravel_index(g, [len(a.values) for a in self._geo_axes] or [1])
        cols = [a.values[i] for a, i in zip(self._geo_axes, idx, strict=False)]
        return np.stack(cols, -1) if cols else np.zeros((len(g), 0))

    def _var_values(self, g: np.ndarray, e: np.ndarray) -> np.ndarray:
        if self.plan.mode != "grid":
            r = g if self._geo_axes else e  # (g_c, e_c) run indices
            cols = [self._runs[a.param][r] for a in self._var_axes]
            return np.stack(cols, -1) if cols else np.zeros(r.shape + (0,))
        idx = np.unravel_index(e, [len(a.values) for a in self._var_axes] or [1])
        cols = [a.values[i] for a, i in zip(self._var_axes, idx, strict=False)]
        return np.stack(cols, -1) if cols else np.zeros(e.shape + (0,))

    def _mu_values(self) -> np.ndarray:
        return self._mu_axes[0].values if self._mu_axes else np.array([self._mu0])

    def _chunk_indices(self, i):
        gb, eb = divmod(i, self._e_blocks)
        g = np.arange(gb * self.g_c, min((gb + 1) * self.g_c, self.G))
        e = np.arange(eb * self.e_c, min((eb + 1) * self.e_c, self.E))
        return g, e

    def chunk_runs(self, i: int) -> np.ndarray:
        g, e = self._chunk_indices(i)
        if self.plan.mode != "grid":
            return g if self._geo_axes else e
        k = np.arange(self.K)
        G, E, K = np.meshgrid(g, e, k, indexing="ij")
        per_axis = {}
        for axes, flat in ((self._geo_axes, G), (self._var_axes, E), (self._mu_axes, K)):
            if axes:
                for a, ix in zip(axes, np.unravel_index(flat, [len(a.values) for a in axes]),
                                 strict=True):  # fmt: skip
                    per_axis[a.label] = ix
        if not self._axes:
            return np.zeros(1, dtype=int)
        idx = [per_axis[a.label] for a in self._axes]
        return np.ravel_multi_index(idx, self.plan.shape).reshape(-1)

    # -- sampling ------------------------------------------------------------------------------
    def _num_samples(self) -> int:
        """Instants per run: the base run's duration over the config's dt, plus one. Every
        run is sampled on that many instants over its own duration, so a run whose profile
        is scaled in time (speed scale c) is sampled at dt / c: the samples follow the run.
        (Peaks and integrals do not depend on the grid's step, `sampling`.)"""
        plan = self.plan
        base = plan.duration if plan.duration is not None else float(plan.scenario.profile.duration)
        return max(2, int(round(base / plan.dt)) + 1)

    # -- the compiled chunk function -----------------------------------------------------------
    def _base_structure(self):
        """The base profile and solver settings split into their array leaves (the
        program's last input, `base_leaves`) and the rest: the tree's structure and its
        static fields (the profile's kind, the solver type, the step budget), which the
        program is built for."""
        plan = self.plan
        arrays, static = eqx.partition((plan.scenario.profile, plan.settings), eqx.is_array)
        leaves, treedef = jax.tree.flatten(arrays)
        if plan.duration is not None:  # the config's fixed duration (s), an input too
            leaves = [*leaves, jnp.asarray(plan.duration, dtype=float)]
        return leaves, treedef, static

    def _canonical(self, robot, scenario):
        """A geometry as the program takes it: the robot and the path as a table of
        `path_rows` rows (`nonholo.Path.table`), whatever the path's segment kinds."""
        return robot, scenario.path.table(self.path_rows)

    def _geometry_structure(self):
        """The structure and static fields of a geometry's `_canonical` form."""
        arrays, static = eqx.partition(self._canonical(self.plan.robot, self.plan.scenario),
                                       eqx.is_array)  # fmt: skip
        return jax.tree.structure(arrays), static

    def _geometries(self, gv: np.ndarray) -> list:
        """The chunk's geometries (their geometry-axis values ``gv``, (g_c, n)) as the
        program's first input: the array leaves of each one's `_canonical` form, stacked.
        The axis values are set on the host (`nonholo.params.apply`, batched), so the
        program depends neither on the geometry axes nor on the path's segment kinds."""
        plan, names = self.plan, [a.param for a in self._geo_axes]

        def one(values):
            robot, scenario = apply(plan.robot, plan.scenario,
                                    dict(zip(names, values, strict=True)))  # fmt: skip
            return jax.tree.leaves(eqx.filter(self._canonical(robot, scenario), eqx.is_array))

        # Compiled: a small program (0.1 s) that the persistent cache does not keep, where the
        # same batched ops run eagerly would compile one by one (0.4 s).
        return jax.jit(jax.vmap(one))(jnp.asarray(gv, dtype=float))

    def _build(self, grouped: bool = True):
        """The chunk function (geometries, ev, mu, base_leaves) -> result arrays (g_c, e_c,
        K, ...): the chunk's geometries (`_geometries`) solved together, then evaluated
        ``g_e`` at a time where ``grouped`` (a sharded chunk is evaluated all at once: its
        batch is split over the devices). The geometries come in as the arrays of their
        robots and path tables, the base profile and settings as their arrays
        (`_base_structure`), not as constants: a config that changes values alone (another
        preset override, another path of as many table rows, other tolerances, other
        geometry axes) runs the same program."""
        plan = self.plan
        _, base_treedef, base_static = self._base_structure()
        geo_treedef, geo_static = self._geometry_structure()
        var_names = [a.param for a in self._var_axes]
        broadcast_mu = plan.mode == "grid"
        family = self.uses_family
        group = self.g_e
        fixed_duration = plan.duration is not None

        def fn(geos, ev, mu, base_leaves):
            duration = base_leaves[-1] if fixed_duration else None
            leaves = base_leaves[:-1] if fixed_duration else base_leaves
            profile0, settings = eqx.combine(jax.tree.unflatten(base_treedef, leaves), base_static)

            def base(geo):
                robot_g, table = eqx.combine(jax.tree.unflatten(geo_treedef, geo), geo_static)
                return robot_g, Scenario(table, profile0)

            def run_end(scenario):
                return duration if duration is not None else scenario.profile.duration

            def solve(geo, ev_block):
                robot_g, sc_g = base(geo)

                def end_distance(ev):
                    _, sc_e = apply(robot_g, sc_g, dict(zip(var_names, ev, strict=True)))
                    return sc_e.profile.distance(run_end(sc_e))

                sigma_end = jnp.max(jax.vmap(end_distance)(ev_block))
                return solve_path_geometry(robot_g, sc_g.path, sigma_end, settings)

            def one_geometry(geo, ev_block, geometry, mu):
                robot_g, sc_g = base(geo)
                if family:
                    fam = speed_family(robot_g, sc_g, geometry,
                                       jnp.stack([0.0, sc_g.profile.duration]))  # fmt: skip

                def evaluate(ev):
                    if family:  # the time-scaled family: no geometry lookup, no linear solve
                        values = dict(zip(var_names, ev, strict=True))
                        scale = values.pop(SPEED_SCALE, 1.0)
                        robot_e, _ = apply(robot_g, sc_g, values)
                        s = run_scaled(robot_e, sc_g, geometry, fam, scale, polish=False).summary
                    else:
                        robot_e, sc_e = apply(robot_g, sc_g, dict(zip(var_names, ev, strict=True)))
                        s = summarise_on_geometry(robot_e, sc_e, geometry, 0.0, run_end(sc_e),
                                                  polish=False)  # fmt: skip
                    if not broadcast_mu:  # zip / lhs: each run's own mu is already applied
                        return jax.vmap(lambda m: _summary_outputs(robot_e, s, 1.0))(mu)
                    return jax.vmap(lambda m: _summary_outputs(robot_e, s, robot_e.mu / m))(mu)

                return jax.vmap(evaluate)(ev_block)

            evaluate_all = jax.vmap(one_geometry, in_axes=(0, 0, 0, None))
            geometries = jax.vmap(solve)(geos, ev)
            g = ev.shape[0]
            if not grouped or group >= g or g % group:
                return evaluate_all(geos, ev, geometries, mu)
            # One group after another: each group's working set stays small.
            arrays, static = eqx.partition((geos, ev, geometries), eqx.is_array)
            split = jax.tree.map(lambda x: x.reshape((g // group, group) + x.shape[1:]), arrays)

            def one_group(xs):
                gv_k, ev_k, geo_k = eqx.combine(xs, static)
                return evaluate_all(gv_k, ev_k, geo_k, mu)

            out = jax.lax.map(one_group, split)
            return jax.tree.map(lambda x: x.reshape((g,) + x.shape[2:]), out)

        return eqx.filter_jit(fn)

    def _inputs(self, i):
        g, e = self._chunk_indices(i)
        gp = np.concatenate([g, np.full(self.g_c - len(g), g[-1])])
        ep = np.concatenate([e, np.full(self.e_c - len(e), e[-1])])
        G2 = np.repeat(gp[:, None], self.e_c, 1)
        E2 = np.repeat(ep[None, :], self.g_c, 0)
        ev = self._var_values(G2, E2)
        geos = [jnp.asarray(x[gp]) for x in self._all_geometries()]
        return geos, jnp.asarray(ev), jnp.asarray(self._mu_values()), len(g), len(e)

    def _all_geometries(self) -> list[np.ndarray]:
        """`_geometries` of every geometry of the sweep, once (host arrays, (G, ...))."""
        if self._geometry_arrays is None:
            every = self._geometries(self._geo_values(np.arange(self.G)))
            self._geometry_arrays = [np.asarray(x) for x in every]
        return self._geometry_arrays

    def _base_leaves(self) -> list:
        if self._leaves is None:
            self._leaves = self._base_structure()[0]
        return self._leaves

    # -- the exported-program cache -----------------------------------------------------------
    def program_key(self) -> str:
        """The key of the traced chunk function (`programs.program_key`): besides nonholo's
        source and the libraries, the robot, the path table (`path_rows` rows), the profile and
        the solver settings by structure (`programs.structure_key`: the shapes of their arrays
        and their static fields; the arrays' values are inputs of the program), the profile,
        dynamics and friction axes' names and the chunk shapes. The config's dt is not part
        of it: summaries do not depend on the grid (`sampling.summary_points`). Axis values,
        and which geometry axes are swept, are inputs of the program, not part of it."""
        plan = self.plan
        static = (plan.mode, plan.duration is None, self.uses_family,
                  [a.param for a in self._var_axes], [a.param for a in self._mu_axes],
                  self.g_c, self.g_e, self.e_c, self.K)  # fmt: skip
        geometry = self._canonical(plan.robot, plan.scenario)
        return program_key(
            "sweep chunk",
            structure_key((geometry, plan.scenario.profile, plan.settings)),
            repr(static),
        )

    def _unsharded(self):
        """The chunk function for unsharded calls: the traced one exported into the
        persistent cache folder, or read from it (`programs.cached_program`); the traced
        function where the cache is off."""
        if self._program is None:
            gv, ev, mu, _, _ = self._inputs(0)
            fn = lambda *args: self._built()(*args)
            self._program, self.program_source = cached_program(
                fn, (gv, ev, mu, self._base_leaves()), self.program_key()
            )
        return self._program

    def _built(self):
        self._fn = self._fn or self._build()
        return self._fn

    def compile(self, sharding=None) -> float:
        """Build (trace, or read from the cache) and compile the chunk function by evaluating
        the first chunk (with ``sharding``: the sharded function that `evaluate` will call
        with it); returns the seconds it took."""
        start = time.perf_counter()
        self.evaluate(0, sharding=sharding)
        return time.perf_counter() - start

    def evaluate(self, i: int, sharding=None) -> dict[str, np.ndarray]:
        gv, ev, mu, ng, ne = self._inputs(i)
        if sharding is None:
            fn = self._unsharded()
        else:
            self._fn_sharded = self._fn_sharded or self._build(grouped=False)
            fn = self._fn_sharded
            # The run axis is split evenly over the devices: pad it to a multiple of their
            # number with copies of the last geometry (dropped below, as the chunk's padding).
            extra = -ev.shape[0] % sharding.num_devices
            if extra:
                pad = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)])
                gv, ev = jax.tree.map(pad, gv), pad(ev)
            gv, ev = jax.device_put(gv, sharding), jax.device_put(ev, sharding)
        out = fn(gv, ev, mu, self._base_leaves())  # each (g_c, e_c, K, ...)
        out = {k: np.asarray(v)[:ng, :ne] for k, v in out.items()}
        if self.plan.mode != "grid":
            flat = {k: v.reshape((ng * ne,) + v.shape[3:]) for k, v in out.items()}
            return flat
        return {k: v.reshape((ng * ne * self.K,) + v.shape[3:]) for k, v in out.items()}
