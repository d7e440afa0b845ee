"""Figures (matplotlib is imported here only): of a run (from a dataset as written by
`nonholo.motion_dataset`), of a sweep's results, of envelopes and fastest profiles."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: The figures of the source paper that a run's figures reproduce, per robot kind: figure ->
#: the paper's figure number. Titles cite these numbers and file names carry them
#: (``fig5_path.png``); a robot kind not listed (a robot of the user's) gets titles without a
#: citation and plain file names (``path.png``, ``kinematics.png``, ``loads.png``).
PAPER_FIGURES = {
    "three_wheel": {"path": 5, "kinematics": 6, "loads": 8},
    "two_wheel": {"path": 5, "kinematics": 7, "loads": 8},
}


def paper_figure(robot, figure: str) -> int | None:
    """The paper's number of ``figure`` (``"path"``, ``"kinematics"``, ``"loads"``) for
    ``robot``'s kind (`PAPER_FIGURES`), or None."""
    return PAPER_FIGURES.get(robot.kind, {}).get(figure)


def _cite(title: str, number: int | None) -> str:
    return title if number is None else f"{title} (paper Fig. {number})"


def _file_name(robot, figure: str) -> str:
    number = paper_figure(robot, figure)
    return f"{figure}.png" if number is None else f"fig{number}_{figure}.png"


def path_figure(ds, path=None, robot=None, guide=None):
    """The guide path and the traces of the robot's points (every ``x_<p>``/``y_<p>`` pair
    of the dataset; ``robot``, if given, names them); for the shipped robots the paper's
    figure of `PAPER_FIGURES`. The guide path is drawn through ``guide`` ((n, 2) points, m)
    where given, else through 800 points of ``path``."""
    fig, ax = plt.subplots(figsize=(7, 6), layout="constrained")
    if guide is None and path is not None:
        import jax

        s = np.linspace(0.0, float(path.length), 800)
        guide = jax.vmap(path.position)(s)
    if guide is not None:
        xy = np.asarray(guide)
        ax.plot(xy[:, 0], xy[:, 1], color="0.75", lw=6, label="guide path", zorder=0)
    names = [v[2:] for v in ds.data_vars if v.startswith("x_") and f"y_{v[2:]}" in ds]
    described = {p.name: p.description for p in getattr(robot, "point_parts", ())}
    for i, p in enumerate(names):
        style = dict(color="k", ls="--", lw=1.2) if p == "E" else dict(color=f"C{i}", lw=1.2)
        ax.plot(ds[f"x_{p}"], ds[f"y_{p}"], label=described.get(p, p), **style)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{ds.attrs.get('robot', '')}: traces along the guide path")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return fig


def _panels(ds, panels, title):
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(8, 2.2 * len(panels)), sharex=True, layout="constrained"
    )
    for ax, (names, label) in zip(np.atleast_1d(axes), panels, strict=True):
        for name in names:
            ax.plot(ds.t, ds[name], label=f"{name}")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if len(names) > 1:
            ax.legend(loc="best", fontsize="small")
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    return fig


def kinematics_figure(ds, robot):
    """The robot's kinematics figure, panel by panel as ``robot.kinematics_panels`` declares
    (for the shipped robots the paper's figure of `PAPER_FIGURES`); without a declaration:
    the wheel speeds, each reported coordinate, and the speed of A."""
    panels = list(robot.kinematics_panels)
    if not panels:
        panels = [(tuple(f"omega_{w}" for w in robot.wheel_names), "wheel speed [rad/s]")]
        panels += [((c.name,), f"{c.name} [{c.units}]") for c in robot.coordinate_parts if c.report]
        panels.append((("v_A",), "v_A [m/s]"))
    return _panels(ds, panels, _cite(f"{robot.kind} kinematics", paper_figure(robot, "kinematics")))


def save(fig, path) -> None:
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_figures(ds, robot, path, out_dir, guide=None) -> list:
    """Write a run's figures into ``out_dir``: the path figure, the kinematics figure and
    (if the dataset has loads) the loads figure, named after the paper's figure that each
    reproduces for the robot's kind (`PAPER_FIGURES`: ``fig5_path.png``,
    ``fig6_kinematics.png`` or ``fig7_kinematics.png``, ``fig8_loads.png``), else
    ``path.png``, ``kinematics.png``, ``loads.png``. Returns the paths. ``guide``: the guide
    path's points, as `path_figure` takes them."""
    from pathlib import Path as FsPath

    out_dir = FsPath(out_dir)
    written = [out_dir / _file_name(robot, "path")]
    save(path_figure(ds, path, robot, guide), written[-1])
    written.append(out_dir / _file_name(robot, "kinematics"))
    save(kinematics_figure(ds, robot), written[-1])
    if "drive_motor_torque" in ds:
        written.append(out_dir / _file_name(robot, "loads"))
        save(loads_figure(ds, robot), written[-1])
    return written


def loads_figure(ds, robot):
    """Drive motor torque, multipliers, friction on each wheel contact against its mu N
    limit, and the other actuators' moments (as the robot declares them); for the shipped
    robots the paper's figure of `PAPER_FIGURES`."""
    contacts = list(robot.wheel_contacts)
    lambdas = [v for v in ds.data_vars if v.startswith("lambda_")]
    others = [a.series for a in robot.actuators if a.series != "drive_torque"]
    n = 2 + len(contacts) + (1 if others else 0)
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.3 * n), sharex=True, layout="constrained")
    axes[0].plot(ds.t, ds.drive_motor_torque, "C0")
    axes[0].set_ylabel("drive motor [N m]")
    axes[0].set_title("drive moment at the motor side")
    for name in lambdas:
        axes[1].plot(ds.t, ds[name], label=name)
    axes[1].set_ylabel("multipliers [N]")
    axes[1].legend(loc="best", fontsize="small", ncol=max(len(lambdas), 1))
    for ax, w in zip(axes[2 : 2 + len(contacts)], contacts, strict=True):
        ax.plot(ds.t, ds[f"friction_{w}"], "k", label="resultant")
        ax.plot(ds.t, ds[f"friction_long_{w}"], "C0", lw=0.8, label="circumferential")
        ax.plot(ds.t, ds[f"friction_lat_{w}"], "C1", lw=0.8, label="transverse")
        ax.plot(ds.t, ds[f"friction_limit_{w}"], color="C3", ls="--", label="mu N")
        ax.set_ylabel(f"wheel {w} [N]")
        ax.legend(loc="best", fontsize="small", ncol=4)
    if others:
        for name in others:
            axes[-1].plot(ds.t, ds[name], label=name)
        axes[-1].set_ylabel("moment [N m]")
        axes[-1].legend(loc="best", fontsize="small")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(_cite(f"{robot.kind} loads", paper_figure(robot, "loads")))
    return fig


# -- sweeps ----------------------------------------------------------------------------------
# Figures of a sweep's results (`store.open_results`): one dimension per axis
# in grid mode, or a ``run`` dimension with the parameters as coordinates.


def _sweep_params(ds) -> list[str]:
    """The swept parameters: the dimensions (grid) or the coordinates on ``run``."""
    if "run" in ds.dims:
        return [str(c) for c in ds.coords if ds[c].dims == ("run",) and c != "run"]
    return [str(d) for d in ds.dims]


def _choose(ds, x, y, *, need: int) -> tuple[str, str | None]:
    params = _sweep_params(ds)
    for name, value in (("--x", x), ("--y", y)):
        if value is not None and value not in params:
            raise ValueError(f"{name}: {value!r} is not a sweep axis; axes: {', '.join(params)}")
    if x is not None and x == y:
        raise ValueError(f"--x and --y name the same axis {x!r}")
    rest = [p for p in params if p not in (x, y)]
    x = x if x is not None else rest.pop(0)
    if y is None and need > 1 and rest:
        y = rest.pop(0)
    return x, y


def _axis_label(ds, name) -> str:
    attrs = ds[name].attrs
    param = attrs.get("param", name)
    text = name if param == name else f"{name} ({param})"
    units = attrs.get("units", "")
    return f"{text} [{units}]" if units else text


def _is_geometric(values) -> bool:
    v = np.asarray(values, dtype=float)
    if v.size < 3 or np.any(v <= 0):
        return False
    steps = np.diff(np.log(v))
    return bool(np.allclose(steps, steps[0], rtol=1e-6)) and not bool(
        np.allclose(np.diff(v), v[1] - v[0], rtol=1e-6)
    )


def _edges(values) -> np.ndarray:
    """Cell edges around sorted centres (midpoints; in log space for geometric spacing)."""
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5]) if v[0] == 0 else v[0] * np.array([0.9, 1.1])
    w = np.log(v) if _is_geometric(v) else v
    mid = 0.5 * (w[1:] + w[:-1])
    e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    return np.exp(e) if _is_geometric(v) else e


def _middle(da, keep) -> tuple[object, list[str]]:
    """``da`` at the middle value of every dimension not in ``keep``, and words saying so."""
    notes = []
    for dim in da.dims:
        if dim in keep:
            continue
        n = da.sizes[dim]
        i = n // 2
        value = da[dim].values[i]
        units = da[dim].attrs.get("units", "")
        notes.append(f"{dim} = {value:.4g}{' ' + units if units not in ('', '1') else ''}")
        da = da.isel({dim: i})
    return da, notes


def _slip_norm(values):
    from matplotlib.colors import TwoSlopeNorm

    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    top = float(np.max(finite)) if finite.size else 2.0
    return TwoSlopeNorm(vmin=0.0, vcenter=1.0, vmax=min(max(top, 1.1), 3.0))


def _failed_note(ds, sel) -> str:
    if "status" not in ds:
        return ""
    status = np.asarray(sel(ds["status"]).values)
    failed = int(np.count_nonzero((status != "ok") & (status != 0)))
    return f"{failed} failed run{'s' if failed != 1 else ''} (grey, NaN)" if failed else ""


def slip_figure(ds, x: str | None = None, y: str | None = None):
    """Peak slip ratio (largest |friction| / (mu N) over the wheels and the run) over two
    sweep axes (by default the first axis against the friction coefficient if it is swept,
    where the slip boundary lies, else the first two; the others at their middle value, named
    in the title), with the slip boundary (ratio = 1) drawn as a black contour. One axis: a
    line."""
    import matplotlib.lines as mlines

    ratio = ds["peak_slip_ratio"]
    if x is None and y is None:
        params = _sweep_params(ds)
        limit = [p for p in params if ds[p].attrs.get("kind") == "limit"]
        if limit and len(params) > 1:
            y = limit[0]
            x = next(p for p in params if p != y)
    x, y = _choose(ds, x, y, need=2)
    cmap = plt.get_cmap("RdBu_r").with_extremes(bad="0.6")
    fig, ax = plt.subplots(figsize=(7.5, 5.5), layout="constrained")
    subtitle = []
    if "run" in ratio.dims and (y is None or ds.attrs.get("mode") == "zip"):
        order = np.argsort(ds[x].values)
        xs, rs = ds[x].values[order], ratio.values[order]
        ax.plot(xs, rs, "o-", color="C0", ms=3, label="peak slip ratio")
        ax.axhline(1.0, color="k", lw=1.5, label="slip boundary (ratio = 1)")
        ax.set_xlabel(_axis_label(ds, x))
        ax.set_ylabel("peak slip ratio [1]")
        ax.legend(loc="best")
        subtitle += [f"{ratio.sizes['run']} runs", _failed_note(ds, lambda v: v)]
    elif "run" in ratio.dims:
        norm = _slip_norm(ratio.values)
        xs, ys, rs = ds[x].values, ds[y].values, np.ma.masked_invalid(ratio.values)
        sc = ax.scatter(xs, ys, c=rs, cmap=cmap, norm=norm, s=18, edgecolors="none")
        ok = np.isfinite(ratio.values)
        if ok.sum() >= 6 and np.nanmin(rs) < 1.0 < np.nanmax(rs):
            ax.tricontour(xs[ok], ys[ok], ratio.values[ok], levels=[1.0], colors="k")
        fig.colorbar(sc, ax=ax, label="peak slip ratio [1] (slips above 1)", extend="max")
        ax.set_xlabel(_axis_label(ds, x))
        ax.set_ylabel(_axis_label(ds, y))
        subtitle += [f"{ratio.sizes['run']} runs, other parameters vary"]
        subtitle += [_failed_note(ds, lambda v: v)]
    elif y is None:
        sel, notes = _middle(ratio, {x})
        ax.plot(sel[x].values, sel.values, "o-", color="C0", ms=3, label="peak slip ratio")
        ax.axhline(1.0, color="k", lw=1.5, label="slip boundary (ratio = 1)")
        if _is_geometric(sel[x].values):
            ax.set_xscale("log")
        ax.set_xlabel(_axis_label(ds, x))
        ax.set_ylabel("peak slip ratio [1]")
        ax.legend(loc="best")
        if notes:
            subtitle.append("at the middle value of " + ", ".join(notes))
        subtitle.append(_failed_note(ds, lambda v: _middle(v, {x})[0]))
    else:
        sel, notes = _middle(ratio, {x, y})
        sel = sel.transpose(y, x)
        z = np.ma.masked_invalid(np.asarray(sel.values, dtype=float))
        xv, yv = sel[x].values, sel[y].values
        mesh = ax.pcolormesh(
            _edges(xv), _edges(yv), z, cmap=cmap, norm=_slip_norm(z.compressed()), shading="flat"
        )
        fig.colorbar(mesh, ax=ax, label="peak slip ratio [1] (slips above 1)", extend="max")
        handles = []
        if notes:
            subtitle.append("at the middle value of " + ", ".join(notes))
        if z.count() and z.min() < 1.0 < z.max() and min(z.shape) >= 2:
            ax.contour(xv, yv, z, levels=[1.0], colors="k", linewidths=2.0)
            handles.append(mlines.Line2D([], [], color="k", lw=2.0, label="slip boundary (= 1)"))
        elif z.count():
            where = "everywhere" if z.min() >= 1.0 else "nowhere"
            subtitle.append(f"slips {where} in this plane")
        if "status" in ds and _failed_note(ds, lambda v: _middle(v, {x, y})[0]):
            import matplotlib.patches as mpatches

            handles.append(mpatches.Patch(color="0.6", label="failed run (NaN)"))
        if handles:
            ax.legend(handles=handles, loc="upper right", framealpha=0.9)
        for axis, values in (("x", xv), ("y", yv)):
            if _is_geometric(values):
                getattr(ax, f"set_{axis}scale")("log")
        ax.set_xlabel(_axis_label(ds, x))
        ax.set_ylabel(_axis_label(ds, y))
        subtitle.append(_failed_note(ds, lambda v: _middle(v, {x, y})[0]))
    title = "Peak slip ratio" + (f" over {x} and {y}" if y else f" against {x}")
    kind = ds.attrs.get("robot_kind")
    if kind:
        title = f"{kind}: {title}"
    subtitle = [s for s in subtitle if s]
    ax.set_title(title + ("\n" + "; ".join(subtitle) if subtitle else ""), fontsize="medium")
    return fig


def torque_figure(ds, x: str | None = None, by: str | None = None, *, lines: int = 6):
    """Peak drive motor torque against one sweep axis (``x``, the first by default) for up to
    ``lines`` values of another (``by``, the second), the other axes at their middle value;
    slipping runs (``slips``) ringed in red."""
    torque = ds["peak_drive_motor_torque"]
    units = torque.attrs.get("units", "N m")
    x, by = _choose(ds, x, by, need=2)
    slips = ds["slips"] if "slips" in ds else None
    fig, ax = plt.subplots(figsize=(8.5, 5.0), layout="constrained")
    notes = []
    if "run" in torque.dims:
        xs = ds[x].values
        if by is not None and ds.attrs.get("mode") != "zip":
            sc = ax.scatter(xs, torque.values, c=ds[by].values, cmap="viridis", s=14)
            fig.colorbar(sc, ax=ax, label=_axis_label(ds, by))
        else:
            order = np.argsort(xs)
            ax.plot(xs[order], torque.values[order], "o-", ms=3)
        if slips is not None and np.any(slips.values):
            s = np.asarray(slips.values, dtype=bool)
            ax.scatter(
                xs[s], torque.values[s], s=40, facecolors="none", edgecolors="C3", label="slips"
            )
            ax.legend(loc="best")
        notes.append(f"{torque.sizes['run']} runs")
    else:
        keep = {x} | ({by} if by else set())
        sel, notes = _middle(torque, keep)
        slip_sel = _middle(slips, keep)[0] if slips is not None else None
        if by is None:
            picks = [None]
        else:
            n = sel.sizes[by]
            picks = sorted(set(np.linspace(0, n - 1, min(lines, n)).round().astype(int).tolist()))
        cmap = plt.get_cmap("viridis")
        handles, rings = [], None
        for k, j in enumerate(picks):
            line = sel if j is None else sel.isel({by: j})
            color = cmap(k / max(len(picks) - 1, 1)) if j is not None else "C0"
            label = None if j is None else f"{sel[by].values[j]:.3g}"
            handles += ax.plot(line[x].values, line.values, "o-", ms=3, color=color, label=label)
            if slip_sel is not None:
                s = np.asarray((slip_sel if j is None else slip_sel.isel({by: j})).values, bool)
                if s.any():
                    rings = ax.scatter(
                        line[x].values[s], line.values[s], s=50, lw=1.2, facecolors="none",
                        edgecolors="C3", label="slips",
                    )  # fmt: skip
        if by is None:
            handles = []
        if rings is not None:
            handles.append(rings)
        if handles:
            title = _axis_label(ds, by).replace(" (", "\n(") if by else None
            ax.legend(handles=handles, title=title, fontsize="small", title_fontsize="small",
                      loc="upper left", bbox_to_anchor=(1.01, 1.0))  # fmt: skip
        if _is_geometric(sel[x].values):
            ax.set_xscale("log")
    ax.set_xlabel(_axis_label(ds, x))
    ax.set_ylabel(f"peak drive motor torque [{units}]")
    ax.grid(alpha=0.3)
    title = f"Peak drive motor torque against {x}" + (f", by {by}" if by else "")
    kind = ds.attrs.get("robot_kind")
    if kind:
        title = f"{kind}: {title}"
    if notes and "run" not in torque.dims:
        notes = ["at the middle value of " + ", ".join(notes)]
    ax.set_title(title + ("\n" + "; ".join(notes) if notes else ""), fontsize="medium")
    return fig


def travel_time_figure(ds, *, lines: int = 6):
    """``fastest_travel_time`` (``[outputs] fastest``) against the first axis that moves it
    (not a profile axis), one line per value of the second (up to ``lines``), the others at
    their middle value; in zip and lhs sweeps a scatter over the first, coloured by the
    second."""
    T = ds["fastest_travel_time"]
    axes = [p for p in _sweep_params(ds) if ds[p].attrs.get("kind") != "profile"] or (
        _sweep_params(ds))  # fmt: skip
    x, by = axes[0], (axes[1] if len(axes) > 1 else None)
    fig, ax = plt.subplots(figsize=(8.5, 5.0), layout="constrained")
    notes = []
    if "run" in T.dims:
        if by is not None:
            sc = ax.scatter(ds[x].values, T.values, c=ds[by].values, cmap="viridis", s=14)
            fig.colorbar(sc, ax=ax, label=_axis_label(ds, by))
        else:
            ax.plot(ds[x].values, T.values, "o", ms=3)
    else:
        sel, notes = _middle(T, {x} | ({by} if by else set()))
        picks = [None] if by is None else sorted(set(
            np.linspace(0, sel.sizes[by] - 1, min(lines, sel.sizes[by])).round().astype(int)))
        cmap = plt.get_cmap("viridis")
        for k, j in enumerate(picks):
            line = sel if j is None else sel.isel({by: int(j)})
            color = "C0" if j is None else cmap(k / max(len(picks) - 1, 1))
            label = None if j is None else f"{sel[by].values[j]:.3g}"
            ax.plot(line[x].values, line.values, "o-", ms=3, color=color, label=label)
        if by is not None:
            ax.legend(title=_axis_label(ds, by).replace(" (", "\n("), fontsize="small",
                      title_fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
        profile = [p for p in _sweep_params(ds) if ds[p].attrs.get("kind") == "profile"]
        notes = [n for n in notes if n.split(" = ")[0] not in profile]
        notes = ["at the middle value of " + ", ".join(notes)] if notes else []
        if profile:  # the fastest profile replaces the run's own
            notes.append(f"the same for every {', '.join(profile)}")
    missing = int(np.count_nonzero(~np.isfinite(np.asarray(T.values))))
    if missing:
        notes.append(f"{missing} runs without a profile (see fastest_status)")
    ax.set_xlabel(_axis_label(ds, x))
    ax.set_ylabel(f"T* [{T.attrs.get('units', 's')}]")
    ax.grid(alpha=0.3)
    title = f"Travel time of the fastest slip-safe profile against {x}"
    kind = ds.attrs.get("robot_kind")
    if kind:
        title = f"{kind}: {title}"
    ax.set_title(title + ("\n" + "; ".join(notes) if notes else ""), fontsize="medium")
    return fig  # fmt: skip


def sweep_figures(ds, out_dir, x: str | None = None, y: str | None = None) -> list:
    """Write a sweep's figures into ``out_dir``: ``slip_ratio.png`` (`slip_figure`),
    ``torque.png`` (`torque_figure`) and, with ``[outputs] fastest``,
    ``fastest_travel_time.png`` (`travel_time_figure`), each where its variable is in ``ds``;
    nothing for a sweep without axes (one run). Returns the paths."""
    from pathlib import Path as FsPath

    out_dir = FsPath(out_dir)
    written = []
    if not _sweep_params(ds):
        return written
    if "peak_slip_ratio" in ds:
        written.append(out_dir / "slip_ratio.png")
        save(slip_figure(ds, x, y), written[-1])
    if "peak_drive_motor_torque" in ds:
        written.append(out_dir / "torque.png")
        save(torque_figure(ds, x, y), written[-1])
    if "fastest_travel_time" in ds and np.any(np.isfinite(ds["fastest_travel_time"].values)):
        written.append(out_dir / "fastest_travel_time.png")
        save(travel_time_figure(ds), written[-1])
    return written


def fastest_figure(kept, out_dir):
    """Speed of A against the maximum-velocity curve along the distance of A, for the first
    runs' fastest profiles. Returns the written path (None without a profile)."""
    if not kept:
        return None
    fig, ax = plt.subplots(figsize=(7, 4))
    for k, (label, fp) in enumerate(kept):
        color = f"C{k}"
        sigma = np.asarray(fp.sigma)
        ax.plot(sigma, np.asarray(fp.profile.v), color=color,
                label=f"{label}: fastest ({float(fp.travel_time):.4g} s)")  # fmt: skip
        ax.plot(sigma, np.asarray(fp.v_max), color=color, ls=":", lw=1,
                label=f"{label}: maximum-velocity curve")  # fmt: skip
    ax.set_xlabel("distance travelled by A, sigma [m]")
    ax.set_ylabel("v_A [m/s]")
    ax.set_title("fastest slip-safe profile")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    p = out_dir / "fastest.png"
    fig.tight_layout()
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def envelope_figures(ds, robot, out_dir) -> list:
    """v_star against the first axis for each value of the second (lines), and a heatmap
    over the first two axes with the binding wheel marked. Returns the written paths."""
    paths = []
    dims = [d for d in ds.v_star.dims if d != "run"]
    if not dims:
        return paths
    x = dims[0]
    fig, ax = plt.subplots(figsize=(6, 4))
    v = ds.v_star
    if len(dims) >= 2:
        y = dims[1]
        other = {d: 0 for d in dims[2:]}
        for j in range(ds.sizes[y]):
            line = v.isel({y: j, **other})
            ax.plot(ds[x], line, marker=".", label=f"{y} = {float(ds[y][j]):.3g}")
        if ds.sizes[y] <= 10:
            ax.legend(fontsize=7)
    else:
        ax.plot(ds[x], v.isel({d: 0 for d in dims[1:]}), marker=".")
    ax.set_xlabel(f"{x} [{ds[x].attrs.get('units', '')}]")
    ax.set_ylabel("v* (speed scale)")
    ax.set_title("largest slip-safe speed scale")
    ax.grid(alpha=0.3)
    p = out_dir / "v_star.png"
    fig.tight_layout()
    fig.savefig(p, dpi=120)
    plt.close(fig)
    paths.append(p)
    if len(dims) >= 2:
        y = dims[1]
        sel = {d: 0 for d in dims[2:]}
        vv = v.isel(sel).transpose(y, x)
        bw = ds.binding_wheel.isel(sel).transpose(y, x)
        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        mesh = ax.pcolormesh(ds[x], ds[y], vv, shading="nearest", cmap="viridis")
        fig.colorbar(mesh, ax=ax, label="v* (speed scale)")
        names = robot.wheel_contacts
        markers = "os^vD"
        X, Y = np.meshgrid(ds[x].values, ds[y].values)
        for k, w in enumerate(names):
            m = np.asarray(bw) == k
            if m.any():
                ax.scatter(X[m], Y[m], s=12, marker=markers[k % len(markers)],
                           facecolors="none", edgecolors="w", linewidths=0.7,
                           label=f"binds: wheel {w}")  # fmt: skip
        ax.legend(fontsize=7, loc="upper left")
        ax.set_xlabel(f"{x} [{ds[x].attrs.get('units', '')}]")
        ax.set_ylabel(f"{y} [{ds[y].attrs.get('units', '')}]")
        ax.set_title("slip-safe speed envelope")
        p = out_dir / "v_star_map.png"
        fig.tight_layout()
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)
    return paths
