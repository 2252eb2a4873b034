"""The structured Newton system of the augmented Lagrangian: gradient, block-tridiagonal
Hessian and its O(N) solve by block cyclic reduction.

The Hessian of ``L_A`` is block tridiagonal in the node blocks ``w_k = (x_k, u_k)``
(5 x 5 blocks): the defect ``k`` couples nodes ``k`` and ``k + 1`` only, and the curvature
of the constraints is ``-dt/2 Hess(mu_k . f)(w_k)`` with ``mu_k = lam~_{k-1} + lam~_k`` at
each node.  The Newton system is therefore factorised by block cyclic reduction (a block
Cholesky factorisation in odd-even order, log2 N vectorised levels, O(N) work), which also
detects indefiniteness.  Shapes: nodes
w (N, 5), defect Jacobians (N-1, 4, 5), Hessian blocks (N, 5, 5) and (N-1, 5, 5).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from brachx.robot import acrobot
from brachx.trajopt.problem import (
    NODE_DIM,
    STATE_DIM,
    Problem,
    dynamics,
    inequality_constraints,
    path_constraints,
    path_derivatives,
    trapezoid_weights,
)


def node_dynamics(problem: Problem) -> Callable[[jax.Array], jax.Array]:
    """f(w) (4,) of a node vector w = (x, u) (5,); the model is time invariant."""
    zero = jnp.zeros((), problem.horizon.dtype)
    return lambda w: dynamics(w[:STATE_DIM], w[STATE_DIM:], zero, problem.params)


def mat_t_mat(a: jax.Array, b: jax.Array) -> jax.Array:
    """a^T b over the last two axes, (..., i, j) and (..., i, l) -> (..., j, l).

    Written as elementwise products and a sum, not ``einsum``: XLA on the CPU runs a
    batch of 5 x 5 ``dot_general`` an order of magnitude slower than this fused form,
    and the solver's Newton steps are made of such small blocks.
    """
    return jnp.sum(a[..., :, :, None] * b[..., :, None, :], axis=-3)


def mat_t_vec(a: jax.Array, v: jax.Array) -> jax.Array:
    """a^T v, (..., i, j) and (..., i) -> (..., j) (elementwise, see :func:`mat_t_mat`)."""
    return jnp.sum(a * v[..., :, None], axis=-2)


def mat_vec(a: jax.Array, v: jax.Array) -> jax.Array:
    """a v, (..., i, j) and (..., j) -> (..., i) (elementwise, see :func:`mat_t_mat`)."""
    return jnp.sum(a * v[..., None, :], axis=-1)


def node_derivatives(
    w: jax.Array, mu: jax.Array, problem: Problem
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """f (N, 4), df/dw (N, 4, 5) and Hess_w (mu_k . f)(w_k) (N, 5, 5) at the nodes w (N, 5)
    for the node weights mu (N, 4), in closed form
    (:func:`brachx.robot.acrobot.dynamics_derivatives`).

    Only the contraction of the second derivatives with the multipliers enters the
    Hessian of L_A.  The closed form replaces nested automatic differentiation of f,
    which XLA on the CPU compiled into fusions that recompute the dynamics many times
    over (5x slower for the same numbers; ``tests/robot/test_acrobot.py`` and the
    structured-vs-dense test in ``tests/trajopt/test_trajopt.py`` check them).  Unused
    outputs cost nothing: XLA drops them, and shares the work of two calls at the same w.
    """
    params = problem.params
    return jax.vmap(
        lambda wk, mk: acrobot.dynamics_derivatives(params, wk[:STATE_DIM], wk[STATE_DIM:], mk)
    )(w, mu)


def node_weights(y: jax.Array, num_nodes: int) -> jax.Array:
    """mu (N, 4): node k appears in defects k-1 and k, so mu_k = y_{k-1} + y_k."""
    y_def = y[: 4 * (num_nodes - 1)].reshape(num_nodes - 1, STATE_DIM)
    zero = jnp.zeros((1, STATE_DIM), y.dtype)
    return jnp.concatenate([zero, y_def]) + jnp.concatenate([y_def, zero])


def constraints_from(w: jax.Array, fw: jax.Array, problem: Problem) -> jax.Array:
    """c (4N+4,) from nodes w (N, 5) and their dynamics fw (N, 4)."""
    x = w[:, :STATE_DIM]
    dt = problem.horizon / (w.shape[0] - 1)
    d = x[1:] - x[:-1] - 0.5 * dt * (fw[1:] + fw[:-1])
    return jnp.concatenate([d.ravel(), x[0] - problem.x0, x[-1] - problem.xf])


def lagrangian_from(
    w: jax.Array,
    fw: jax.Array,
    problem: Problem,
    lam: jax.Array,
    nu: jax.Array,
    rho: jax.Array,
) -> jax.Array:
    """L_A from nodes w (N, 5) and fw (N, 4); equals :func:`augmented_lagrangian`."""
    u = w[:, STATE_DIM:]
    n = w.shape[0]
    c = constraints_from(w, fw, problem)
    g = inequality_constraints(w[:, :STATE_DIM], u, problem)
    dt = problem.horizon / (n - 1)
    obj = jnp.sum(trapezoid_weights(n, w.dtype) * u[:, 0] ** 2) * dt
    phr = jnp.sum(jnp.maximum(0.0, nu + rho * g) ** 2 - nu**2) / (2.0 * rho)
    return obj + jnp.sum(lam * c) + 0.5 * rho * jnp.sum(c * c) + phr


def defect_jacobians(jac: jax.Array, problem: Problem) -> tuple[jax.Array, jax.Array]:
    """(A, B), each (N-1, 4, 5): d defect_k / d w_k and d defect_k / d w_{k+1}."""
    dt = problem.horizon / (jac.shape[0] - 1)
    sel = jnp.eye(STATE_DIM, NODE_DIM, dtype=jac.dtype)  # picks x out of w
    return -sel - 0.5 * dt * jac[:-1], sel - 0.5 * dt * jac[1:]


def gradient(
    w: jax.Array,
    a: jax.Array,
    b: jax.Array,
    problem: Problem,
    lam_t: jax.Array,
    nu_t: jax.Array,
) -> jax.Array:
    """grad_w L_A (N, 5) given the multiplier estimates lam~ = lam + rho c, nu~ (3N,)."""
    n = w.shape[0]
    dt = problem.horizon / (n - 1)
    lam_def = lam_t[: 4 * (n - 1)].reshape(n - 1, STATE_DIM)
    grad = jnp.zeros_like(w)
    grad = grad.at[:-1].add(mat_t_vec(a, lam_def))
    grad = grad.at[1:].add(mat_t_vec(b, lam_def))
    grad = grad.at[0, :STATE_DIM].add(lam_t[4 * (n - 1) : 4 * n])
    grad = grad.at[-1, :STATE_DIM].add(lam_t[4 * n :])
    grad_u = 2.0 * trapezoid_weights(n, w.dtype) * dt * w[:, STATE_DIM] + nu_t[:n] - nu_t[n : 2 * n]
    grad = grad + nu_t[2 * n :, None] * path_derivatives(w, problem)[0]
    return grad.at[:, STATE_DIM].add(grad_u)


def hessian_blocks(
    a: jax.Array,
    b: jax.Array,
    curv: jax.Array,
    problem: Problem,
    active: jax.Array,
    rho: jax.Array,
    path: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Generalised Hessian of L_A as block-tridiagonal blocks.

    Args:
      a, b: (N-1, 4, 5) defect Jacobians (:func:`defect_jacobians`).
      curv: (N, 5, 5) Hess (mu_k . f)(w_k) with mu = :func:`node_weights` of the
        equality multipliers (``lam + rho c`` gives the exact Hessian of L_A).
      active: (N,) number of active PHR bound terms at each node (0 or 1).
      rho: () penalty.
      path: (N, 5, 5) the approach constraints' node blocks
        (:func:`path_hessian`), or None.

    Returns:
      diag (N, 5, 5) and upper (N-1, 5, 5), upper[k] = d^2 L_A / dw_k dw_{k+1}.
    """
    n = curv.shape[0]
    dt = problem.horizon / (n - 1)
    dtype = curv.dtype
    sel = jnp.eye(STATE_DIM, NODE_DIM, dtype=dtype)
    gn = jnp.zeros((n, NODE_DIM, NODE_DIM), dtype)
    gn = gn.at[:-1].add(mat_t_mat(a, a))
    gn = gn.at[1:].add(mat_t_mat(b, b))
    gn = gn.at[0].add(sel.T @ sel).at[-1].add(sel.T @ sel)
    upper = rho * mat_t_mat(a, b)
    u_diag = 2.0 * trapezoid_weights(n, dtype) * dt + rho * active  # objective + PHR
    e_u = jnp.zeros((NODE_DIM, NODE_DIM), dtype).at[STATE_DIM, STATE_DIM].set(1.0)
    # Each node enters its defects as -dt/2 f(w_k).
    diag = -0.5 * dt * curv + rho * gn + u_diag[:, None, None] * e_u
    if path is not None:
        diag = diag + path
    return diag, upper


def path_hessian(w: jax.Array, problem: Problem, nu: jax.Array, rho: jax.Array) -> jax.Array:
    """(N, 5, 5) generalised Hessian of the approach terms of the PHR penalty:
    ``rho grad g grad g^T + nu~ Hess g`` where ``nu~ = max(0, nu + rho g) > 0``."""
    n = w.shape[0]
    g = path_constraints(w[:, :STATE_DIM], problem)
    nu_t = jnp.maximum(0.0, nu[2 * n :] + rho * g)
    on = (nu[2 * n :] + rho * g > 0).astype(w.dtype)
    grad, hess = path_derivatives(w, problem)
    outer = grad[:, :, None] * grad[:, None, :]
    return rho * on[:, None, None] * outer + nu_t[:, None, None] * hess


def _cholesky_small(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor of a small SPD matrix (b, b), unrolled over its entries.

    Same result as ``jnp.linalg.cholesky`` up to rounding (NaN or inf entries when ``a`` is
    not positive definite), but made of scalar elementwise operations only, so that under
    ``vmap`` it runs as wide vector arithmetic over the batch instead of one LAPACK call per
    5 x 5 block.  Each column is scaled by the reciprocal of its pivot: XLA copies cheap
    products into the operations that use them, where it keeps every quotient as an
    operation of its own.
    """
    n = a.shape[-1]
    el = [[None] * n for _ in range(n)]
    for j in range(n):
        s = a[j, j] - sum((el[j][k] * el[j][k] for k in range(j)), jnp.zeros((), a.dtype))
        el[j][j] = jnp.sqrt(s)
        inv = 1.0 / el[j][j]
        for i in range(j + 1, n):
            t = a[i, j] - sum((el[i][k] * el[j][k] for k in range(j)), jnp.zeros((), a.dtype))
            el[i][j] = t * inv
    zero = jnp.zeros((), a.dtype)
    return jnp.stack(
        [jnp.stack([el[i][j] if j <= i else zero for j in range(n)]) for i in range(n)]
    )


def _forward_subst(chol: jax.Array, rhs: jax.Array) -> jax.Array:
    """Solve L y = rhs for lower-triangular L (b, b); rhs (b,) or (b, m); unrolled."""
    inv = 1.0 / jnp.diagonal(chol)
    rows = []
    for i in range(chol.shape[-1]):
        acc = rhs[i]
        for k in range(i):
            acc = acc - chol[i, k] * rows[k]
        rows.append(acc * inv[i])
    return jnp.stack(rows)


def _backward_subst(chol: jax.Array, rhs: jax.Array) -> jax.Array:
    """Solve L^T x = rhs for lower-triangular L (b, b); rhs (b,); unrolled."""
    n = chol.shape[-1]
    inv = 1.0 / jnp.diagonal(chol)
    rows: list = [None] * n
    for i in reversed(range(n)):
        acc = rhs[i]
        for k in range(i + 1, n):
            acc = acc - chol[k, i] * rows[k]
        rows[i] = acc * inv[i]
    return jnp.stack(rows)


def dense_matrix(diag: jax.Array, upper: jax.Array) -> np.ndarray:
    """(N b, N b) dense symmetric matrix of the blocks ``diag`` (N, b, b) and ``upper``
    (N-1, b, b), ``upper[k]`` = H[k, k+1]: the reference for checks of the structured
    solve (numpy, small N only)."""
    diag, upper = np.asarray(diag), np.asarray(upper)
    n, b = diag.shape[0], diag.shape[-1]
    dense = np.zeros((n * b, n * b), diag.dtype)
    for k in range(n):
        dense[k * b : (k + 1) * b, k * b : (k + 1) * b] = diag[k]
    for k in range(n - 1):
        dense[k * b : (k + 1) * b, (k + 1) * b : (k + 2) * b] = upper[k]
        dense[(k + 1) * b : (k + 2) * b, k * b : (k + 1) * b] = upper[k].T
    return dense


def block_tridiag_solve(
    diag: jax.Array, upper: jax.Array, rhs: jax.Array, damping: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Solve (H + damping I) s = rhs for a symmetric block-tridiagonal H by block cyclic
    reduction.

    Each level eliminates the odd-numbered nodes of the system at once: with the Cholesky
    factor ``C_i`` of the block ``D_i``, ``V_i = C_i^{-1} H[i, i -/+ 1]`` and
    ``y_i = C_i^{-1} r_i``, the even nodes keep a block-tridiagonal system with
    ``D_k - V^T V`` on the diagonal, ``-V_{k+1}^{L T} V_{k+1}^R`` coupling ``k`` and
    ``k + 2`` and ``r_k - V^T y`` (the last node of a system of even length has no right
    neighbour).  After ceil(log2 N) levels one block is left; the odd nodes follow level
    by level, ``s_i = C_i^{-T} (y_i - V_i^L s_{i-1} - V_i^R s_{i+1})``.  This is the block
    Cholesky factorisation of H in the odd-even (nested dissection) order, so the pivots
    are positive definite exactly when H + damping I is.  Each level is a few vectorised
    operations over its nodes instead of one sequential step per node: a solve is
    ``2 ceil(log2 N)`` dependent stages (12 for N = 41) instead of ``2 N``, for about twice
    the arithmetic of the sequential recursion.

    Args:
      diag: (N, b, b) diagonal blocks; upper: (N-1, b, b) blocks H[k, k+1];
      rhs: (N, b); damping: () Levenberg term.

    Returns:
      s (N, b) and ok (): False when H + damping I is not positive definite
      (a Cholesky pivot failed); s is then not to be used.
    """
    nb = diag.shape[-1]
    eye = jnp.eye(nb, dtype=diag.dtype)
    chol_all = jax.vmap(_cholesky_small)
    fwd_all = jax.vmap(_forward_subst)
    bwd_all = jax.vmap(_backward_subst)
    d, u, r = diag + damping * eye, upper, rhs
    levels = []
    ok = jnp.ones((), bool)
    while d.shape[0] > 1:
        n = d.shape[0]
        n_odd, n_even = n // 2, (n + 1) // 2
        odd = d[1::2]
        chol = chol_all(0.5 * (odd + jnp.swapaxes(odd, -1, -2)))
        ok = ok & jnp.all(jnp.isfinite(chol))
        right = u[1::2]  # H[i, i+1]; the last node of an even-length system has none
        right = jnp.concatenate([right, jnp.zeros((n_odd - right.shape[0], nb, nb), d.dtype)])
        # One substitution for C_i^{-1} [H[i, i-1] | H[i, i+1] | r_i].
        both = jnp.concatenate([jnp.swapaxes(u[0::2], -1, -2), right, r[1::2, :, None]], -1)
        solved = fwd_all(chol, both)
        v_left, v_right, y = solved[..., :nb], solved[..., nb : 2 * nb], solved[..., 2 * nb]
        # Even node j loses the terms of its odd neighbours j - 1/2 (right) and j + 1/2
        # (left); padding instead of scatter-adds lets XLA fuse the updates into one.
        tail, head = [(0, n_even - n_odd)], [(1, 0)]
        right_in = v_right[: n_even - 1]
        d = (
            d[0::2]
            - jnp.pad(mat_t_mat(v_left, v_left), tail + [(0, 0)] * 2)
            - jnp.pad(mat_t_mat(right_in, right_in), head + [(0, 0)] * 2)
        )
        r = (
            r[0::2]
            - jnp.pad(mat_t_vec(v_left, y), tail + [(0, 0)])
            - jnp.pad(mat_t_vec(right_in, y[: n_even - 1]), head + [(0, 0)])
        )
        u = -mat_t_mat(v_left[: n_even - 1], v_right[: n_even - 1])
        levels.append((n, chol, v_left, v_right, y))
    chol = _cholesky_small(0.5 * (d[0] + d[0].T))
    ok = ok & jnp.all(jnp.isfinite(chol))
    s = _backward_subst(chol, _forward_subst(chol, r[0]))[None]
    for n, chol, v_left, v_right, y in reversed(levels):
        n_odd = n // 2
        s_next = jnp.concatenate([s[1:], jnp.zeros((n_odd + 1 - s.shape[0], nb), s.dtype)])
        s_odd = bwd_all(chol, y - mat_vec(v_left, s[:n_odd]) - mat_vec(v_right, s_next))
        both = jnp.stack([s[:n_odd], s_odd], axis=1).reshape(-1, nb)
        s = jnp.concatenate([both, s[n_odd:]])
    return s, ok


def damped_newton_step(
    diag: jax.Array, upper: jax.Array, grad: jax.Array, damping: jax.Array, options
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Newton step -(H + d I)^{-1} grad with the smallest d = damping * 8^j that is PD.

    ``options`` gives ``max_damping_tries`` and ``damping_max``
    (:class:`brachx.trajopt.solver.SolverOptions`).  Returns the step (N, b), whether a PD
    factorisation was found and the d used.
    """

    def cond(c):
        _, ok, d, j = c
        return ~ok & (j < options.max_damping_tries)

    def body(c):
        _, _, d, j = c
        d = jnp.where(j == 0, d, jnp.minimum(d * 8.0, options.damping_max))
        step, ok = block_tridiag_solve(diag, upper, -grad, d)
        return step, ok, d, j + 1

    init = (jnp.zeros_like(grad), jnp.zeros((), bool), damping, jnp.zeros((), jnp.int32))
    step, ok, d, _ = jax.lax.while_loop(cond, body, init)
    return jnp.where(ok, step, 0.0), ok, d
