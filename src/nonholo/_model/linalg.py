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

`solve` is Gaussian elimination with partial pivoting and back substitution (unrolled over
the entries for small systems, a loop over the columns for larger ones); its derivative is
the standard one, dx = A^{-1}(db - dA x), by a custom JVP (so the derivative program is the
same elimination again, not the differentiated pivoting). A singular system gives
non-finite values, exactly as LU does: the callers' verdicts read them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._types import Array

#: Systems up to this size are eliminated entry by entry, unrolled (see `_eliminate`).
UNROLL_MAX = 12


def _eliminate(a: Array, b: Array) -> Array:
    """Solve ``a x = b``, ``a`` (n, n), ``b`` (n, k): Gaussian elimination with partial
    (row) pivoting, then back substitution, as LAPACK's ``getrf`` + ``getrs`` do. Every
    operation on ``b`` is linear in ``b`` with coefficients taken from ``a`` alone, so the
    function transposes (reverse mode through the custom JVP).

    Up to `UNROLL_MAX` unknowns the elimination is unrolled over the scalar entries (a row
    swap is a select per entry), so that under vmap every operation is one element-wise
    operation over the batch and XLA fuses them: 5x faster per sample than the column loop
    on a 6 x 6 system (0.29 against 1.4 us on the CPU). Larger systems loop over the columns
    (a fori_loop: the program stays small whatever n)."""
    if a.shape[0] <= UNROLL_MAX:
        return _eliminate_unrolled(a, b)
    return _eliminate_loop(a, b)


def _eliminate_unrolled(a: Array, b: Array) -> Array:
    # lax primitives throughout (not jnp's jitted wrappers): the unrolled program has a few
    # hundred operations, and under vmap each jnp call is batched as a sub-program of its own,
    # which made tracing a sweep's chunk function seconds slower.
    n, k = b.shape
    select, absolute = jax.lax.select, jax.lax.abs
    # The rows still to eliminate, each from the current column on, then b's entries.
    live = [[a[i, j] for j in range(n)] + [b[i, c] for c in range(k)] for i in range(n)]
    upper = []  # the pivot rows in elimination order: upper[j] = a[j, j:], then b[j]
    for _ in range(n):
        # The pivot: the first largest |entry| of the column among the live rows (as argmax):
        # is_p[i] says whether live row i is the pivot row.
        best = absolute(live[0][0])
        chosen = [None] * len(live)
        for i in range(1, len(live)):
            bigger = absolute(live[i][0]) > best
            best = select(bigger, absolute(live[i][0]), best)
            chosen[i] = bigger
        # Row i is the pivot if it was the last to beat the best so far.
        is_p = [None] * len(live)
        later = None
        for i in range(len(live) - 1, 0, -1):
            is_p[i] = chosen[i] if later is None else chosen[i] & ~later
            later = chosen[i] if later is None else later | chosen[i]
        pivot = live[0]
        for i in range(1, len(live)):
            pivot = [select(is_p[i], x, y) for x, y in zip(live[i], pivot, strict=True)]
        upper.append(pivot)
        # The first live row takes the pivot row's place; every other row loses the column.
        rest = [[select(is_p[i], x, y) for x, y in zip(live[0], live[i], strict=True)]
                for i in range(1, len(live))]  # fmt: skip
        live = [[y - (row[0] / pivot[0]) * x for x, y in zip(pivot[1:], row[1:], strict=True)]
                for row in rest]  # fmt: skip
    x = [None] * n
    for j in range(n - 1, -1, -1):
        row = upper[j]
        x[j] = []
        for c in range(k):
            acc = row[n - j + c]
            for m in range(j + 1, n):
                acc = acc - row[m - j] * x[m][c]
            x[j].append(acc / row[0])
    return jnp.stack([jnp.stack(r) for r in x])


def _eliminate_loop(a: Array, b: Array) -> Array:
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
