"""Per-run metrics: peaks of sampled series (pure functions, vmappable) and the table of
metrics a run's `Summary` gives (`summary_metrics`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

from .._types import Array
from .runs import COMPONENTS, STATUS


def peak_rate(x: Array, t: Array) -> Array:
    """Largest |dx/dt| by differences of consecutive samples (units of x per s).

    For a series with a jump this grows as the sampling gets finer (jump / dt); for a
    continuous one it converges. Compare at two sample spacings to tell them apart."""
    return jnp.max(jnp.abs(jnp.diff(x, axis=0) / jnp.diff(t)[:, None] if x.ndim > 1
                           else jnp.diff(x) / jnp.diff(t)), axis=0)  # fmt: skip


def peak(x: Array) -> Array:
    """Largest |x| over the run."""
    return jnp.max(jnp.abs(x), axis=0)


class Metric(NamedTuple):
    """One per-run metric of a `Summary`: what a sweep stores, what sensitivities and design
    differentiate.

    - `extract(summary, mu_ratio)`: the value; ``mu_ratio`` = mu_0 / mu rescales the slip
      ratios for a friction coefficient mu other than the robot's mu_0 (1 for the robot's).
    - `dtype`, `units` (CF: ``"1"`` where dimensionless), `long_name`, `attrs` (CF flags).
    - `differentiable`: a smooth function of the parameters (a float, not a flag, index or
      count), offered to `nonholo.sensitivities` and `nonholo.design`.
    """

    extract: Callable
    dtype: str
    units: str
    long_name: str
    attrs: dict = {}
    differentiable: bool = False


def _flags(meanings) -> dict:
    return {"flag_values": list(range(len(meanings))), "flag_meanings": " ".join(meanings)}


def summary_metrics(robot) -> dict[str, Metric]:
    """The per-run metrics of ``robot``'s runs, named after its declarations (wheels'
    contacts, actuators): one table for sweeps' result variables, sensitivities and design."""
    contacts = robot.wheel_contacts
    ratio = lambda s, k: s.peak_slip_ratio * k
    peak = lambda s, k: jnp.max(ratio(s, k))
    binding = lambda s: jnp.argmax(s.peak_slip_ratio)
    f8 = lambda fn, units, what, smooth=False: Metric(fn, "float64", units, what, {}, smooth)
    out = {
        "status": Metric(
            lambda s, k: s.status.astype(jnp.int8), "int8", "1", "run status", _flags(STATUS)
        ),
        "slips": Metric(
            lambda s, k: peak(s, k) >= 1.0, "bool", "1", "some wheel exceeds mu N (slip ratio >= 1)"
        ),
        "peak_slip_ratio": f8(
            peak, "1", "largest |friction| / (mu N) over wheels and the run", True
        ),
        "slip_margin": f8(
            lambda s, k: 1.0 - peak(s, k), "1", "1 - peak_slip_ratio (the run slips below 0)"
        ),
        "binding_wheel": Metric(
            lambda s, k: binding(s).astype(jnp.int8),
            "int8",
            "1",
            "wheel whose slip ratio peaks highest",
            _flags(contacts),
        ),
        "binding_component": Metric(
            lambda s, k: s.peak_slip_component[binding(s)].astype(jnp.int8),
            "int8",
            "1",
            "larger friction component there",
            _flags(COMPONENTS),
        ),
        "binding_time": f8(
            lambda s, k: s.peak_slip_time[binding(s)],
            "s",
            "time of the binding wheel's peak slip ratio",
        ),
        "binding_s_E": f8(
            lambda s, k: s.peak_slip_s_E[binding(s)], "m", "path position of E at the binding peak"
        ),
    }
    for j, w in enumerate(contacts):
        out[f"peak_slip_ratio_{w}"] = f8(
            lambda s, k, j=j: ratio(s, k)[j], "1", f"largest slip ratio of wheel {w}", True
        )
    # The tip margin does not depend on mu; the nearer limit does (through the slip margin).
    out["min_tip_margin"] = f8(
        lambda s, k: s.tip_margin,
        "1",
        "smallest normal load / its static value over wheels and the run (the robot tips at 0)",
    )
    out["lifted"] = Metric(
        lambda s, k: jnp.any(s.lifted).astype(jnp.int8),
        "int8",
        "1",
        "some wheel lifts off: its normal load reaches 0 (min_tip_margin "
        "<= 0; its slip ratio is then inf)",
        _flags(("on_ground", "lifted")),
    )
    # a lifted wheel's slip ratio is inf by convention: the nearer limit there is tip
    out["first_limit"] = Metric(
        lambda s, k: (jnp.any(s.lifted) | (s.tip_margin < 1.0 - peak(s, k))).astype(jnp.int8),
        "int8",
        "1",
        "the nearer limit: slip (slip_margin < min_tip_margin) or tip (also where a wheel lifted)",
        _flags(("slip", "tip")),
    )
    out["peak_drive_torque"] = f8(
        lambda s, k: s.peak_drive_torque, "N m", "largest |drive moment|", True
    )
    out["peak_drive_motor_torque"] = f8(
        lambda s, k: s.peak_drive_motor_torque,
        "N m",
        "largest |drive moment| at the motor side",
        True,
    )
    out["rms_drive_motor_torque"] = f8(
        lambda s, k: s.rms_drive_motor_torque, "N m", "RMS drive moment at the motor side", True
    )
    for i, a in enumerate(robot.actuators):
        out[f"peak_{a.series}"] = f8(
            lambda s, k, i=i: s.peak_torque[i], "N m", f"largest |{a.description}|", True
        )
        if a.motor_series is not None:
            out[f"peak_{a.motor_series}"] = f8(
                lambda s, k, i=i: s.peak_motor_torque[i],
                "N m",
                f"largest |{a.description}| at the motor",
                True,
            )
            out[f"rms_{a.motor_series}"] = f8(
                lambda s, k, i=i: s.rms_motor_torque[i],
                "N m",
                f"RMS {a.description} at the motor",
                True,
            )
    out["energy"] = f8(lambda s, k: s.energy, "J", "actuator energy over the run", True)
    out["peak_power"] = f8(lambda s, k: s.peak_power, "W", "largest |actuator power|", True)
    out["travel_time"] = f8(
        lambda s, k: s.travel_time, "s", "time of the profile's last knot", True
    )
    out["regularised_fraction"] = f8(
        lambda s, k: s.regularised_fraction, "1", "share of moving samples in the smooth-sign band"
    )
    out["num_steps"] = Metric(
        lambda s, k: s.num_steps.astype(jnp.int32), "int32", "1", "ODE steps of the geometry solve"
    )
    return out
