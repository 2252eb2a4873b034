"""Trapezoidal direct collocation (paper Eq. 3-6) solved by an augmented Lagrangian in JAX.

The nonlinear program, exactly as Eq. (6) of the paper::

    min_{X, U}  J = sum_k w_k u_k^2 dt               w_1 = w_N = 1/2, else 1
    s.t.        x_{k+1} - x_k - dt/2 (f_k + f_{k+1}) = 0      k = 1 .. N-1
                x_1 = x0,  x_N = xF
                u_min <= u_k <= u_max                           k = 1 .. N

with ``t_k = (k - 1) T / (N - 1)``, ``dt = T / (N - 1)`` and ``f`` the simplified
acrobot model :func:`brachx.dynamics.forward_dynamics`.

Shapes (one problem; a batch adds a leading axis to every leaf)::

    X  (N, 4)   states [q1, q2, dq1, dq2] at the nodes [rad, rad/s]
    U  (N, 1)   elbow torque at the nodes [N m]
    t  (N,)     node times [s]
    c  (4 N + 4,)  equality constraints: defects (N-1, 4) raveled, then x_1 - x0, x_N - xF
    g  (2 N,)   bound constraints g <= 0: U - u_max, then u_min - U

As in trajax, the optimal-control problem is two pure functions,
:func:`dynamics` ``(x, u, t, params)`` and :func:`cost` ``(x, u, t, params)``;
everything else (defects, gradients, Hessians) is built from them with
``jax.jacfwd``/``jax.grad``/``jax.vmap``.

Solver (:func:`solve`): an augmented Lagrangian (Powell-Hestenes-Rockafellar)
on the variables ``z = (X, U)``::

    L_A(z; lam, nu, rho) = J + lam.c + rho/2 |c|^2 + 1/(2 rho) sum(max(0, nu + rho g)^2 - nu^2)

The bounds enter through the PHR term (no projection, no slacks), so the inner
problem is an unconstrained, twice piecewise-differentiable minimisation.  It
is solved by Levenberg-Marquardt-damped Newton steps with the exact
(generalised) Hessian of ``L_A``.  That Hessian is block tridiagonal in the
node blocks ``w_k = (x_k, u_k)`` (5 x 5 blocks): the defect ``k`` couples nodes
``k`` and ``k + 1`` only, and the curvature of the constraints is
``-dt/2 Hess(mu_k . f)(w_k)`` with ``mu_k = lam~_{k-1} + lam~_k`` at each node.
The Newton system is therefore factorised by a block Cholesky recursion in a
``lax.scan`` over the nodes (O(N) work), which also detects indefiniteness;
a failed factorisation or a step that does not lower ``L_A`` raises the
damping and is rejected.  When the inner gradient is small enough (or after
``max_inner`` steps) the multipliers are updated (``lam += rho c``,
``nu = max(0, nu + rho g)``) and ``rho`` grows by ``penalty_growth`` unless the
constraint violation fell by ``violation_decrease``.  Everything is one
``lax.while_loop`` with a static shape, so the single-problem solver is
``jax.vmap``-ed over batches of problems (different robots and boundary
states); each problem keeps its own iteration count and convergence flag.

A problem has converged when ``max|c| <= tol_constraint``, the largest bound
violation ``<= tol_constraint`` and the Lagrangian's gradient
``|grad L_A|_inf <= tol_stationarity`` (its multipliers are ``lam + rho c`` and
``max(0, nu + rho g)``).  A problem that hits ``max_iterations`` or produces a
non-finite iterate is reported as not converged, with its violation, and
must not be used downstream.

Sensitivity of the optimal cost (:func:`cost_sensitivity`): by the envelope
theorem ``dJ*/dp = d L_A/dp`` at the solution with its multipliers fixed, for
every leaf of :class:`Problem` (robot parameters, boundary states, bounds, T).

Float64: call :func:`enable_float64` (or set ``jax_enable_x64``) before building
problems; :func:`make_problem` casts to the requested dtype and the solver's
default tolerances follow the dtype (float32 reaches max|defect| ~ 1e-5 only).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from brachx import dynamics as acrobot
from brachx.dynamics import AcrobotParams

STATE_DIM = 4
CONTROL_DIM = 1
NODE_DIM = STATE_DIM + CONTROL_DIM

# Names, shapes and SI units of the simplified-model parameters (AcrobotParams).
PARAM_UNITS: dict[str, str] = {
    "length1": "m",
    "length2": "m",
    "mass": "kg",
    "com": "m",
    "inertia": "kg m^2",
    "armature": "kg m^2",
    "damping": "N m s/rad",
    "gravity": "m/s^2",
}


class TrajoptInputError(ValueError):
    """The request cannot form a valid NLP (N < 3, T <= 0, bad bounds, non-finite input)."""


def enable_float64() -> None:
    """Turn on float64 in JAX (a global switch: call it at program start, before tracing)."""
    jax.config.update("jax_enable_x64", True)


# ---------------------------------------------------------------------------
# The optimal-control problem: two pure functions (trajax style).
# ---------------------------------------------------------------------------


def dynamics(x: jax.Array, u: jax.Array, t: jax.Array, params: AcrobotParams) -> jax.Array:
    """dx/dt (4,) of the simplified acrobot at state x (4,), torque u (1,) [N m]; t unused."""
    del t
    return acrobot.forward_dynamics(params, x, u)


def cost(x: jax.Array, u: jax.Array, t: jax.Array, params: AcrobotParams) -> jax.Array:
    """Running cost |u|^2 [N^2 m^2] of Eq. (3); the trapezoid weights are applied in J."""
    del x, t, params
    return jnp.sum(u * u)


class Problem(NamedTuple):
    """One NLP instance (a pytree; every leaf may be traced and vmapped).

    N is not stored: it is the static ``num_nodes`` of :class:`SolverOptions`.
    """

    params: AcrobotParams  # simplified-model parameters of the robot
    x0: jax.Array  # (4,) initial state [rad, rad/s]
    xf: jax.Array  # (4,) terminal state [rad, rad/s]
    u_min: jax.Array  # () lower torque bound [N m]
    u_max: jax.Array  # () upper torque bound [N m]
    horizon: jax.Array  # () T, duration of the swing [s]


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Static solver settings (hashable; changing one recompiles).

    Tolerances left at ``None`` follow the dtype of the problem: float64
    1e-9 (constraints) and 1e-7 (stationarity); float32 2e-5 and 2e-3.
    """

    num_nodes: int = 41  # N collocation nodes [-]
    max_iterations: int = 300  # Newton steps + multiplier updates, all together [-]
    max_inner: int = 12  # Newton steps before a forced multiplier update [-]
    penalty_init: float = 10.0  # rho_0 [-]
    penalty_growth: float = 10.0  # rho <- growth * rho when the violation stalls [-]
    penalty_max: float = 1e10  # cap on rho [-]
    violation_decrease: float = 0.25  # keep rho if max|c| fell by this factor [-]
    inner_tol_init: float = 1e-1  # inner |grad L_A|_inf target at rho_0 [-]
    damping_init: float = 1e-6  # Levenberg damping, added to the Hessian's diagonal [-]
    damping_min: float = 1e-12  # [-]
    damping_max: float = 1e12  # [-]
    tol_constraint: float | None = None  # max |c| and max bound violation [rad, rad/s, N m]
    tol_stationarity: float | None = None  # |grad L_A|_inf [-]
    verbose: bool = False  # print every iteration (jax.debug.print; for debugging only)

    def tolerances(self, dtype: jnp.dtype) -> tuple[float, float]:
        """(tol_constraint, tol_stationarity) for ``dtype``."""
        f64 = jnp.dtype(dtype) == jnp.float64
        tc = self.tol_constraint if self.tol_constraint is not None else (1e-9 if f64 else 2e-5)
        ts = self.tol_stationarity if self.tol_stationarity is not None else (1e-7 if f64 else 2e-3)
        return tc, ts


class Solution(NamedTuple):
    """Result of :func:`solve` (a pytree; a batch adds a leading axis)."""

    t: jax.Array  # (N,) node times [s]
    x: jax.Array  # (N, 4) states [rad, rad/s]
    u: jax.Array  # (N, 1) elbow torques [N m]
    objective: jax.Array  # () J of Eq. (4) [N^2 m^2 s]
    max_defect: jax.Array  # () max |x_{k+1} - x_k - dt/2 (f_k + f_{k+1})| [rad, rad/s]
    max_boundary: jax.Array  # () max |x_1 - x0|, |x_N - xF| [rad, rad/s]
    max_bound_violation: jax.Array  # () max(0, u - u_max, u_min - u) [N m]
    stationarity: jax.Array  # () |grad L_A|_inf at the returned point [-]
    iterations: jax.Array  # () int: Newton steps and multiplier updates taken [-]
    outer_iterations: jax.Array  # () int: multiplier updates [-]
    converged: jax.Array  # () bool
    lam: jax.Array  # (4N+4,) equality multipliers lam + rho c
    nu: jax.Array  # (2N,) bound multipliers max(0, nu + rho g) >= 0
    penalty: jax.Array  # () final rho [-]


# ---------------------------------------------------------------------------
# The NLP (Eq. 4-6).
# ---------------------------------------------------------------------------


def node_times(horizon: jax.Array, num_nodes: int) -> jax.Array:
    """t_k = (k - 1) T / (N - 1), shape (N,) [s]."""
    return jnp.linspace(0.0, 1.0, num_nodes, dtype=jnp.result_type(horizon)) * horizon


def trapezoid_weights(num_nodes: int, dtype: jnp.dtype = jnp.float32) -> jax.Array:
    """w_k of Eq. (4), shape (N,): 1/2 at both ends, 1 elsewhere."""
    return jnp.ones(num_nodes, dtype).at[0].set(0.5).at[-1].set(0.5)


def objective(x: jax.Array, u: jax.Array, problem: Problem) -> jax.Array:
    """J = sum_k w_k cost(x_k, u_k) dt [N^2 m^2 s] for X (N, 4), U (N, 1)."""
    n = x.shape[0]
    t = node_times(problem.horizon, n)
    running = jax.vmap(cost, in_axes=(0, 0, 0, None))(x, u, t, problem.params)
    return jnp.sum(trapezoid_weights(n, running.dtype) * running) * problem.horizon / (n - 1)


def defects(x: jax.Array, u: jax.Array, problem: Problem) -> jax.Array:
    """Trapezoidal defects (N-1, 4) of Eq. (5) for X (N, 4), U (N, 1)."""
    n = x.shape[0]
    t = node_times(problem.horizon, n)
    f = jax.vmap(dynamics, in_axes=(0, 0, 0, None))(x, u, t, problem.params)
    dt = problem.horizon / (n - 1)
    return x[1:] - x[:-1] - 0.5 * dt * (f[1:] + f[:-1])


def equality_constraints(x: jax.Array, u: jax.Array, problem: Problem) -> jax.Array:
    """c (4N+4,): raveled defects, then x_1 - x0 and x_N - xF."""
    return jnp.concatenate([defects(x, u, problem).ravel(), x[0] - problem.x0, x[-1] - problem.xf])


def bound_constraints(u: jax.Array, problem: Problem) -> jax.Array:
    """g (2N,) <= 0: U - u_max, then u_min - U [N m]."""
    return jnp.concatenate([u[:, 0] - problem.u_max, problem.u_min - u[:, 0]])


def augmented_lagrangian(
    x: jax.Array,
    u: jax.Array,
    problem: Problem,
    lam: jax.Array,
    nu: jax.Array,
    rho: jax.Array,
) -> jax.Array:
    """PHR augmented Lagrangian L_A (scalar) for X (N, 4), U (N, 1)."""
    c = equality_constraints(x, u, problem)
    g = bound_constraints(u, problem)
    phr = jnp.sum(jnp.maximum(0.0, nu + rho * g) ** 2 - nu**2) / (2.0 * rho)
    return objective(x, u, problem) + lam @ c + 0.5 * rho * (c @ c) + phr


# ---------------------------------------------------------------------------
# Structured Newton system.
# ---------------------------------------------------------------------------


def _node_dynamics(problem: Problem) -> Callable[[jax.Array], jax.Array]:
    """f(w) (4,) of a node vector w = (x, u) (5,); the model is time invariant."""
    zero = jnp.zeros((), problem.horizon.dtype)
    return lambda w: dynamics(w[:STATE_DIM], w[STATE_DIM:], zero, problem.params)


class _NodeDerivatives(NamedTuple):
    f: jax.Array  # (N, 4) f(w_k)
    jac: jax.Array  # (N, 4, 5) df/dw at w_k
    hess: jax.Array  # (N, 4, 5, 5) d^2 f / dw^2 at w_k


def _node_derivatives(w: jax.Array, problem: Problem) -> _NodeDerivatives:
    """f, its Jacobian and its second derivatives at every node w (N, 5), forward mode.

    One nested ``jacfwd`` yields all three (the lower orders as auxiliary
    outputs), which keeps the compiled program small.
    """
    f = _node_dynamics(problem)

    def with_value(v: jax.Array) -> tuple[jax.Array, jax.Array]:
        fv = f(v)
        return fv, fv

    def jac_with_aux(v: jax.Array) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
        jac, fv = jax.jacfwd(with_value, has_aux=True)(v)
        return jac, (jac, fv)

    hess, (jac, fv) = jax.vmap(jax.jacfwd(jac_with_aux, has_aux=True))(w)
    return _NodeDerivatives(f=fv, jac=jac, hess=hess)


def _constraints_from(w: jax.Array, fw: jax.Array, problem: Problem) -> jax.Array:
    """c (4N+4,) from nodes w (N, 5) and their dynamics fw (N, 4)."""
    x = w[:, :STATE_DIM]
    dt = problem.horizon / (w.shape[0] - 1)
    d = x[1:] - x[:-1] - 0.5 * dt * (fw[1:] + fw[:-1])
    return jnp.concatenate([d.ravel(), x[0] - problem.x0, x[-1] - problem.xf])


def _lagrangian_from(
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
    c = _constraints_from(w, fw, problem)
    g = bound_constraints(u, problem)
    dt = problem.horizon / (n - 1)
    obj = jnp.sum(trapezoid_weights(n, w.dtype) * u[:, 0] ** 2) * dt
    phr = jnp.sum(jnp.maximum(0.0, nu + rho * g) ** 2 - nu**2) / (2.0 * rho)
    return obj + lam @ c + 0.5 * rho * (c @ c) + phr


def _defect_jacobians(jac: jax.Array, problem: Problem) -> tuple[jax.Array, jax.Array]:
    """(A, B), each (N-1, 4, 5): d defect_k / d w_k and d defect_k / d w_{k+1}."""
    dt = problem.horizon / (jac.shape[0] - 1)
    sel = jnp.eye(STATE_DIM, NODE_DIM, dtype=jac.dtype)  # picks x out of w
    return -sel - 0.5 * dt * jac[:-1], sel - 0.5 * dt * jac[1:]


def _gradient(
    w: jax.Array,
    a: jax.Array,
    b: jax.Array,
    problem: Problem,
    lam_t: jax.Array,
    nu_t: jax.Array,
) -> jax.Array:
    """grad_w L_A (N, 5) given the multiplier estimates lam~ = lam + rho c, nu~."""
    n = w.shape[0]
    dt = problem.horizon / (n - 1)
    lam_def = lam_t[: 4 * (n - 1)].reshape(n - 1, STATE_DIM)
    grad = jnp.zeros_like(w)
    grad = grad.at[:-1].add(jnp.einsum("kij,ki->kj", a, lam_def))
    grad = grad.at[1:].add(jnp.einsum("kij,ki->kj", b, lam_def))
    grad = grad.at[0, :STATE_DIM].add(lam_t[4 * (n - 1) : 4 * n])
    grad = grad.at[-1, :STATE_DIM].add(lam_t[4 * n :])
    grad_u = 2.0 * trapezoid_weights(n, w.dtype) * dt * w[:, STATE_DIM] + nu_t[:n] - nu_t[n:]
    return grad.at[:, STATE_DIM].add(grad_u)


def _hessian_blocks(
    a: jax.Array,
    b: jax.Array,
    hess: jax.Array,
    problem: Problem,
    lam_t: jax.Array,
    active: jax.Array,
    rho: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Exact generalised Hessian of L_A as block-tridiagonal blocks.

    Args:
      a, b: (N-1, 4, 5) defect Jacobians (:func:`_defect_jacobians`).
      hess: (N, 4, 5, 5) second derivatives of f at the nodes.
      lam_t: (4N+4,) first-order multiplier estimate lam + rho c.
      active: (N,) number of active PHR bound terms at each node (0 or 1).
      rho: () penalty.

    Returns:
      diag (N, 5, 5) and upper (N-1, 5, 5), upper[k] = d^2 L_A / dw_k dw_{k+1}.
    """
    n = hess.shape[0]
    dt = problem.horizon / (n - 1)
    dtype = hess.dtype
    lam_def = lam_t[: 4 * (n - 1)].reshape(n - 1, STATE_DIM)
    zero = jnp.zeros((1, STATE_DIM), dtype)
    # Node k appears in defects k-1 and k, both times as -dt/2 f(w_k).
    mu = jnp.concatenate([zero, lam_def]) + jnp.concatenate([lam_def, zero])
    curv = -0.5 * dt * jnp.einsum("ki,kijl->kjl", mu, hess)
    sel = jnp.eye(STATE_DIM, NODE_DIM, dtype=dtype)
    gn = jnp.zeros((n, NODE_DIM, NODE_DIM), dtype)
    gn = gn.at[:-1].add(jnp.einsum("kij,kil->kjl", a, a))
    gn = gn.at[1:].add(jnp.einsum("kij,kil->kjl", b, b))
    gn = gn.at[0].add(sel.T @ sel).at[-1].add(sel.T @ sel)
    upper = rho * jnp.einsum("kij,kil->kjl", a, b)
    u_diag = 2.0 * trapezoid_weights(n, dtype) * dt + rho * active  # objective + PHR
    e_u = jnp.zeros((NODE_DIM, NODE_DIM), dtype).at[STATE_DIM, STATE_DIM].set(1.0)
    diag = curv + rho * gn + u_diag[:, None, None] * e_u
    return diag, upper


def _block_tridiag_solve(
    diag: jax.Array, upper: jax.Array, rhs: jax.Array, damping: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Solve (H + damping I) s = rhs for a symmetric block-tridiagonal H.

    Args:
      diag: (N, b, b) diagonal blocks; upper: (N-1, b, b) blocks H[k, k+1];
      rhs: (N, b); damping: () Levenberg term.

    Returns:
      s (N, b) and ok (): False when H + damping I is not positive definite
      (a Cholesky pivot failed); s is then not to be used.
    """
    nb = diag.shape[-1]
    eye = jnp.eye(nb, dtype=diag.dtype)
    lower_prev = jnp.concatenate([jnp.zeros_like(upper[:1]), upper])  # H[k-1, k]
    upper_ext = jnp.concatenate([upper, jnp.zeros_like(upper[:1])])  # H[k, k+1]

    def forward(carry, inputs):
        chol_prev, y_prev = carry
        d, c_prev, r = inputs
        # Schur complement S_k = D_k - C^T S_{k-1}^{-1} C with C = H[k-1, k].
        v = jax.scipy.linalg.solve_triangular(chol_prev, c_prev, lower=True)
        yv = jax.scipy.linalg.solve_triangular(chol_prev, y_prev, lower=True)
        s = d + damping * eye - v.T @ v
        chol = jnp.linalg.cholesky(0.5 * (s + s.T))
        y = r - v.T @ yv
        return (chol, y), (chol, y)

    init = (eye, jnp.zeros((nb,), diag.dtype))
    _, (chols, ys) = jax.lax.scan(forward, init, (diag, lower_prev, rhs))
    ok = jnp.all(jnp.isfinite(chols))

    def backward(s_next, inputs):
        chol, y, c_next = inputs
        s = jax.scipy.linalg.cho_solve((chol, True), y - c_next @ s_next)
        return s, s

    _, steps = jax.lax.scan(
        backward, jnp.zeros((nb,), diag.dtype), (chols, ys, upper_ext), reverse=True
    )
    return steps, ok


# ---------------------------------------------------------------------------
# Solver.
# ---------------------------------------------------------------------------


class _State(NamedTuple):
    w: jax.Array  # (N, 5) nodes (x_k, u_k)
    fw: jax.Array  # (N, 4) f at w (valid after the first iteration)
    lam: jax.Array  # (4N+4,)
    nu: jax.Array  # (2N,)
    rho: jax.Array  # ()
    damping: jax.Array  # ()
    inner_tol: jax.Array  # ()
    inner_count: jax.Array  # () int
    last_violation: jax.Array  # () max violation at the last multiplier update
    iterations: jax.Array  # () int
    outer: jax.Array  # () int
    done: jax.Array  # () bool
    failed: jax.Array  # () bool


def initial_guess(problem: Problem, num_nodes: int) -> tuple[jax.Array, jax.Array]:
    """Warm start: X linear from x0 to xF (N, 4), U = 0 (N, 1)."""
    s = jnp.linspace(0.0, 1.0, num_nodes, dtype=problem.x0.dtype)[:, None]
    x = (1.0 - s) * problem.x0 + s * problem.xf
    return x, jnp.zeros((num_nodes, CONTROL_DIM), problem.x0.dtype)


def solve(
    problem: Problem,
    options: SolverOptions = SolverOptions(),
    init: tuple[jax.Array, jax.Array] | None = None,
) -> Solution:
    """Solve one NLP (Eq. 6) by the augmented Lagrangian; ``jax.vmap`` it for batches.

    Args:
      problem: one :class:`Problem` (all leaves of one float dtype).
      options: static settings; ``options.num_nodes`` is N.
      init: optional warm start (X (N, 4), U (N, 1)); default :func:`initial_guess`.

    Returns:
      :class:`Solution`; only a ``converged`` one may be used.
    """
    n = options.num_nodes
    dtype = problem.x0.dtype
    eps = jnp.finfo(dtype).eps
    tol_c, tol_s = options.tolerances(dtype)
    x_init, u_init = initial_guess(problem, n) if init is None else init
    w0 = jnp.concatenate([x_init, u_init], axis=1).astype(dtype)
    f_nodes = jax.vmap(_node_dynamics(problem))

    def body(s: _State) -> _State:
        nd = _node_derivatives(s.w, problem)
        a, b = _defect_jacobians(nd.jac, problem)
        c = _constraints_from(s.w, nd.f, problem)
        g_b = bound_constraints(s.w[:, STATE_DIM:], problem)
        lam_t = s.lam + s.rho * c
        nu_t = jnp.maximum(0.0, s.nu + s.rho * g_b)
        grad = _gradient(s.w, a, b, problem, lam_t, nu_t)
        gnorm = jnp.max(jnp.abs(grad))
        viol = jnp.maximum(jnp.max(jnp.abs(c)), jnp.max(jnp.maximum(0.0, g_b)))
        finite = jnp.all(jnp.isfinite(s.w)) & jnp.isfinite(gnorm) & jnp.isfinite(viol)
        converged = (viol <= tol_c) & (gnorm <= tol_s) & finite
        # Multiplier update once the inner problem is solved well enough.
        update = ((gnorm <= s.inner_tol) | (s.inner_count >= options.max_inner)) & ~converged
        stalled = viol > options.violation_decrease * s.last_violation
        rho_up = jnp.minimum(s.rho * options.penalty_growth, options.penalty_max)
        rho = jnp.where(update & stalled, rho_up, s.rho)
        lam = jnp.where(update, lam_t, s.lam)
        nu = jnp.where(update, nu_t, s.nu)
        inner_tol = jnp.where(update, jnp.maximum(tol_s, 0.1 * s.inner_tol), s.inner_tol)
        last_violation = jnp.where(update, viol, s.last_violation)
        # One damped Newton step on L_A with the (possibly updated) multipliers.
        lam_t = lam + rho * c
        nu_t = jnp.maximum(0.0, nu + rho * g_b)
        grad = _gradient(s.w, a, b, problem, lam_t, nu_t)
        active = (nu + rho * g_b > 0).reshape(2, n).sum(0).astype(dtype)
        diag, upper = _hessian_blocks(a, b, nd.hess, problem, lam_t, active, rho)
        step, ok = _block_tridiag_solve(diag, upper, -grad, s.damping)
        w_try = s.w + step
        f_try = f_nodes(w_try)
        f0 = _lagrangian_from(s.w, nd.f, problem, lam, nu, rho)
        f1 = _lagrangian_from(w_try, f_try, problem, lam, nu, rho)
        predicted = -0.5 * jnp.sum(grad * step)
        # Accept a sufficient decrease, or a change at rounding level near a minimum.
        accept = ok & jnp.isfinite(f1) & ~converged
        accept &= f1 <= f0 - 1e-4 * predicted + 16 * eps * jnp.abs(f0)
        if options.verbose:
            jax.debug.print(
                "it {i} upd {u} rho {r:.1e} viol {v:.2e} grad {g:.2e} L {f:.6e} acc {a} "
                "damp {d:.1e} ok {o} J {j:.4f}",
                i=s.iterations,
                u=update,
                r=rho,
                v=viol,
                g=gnorm,
                f=f0,
                a=accept,
                d=s.damping,
                o=ok,
                j=jnp.sum(s.w[:, 4] ** 2) * problem.horizon / (n - 1),
            )
        damping = jnp.where(
            accept,
            jnp.maximum(s.damping / 3.0, options.damping_min),
            jnp.minimum(s.damping * 10.0, options.damping_max),
        )
        return _State(
            w=jnp.where(accept, w_try, s.w),
            fw=jnp.where(accept, f_try, nd.f),
            lam=jnp.where(converged, s.lam, lam),
            nu=jnp.where(converged, s.nu, nu),
            rho=jnp.where(converged, s.rho, rho),
            damping=damping,
            inner_tol=inner_tol,
            inner_count=jnp.where(update, 0, s.inner_count) + 1,
            last_violation=last_violation,
            iterations=s.iterations + jnp.where(converged, 0, 1),
            outer=s.outer + update.astype(s.outer.dtype),
            done=converged,
            failed=~finite,
        )

    def cond(s: _State) -> jax.Array:
        return ~s.done & ~s.failed & (s.iterations < options.max_iterations)

    state = _State(
        w=w0,
        fw=jnp.zeros((n, STATE_DIM), dtype),
        lam=jnp.zeros((4 * n + 4,), dtype),
        nu=jnp.zeros((2 * n,), dtype),
        rho=jnp.asarray(options.penalty_init, dtype),
        damping=jnp.asarray(options.damping_init, dtype),
        inner_tol=jnp.asarray(options.inner_tol_init, dtype),
        inner_count=jnp.zeros((), jnp.int32),
        last_violation=jnp.asarray(jnp.inf, dtype),
        iterations=jnp.zeros((), jnp.int32),
        outer=jnp.zeros((), jnp.int32),
        done=jnp.zeros((), bool),
        failed=jnp.zeros((), bool),
    )
    s = jax.lax.while_loop(cond, body, state)
    return _summarise(s, problem, n, tol_c)


def _summarise(s: _State, problem: Problem, n: int, tol_c: float) -> Solution:
    """Solution from the final state; the stationarity is that of the last iteration."""
    x, u = s.w[:, :STATE_DIM], s.w[:, STATE_DIM:]
    c = _constraints_from(s.w, s.fw, problem)
    g_b = bound_constraints(u, problem)
    max_def = jnp.max(jnp.abs(c[: 4 * (n - 1)]))
    max_bnd = jnp.max(jnp.abs(c[4 * (n - 1) :]))
    viol = jnp.max(jnp.maximum(0.0, g_b))
    finite = jnp.all(jnp.isfinite(s.w)) & jnp.all(jnp.isfinite(s.fw))
    converged = s.done & finite & (max_def <= tol_c) & (max_bnd <= tol_c) & (viol <= tol_c)
    lam_t = s.lam + s.rho * c
    nu_t = jnp.maximum(0.0, s.nu + s.rho * g_b)
    return Solution(
        t=node_times(problem.horizon, n),
        x=x,
        u=u,
        objective=jnp.sum(trapezoid_weights(n, u.dtype) * u[:, 0] ** 2) * problem.horizon / (n - 1),
        max_defect=max_def,
        max_boundary=max_bnd,
        max_bound_violation=viol,
        stationarity=jnp.asarray(jnp.nan, u.dtype),
        iterations=s.iterations,
        outer_iterations=s.outer,
        converged=converged,
        lam=lam_t,
        nu=nu_t,
        penalty=s.rho,
    )
