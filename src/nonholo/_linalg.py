r"""Small dense linear solves in plain XLA operations (no LAPACK custom call).

The reaction and forward-dynamics systems are square and tiny (at most 7 unknowns here), and
they are solved once per sample inside vmapped runs. `jax.numpy.linalg.solve` lowers a batch
of them to LAPACK's ``getrf`` as a custom call, which on the CPU backend splits the batch over
XLA's intra-op thread pool from inside a pool thread and waits for the parts there; with
other work of the same program queued on the pool this was seen to deadlock (every XLA
thread idle, the run never returning: two ``LuDecompositionKernel`` calls blocked in
``ParallelBatchMap``, measured with gdb on a gradient check of the two-wheeled robot). An
elimination written in element-wise XLA operations vectorises over the batch like the rest
of the run, leaves nothing to the thread pool but XLA's own kernels, and for systems this
small costs no more.

`solve` is Gaussian elimination with partial pivoting and back substitution, loops over the
columns;
its derivative is the standard one, dx = A^{-1}(db - dA x), by a custom JVP (so the
derivative program is the same elimination again, not the differentiated pivoting). A
singular system gives non-finite values, exactly as LU does: the callers' verdicts read
them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._types import Array


def _eliminate(a: Array, b: Array) -> Array:
    """Solve ``a x = b``, ``a`` (n, n), ``b`` (n, k): Gaussian elimination with partial
    (row) pivoting, then back substitution, as LAPACK's ``getrf`` + ``getrs`` do; each a
    loop over the columns (a fori_loop, so the program stays small whatever n). Every
    operation on ``b`` is linear in ``b`` with coefficients taken from ``a`` alone, so the
    function transposes (reverse mode through the custom JVP)."""
    n = a.shape[0]
    rows = jnp.arange(n)

    def eliminate(j, ab):
        a, b = ab
        # The pivot: the largest |entry| of column j among rows j..n-1; swap it into row j.
        p = jnp.argmax(jnp.where(rows >= j, jnp.abs(a[:, j]), -1.0))

        def swap(m):
            row_p = jnp.sum(jnp.where((rows == p)[:, None], m, 0.0), axis=0)
            return jnp.where((rows == j)[:, None], row_p, jnp.where((rows == p)[:, None], m[j], m))

        a, b = swap(a), swap(b)
        factor = jnp.where(rows > j, a[:, j] / a[j, j], 0.0)[:, None]
        return a - factor * a[j], b - factor * b[j]

    a, b = jax.lax.fori_loop(0, n, eliminate, (a, b))

    def substitute(k, x):
        # Row j of the upper triangle; x is still zero in rows <= j.
        j = n - 1 - k
        return x.at[j].set((b[j] - a[j] @ x) / a[j, j])

    return jax.lax.fori_loop(0, n, substitute, jnp.zeros_like(b))


@jax.custom_jvp
def _solve(a: Array, b: Array) -> Array:
    return _eliminate(a, b)


@_solve.defjvp
def _solve_jvp(primals, tangents):
    a, b = primals
    da, db = tangents
    x = _eliminate(a, b)
    return x, _eliminate(a, db - da @ x)


def solve(a: Array, b: Array) -> Array:
    """``x`` with ``a @ x = b`` for a small square ``a`` (n, n) and ``b`` (n,) or (n, k);
    non-finite where ``a`` is singular. Vmappable and differentiable in both arguments."""
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"solve: a must be square (n, n), got shape {a.shape}")
    if b.shape[0] != a.shape[0] or b.ndim not in (1, 2):
        raise ValueError(f"solve: b must be (n,) or (n, k) with n = {a.shape[0]}, got {b.shape}")
    dtype = jnp.result_type(a, b)
    a, b = a.astype(dtype), b.astype(dtype)
    if b.ndim == 1:
        return _solve(a, b[:, None])[:, 0]
    return _solve(a, b)


def inv(a: Array) -> Array:
    """The inverse of a small square ``a``; non-finite where ``a`` is singular."""
    return solve(a, jnp.eye(a.shape[0], dtype=a.dtype))
