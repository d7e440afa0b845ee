"""Construction-time validation of physical parameters (host side, skipped under tracing)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np


def as_float(x) -> jax.Array:
    """Convert a number or array to a float64 JAX array (tracers pass through)."""
    return jnp.asarray(x, dtype=float)


def concrete(x) -> np.ndarray | None:
    """The value of ``x`` as a float64 numpy array, or ``None`` when ``x`` is traced (under
    ``jit``/``vmap``/``grad``) or not numeric. The one way this package asks "is this traced?":
    host-side checks run on concrete values only."""
    if isinstance(x, jax.core.Tracer):
        return None
    try:
        return np.asarray(x, dtype=float)
    except (TypeError, ValueError, jax.errors.ConcretizationTypeError):
        return None


def check_value(
    owner: str,
    name: str,
    x,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = True,
    high_open: bool = False,
) -> None:
    """Raise ``ValueError`` naming ``owner.name`` if a concrete value is not finite or out of range.

    The message gives the accepted interval, an infinite end open since inf is refused:
    ``must lie in [0, inf), got -1.0``.

    Values that are tracers (under ``jit``/``vmap``/``grad``) are not checked: validation is a
    host-side guard for user input, not a runtime assertion.
    """
    arr = concrete(x)
    if arr is None:
        return
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner}.{name} must be finite, got {arr.tolist()}")
    too_low = arr <= low if low_open else arr < low
    too_high = arr >= high if high_open else arr > high
    if np.any(too_low) or np.any(too_high):
        # an infinite end is never accepted (the value must be finite): an open bracket
        lo = "(" if low_open or low == -math.inf else "["
        hi = ")" if high_open or high == math.inf else "]"
        raise ValueError(
            f"{owner}.{name} must lie in {lo}{low:g}, {high:g}{hi}, got {arr.tolist()}"
        )


def check_positive(owner: str, name: str, x) -> None:
    check_value(owner, name, x, low=0.0)
