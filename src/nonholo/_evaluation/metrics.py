"""Per-run summaries of sampled series (pure functions, vmappable)."""

from __future__ import annotations

import jax.numpy as jnp

from .._types import Array


def peak_rate(x: Array, t: Array) -> Array:
    """Largest |dx/dt| by differences of consecutive samples (units of x per s).

    For a series with a jump this grows as the sampling gets finer (jump / dt); for a
    continuous one it converges. Compare at two sample spacings to tell them apart."""
    return jnp.max(jnp.abs(jnp.diff(x, axis=0) / jnp.diff(t)[:, None] if x.ndim > 1
                           else jnp.diff(x) / jnp.diff(t)), axis=0)  # fmt: skip


def peak(x: Array) -> Array:
    """Largest |x| over the run."""
    return jnp.max(jnp.abs(x), axis=0)
