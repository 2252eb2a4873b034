"""The augmented-Lagrangian solver of the swing NLP: one problem, ``jax.vmap`` for batches.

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
The Newton system is therefore factorised by block cyclic reduction
(:func:`brachx.trajopt.newton.block_tridiag_solve`, O(N) work), which also detects
indefiniteness;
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


The structured Newton system (gradient, block-tridiagonal Hessian, its solve) is in
:mod:`brachx.trajopt.newton`; the solver's default tolerances follow the dtype (float32
reaches max|defect| ~ 1e-5 only).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from brachx.trajopt.newton import (
    constraints_from,
    damped_newton_step,
    defect_jacobians,
    gradient,
    hessian_blocks,
    lagrangian_from,
    mat_vec,
    node_derivatives,
    node_dynamics,
    node_weights,
    path_hessian,
)
from brachx.trajopt.problem import (
    CONTROL_DIM,
    STATE_DIM,
    Problem,
    check_approach,
    check_release,
    check_request,
    equality_constraints,
    inequality_constraints,
    node_times,
    objective,
    trapezoid_weights,
)


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Static solver settings (hashable; changing one recompiles).

    Tolerances left at ``None`` follow the dtype of the problem: float64
    1e-9 (constraints) and 1e-7 (stationarity); float32 2e-5 and 2e-3.
    """

    num_nodes: int = 41  # N collocation nodes [-]
    max_iterations: int = 150  # Newton steps, all outer iterations together [-]
    max_inner: int = 20  # Newton steps before a forced multiplier update [-]
    penalty_init: float = 1000.0  # rho_0 [-]
    penalty_growth: float = 10.0  # rho <- growth * rho when the violation stalls [-]
    penalty_max: float = 1e8  # cap on rho [-]
    violation_decrease: float = 0.25  # keep rho if the violation fell by this factor [-]
    inner_tol_init: float = 1e-1  # first inner tolerance on |grad M|_inf [-]
    inner_tol_decrease: float = 0.1  # inner tolerance factor per multiplier update [-]
    damping_init: float = 1e-8  # Levenberg damping on the Hessian's diagonal [-]
    damping_min: float = 1e-10  # [-]
    damping_max: float = 1e10  # [-]
    max_damping_tries: int = 16  # factorisations per step, damping x8 each [-]
    line_search_steps: int = 5  # trial step lengths 1, 1/2, ..., 2^-(n-1) [-]
    velocity_guess: bool = True  # warm start with dq = (qF - q0) / T inside the interval
    tol_constraint: float | None = None  # max |c| and bound violation [rad, rad/s, N m]
    tol_stationarity: float | None = None  # |grad of the Lagrangian|_inf [-]
    verbose: bool = False  # print every iteration (jax.debug.print; debugging only)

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
    max_bound_violation: jax.Array  # () max(0, u - u_max, lo - u) [N m]
    max_path_violation: jax.Array  # () max(0, path constraint: either wedge) [m]
    stationarity: jax.Array  # () |grad_z Lagrangian|_inf with (lam, nu) at the last check [-]
    iterations: jax.Array  # () int: Newton steps and multiplier updates taken [-]
    outer_iterations: jax.Array  # () int: multiplier updates [-]
    converged: jax.Array  # () bool
    lam: jax.Array  # (4N+4,) equality multipliers (the dual variable y)
    nu: jax.Array  # (3N,) inequality multipliers max(0, nu + rho g) >= 0
    penalty: jax.Array  # () final rho [-]


def outer_update(s, c, nu_t, viol, inner, converged, options: SolverOptions, tol_s: float):
    """The method of multipliers' update, taken once the inner problem is solved (or after
    ``max_inner`` steps) and not at a converged iterate: ``lam += rho c``, ``y = lam``,
    ``nu = nu_t``, the inner tolerance tightened, and rho grown only when a solved inner
    problem left the violation above ``violation_decrease`` of the last one.  ``s`` is a
    solver state with ``lam, y, nu, rho, inner_tol, inner_count, last_violation``.

    Returns (update, rho, lam, y, nu, inner_tol, last_violation).
    """
    solved = inner <= s.inner_tol
    update = (solved | (s.inner_count >= options.max_inner)) & ~converged
    stalled = solved & (viol > options.violation_decrease * s.last_violation)
    rho_up = jnp.minimum(s.rho * options.penalty_growth, options.penalty_max)
    rho = jnp.where(update & stalled, rho_up, s.rho)
    lam = jnp.where(update, s.lam + s.rho * c, s.lam)
    y = jnp.where(update, lam, s.y)
    nu = jnp.where(update, nu_t, s.nu)
    tol_next = jnp.maximum(tol_s, options.inner_tol_decrease * s.inner_tol)
    inner_tol = jnp.where(update, tol_next, s.inner_tol)
    last_violation = jnp.where(update, viol, s.last_violation)
    return update, rho, lam, y, nu, inner_tol, last_violation


def armijo_ok(m0, m1, alpha, slope, eps) -> jax.Array:
    """Armijo's condition on the merit m1 at step length ``alpha`` (or a change at rounding
    level near a minimum), and m1 finite."""
    return (m1 <= m0 + 1e-4 * alpha * slope + 16 * eps * jnp.abs(m0)) & jnp.isfinite(m1)


def armijo_pick(m0, m1, alphas, slope, ok, eps) -> tuple[jax.Array, jax.Array]:
    """(index of the longest acceptable step length, whether there is one): Armijo on the
    merit (m1 at every trial length ``alphas``), or a change at rounding level near a
    minimum; nothing is accepted unless ``ok``."""
    good = armijo_ok(m0, m1, alphas, slope, eps) & ok
    pick = jnp.argmax(good)
    return pick, good[pick]


def backtrack(trial, keep, m0, slope, ok, eps, steps: int):
    """The same pick as :func:`armijo_pick` over the lengths 1, 1/2, ..., 2^-(steps-1),
    but the lengths are tried one at a time, longest first, and the search stops at the
    first that passes: most Newton steps are taken whole, so one evaluation of the merit
    usually does instead of ``steps``.

    ``trial(alpha)`` gives (merit, payload) at step length ``alpha``; ``keep`` is the
    payload returned when no length passes (or not ``ok``).  Returns (pick, accept,
    payload) with ``pick`` the index of the length taken.
    """
    dtype = jnp.result_type(m0)

    def cond(c):
        j, found, _ = c
        return ok & ~found & (j < steps)

    def body(c):
        j, _, best = c
        alpha = jnp.asarray(0.5, dtype) ** j
        m1, payload = trial(alpha)
        good = armijo_ok(m0, m1, alpha, slope, eps)
        best = jax.tree.map(lambda a, b: jnp.where(good, a, b), payload, best)
        return j + jnp.where(good, 0, 1), good, best

    init = (jnp.zeros((), jnp.int32), jnp.zeros((), bool), keep)
    pick, accept, payload = jax.lax.while_loop(cond, body, init)
    return pick, accept, payload


def print_iteration(it, outer, search, damping, ok, objective) -> None:
    """One line per Newton step (``verbose``; ``jax.debug.print``, for debugging only):
    ``outer`` = (update, rho, viol, kkt, inner, merit), ``search`` = (alphas, pick, accept).
    """
    update, rho, viol, kkt, inner, merit = outer
    alphas, pick, accept = search
    jax.debug.print(
        "it {i} upd {u} rho {r:.1e} viol {v:.2e} kkt {g:.2e} inner {h:.2e} M {f:.6e} "
        "alpha {al:.3f} damp {d:.1e} ok {o} J {j:.5f}",
        i=it,
        u=update,
        r=rho,
        v=viol,
        g=kkt,
        h=inner,
        f=merit,
        al=jnp.where(accept, alphas[pick], 0.0),
        d=damping,
        o=ok,
        j=objective,
    )


def carried(s, converged, update, multipliers, damping, inner_tol, last_violation, kkt, finite):
    """The solver state's fields other than the iterate after a Newton step (a dict): the
    multipliers ``(lam, nu, rho)`` frozen once converged, the counters advanced."""
    lam, nu, rho = multipliers
    return {
        "lam": jnp.where(converged, s.lam, lam),
        "nu": jnp.where(converged, s.nu, nu),
        "rho": jnp.where(converged, s.rho, rho),
        "damping": damping,
        "inner_tol": inner_tol,
        "inner_count": jnp.where(update, 0, s.inner_count) + 1,
        "last_violation": last_violation,
        "kkt": kkt,
        "iterations": s.iterations + jnp.where(converged, 0, 1),
        "outer": s.outer + update.astype(s.outer.dtype),
        "done": converged,
        "failed": ~finite,
    }


def next_damping(
    damping: jax.Array, accept: jax.Array, pick: jax.Array, options: SolverOptions
) -> jax.Array:
    """The Levenberg damping after a line search: a full step (``pick`` 0) relaxes it by 4,
    steps of length 1/2 or 1/4 keep it, shorter or rejected steps raise it by 8."""
    return jnp.where(
        accept & (pick == 0),
        jnp.maximum(damping / 4.0, options.damping_min),
        jnp.where(
            accept & (pick <= 2),
            damping,
            jnp.minimum(jnp.maximum(damping, 1e-4) * 8.0, options.damping_max),
        ),
    )


class _State(NamedTuple):
    w: jax.Array  # (N, 5) nodes (x_k, u_k)
    y: jax.Array  # (4N+4,) equality multipliers (the dual variable of the inner problem)
    fw: jax.Array  # (N, 4) f at w (valid after the first iteration)
    lam: jax.Array  # (4N+4,) multiplier estimate lam_e of the outer iteration
    nu: jax.Array  # (3N,) inequality multiplier estimate
    rho: jax.Array  # () penalty
    damping: jax.Array  # ()
    inner_tol: jax.Array  # ()
    inner_count: jax.Array  # () int
    last_violation: jax.Array  # () violation at the last multiplier update
    kkt: jax.Array  # () |grad of the Lagrangian|_inf at the last check
    iterations: jax.Array  # () int
    outer: jax.Array  # () int
    done: jax.Array  # () bool
    failed: jax.Array  # () bool


def initial_guess(
    problem: Problem, num_nodes: int, velocity: bool = True
) -> tuple[jax.Array, jax.Array]:
    """Warm start (X (N, 4), U (N, 1)): X linear from x0 to xF, U = 0.

    With ``velocity`` the interior nodes get the joint velocity of the
    straight line, (qF - q0) / T, added to the interpolated end velocities.
    """
    s = jnp.linspace(0.0, 1.0, num_nodes, dtype=problem.x0.dtype)[:, None]
    x = (1.0 - s) * problem.x0 + s * problem.xf
    if velocity:
        dq = (problem.xf[:2] - problem.x0[:2]) / problem.horizon
        x = x.at[1:-1, 2:].add(dq)
    return x, jnp.zeros((num_nodes, CONTROL_DIM), problem.x0.dtype)


def _constraint_jvp(a: jax.Array, b: jax.Array, dw: jax.Array) -> jax.Array:
    """Jc dw (4N+4,) for the defect Jacobians a, b (N-1, 4, 5) and dw (N, 5)."""
    dd = mat_vec(a, dw[:-1]) + mat_vec(b, dw[1:])
    return jnp.concatenate([dd.ravel(), dw[0, :STATE_DIM], dw[-1, :STATE_DIM]])


def _merit(
    w: jax.Array,
    fw: jax.Array,
    y: jax.Array,
    problem: Problem,
    lam: jax.Array,
    nu: jax.Array,
    rho: jax.Array,
) -> jax.Array:
    """Primal-dual augmented Lagrangian M(w, y) = L_A(w) + rho/2 |c + (lam - y)/rho|^2."""
    c = constraints_from(w, fw, problem)
    r = c + (lam - y) / rho
    return lagrangian_from(w, fw, problem, lam, nu, rho) + 0.5 * rho * jnp.sum(r * r)


DEFAULT_OPTIONS = SolverOptions()


def solve(
    problem: Problem,
    options: SolverOptions = DEFAULT_OPTIONS,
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
    if init is None:
        init = initial_guess(problem, n, options.velocity_guess)
    w0 = jnp.concatenate([init[0], init[1]], axis=1).astype(dtype)
    f_nodes = jax.vmap(node_dynamics(problem))

    def body(s: _State) -> _State:
        f_w, jac, _ = node_derivatives(s.w, jnp.zeros_like(s.fw), problem)
        a, b = defect_jacobians(jac, problem)
        c = constraints_from(s.w, f_w, problem)
        g_b = inequality_constraints(s.w[:, :STATE_DIM], s.w[:, STATE_DIM:], problem)
        # KKT residual of the NLP with the multipliers (y, max(0, nu + rho g)).
        nu_t = jnp.maximum(0.0, s.nu + s.rho * g_b)
        kkt = jnp.max(jnp.abs(gradient(s.w, a, b, problem, s.y, nu_t)))
        viol = jnp.maximum(jnp.max(jnp.abs(c)), jnp.max(jnp.maximum(0.0, g_b)))
        finite = jnp.all(jnp.isfinite(s.w)) & jnp.isfinite(kkt) & jnp.isfinite(viol)
        converged = (viol <= tol_c) & (kkt <= tol_s) & finite
        # Inner optimality of M: grad_w M = grad L_A + Jc^T (lam + rho c - y), grad_y M.
        r_y = c + (s.lam - s.y) / s.rho
        grad_m = gradient(s.w, a, b, problem, 2 * s.lam - s.y + 2 * s.rho * c, nu_t)
        inner = jnp.maximum(jnp.max(jnp.abs(grad_m)), s.rho * jnp.max(jnp.abs(r_y)))
        # Outer update (method of multipliers) once the inner problem is solved.
        update, rho, lam, y, nu, inner_tol, last_violation = outer_update(
            s, c, nu_t, viol, inner, converged, options, tol_s
        )
        # Primal-dual Newton step on M: (H(y) + rho Jc^T Jc + d I) dw = -grad_w L_A,
        # dy = rho (c + Jc dw) + lam - y.
        nu_t = jnp.maximum(0.0, nu + rho * g_b)
        grad_la = gradient(s.w, a, b, problem, lam + rho * c, nu_t)
        active = (nu + rho * g_b > 0)[: 2 * n].reshape(2, n).sum(0).astype(dtype)
        # The constraint curvature is weighted by the dual variable y.  Exact Newton on
        # M would weight it by 2 lam - y + 2 rho c, which equals y at the inner solution
        # but is large and makes the Hessian badly indefinite far from feasibility.
        curv = node_derivatives(s.w, node_weights(y, n), problem)[2]
        path = path_hessian(s.w, problem, nu, rho)
        diag, upper = hessian_blocks(a, b, curv, problem, active, rho, path)
        dw, ok, damping = damped_newton_step(diag, upper, grad_la, s.damping, options)
        dy = rho * (c + _constraint_jvp(a, b, dw)) + lam - y
        # Directional derivative of M along (dw, dy).
        grad_mw = gradient(s.w, a, b, problem, 2 * lam - y + 2 * rho * c, nu_t)
        slope = jnp.sum(grad_mw * dw) - jnp.sum((c + (lam - y) / rho) * dy)
        ok &= slope < 0
        # Backtracking line search on M, one trial step length at a time.
        m0 = _merit(s.w, f_w, y, problem, lam, nu, rho)

        def trial(alpha):
            w_t, y_t = s.w + alpha * dw, y + alpha * dy
            f_t = f_nodes(w_t)
            return _merit(w_t, f_t, y_t, problem, lam, nu, rho), (w_t, y_t, f_t)

        allowed = ok & ~converged
        pick, accept, (w_new, y_new, f_new) = backtrack(
            trial, (s.w, y, f_w), m0, slope, allowed, eps, options.line_search_steps
        )
        if options.verbose:
            objective_now = jnp.sum(s.w[:, 4] ** 2) * problem.horizon / (n - 1)
            alphas = 0.5 ** jnp.arange(options.line_search_steps, dtype=dtype)
            print_iteration(
                s.iterations,
                (update, rho, viol, kkt, inner, m0),
                (alphas, pick, accept),
                damping,
                ok,
                objective_now,
            )
        damping = next_damping(damping, accept, pick, options)
        return _State(
            w=w_new,
            y=y_new,
            fw=f_new,
            **carried(
                s,
                converged,
                update,
                (lam, nu, rho),
                damping,
                inner_tol,
                last_violation,
                kkt,
                finite,
            ),
        )

    def cond(s: _State) -> jax.Array:
        return ~s.done & ~s.failed & (s.iterations < options.max_iterations)

    state = _State(
        w=w0,
        y=jnp.zeros((4 * n + 4,), dtype),
        fw=jnp.zeros((n, STATE_DIM), dtype),
        lam=jnp.zeros((4 * n + 4,), dtype),
        nu=jnp.zeros((3 * n,), dtype),
        rho=jnp.asarray(options.penalty_init, dtype),
        damping=jnp.asarray(options.damping_init, dtype),
        inner_tol=jnp.asarray(options.inner_tol_init, dtype),
        inner_count=jnp.zeros((), jnp.int32),
        last_violation=jnp.asarray(jnp.inf, dtype),
        kkt=jnp.asarray(jnp.inf, dtype),
        iterations=jnp.zeros((), jnp.int32),
        outer=jnp.zeros((), jnp.int32),
        done=jnp.zeros((), bool),
        failed=jnp.zeros((), bool),
    )
    return _summarise(jax.lax.while_loop(cond, body, state), problem, n, tol_c)


def _summarise(s: _State, problem: Problem, n: int, tol_c: float) -> Solution:
    """Solution from the final state."""
    g_b = inequality_constraints(s.w[:, :STATE_DIM], s.w[:, STATE_DIM:], problem)
    nu = jnp.maximum(0.0, s.nu + s.rho * g_b)
    return solution_of(s.w, problem, n, tol_c, s.done, s.kkt, s.iterations, s.outer, s.y, nu, s.rho)


def solution_of(
    w: jax.Array,
    problem: Problem,
    n: int,
    tol_c: float,
    done: jax.Array,
    kkt: jax.Array,
    iterations: jax.Array,
    outer: jax.Array,
    lam: jax.Array,
    nu: jax.Array,
    penalty: jax.Array,
) -> Solution:
    """The :class:`Solution` of the nodes w (N, 5) with multipliers lam (4N+4,), nu (3N,):
    converged where ``done`` (the stationarity test passed) and every constraint is met to
    ``tol_c``."""
    x, u = w[:, :STATE_DIM], w[:, STATE_DIM:]
    fw = jax.vmap(node_dynamics(problem))(w)
    c = constraints_from(w, fw, problem)
    g_b = inequality_constraints(x, u, problem)
    max_def = jnp.max(jnp.abs(c[: 4 * (n - 1)]))
    max_bnd = jnp.max(jnp.abs(c[4 * (n - 1) :]))
    viol = jnp.max(jnp.maximum(0.0, g_b[: 2 * n]))
    path_viol = jnp.max(jnp.maximum(0.0, g_b[2 * n :]))
    finite = jnp.all(jnp.isfinite(w)) & jnp.all(jnp.isfinite(fw))
    converged = done & finite & (max_def <= tol_c) & (max_bnd <= tol_c)
    converged &= (viol <= tol_c) & (path_viol <= tol_c)
    dt = problem.horizon / (n - 1)
    return Solution(
        t=node_times(problem.horizon, n),
        x=x,
        u=u,
        objective=jnp.sum(trapezoid_weights(n, u.dtype) * u[:, 0] ** 2) * dt,
        max_defect=max_def,
        max_boundary=max_bnd,
        max_bound_violation=viol,
        max_path_violation=path_viol,
        stationarity=kkt,
        iterations=iterations,
        outer_iterations=outer,
        converged=converged,
        lam=lam,
        nu=nu,
        penalty=penalty,
    )


def program_structure(options: SolverOptions) -> SolverOptions:
    """``options`` with the fields that compiled programs take as traced arguments
    (``max_iterations``, ``penalty_init``) zeroed: the key of one compiled program."""
    return dataclasses.replace(options, max_iterations=0, penalty_init=0.0)


def traced_limits(options: SolverOptions, dtype: jnp.dtype) -> tuple[jax.Array, jax.Array]:
    """(max_iterations, penalty_init) of ``options`` as the traced arguments of a program."""
    return (
        jnp.asarray(options.max_iterations, jnp.int32),
        jnp.asarray(options.penalty_init, dtype),
    )


def with_limits(
    structure: SolverOptions, max_iterations: jax.Array, penalty_init: jax.Array
) -> SolverOptions:
    """The options of a solve inside a program: ``structure`` with the traced limits."""
    return dataclasses.replace(structure, max_iterations=max_iterations, penalty_init=penalty_init)


@functools.lru_cache(maxsize=16)
def _single_program(structure: SolverOptions) -> Callable[..., Solution]:
    return jax.jit(lambda problem, it, rho: solve(problem, with_limits(structure, it, rho)))


def single_solver(options: SolverOptions) -> Callable[[Problem], Solution]:
    """Jitted :func:`solve` of one problem from the straight line; every ``options`` with the
    same :func:`program_structure` runs one compiled program (``max_iterations`` and
    ``penalty_init`` are traced)."""
    program = _single_program(program_structure(options))
    return lambda problem: program(problem, *traced_limits(options, problem.x0.dtype))


def solve_checked(problem: Problem, options: SolverOptions = DEFAULT_OPTIONS) -> Solution:
    """:func:`solve` after :func:`check_request` on the concrete problem (for scripts)."""
    lims = (float(problem.horizon), float(problem.u_min), float(problem.u_max))
    check_request(options.num_nodes, *lims)
    check_release((float(problem.release_torque), float(problem.release_time)), *lims)
    approach = (problem.approach_time, problem.approach_margin, problem.approach_slope)
    check_approach(tuple(float(v) for v in approach), lims[0])
    return single_solver(options)(problem)


def report(sol: Solution) -> str:
    """One line for a single solution: converged, or "did not converge" with the violation."""
    stats = (
        f"J = {float(sol.objective):.6g} N^2 m^2 s, max|defect| = {float(sol.max_defect):.2e},"
        f" max|boundary| = {float(sol.max_boundary):.2e},"
        f" bound violation = {float(sol.max_bound_violation):.2e} N m,"
        f" path violation = {float(sol.max_path_violation):.2e} m,"
        f" stationarity = {float(sol.stationarity):.2e}, iterations = {int(sol.iterations)}"
    )
    if bool(sol.converged):
        return "converged: " + stats
    return "did not converge: " + stats


def cost_sensitivity(problem: Problem, sol: Solution) -> Problem:
    """dJ*/d(problem) by the envelope theorem: d/dp of the Lagrangian at the solution.

    J* = J(z*) and, with the multipliers (lam, nu) fixed at their optimal values,
    dJ*/dp = d/dp [J + lam . c + nu . g](z*, p).  The result is a :class:`Problem`
    pytree of gradients (params, x0, xf, u_min, u_max, horizon, and the release and
    approach settings).
    """

    def lagrangian(pr: Problem) -> jax.Array:
        return (
            objective(sol.x, sol.u, pr)
            + sol.lam @ equality_constraints(sol.x, sol.u, pr)
            + sol.nu @ inequality_constraints(sol.x, sol.u, pr)
        )

    return jax.grad(lagrangian)(problem)


def node_derivative(problem: Problem, sol: Solution) -> jax.Array:
    """dx/dt (N, 4) of the simplified model at the solution's nodes (for interpolation)."""
    return jax.vmap(node_dynamics(problem))(jnp.concatenate([sol.x, sol.u], axis=1))
