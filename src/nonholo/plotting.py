"""Figures (matplotlib is imported here only). Each function takes an xarray dataset as
written by `nonholo.io.motion_dataset` and returns a matplotlib Figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def path_figure(ds, path=None):
    """The paper's Fig. 5: the guide path and the traces of A, E and wheel 4."""
    fig, ax = plt.subplots(figsize=(7, 6), layout="constrained")
    if path is not None:
        import jax

        s = np.linspace(0.0, float(path.length), 800)
        xy = np.asarray(jax.vmap(path.position)(s))
        ax.plot(xy[:, 0], xy[:, 1], color="0.75", lw=6, label="guide path", zorder=0)
    ax.plot(ds.x_E, ds.y_E, "k--", lw=1.2, label="E (sensor)")
    ax.plot(ds.x_A, ds.y_A, "C0", lw=1.5, label="A (driving axle)")
    ax.plot(ds.x_4, ds.y_4, "C3", lw=1.0, label="wheel 4")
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


def kinematics_figure(ds):
    """The paper's Fig. 6 (three-wheeled) or Fig. 7 (two-wheeled): wheel speeds, frame rate,
    steering angle and rate (three-wheeled) or frame yaw (two-wheeled), speed of A."""
    if ds.attrs.get("robot") == "three_wheel":
        panels = [
            (["omega_2", "omega_3", "omega_4"], "wheel speed [rad/s]"),
            (["gamma_dot"], "frame rate [rad/s]"),
            (["phi"], "steering angle [rad]"),
            (["phi_dot"], "steering rate [rad/s]"),
            (["v_A"], "v_A [m/s]"),
        ]
        title = "Three-wheeled robot kinematics (paper Fig. 6)"
    else:
        panels = [
            (["omega_2", "omega_3", "omega_4"], "wheel speed [rad/s]"),
            (["gamma_dot"], "frame rate [rad/s]"),
            (["gamma"], "frame yaw [rad]"),
            (["v_A"], "v_A [m/s]"),
        ]
        title = "Two-wheeled robot kinematics (paper Fig. 7)"
    return _panels(ds, panels, title)


def save(fig, path) -> None:
    fig.savefig(path, dpi=120)
    plt.close(fig)
