"""Figures (matplotlib is imported here only). Each function takes an xarray dataset as
written by `nonholo.io.motion_dataset` and returns a matplotlib Figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def path_figure(ds, path=None, robot=None):
    """The paper's Fig. 5: the guide path and the traces of the robot's points (every
    ``x_<p>``/``y_<p>`` pair of the dataset; ``robot``, if given, names them)."""
    fig, ax = plt.subplots(figsize=(7, 6), layout="constrained")
    if path is not None:
        import jax

        s = np.linspace(0.0, float(path.length), 800)
        xy = np.asarray(jax.vmap(path.position)(s))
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
    (the paper's Fig. 6 for the three-wheeled robot, Fig. 7 for the two-wheeled one); without
    a declaration: the wheel speeds, each reported coordinate, and the speed of A."""
    panels = list(robot.kinematics_panels)
    if not panels:
        panels = [(tuple(f"omega_{w}" for w in robot.wheel_names), "wheel speed [rad/s]")]
        panels += [((c.name,), f"{c.name} [{c.units}]") for c in robot.coordinate_parts if c.report]
        panels.append((("v_A",), "v_A [m/s]"))
    title = f"{robot.kind} kinematics"
    if robot.paper_figure is not None:
        title += f" (paper Fig. {robot.paper_figure})"
    return _panels(ds, panels, title)


def save(fig, path) -> None:
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_figures(ds, robot, path, out_dir) -> list:
    """Write a run's figures into ``out_dir``: ``fig5_path.png``, the kinematics figure
    (``fig<N>_kinematics.png`` with the robot's paper figure number, else
    ``kinematics.png``) and ``fig8_loads.png`` (if the dataset has loads). Returns the paths."""
    from pathlib import Path as FsPath

    out_dir = FsPath(out_dir)
    written = [out_dir / "fig5_path.png"]
    save(path_figure(ds, path, robot), written[-1])
    number = robot.paper_figure
    written.append(out_dir / (f"fig{number}_kinematics.png" if number else "kinematics.png"))
    save(kinematics_figure(ds, robot), written[-1])
    if "drive_motor_torque" in ds:
        written.append(out_dir / "fig8_loads.png")
        save(loads_figure(ds, robot), written[-1])
    return written


def loads_figure(ds, robot):
    """The paper's Fig. 8: drive motor torque, multipliers, friction on each wheel contact
    against its mu N limit, and the other actuators' moments (as the robot declares them)."""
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
    fig.suptitle(f"{robot.kind} loads (paper Fig. 8)")
    return fig
