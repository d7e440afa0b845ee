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


def loads_figure(ds):
    """The paper's Fig. 8 (three-wheeled): drive motor torque, multipliers, friction on each
    wheel against its mu N limit, and the steering torque."""
    contacts = [
        v[len("friction_limit_") :] for v in ds.data_vars if v.startswith("friction_limit_")
    ]
    lambdas = [v for v in ds.data_vars if v.startswith("lambda_")]
    n = 3 + len(contacts)
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.3 * n), sharex=True, layout="constrained")
    axes[0].plot(ds.t, ds.drive_motor_torque, "C0")
    axes[0].set_ylabel("M_NS [N m]")
    axes[0].set_title(
        "drive motor torque (M_n / i_N)"
        if "steer_torque" in ds
        else "drive motor torque, both wheels"
    )
    for name in lambdas:
        axes[1].plot(ds.t, ds[name], label=name)
    axes[1].set_ylabel("multipliers [N]")
    axes[1].legend(loc="best", fontsize="small", ncol=len(lambdas))
    for ax, w in zip(axes[2 : 2 + len(contacts)], contacts, strict=True):
        ax.plot(ds.t, ds[f"friction_{w}"], "k", label="resultant")
        ax.plot(ds.t, ds[f"friction_long_{w}"], "C0", lw=0.8, label="circumferential")
        ax.plot(ds.t, ds[f"friction_lat_{w}"], "C1", lw=0.8, label="transverse")
        ax.axhline(float(ds[f"friction_limit_{w}"][0]), color="C3", ls="--", label="mu N")
        ax.set_ylabel(f"wheel {w} [N]")
        ax.legend(loc="best", fontsize="small", ncol=4)
    if "steer_torque" in ds:
        axes[-1].plot(ds.t, ds.steer_torque, "C2")
        axes[-1].set_ylabel("M_s [N m]")
        axes[-1].set_title("steering torque at the wheel")
    else:
        for name in ("wheel_torque_2", "wheel_torque_3"):
            axes[-1].plot(ds.t, ds[name], label=name)
        axes[-1].set_ylabel("wheel torque [N m]")
        axes[-1].legend(loc="best", fontsize="small")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Loads (paper Fig. 8)")
    return fig
