r"""Generic constrained-Lagrange dynamics, robot-agnostic.

A robot supplies its kinetic energy $T(q, \dot q)$, its Pfaffian constraints
$A(q)\dot q = 0$, its passive generalised forces $Q(q, \dot q)$ (rolling and steering
resistance) and the actuator map $B$ (which coordinate each motor moment acts on). Lagrange's
equations with multipliers read

$$ \frac{d}{dt}\frac{\partial T}{\partial \dot q} - \frac{\partial T}{\partial q}
   = Q + B u + A(q)^T \lambda , $$

and the left side is $M(q)\ddot q + c(q, \dot q)$ with $M = \partial^2 T/\partial\dot q^2$ and
$c = (\partial^2 T/\partial\dot q\,\partial q)\dot q - \partial T/\partial q$, all by automatic
differentiation of $T$. The multipliers are the ground forces that enforce the constraints.

- Inverse dynamics (`inverse_dynamics`): given $q, \dot q, \ddot q$ from the kinematics, solve
  the square linear system $[B \;\; A^T] \, [u; \lambda] = M\ddot q + c - Q$ (LU with
  partial pivoting, `linalg`). Where each actuator drives one coordinate of its own
  (B a selection of columns of the identity, ``actuated`` naming them), the rows of the other
  coordinates hold the multipliers alone: $A_R^T \lambda = b_R$ is solved (nc unknowns
  instead of nq), then $u = b_S - A_S^T \lambda$ on the actuated rows S (`solve_reactions`).
- Forward dynamics (`forward_dynamics`): given $u$, solve
  $\begin{bmatrix} M & -A^T \\ A & 0 \end{bmatrix}
   \begin{bmatrix} \ddot q \\ \lambda \end{bmatrix}
   = \begin{bmatrix} Q + B u - c \\ -\dot A \dot q \end{bmatrix}$.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from .._types import Array
from . import linalg as _linalg


def lagrangian_terms(kinetic_energy: Callable, q: Array, qd: Array, qdd: Array) -> Array:
    r"""$\frac{d}{dt}\partial T/\partial\dot q - \partial T/\partial q$ along
    $(q, \dot q, \ddot q)$."""
    dT_dqd = lambda q, qd: jax.grad(kinetic_energy, argnums=1)(q, qd)
    _, ddt = jax.jvp(dT_dqd, (q, qd), (qd, qdd))
    return ddt - jax.grad(kinetic_energy, argnums=0)(q, qd)


def mass_matrix_and_bias(kinetic_energy: Callable, q: Array, qd: Array) -> tuple[Array, Array]:
    """M(q) and c(q, qd) such that the Lagrangian terms equal M qdd + c."""
    c = lagrangian_terms(kinetic_energy, q, qd, jnp.zeros_like(qd))
    M = jax.hessian(kinetic_energy, argnums=1)(q, qd)
    return M, c


def dynamics_lhs(
    kinetic_energy: Callable, passive_forces: Callable, q: Array, qd: Array, qdd: Array
) -> Array:
    r"""The side of Lagrange's equations that the motion fixes:
    $M\ddot q + c - Q$ (what $B u + A^T\lambda$ must balance)."""
    return lagrangian_terms(kinetic_energy, q, qd, qdd) - passive_forces(q, qd)


def reaction_matrix(constraints: Callable, actuation: Array, q: Array) -> Array:
    r"""$[B \;\; A(q)^T]$: the generalised forces of unit actuator moments and of unit
    multipliers. It depends on the configuration alone (no masses, no rates), so along a
    solved geometry it serves every speed and every set of dynamic parameters."""
    A = constraints(q)
    mat = jnp.concatenate([actuation, A.T], axis=1)
    if mat.shape[0] != mat.shape[1]:
        raise ValueError(
            f"inverse_dynamics: {actuation.shape[1]} actuators + {A.shape[0]} constraints "
            f"must equal {q.shape[0]} coordinates"
        )
    return mat


def _rows(nq: int, nc: int, actuated) -> tuple[np.ndarray, np.ndarray]:
    """The unactuated rows R and the actuated rows S (in actuator order) of a system with
    one coordinate per actuator; refused unless R is as long as the multipliers."""
    S = np.asarray(actuated, dtype=int)
    R = np.array([i for i in range(nq) if i not in set(S.tolist())], dtype=int)
    if len(R) != nc or len(set(S.tolist())) != len(S):
        raise ValueError(
            f"inverse_dynamics: {len(S)} distinct actuated coordinates + {nc} constraints must "
            f"equal {nq} coordinates, got actuated = {tuple(S.tolist())}"
        )
    return R, S


def _take(x: Array, rows: np.ndarray) -> Array:
    """The rows ``rows`` (static) of ``x``, as static slices: no gather under vmap."""
    return jnp.stack([x[int(i)] for i in rows])


def solve_reactions(constraints: Callable, actuation: Array, q: Array, rhs: Array,
                    actuated: tuple[int, ...] | None = None) -> Array:  # fmt: skip
    r"""$x = [u; \lambda]$ with $[B \;\; A(q)^T]\,x$ = ``rhs`` (nq,). ``actuated``: the
    coordinate that each actuator drives, where B is that selection of the identity's columns
    (``AbstractRobot.actuated_coordinates``); then only the multipliers' square system is
    eliminated (the unactuated rows), and u follows from the actuated rows by one product.
    Otherwise (None) the whole system is."""
    if actuated is None:
        return _linalg.solve(reaction_matrix(constraints, actuation, q), rhs)
    At = constraints(q).T  # (nq, nc)
    R, S = _rows(At.shape[0], At.shape[1], actuated)
    lam = _linalg.solve(_take(At, R), _take(rhs, R))
    # u = b_S - A_S^T lambda by scalar sums (a batched small dot_general is slower under vmap)
    u = [rhs[int(i)] - sum(At[int(i), m] * lam[m] for m in range(At.shape[1])) for i in S]
    return jnp.concatenate([jnp.stack(u), lam])


def reaction_inverse_matrix(constraints: Callable, actuation: Array, q: Array,
                            actuated: tuple[int, ...] | None = None) -> Array:  # fmt: skip
    r"""The inverse of $[B \;\; A(q)^T]$ (nq, nq), so that `solve_reactions` is one product
    with it; with ``actuated`` (as there) assembled from the inverse $G$ of the unactuated
    rows' $A_R^T$ (nc, nc): column i of the inverse is $[-A_S^T G_{:,p}; G_{:,p}]$ for the
    p-th unactuated coordinate i, and $[e_j; 0]$ for the coordinate of actuator j."""
    if actuated is None:
        return _linalg.inv(reaction_matrix(constraints, actuation, q))
    At = constraints(q).T
    nq, nc = At.shape
    R, S = _rows(nq, nc, actuated)
    G = _linalg.inv(_take(At, R))
    # -A_S^T G by scalar sums (a batched small dot_general is slower under vmap)
    top = [[-sum(At[int(i), m] * G[m, p] for m in range(nc)) for p in range(nc)] for i in S]
    # Entry by entry (static positions): one fused concatenation under vmap.
    where_r = {int(i): p for p, i in enumerate(R)}
    where_s = {int(i): j for j, i in enumerate(S)}
    zero, one = jnp.zeros((), At.dtype), jnp.ones((), At.dtype)
    rows = []
    for j in range(len(S)):
        rows.append([top[j][where_r[i]] if i in where_r else (one if where_s[i] == j else zero)
                     for i in range(nq)])  # fmt: skip
    for m in range(nc):
        rows.append([G[m, where_r[i]] if i in where_r else zero for i in range(nq)])
    return jnp.stack([jnp.stack(r) for r in rows])


def inverse_dynamics(
    kinetic_energy: Callable,
    constraints: Callable,
    passive_forces: Callable,
    actuation: Array,
    q: Array,
    qd: Array,
    qdd: Array,
    actuated: tuple[int, ...] | None = None,
) -> tuple[Array, Array, lx.RESULTS]:
    """Actuator moments ``u`` (nu,) and multipliers ``lam`` (nc,) for a prescribed motion,
    with the linear solver's verdict (a singular system is data, never an exception).

    Requires nu + nc = nq (one unknown per equation), true for the robots here. The square
    system is solved by LU with partial pivoting in plain XLA operations
    (`linalg.solve`: no LAPACK custom call, which deadlocked XLA:CPU's thread pool
    inside vmapped runs; lineax's LU cost 4x as much per sample); with ``actuated`` only its
    multipliers' part (`solve_reactions`)."""
    lhs = dynamics_lhs(kinetic_energy, passive_forces, q, qd, qdd)
    x = solve_reactions(constraints, actuation, q, lhs, actuated)
    nu = actuation.shape[1]
    return x[:nu], x[nu:], _verdict(x)


def _verdict(x: Array) -> lx.RESULTS:
    """The solve's verdict: LU with partial pivoting (`linalg.solve`) returns non-finite
    values exactly where the system is singular."""
    return lx.RESULTS.where(jnp.all(jnp.isfinite(x)), lx.RESULTS.successful,
                            lx.RESULTS.singular)  # fmt: skip


def forward_dynamics(
    kinetic_energy: Callable,
    constraints: Callable,
    passive_forces: Callable,
    actuation: Array,
    q: Array,
    qd: Array,
    u: Array,
) -> tuple[Array, Array, lx.RESULTS]:
    """Accelerations ``qdd`` and multipliers ``lam`` for given actuator moments ``u``, with
    the linear solver's verdict."""
    M, c = mass_matrix_and_bias(kinetic_energy, q, qd)
    A = constraints(q)
    A_dot = jax.jvp(constraints, (q,), (qd,))[1]
    nq, nc = q.shape[0], A.shape[0]
    mat = jnp.block([[M, -A.T], [A, jnp.zeros((nc, nc))]])
    rhs = jnp.concatenate([passive_forces(q, qd) + actuation @ u - c, -A_dot @ qd])
    x = _linalg.solve(mat, rhs)
    return x[:nq], x[nq:], _verdict(x)
