"""KKT polishing of a swing NLP: Newton on the KKT system of a fixed active set, from an
augmented-Lagrangian iterate that has found the active set but not met the tolerances.

On some course swings (a short gap after a long one, under the approach wedge) the augmented
Lagrangian (:mod:`brachx.trajopt.solver`) stalls within 1 % of the optimal cost: after 1000
steps the constraints are met to 1e-5 to 1e-8 and the Lagrangian's gradient is 1e-10 to 1e-3,
against the tolerances 1e-9 and 1e-7, with the penalty at 1e6.  At such an iterate the active
set is known, so what remains is a square nonlinear system: stationarity
``grad J + Jc^T y + JA^T nu_A = 0``, ``c = 0`` and ``g_A = 0``.  :func:`polish_solution` solves
it by Newton's method in dense form (N = 41 nodes: 205 variables, 4N + 4 equalities and 3N
inequalities, a 496 x 496 system per step); the inactive inequalities carry the rows
``nu_i = 0``.  The active set starts as the iterate's positive multipliers and violated
constraints; between rounds a constraint whose multiplier came out negative leaves it and one
that came out violated joins it (a primal-dual active-set update).  The last node's path
constraint is never in it: the terminal condition ``x_N = xF`` implies it, and its gradient
would repeat theirs.  Each step solves the system by LU with +-1e-10 on the diagonal.

A polished point is accepted only by the solver's own test (max |c| and the largest
inequality violation <= ``tol_constraint``, the Lagrangian's gradient <= ``tol_stationarity``)
with ``nu >= 0``, ``g_A`` at zero, ``nu = 0`` off the active set, and the KKT matrix's inertia
of a strict local minimum (:func:`is_local_minimum`); otherwise the input comes back unchanged.
Written by hand because no JAX library polishes an NLP's active set (jaxopt's solvers are for
unconstrained or box-constrained problems) and the dense KKT solve of one small problem vmaps
over a batch as it is.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

from brachx.trajopt.problem import (
    NODE_DIM,
    STATE_DIM,
    Problem,
    equality_constraints,
    inequality_constraints,
    objective,
)
from brachx.trajopt.solver import Solution, SolverOptions, solution_of

POLISH_ROUNDS = 3  # active-set updates [-]
POLISH_STEPS = 4  # Newton steps per active set [-]
KKT_REGULARISATION = 1e-10  # +- on the KKT matrix's diagonal [-]


def _split(z: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    w = z.reshape(n, NODE_DIM)
    return w[:, :STATE_DIM], w[:, STATE_DIM:]


def _kkt_system(
    z: jax.Array, y: jax.Array, nu: jax.Array, active: jax.Array, problem: Problem, n: int
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(K, grad, c, g) at the variables z (5N,), the equality multipliers y (4N+4,) and the
    inequality multipliers nu (3N,): the KKT matrix (5N + 7N + 4 square) of the active set
    ``active`` (3N,) bool, whose rows off the active set are ``dnu_i = -nu_i``, the gradient
    of the Lagrangian ``J + y.c + nu_A.g_A`` of the active set (5N,: the Newton step sets
    the other nu_i to zero), and the constraints c (4N+4,), g (3N,)."""
    c_fn = lambda v: equality_constraints(*_split(v, n), problem)  # noqa: E731
    g_fn = lambda v: inequality_constraints(*_split(v, n), problem)  # noqa: E731

    def lagrangian(v: jax.Array) -> jax.Array:
        return objective(*_split(v, n), problem) + y @ c_fn(v) + nu @ g_fn(v)

    grad = jax.grad(lagrangian)(z)
    hess = jax.jacfwd(jax.grad(lagrangian))(z)
    jc, jg = jax.jacfwd(c_fn)(z), jax.jacfwd(g_fn)(z)
    c, g = c_fn(z), g_fn(z)
    a = active.astype(z.dtype)
    nz, nc, ng = z.size, c.size, g.size
    kkt = jnp.zeros((nz + nc + ng, nz + nc + ng), z.dtype)
    kkt = kkt.at[:nz, :nz].set(hess)
    kkt = kkt.at[:nz, nz : nz + nc].set(jc.T).at[nz : nz + nc, :nz].set(jc)
    kkt = kkt.at[:nz, nz + nc :].set(jg.T * a[None, :])
    kkt = kkt.at[nz + nc :, :nz].set(jg * a[:, None])
    kkt = kkt.at[nz + nc :, nz + nc :].set(jnp.diag(1.0 - a))
    return kkt, grad + jg.T @ (nu * (a - 1.0)), c, g


def _kkt_step(
    z: jax.Array, y: jax.Array, nu: jax.Array, active: jax.Array, problem: Problem, n: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One full Newton step (z, y, nu) on the KKT system of :func:`_kkt_system`, regularised
    by ``+-KKT_REGULARISATION`` on the diagonal (dependent active constraints)."""
    kkt, grad, c, g = _kkt_system(z, y, nu, active, problem, n)
    a = active.astype(z.dtype)
    rhs = -jnp.concatenate([grad, c, a * g + (1.0 - a) * nu])
    nz, nc = z.size, y.size
    reg = jnp.where(jnp.arange(rhs.size) < nz, KKT_REGULARISATION, -KKT_REGULARISATION)
    step = jnp.linalg.solve(kkt + jnp.diag(reg.astype(z.dtype)), rhs)
    return z + step[:nz], y + step[nz : nz + nc], nu + step[nz + nc :]


def is_local_minimum(kkt: jax.Array, num_variables: int, num_multipliers: int) -> jax.Array:
    """Whether the KKT matrix ``kkt`` has the inertia of a strict local minimum:
    ``num_variables`` positive eigenvalues and ``num_multipliers`` (equalities and active
    inequalities) negative, none near zero, i.e. the Hessian of the Lagrangian is positive
    definite on the tangent space of the active constraints and their gradients are
    independent (the second-order sufficient condition).  The rows ``nu_i = 0`` of the
    inactive inequalities add one positive eigenvalue each."""
    eig = jnp.linalg.eigvalsh(kkt)
    small = 1e-10 * jnp.max(jnp.abs(eig))
    negative = jnp.sum(eig < -small)
    positive = jnp.sum(eig > small)
    return (
        (negative == num_multipliers)
        & (positive == eig.size - num_multipliers)
        & (positive >= num_variables)
    )


def polish_solution(problem: Problem, sol: Solution, options: SolverOptions) -> Solution:
    """``sol`` (one problem's solution, its multipliers ``lam``, ``nu``) polished on its
    active set; the polished solution where it passes the solver's convergence test
    (marked converged), else ``sol`` unchanged.  ``jax.vmap`` it for batches."""
    polished = polished_point(problem, sol, options)
    return jax.tree.map(lambda p, s: jnp.where(polished.converged, p, s), polished, sol)


def polished_point(problem: Problem, sol: Solution, options: SolverOptions) -> Solution:
    """The polished point of :func:`polish_solution` whether or not it passes (its
    ``converged`` says whether it does; an already converged ``sol`` is never marked
    polished)."""
    n = options.num_nodes
    tol_c, tol_s = options.tolerances(problem.x0.dtype)
    z0 = jnp.concatenate([sol.x, sol.u], axis=1).ravel()
    g0 = inequality_constraints(sol.x, sol.u, problem)
    # The last node's path constraint is implied by the terminal condition x_N = xF (it is
    # then -m_a <= 0): kept out of the active set, where its gradient would repeat those of
    # the terminal condition and leave the KKT matrix singular.
    implied = jnp.arange(g0.size) == g0.size - 1
    active0 = ((sol.nu > 0) | (g0 > tol_c)) & ~implied

    def steps(carry, _):
        z, y, nu, active = carry
        z, y, nu = _kkt_step(z, y, nu, active, problem, n)
        return (z, y, nu, active), None

    def rounds(carry, _):
        (z, y, nu, active), _ = jax.lax.scan(steps, carry, None, POLISH_STEPS)
        g = inequality_constraints(*_split(z, n), problem)
        active = ((active & (nu >= 0)) | (g > tol_c)) & ~implied
        return (z, y, nu, active), None

    start = (z0, sol.lam, jnp.where(active0, sol.nu, 0.0), active0)
    (z, y, nu, active), _ = jax.lax.scan(rounds, start, None, POLISH_ROUNDS)
    nu = jnp.where(active, nu, 0.0)
    matrix, grad, c, g = _kkt_system(z, y, nu, active, problem, n)
    viol = jnp.maximum(jnp.max(jnp.abs(c)), jnp.max(jnp.maximum(g, 0.0)))
    kkt = jnp.max(jnp.abs(grad))  # nu is zero off the active set: the Lagrangian's gradient
    comp = jnp.max(jnp.where(active, jnp.abs(g), 0.0))
    ok = (viol <= tol_c) & (kkt <= tol_s) & (comp <= tol_c) & jnp.all(nu >= 0)
    ok &= is_local_minimum(matrix, z.size, y.size + jnp.sum(active))
    ok &= jnp.all(jnp.isfinite(z)) & ~sol.converged
    return solution_of(
        z.reshape(n, NODE_DIM), problem, n, tol_c, ok, kkt,
        sol.iterations + POLISH_ROUNDS * POLISH_STEPS, sol.outer_iterations, y, nu, sol.penalty,
    )  # fmt: skip


@functools.lru_cache(maxsize=8)
def batch_polisher(options: SolverOptions) -> Callable[[Problem, Solution], Solution]:
    """``jit(vmap(polish_solution))`` for a batch of problems and their solutions."""
    return jax.jit(jax.vmap(lambda p, s: polish_solution(p, s, options)))
