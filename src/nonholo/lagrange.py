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
  partial pivoting, `nonholo._linalg`).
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

from . import _linalg
from ._types import Array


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


def dynamics_lhs(kinetic_energy: Callable, passive_forces: Callable, q: Array, qd: Array,
                 qdd: Array) -> Array:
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


def inverse_dynamics(
    kinetic_energy: Callable,
    constraints: Callable,
    passive_forces: Callable,
    actuation: Array,
    q: Array,
    qd: Array,
    qdd: Array,
) -> tuple[Array, Array, lx.RESULTS]:
    """Actuator moments ``u`` (nu,) and multipliers ``lam`` (nc,) for a prescribed motion,
    with the linear solver's verdict (a singular system is data, never an exception).

    Requires nu + nc = nq (one unknown per equation), true for the robots here. The square
    system is solved by LU with partial pivoting in plain XLA operations
    (`nonholo._linalg.solve`: no LAPACK custom call, which deadlocked XLA:CPU's thread pool
    inside vmapped runs; lineax's LU cost 4x as much per sample)."""
    lhs = dynamics_lhs(kinetic_energy, passive_forces, q, qd, qdd)
    mat = reaction_matrix(constraints, actuation, q)
    x = _linalg.solve(mat, lhs)
    nu = actuation.shape[1]
    return x[:nu], x[nu:], _verdict(x)


def _verdict(x: Array) -> lx.RESULTS:
    """The solve's verdict: LU with partial pivoting (`nonholo._linalg.solve`) returns non-finite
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
