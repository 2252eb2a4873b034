"""Trapezoidal direct collocation (paper Eq. 3-6) solved by an augmented Lagrangian in JAX.

The nonlinear program, exactly as Eq. (6) of the paper::

    min_{X, U}  J = sum_k w_k u_k^2 dt               w_1 = w_N = 1/2, else 1
    s.t.        x_{k+1} - x_k - dt/2 (f_k + f_{k+1}) = 0      k = 1 .. N-1
                x_1 = x0,  x_N = xF
                u_min <= u_k <= u_max                           k = 1 .. N
                u_k >= u_r                            t_k <= t_r  (release, below)
                dx_h(q_k) <= m_a + s_a dz_h(q_k)      t_k >= T - t_a  (approach, below)

with ``t_k = (k - 1) T / (N - 1)``, ``dt = T / (N - 1)`` and ``f`` the simplified
acrobot model :func:`brachx.dynamics.forward_dynamics`.

Shapes (one problem; a batch adds a leading axis to every leaf)::

    X  (N, 4)   states [q1, q2, dq1, dq2] at the nodes [rad, rad/s]
    U  (N, 1)   elbow torque at the nodes [N m]
    t  (N,)     node times [s]
    c  (4 N + 4,)  equality constraints: defects (N-1, 4) raveled, then x_1 - x0, x_N - xF
    g  (3 N,)   inequality constraints g <= 0: U - u_max, then lo - U, then the approach

Release floor (beyond the paper): ``lo_k = max(u_min, u_r)`` at the nodes with
``t_k <= t_r`` (``Problem.release_torque``, ``Problem.release_time``), else
``u_min``; ``t_r = 0`` turns it off.  In the full model the released hand's palm
lies against the bar it has just left, and the paper's unconstrained optimum
swings it into that bar (its first elbow torques are negative and lift the hand
by ~5 mm); a short positive elbow torque lets the hand drop and back away first
(docs/trajopt.md has the measurement).  It is a bound like the others.

Approach side (beyond the paper): over the last ``t_a = Problem.approach_time``
seconds the swinging hand's grasp point stays in a wedge on the near side of its
target: with ``x_h(q) = l1 sin q1 + l2 sin(q1 + q2)``, ``z_h(q) = -l1 cos q1 -
l2 cos(q1 + q2)`` and ``dx_h, dz_h`` their offsets from the target posture qF,
``dx_h <= m_a + s_a dz_h`` (``approach_margin``, ``approach_slope``; ``dz_h < 0``
below the bar, so the deeper the hand, the farther on the near side it must be;
``t_a = 0`` turns it off).  The hand rises to the bar from below with its open
fingers pointing up along the bar's near side; a plan that overshoots past the
bar and comes back (robots with short links do, by up to 9 cm) drives the
fingertips into the bar from underneath.  It enters the PHR term like the bounds,
with its gradient and exact curvature in the node blocks of the Hessian.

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

import argparse
import dataclasses
import functools
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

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
    "hand_mass": "kg",
    "hand_offset": "m",
}
# Files written before the servoed-hand parameters existed had none (a rigid hand).
_PARAM_DEFAULTS = {"hand_mass": np.zeros(()), "hand_offset": np.zeros(2)}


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
    release_torque: jax.Array  # () u_r: lower torque bound at the nodes t_k <= t_r [N m]
    release_time: jax.Array  # () t_r: end of the release floor; 0 = none [s]
    approach_time: jax.Array  # () t_a: approach-side window before T; 0 = none [s]
    approach_margin: jax.Array  # () m_a: allowed overshoot of the hand past its target [m]
    approach_slope: jax.Array  # () s_a: near-side offset per metre below the target [-]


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
    max_path_violation: jax.Array  # () max(0, approach constraint) [m]
    stationarity: jax.Array  # () |grad_z Lagrangian|_inf with (lam, nu) at the last check [-]
    iterations: jax.Array  # () int: Newton steps and multiplier updates taken [-]
    outer_iterations: jax.Array  # () int: multiplier updates [-]
    converged: jax.Array  # () bool
    lam: jax.Array  # (4N+4,) equality multipliers (the dual variable y)
    nu: jax.Array  # (3N,) inequality multipliers max(0, nu + rho g) >= 0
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


def lower_bounds(problem: Problem, num_nodes: int) -> jax.Array:
    """lo (N,) [N m]: ``max(u_min, u_r)`` at the release nodes ``t_k <= t_r``, else ``u_min``."""
    t = node_times(problem.horizon, num_nodes)
    slack = 1e-6 * problem.horizon  # t_r on a node counts that node
    release = (problem.release_time > 0) & (t <= problem.release_time + slack)
    return jnp.where(release, jnp.maximum(problem.u_min, problem.release_torque), problem.u_min)


def bound_constraints(u: jax.Array, problem: Problem) -> jax.Array:
    """g (2N,) <= 0: U - u_max, then lo - U [N m] (:func:`lower_bounds`)."""
    lo = lower_bounds(problem, u.shape[0])
    return jnp.concatenate([u[:, 0] - problem.u_max, lo - u[:, 0]])


def hand_xz(q: jax.Array, params: AcrobotParams) -> jax.Array:
    """(..., 2) position (x, z) of the swinging grasp point from the pivot [m] for q (..., 2)."""
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    x = params.length1 * jnp.sin(q1) + params.length2 * jnp.sin(q12)
    z = -params.length1 * jnp.cos(q1) - params.length2 * jnp.cos(q12)
    return jnp.stack([x, z], axis=-1)


def approach_window(problem: Problem, num_nodes: int) -> jax.Array:
    """(N,) bool: the nodes ``t_k >= T - t_a`` of the approach-side constraint."""
    t = node_times(problem.horizon, num_nodes)
    slack = 1e-6 * problem.horizon
    start = problem.horizon - problem.approach_time
    return (problem.approach_time > 0) & (t >= start - slack)


def approach_constraints(x: jax.Array, problem: Problem) -> jax.Array:
    """(N,) <= 0: ``dx_h - m_a - s_a dz_h`` in the window, -1 (inactive) elsewhere [m]."""
    d = hand_xz(x[:, :2], problem.params) - hand_xz(problem.xf[:2], problem.params)
    value = d[:, 0] - problem.approach_margin - problem.approach_slope * d[:, 1]
    return jnp.where(approach_window(problem, x.shape[0]), value, -1.0)


def _approach_derivatives(w: jax.Array, problem: Problem) -> tuple[jax.Array, jax.Array]:
    """Gradient (N, 5) and Hessian (N, 5, 5) of the approach constraints in w (closed form)."""
    n = w.shape[0]
    p = problem.params
    q1, q12 = w[:, 0], w[:, 0] + w[:, 1]
    c1, c12 = p.length1 * jnp.cos(q1), p.length2 * jnp.cos(q12)
    s1, s12 = p.length1 * jnp.sin(q1), p.length2 * jnp.sin(q12)
    k = problem.approach_slope
    on = approach_window(problem, n).astype(w.dtype)
    # g = x_h - k z_h + const: dx_h/dq = (c1 + c12, c12), dz_h/dq = (s1 + s12, s12)
    g1, g2 = c1 + c12 - k * (s1 + s12), c12 - k * s12
    h11, h22 = -s1 - s12 - k * (c1 + c12), -s12 - k * c12
    grad = jnp.zeros_like(w).at[:, 0].set(g1).at[:, 1].set(g2) * on[:, None]
    hess = jnp.zeros((n, NODE_DIM, NODE_DIM), w.dtype)
    hess = hess.at[:, 0, 0].set(h11).at[:, 0, 1].set(h22).at[:, 1, 0].set(h22)
    hess = hess.at[:, 1, 1].set(h22)
    return grad, hess * on[:, None, None]


def inequality_constraints(x: jax.Array, u: jax.Array, problem: Problem) -> jax.Array:
    """g (3N,) <= 0: the torque bounds (:func:`bound_constraints`), then the approach."""
    return jnp.concatenate([bound_constraints(u, problem), approach_constraints(x, problem)])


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
    g = inequality_constraints(x, u, problem)
    phr = jnp.sum(jnp.maximum(0.0, nu + rho * g) ** 2 - nu**2) / (2.0 * rho)
    return objective(x, u, problem) + lam @ c + 0.5 * rho * (c @ c) + phr


# ---------------------------------------------------------------------------
# Structured Newton system.
# ---------------------------------------------------------------------------


def _node_dynamics(problem: Problem) -> Callable[[jax.Array], jax.Array]:
    """f(w) (4,) of a node vector w = (x, u) (5,); the model is time invariant."""
    zero = jnp.zeros((), problem.horizon.dtype)
    return lambda w: dynamics(w[:STATE_DIM], w[STATE_DIM:], zero, problem.params)


def _node_jacobians(w: jax.Array, problem: Problem) -> tuple[jax.Array, jax.Array]:
    """f (N, 4) and df/dw (N, 4, 5) at the nodes w (N, 5), forward mode in one pass."""
    f = _node_dynamics(problem)

    def with_value(v: jax.Array) -> tuple[jax.Array, jax.Array]:
        fv = f(v)
        return fv, fv

    jac, fv = jax.vmap(jax.jacfwd(with_value, has_aux=True))(w)
    return fv, jac


def node_weights(y: jax.Array, num_nodes: int) -> jax.Array:
    """mu (N, 4): node k appears in defects k-1 and k, so mu_k = y_{k-1} + y_k."""
    y_def = y[: 4 * (num_nodes - 1)].reshape(num_nodes - 1, STATE_DIM)
    zero = jnp.zeros((1, STATE_DIM), y.dtype)
    return jnp.concatenate([zero, y_def]) + jnp.concatenate([y_def, zero])


def _node_curvature(w: jax.Array, mu: jax.Array, problem: Problem) -> jax.Array:
    """Hess_w (mu_k . f)(w_k), shape (N, 5, 5): forward-over-reverse, one scalar per node.

    Cheaper than the full second-derivative tensor of f (4 x 5 x 5) since only
    its contraction with the multipliers enters the Hessian of L_A.
    """
    f = _node_dynamics(problem)
    return jax.vmap(lambda wk, mk: jax.hessian(lambda v: mk @ f(v))(wk))(w, mu)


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
    g = inequality_constraints(w[:, :STATE_DIM], u, problem)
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
    """grad_w L_A (N, 5) given the multiplier estimates lam~ = lam + rho c, nu~ (3N,)."""
    n = w.shape[0]
    dt = problem.horizon / (n - 1)
    lam_def = lam_t[: 4 * (n - 1)].reshape(n - 1, STATE_DIM)
    grad = jnp.zeros_like(w)
    grad = grad.at[:-1].add(jnp.einsum("kij,ki->kj", a, lam_def))
    grad = grad.at[1:].add(jnp.einsum("kij,ki->kj", b, lam_def))
    grad = grad.at[0, :STATE_DIM].add(lam_t[4 * (n - 1) : 4 * n])
    grad = grad.at[-1, :STATE_DIM].add(lam_t[4 * n :])
    grad_u = 2.0 * trapezoid_weights(n, w.dtype) * dt * w[:, STATE_DIM] + nu_t[:n] - nu_t[n : 2 * n]
    grad = grad + nu_t[2 * n :, None] * _approach_derivatives(w, problem)[0]
    return grad.at[:, STATE_DIM].add(grad_u)


def _hessian_blocks(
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
      a, b: (N-1, 4, 5) defect Jacobians (:func:`_defect_jacobians`).
      curv: (N, 5, 5) Hess (mu_k . f)(w_k) with mu = :func:`node_weights` of the
        equality multipliers (``lam + rho c`` gives the exact Hessian of L_A).
      active: (N,) number of active PHR bound terms at each node (0 or 1).
      rho: () penalty.
      path: (N, 5, 5) the approach constraints' node blocks
        (:func:`_path_hessian`), or None.

    Returns:
      diag (N, 5, 5) and upper (N-1, 5, 5), upper[k] = d^2 L_A / dw_k dw_{k+1}.
    """
    n = curv.shape[0]
    dt = problem.horizon / (n - 1)
    dtype = curv.dtype
    sel = jnp.eye(STATE_DIM, NODE_DIM, dtype=dtype)
    gn = jnp.zeros((n, NODE_DIM, NODE_DIM), dtype)
    gn = gn.at[:-1].add(jnp.einsum("kij,kil->kjl", a, a))
    gn = gn.at[1:].add(jnp.einsum("kij,kil->kjl", b, b))
    gn = gn.at[0].add(sel.T @ sel).at[-1].add(sel.T @ sel)
    upper = rho * jnp.einsum("kij,kil->kjl", a, b)
    u_diag = 2.0 * trapezoid_weights(n, dtype) * dt + rho * active  # objective + PHR
    e_u = jnp.zeros((NODE_DIM, NODE_DIM), dtype).at[STATE_DIM, STATE_DIM].set(1.0)
    # Each node enters its defects as -dt/2 f(w_k).
    diag = -0.5 * dt * curv + rho * gn + u_diag[:, None, None] * e_u
    if path is not None:
        diag = diag + path
    return diag, upper


def _path_hessian(w: jax.Array, problem: Problem, nu: jax.Array, rho: jax.Array) -> jax.Array:
    """(N, 5, 5) generalised Hessian of the approach terms of the PHR penalty:
    ``rho grad g grad g^T + nu~ Hess g`` where ``nu~ = max(0, nu + rho g) > 0``."""
    n = w.shape[0]
    g = approach_constraints(w[:, :STATE_DIM], problem)
    nu_t = jnp.maximum(0.0, nu[2 * n :] + rho * g)
    on = (nu[2 * n :] + rho * g > 0).astype(w.dtype)
    grad, hess = _approach_derivatives(w, problem)
    outer = jnp.einsum("ki,kj->kij", grad, grad)
    return rho * on[:, None, None] * outer + nu_t[:, None, None] * hess


def _cholesky_small(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor of a small SPD matrix (b, b), unrolled over its entries.

    Same result as ``jnp.linalg.cholesky`` (NaN or inf entries when ``a`` is not
    positive definite), but made of scalar elementwise operations only, so that
    under ``vmap`` it runs as wide vector arithmetic over the batch instead of
    one LAPACK call per 5 x 5 block.
    """
    n = a.shape[-1]
    el = [[None] * n for _ in range(n)]
    for j in range(n):
        s = a[j, j] - sum((el[j][k] * el[j][k] for k in range(j)), jnp.zeros((), a.dtype))
        el[j][j] = jnp.sqrt(s)
        for i in range(j + 1, n):
            t = a[i, j] - sum((el[i][k] * el[j][k] for k in range(j)), jnp.zeros((), a.dtype))
            el[i][j] = t / el[j][j]
    zero = jnp.zeros((), a.dtype)
    return jnp.stack(
        [jnp.stack([el[i][j] if j <= i else zero for j in range(n)]) for i in range(n)]
    )


def _forward_subst(chol: jax.Array, rhs: jax.Array) -> jax.Array:
    """Solve L y = rhs for lower-triangular L (b, b); rhs (b,) or (b, m); unrolled."""
    rows = []
    for i in range(chol.shape[-1]):
        acc = rhs[i]
        for k in range(i):
            acc = acc - chol[i, k] * rows[k]
        rows.append(acc / chol[i, i])
    return jnp.stack(rows)


def _backward_subst(chol: jax.Array, rhs: jax.Array) -> jax.Array:
    """Solve L^T x = rhs for lower-triangular L (b, b); rhs (b,); unrolled."""
    n = chol.shape[-1]
    rows: list = [None] * n
    for i in reversed(range(n)):
        acc = rhs[i]
        for k in range(i + 1, n):
            acc = acc - chol[k, i] * rows[k]
        rows[i] = acc / chol[i, i]
    return jnp.stack(rows)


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
        v = _forward_subst(chol_prev, c_prev)
        yv = _forward_subst(chol_prev, y_prev)
        s = d + damping * eye - v.T @ v
        chol = _cholesky_small(0.5 * (s + s.T))
        y = r - v.T @ yv
        return (chol, y), (chol, y)

    init = (eye, jnp.zeros((nb,), diag.dtype))
    _, (chols, ys) = jax.lax.scan(forward, init, (diag, lower_prev, rhs))
    ok = jnp.all(jnp.isfinite(chols))

    def backward(s_next, inputs):
        chol, y, c_next = inputs
        s = _backward_subst(chol, _forward_subst(chol, y - c_next @ s_next))
        return s, s

    _, steps = jax.lax.scan(
        backward, jnp.zeros((nb,), diag.dtype), (chols, ys, upper_ext), reverse=True
    )
    return steps, ok


# ---------------------------------------------------------------------------
# Solver.
# ---------------------------------------------------------------------------


def _damped_newton_step(
    diag: jax.Array,
    upper: jax.Array,
    grad: jax.Array,
    damping: jax.Array,
    options: SolverOptions,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Newton step -(H + d I)^{-1} grad with the smallest d = damping * 8^j that is PD.

    Returns the step (N, 5), whether a PD factorisation was found and the d used.
    """

    def cond(c):
        _, ok, d, j = c
        return ~ok & (j < options.max_damping_tries)

    def body(c):
        _, _, d, j = c
        d = jnp.where(j == 0, d, jnp.minimum(d * 8.0, options.damping_max))
        step, ok = _block_tridiag_solve(diag, upper, -grad, d)
        return step, ok, d, j + 1

    init = (jnp.zeros_like(grad), jnp.zeros((), bool), damping, jnp.zeros((), jnp.int32))
    step, ok, d, _ = jax.lax.while_loop(cond, body, init)
    return jnp.where(ok, step, 0.0), ok, d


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
    dd = jnp.einsum("kij,kj->ki", a, dw[:-1]) + jnp.einsum("kij,kj->ki", b, dw[1:])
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
    c = _constraints_from(w, fw, problem)
    r = c + (lam - y) / rho
    return _lagrangian_from(w, fw, problem, lam, nu, rho) + 0.5 * rho * (r @ r)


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
    f_nodes = jax.vmap(_node_dynamics(problem))

    def body(s: _State) -> _State:
        f_w, jac = _node_jacobians(s.w, problem)
        a, b = _defect_jacobians(jac, problem)
        c = _constraints_from(s.w, f_w, problem)
        g_b = inequality_constraints(s.w[:, :STATE_DIM], s.w[:, STATE_DIM:], problem)
        # KKT residual of the NLP with the multipliers (y, max(0, nu + rho g)).
        nu_t = jnp.maximum(0.0, s.nu + s.rho * g_b)
        kkt = jnp.max(jnp.abs(_gradient(s.w, a, b, problem, s.y, nu_t)))
        viol = jnp.maximum(jnp.max(jnp.abs(c)), jnp.max(jnp.maximum(0.0, g_b)))
        finite = jnp.all(jnp.isfinite(s.w)) & jnp.isfinite(kkt) & jnp.isfinite(viol)
        converged = (viol <= tol_c) & (kkt <= tol_s) & finite
        # Inner optimality of M: grad_w M = grad L_A + Jc^T (lam + rho c - y), grad_y M.
        r_y = c + (s.lam - s.y) / s.rho
        grad_m = _gradient(s.w, a, b, problem, 2 * s.lam - s.y + 2 * s.rho * c, nu_t)
        inner = jnp.maximum(jnp.max(jnp.abs(grad_m)), s.rho * jnp.max(jnp.abs(r_y)))
        # Outer update (method of multipliers) once the inner problem is solved.
        solved = inner <= s.inner_tol
        update = (solved | (s.inner_count >= options.max_inner)) & ~converged
        # The penalty grows only when a solved inner problem left the violation high.
        stalled = solved & (viol > options.violation_decrease * s.last_violation)
        rho_up = jnp.minimum(s.rho * options.penalty_growth, options.penalty_max)
        rho = jnp.where(update & stalled, rho_up, s.rho)
        lam = jnp.where(update, s.lam + s.rho * c, s.lam)
        y = jnp.where(update, lam, s.y)
        nu = jnp.where(update, nu_t, s.nu)
        tol_next = jnp.maximum(tol_s, options.inner_tol_decrease * s.inner_tol)
        inner_tol = jnp.where(update, tol_next, s.inner_tol)
        last_violation = jnp.where(update, viol, s.last_violation)
        # Primal-dual Newton step on M: (H(y) + rho Jc^T Jc + d I) dw = -grad_w L_A,
        # dy = rho (c + Jc dw) + lam - y.
        nu_t = jnp.maximum(0.0, nu + rho * g_b)
        grad_la = _gradient(s.w, a, b, problem, lam + rho * c, nu_t)
        active = (nu + rho * g_b > 0)[: 2 * n].reshape(2, n).sum(0).astype(dtype)
        # The constraint curvature is weighted by the dual variable y.  Exact Newton on
        # M would weight it by 2 lam - y + 2 rho c, which equals y at the inner solution
        # but is large and makes the Hessian badly indefinite far from feasibility.
        curv = _node_curvature(s.w, node_weights(y, n), problem)
        path = _path_hessian(s.w, problem, nu, rho)
        diag, upper = _hessian_blocks(a, b, curv, problem, active, rho, path)
        dw, ok, damping = _damped_newton_step(diag, upper, grad_la, s.damping, options)
        dy = rho * (c + _constraint_jvp(a, b, dw)) + lam - y
        # Directional derivative of M along (dw, dy).
        grad_mw = _gradient(s.w, a, b, problem, 2 * lam - y + 2 * rho * c, nu_t)
        slope = jnp.sum(grad_mw * dw) - jnp.sum((c + (lam - y) / rho) * dy)
        ok &= slope < 0
        # Backtracking line search on M, all trial step lengths evaluated at once.
        alphas = 0.5 ** jnp.arange(options.line_search_steps, dtype=dtype)
        w_try = s.w[None] + alphas[:, None, None] * dw[None]
        y_try = y[None] + alphas[:, None] * dy[None]
        f_try = jax.vmap(f_nodes)(w_try)
        m0 = _merit(s.w, f_w, y, problem, lam, nu, rho)
        m1 = jax.vmap(lambda wt, ft, yt: _merit(wt, ft, yt, problem, lam, nu, rho))(
            w_try, f_try, y_try
        )
        # Armijo, or a change at rounding level near a minimum.
        good = m1 <= m0 + 1e-4 * alphas * slope + 16 * eps * jnp.abs(m0)
        good &= jnp.isfinite(m1) & ok & ~converged
        pick = jnp.argmax(good)  # the longest acceptable step
        accept = good[pick]
        if options.verbose:
            jax.debug.print(
                "it {i} upd {u} rho {r:.1e} viol {v:.2e} kkt {g:.2e} inner {h:.2e} M {f:.6e} "
                "alpha {al:.3f} damp {d:.1e} ok {o} J {j:.4f}",
                i=s.iterations,
                u=update,
                r=rho,
                v=viol,
                g=kkt,
                h=inner,
                f=m0,
                al=jnp.where(accept, alphas[pick], 0.0),
                d=damping,
                o=ok,
                j=jnp.sum(s.w[:, 4] ** 2) * problem.horizon / (n - 1),
            )
        # Full steps relax the damping; short or failed ones raise it.
        damping = jnp.where(
            accept & (pick == 0),
            jnp.maximum(damping / 4.0, options.damping_min),
            jnp.where(
                accept & (pick <= 2),
                damping,
                jnp.minimum(jnp.maximum(damping, 1e-4) * 8.0, options.damping_max),
            ),
        )
        keep = ~accept
        return _State(
            w=jnp.where(keep, s.w, w_try[pick]),
            y=jnp.where(keep, y, y_try[pick]),
            fw=jnp.where(keep, f_w, f_try[pick]),
            lam=jnp.where(converged, s.lam, lam),
            nu=jnp.where(converged, s.nu, nu),
            rho=jnp.where(converged, s.rho, rho),
            damping=damping,
            inner_tol=inner_tol,
            inner_count=jnp.where(update, 0, s.inner_count) + 1,
            last_violation=last_violation,
            kkt=kkt,
            iterations=s.iterations + jnp.where(converged, 0, 1),
            outer=s.outer + update.astype(s.outer.dtype),
            done=converged,
            failed=~finite,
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
    x, u = s.w[:, :STATE_DIM], s.w[:, STATE_DIM:]
    c = _constraints_from(s.w, s.fw, problem)
    g_b = inequality_constraints(x, u, problem)
    max_def = jnp.max(jnp.abs(c[: 4 * (n - 1)]))
    max_bnd = jnp.max(jnp.abs(c[4 * (n - 1) :]))
    viol = jnp.max(jnp.maximum(0.0, g_b[: 2 * n]))
    path_viol = jnp.max(jnp.maximum(0.0, g_b[2 * n :]))
    finite = jnp.all(jnp.isfinite(s.w)) & jnp.all(jnp.isfinite(s.fw))
    converged = s.done & finite & (max_def <= tol_c) & (max_bnd <= tol_c)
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
        stationarity=s.kkt,
        iterations=s.iterations,
        outer_iterations=s.outer,
        converged=converged,
        lam=s.y,
        nu=jnp.maximum(0.0, s.nu + s.rho * g_b),
        penalty=s.rho,
    )


# ---------------------------------------------------------------------------
# Building problems, batches, checks and reports (Python side, not traced).
# ---------------------------------------------------------------------------

DEFAULT_HORIZON = 0.8  # T [s]; see docs/trajopt.md for the choice
DEFAULT_NUM_NODES = 41  # N [-]


def check_request(num_nodes: int, horizon: float, u_min: float, u_max: float) -> None:
    """Raise :class:`TrajoptInputError` (message starts "did not converge") for a bad request."""
    problems = []
    if not isinstance(num_nodes, int) or num_nodes < 3:
        problems.append(f"N = {num_nodes!r} must be an integer >= 3 (one interior node at least)")
    if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon > 0):
        problems.append(f"T = {horizon!r} s must be a finite number > 0")
    if not (math.isfinite(u_min) and math.isfinite(u_max) and u_min < u_max):
        problems.append(f"torque bounds [{u_min}, {u_max}] N m must be finite with u_min < u_max")
    elif not u_min <= 0.0 <= u_max:
        problems.append(f"torque bounds [{u_min}, {u_max}] N m must contain 0 (rest is u = 0)")
    if problems:
        raise TrajoptInputError("did not converge: invalid request: " + "; ".join(problems))


def make_problem(
    params: AcrobotParams,
    x0: np.ndarray,
    xf: np.ndarray,
    horizon: float,
    u_max: float,
    u_min: float | None = None,
    dtype: jnp.dtype | None = None,
    release: tuple[float, float] = (0.0, 0.0),
    approach: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Problem:
    """One :class:`Problem` from concrete values (checked; ``u_min`` defaults to -u_max).

    ``release = (u_r [N m], t_r [s])``: the release floor ``u_k >= u_r`` for
    ``t_k <= t_r``; ``approach = (t_a [s], m_a [m], s_a [-])``: the approach wedge over
    the last t_a (module docstring); a zero time turns either off.  See
    :func:`brachx.swing_model.release_floor` and :func:`brachx.swing_model.approach_side`
    for the ones the full model needs.
    """
    u_min = -u_max if u_min is None else u_min
    check_request(3, float(horizon), float(u_min), float(u_max))
    check_release(release, float(horizon), float(u_min), float(u_max))
    check_approach(approach, float(horizon))
    x0, xf = np.asarray(x0, np.float64), np.asarray(xf, np.float64)
    if x0.shape != (4,) or xf.shape != (4,) or not np.all(np.isfinite(np.r_[x0, xf])):
        raise TrajoptInputError(f"did not converge: x0 and xF must be finite (4,), got {x0}, {xf}")
    dtype = dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
    cast = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return Problem(
        params=jax.tree.map(cast, params),
        x0=cast(x0),
        xf=cast(xf),
        u_min=cast(u_min),
        u_max=cast(u_max),
        horizon=cast(horizon),
        release_torque=cast(release[0]),
        release_time=cast(release[1]),
        approach_time=cast(approach[0]),
        approach_margin=cast(approach[1]),
        approach_slope=cast(approach[2]),
    )


def check_release(release: tuple[float, float], horizon: float, u_min: float, u_max: float) -> None:
    """Raise :class:`TrajoptInputError` for a release floor outside the bounds or the swing."""
    u_r, t_r = (float(v) for v in release)
    if not (math.isfinite(u_r) and math.isfinite(t_r)):
        raise TrajoptInputError(f"did not converge: release floor {release!r} must be finite")
    if not 0.0 <= t_r < horizon:
        raise TrajoptInputError(
            f"did not converge: release time t_r = {t_r} s must be in [0, T = {horizon} s)"
        )
    if t_r > 0 and not u_min <= u_r <= u_max:
        raise TrajoptInputError(
            f"did not converge: release torque u_r = {u_r} N m must lie in the torque bounds"
            f" [{u_min}, {u_max}] N m"
        )


def check_approach(approach: tuple[float, float, float], horizon: float) -> None:
    """Raise :class:`TrajoptInputError` for an approach wedge outside the swing."""
    if len(approach) != 3:
        raise TrajoptInputError(f"did not converge: approach {approach!r} must be (t_a, m_a, s_a)")
    t_a, m_a, s_a = (float(v) for v in approach)
    if not (math.isfinite(t_a) and math.isfinite(m_a) and math.isfinite(s_a)):
        raise TrajoptInputError(f"did not converge: approach {approach!r} must be finite")
    if not 0.0 <= t_a < horizon:
        raise TrajoptInputError(
            f"did not converge: approach time t_a = {t_a} s must be in [0, T = {horizon} s)"
        )
    if m_a < 0:
        raise TrajoptInputError(f"did not converge: approach margin m_a = {m_a} m must be >= 0")
    if s_a < 0:
        raise TrajoptInputError(f"did not converge: approach slope s_a = {s_a} must be >= 0")


def rest_state(q: tuple[float, float]) -> np.ndarray:
    """State (4,) at rest at joint angles q = (q1, q2) [rad]."""
    return np.array([q[0], q[1], 0.0, 0.0])


def default_problem(
    cfg=None,
    horizon: float = DEFAULT_HORIZON,
    u_max: float | None = None,
    dtype=None,
    hand_b: str = "rigid",
    release: tuple[float, float] | None = None,
    approach: tuple[float, float, float] | None = None,
) -> Problem:
    """Rest at the start posture to rest at the target posture of ``cfg`` (paper Sec. 4.2).

    For the default robot: (-45 deg, -90 deg) -> (+45 deg, +90 deg).  ``u_max``
    defaults to ``cfg.elbow_torque_limit``; the parameters are read from the
    compiled swing model of ``cfg`` (``hand_b``: see
    :func:`brachx.swing_model.derive_swing_spec`).  ``release`` (u_r, t_r) and
    ``approach`` (t_a, m_a, s_a) default to :func:`brachx.swing_model.release_floor` and
    :func:`brachx.swing_model.approach_side` of ``hand_b``.
    """
    from brachx import model, swing_model  # noqa: PLC0415  (MuJoCo only when building)
    from brachx.config import default_robot  # noqa: PLC0415

    cfg = cfg or default_robot()
    return make_problem(
        swing_model.acrobot_params(swing_model.build_swing_model(cfg, hand_b)),
        rest_state(model.start_posture(cfg)),
        rest_state(model.target_posture(cfg)),
        horizon,
        cfg.elbow_torque_limit if u_max is None else u_max,
        dtype=dtype,
        release=swing_model.release_floor(hand_b) if release is None else release,
        approach=swing_model.approach_side(hand_b) if approach is None else approach,
    )


def stack_problems(problems: list[Problem]) -> Problem:
    """Batch (leading axis B) of single problems."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *problems)


@functools.lru_cache(maxsize=16)
def batch_solver(options: SolverOptions) -> Callable[[Problem], Solution]:
    """``jit(vmap(solve))`` for ``options`` (cached: one compile per options and batch shape)."""
    return jax.jit(jax.vmap(functools.partial(solve, options=options)))


def batch_solver_warm(
    options: SolverOptions,
) -> Callable[[Problem, jax.Array, jax.Array], Solution]:
    """``jit(vmap(solve))`` with one warm start (X (N, 4), U (N, 1)) shared by the batch."""
    return jax.jit(jax.vmap(lambda p, x, u: solve(p, options, (x, u)), in_axes=(0, None, None)))


@functools.lru_cache(maxsize=16)
def batch_solver_guesses(
    options: SolverOptions,
) -> Callable[[Problem, jax.Array, jax.Array], Solution]:
    """``jit(vmap(solve))`` with one warm start per problem (X (B, N, 4), U (B, N, 1))."""
    return jax.jit(jax.vmap(lambda p, x, u: solve(p, options, (x, u))))


RETRY_STAGES = (
    "first attempt",
    "straight-line start",
    "nearest converged neighbour",
    "straight line, stiff penalty",
)
STIFF_PENALTY = 1e4  # rho_0 of the last retry stage [-]


def _bucket(n: int) -> int:
    """Padded batch size for a retry of ``n`` problems (few distinct shapes, few compiles)."""
    return max(8, 1 << (n - 1).bit_length())


def _take_padded(tree, idx: np.ndarray, size: int):
    pad = np.concatenate([idx, np.full(size - idx.size, idx[0])])
    return jax.tree.map(lambda a: a[pad], tree)


def _problem_features(problems: Problem) -> np.ndarray:
    """(B, F) standardised features (boundary states and robot parameters) of a batch."""
    leaves = [problems.x0, problems.xf, *jax.tree.leaves(problems.params)]
    b = problems.x0.shape[0]
    f = np.concatenate([np.asarray(a, np.float64).reshape(b, -1) for a in leaves], axis=1)
    scale = f.std(axis=0)
    return (f - f.mean(axis=0)) / np.where(scale > 0, scale, 1.0)


def solve_batch_with_retries(
    problems: Problem,
    options: SolverOptions,
    warm: tuple[jax.Array, jax.Array] | None = None,
    retry_iterations: int = 1000,
) -> tuple[Solution, np.ndarray]:
    """Solve a batch (leading axis B); retry the problems that did not converge.

    1. every problem from ``warm`` (X (N, 4), U (N, 1), shared), or from the straight line;
    2. the failures again from the straight line, with ``retry_iterations``;
    3. the remaining failures from the solution of the nearest converged problem
       (standardised distance over boundary states and robot parameters);
    4. the rest from the straight line with a stiff first penalty (``STIFF_PENALTY``).
       With the approach wedge, the failures of stages 1-3 are slow multiplier updates
       at rho_0 = 1000: all 22 of a 256-episode PD batch converged at rho_0 = 1e4 in
       31-321 iterations, while 3000 iterations at 1000 solved 3.

    Retries run only the few failures, so they get a larger iteration budget: the
    problems that fail are mostly slow, not impossible (of the K = 70 experts, two
    robots with both links 2-3 cm short converge from the line in 400-1000 iterations).

    A retry replaces a result only where it converged, so a problem that never converges
    keeps the report (violation, iterations) of its first attempt.  Returns the merged
    solution and ``stage`` (B,): the index in :data:`RETRY_STAGES` of the attempt that
    converged, -1 for problems that did not converge at all.
    """
    if warm is None:
        sol = batch_solver(options)(problems)
    else:
        sol = batch_solver_warm(options)(problems, *warm)
    return retry_failures(
        problems, sol, options, retry_line=warm is not None, retry_iterations=retry_iterations
    )


def retry_failures(
    problems: Problem,
    sol: Solution,
    options: SolverOptions,
    retry_line: bool = True,
    retry_iterations: int = 1000,
) -> tuple[Solution, np.ndarray]:
    """Stages 2-4 of :func:`solve_batch_with_retries` for an already solved batch."""
    conv = np.asarray(sol.converged)
    stage = np.where(conv, 0, -1)
    retry = dataclasses.replace(
        options, max_iterations=max(retry_iterations, options.max_iterations)
    )

    def merge(sol, retry, idx, stage, which):
        ok = np.asarray(retry.converged)[: idx.size]
        if not ok.any():
            return sol, stage
        good = idx[ok]
        sol = jax.tree.map(lambda a, r: a.at[good].set(r[: idx.size][ok]), sol, retry)
        stage = stage.copy()
        stage[good] = which
        return sol, stage

    failed = np.flatnonzero(stage < 0)
    if failed.size and (retry_line or retry != options):
        sub = _take_padded(problems, failed, _bucket(failed.size))
        sol, stage = merge(sol, batch_solver(retry)(sub), failed, stage, 1)
    failed = np.flatnonzero(stage < 0)
    solved = np.flatnonzero(stage >= 0)
    if failed.size and solved.size:
        feats = _problem_features(problems)
        dist = np.linalg.norm(feats[failed, None, :] - feats[None, solved, :], axis=-1)
        donor = solved[np.argmin(dist, axis=1)]
        size = _bucket(failed.size)
        sub = _take_padded(problems, failed, size)
        donor = np.concatenate([donor, np.full(size - donor.size, donor[0])])
        again = batch_solver_guesses(retry)(sub, sol.x[donor], sol.u[donor])
        sol, stage = merge(sol, again, failed, stage, 2)
    failed = np.flatnonzero(stage < 0)
    if failed.size:
        stiff = dataclasses.replace(retry, penalty_init=max(STIFF_PENALTY, options.penalty_init))
        sub = _take_padded(problems, failed, _bucket(failed.size))
        sol, stage = merge(sol, batch_solver(stiff)(sub), failed, stage, 3)
    return sol, stage


@functools.lru_cache(maxsize=16)
def single_solver(options: SolverOptions) -> Callable[[Problem], Solution]:
    """``jit(solve)`` for ``options`` (cached)."""
    return jax.jit(functools.partial(solve, options=options))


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
        f" approach violation = {float(sol.max_path_violation):.2e} m,"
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
    return jax.vmap(_node_dynamics(problem))(jnp.concatenate([sol.x, sol.u], axis=1))


# ---------------------------------------------------------------------------
# Reference solver (scipy, dense) on the identical NLP.
# ---------------------------------------------------------------------------


def solve_reference(
    problem: Problem,
    num_nodes: int,
    method: str = "SLSQP",
    init: tuple[np.ndarray, np.ndarray] | None = None,
    maxiter: int = 500,
) -> dict:
    """Solve Eq. (6) with scipy.optimize.minimize (SLSQP or trust-constr), float64.

    Objective, constraints and their derivatives are the same JAX functions
    (:func:`objective`, :func:`equality_constraints`); the bounds on U are
    scipy bounds.  Returns a dict with x (N, 4), u (N, 1), objective,
    max_defect, max_boundary, success, message, iterations, seconds.
    """
    import scipy.optimize  # noqa: PLC0415

    n = num_nodes
    pr = jax.tree.map(lambda v: jnp.asarray(v, jnp.float64), problem)

    def split(z):
        w = z.reshape(n, NODE_DIM)
        return w[:, :STATE_DIM], w[:, STATE_DIM:]

    obj = jax.jit(lambda z: objective(*split(z), pr))
    grad = jax.jit(jax.grad(lambda z: objective(*split(z), pr)))
    con = jax.jit(lambda z: equality_constraints(*split(z), pr))
    jac = jax.jit(jax.jacfwd(lambda z: equality_constraints(*split(z), pr)))
    x_init, u_init = initial_guess(pr, n) if init is None else init
    z0 = np.asarray(np.concatenate([np.asarray(x_init), np.asarray(u_init)], 1).ravel())
    lo, hi = np.asarray(lower_bounds(pr, n)), float(pr.u_max)
    bounds = [b for k in range(n) for b in [(None, None)] * STATE_DIM + [(float(lo[k]), hi)]]
    for f in (obj, grad, con, jac):  # compile outside the timed region
        jax.block_until_ready(f(z0))
    eq = {"type": "eq", "fun": lambda z: np.asarray(con(z)), "jac": lambda z: np.asarray(jac(z))}
    window = np.asarray(approach_window(pr, n))
    app = jax.jit(lambda z: -approach_constraints(split(z)[0], pr)[window])  # scipy: >= 0
    app_jac = jax.jit(jax.jacfwd(lambda z: -approach_constraints(split(z)[0], pr)[window]))
    ineq = {"type": "ineq", "fun": lambda z: np.asarray(app(z))}
    ineq["jac"] = lambda z: np.asarray(app_jac(z))
    extra = [ineq] if window.any() else []
    t0 = time.perf_counter()
    if method == "SLSQP":
        res = scipy.optimize.minimize(
            lambda z: float(obj(z)),
            z0,
            jac=lambda z: np.asarray(grad(z)),
            constraints=[eq, *extra],
            bounds=bounds,
            method="SLSQP",
            options={"maxiter": maxiter, "ftol": 1e-12},
        )
    else:
        nlc = [
            scipy.optimize.NonlinearConstraint(
                lambda z: np.asarray(con(z)), 0.0, 0.0, jac=lambda z: np.asarray(jac(z))
            )
        ]
        if window.any():
            nlc.append(
                scipy.optimize.NonlinearConstraint(
                    lambda z: np.asarray(app(z)), 0.0, np.inf, jac=lambda z: np.asarray(app_jac(z))
                )
            )
        res = scipy.optimize.minimize(
            lambda z: float(obj(z)),
            z0,
            jac=lambda z: np.asarray(grad(z)),
            constraints=[nlc],
            bounds=scipy.optimize.Bounds(
                [-np.inf if b[0] is None else b[0] for b in bounds],
                [np.inf if b[1] is None else b[1] for b in bounds],
            ),
            method="trust-constr",
            options={"maxiter": maxiter, "gtol": 1e-10, "xtol": 1e-12},
        )
    seconds = time.perf_counter() - t0
    x, u = (np.asarray(a) for a in split(jnp.asarray(res.x)))
    c = np.asarray(con(res.x))
    return {
        "x": x,
        "u": u,
        "objective": float(obj(res.x)),
        "max_defect": float(np.abs(c[: 4 * (n - 1)]).max()),
        "max_boundary": float(np.abs(c[4 * (n - 1) :]).max()),
        "max_path_violation": float(max(0.0, -np.asarray(app(res.x)).min(initial=0.0))),
        "success": bool(res.success),
        "message": str(res.message),
        "iterations": int(getattr(res, "nit", -1)),
        "seconds": seconds,
    }


# ---------------------------------------------------------------------------
# Files.
# ---------------------------------------------------------------------------


def save_solution(path: str | Path, problem: Problem, sol: Solution) -> Path:
    """Write one solution as .npz (schema in docs/trajopt.md).

    Keys: t (N,) [s]; x (N, 4) [rad, rad/s]; u (N, 1) [N m]; x0, xF (4,);
    T [s]; N; u_min, u_max [N m]; release_torque [N m], release_time [s];
    approach_time [s], approach_margin [m], approach_slope [-];
    objective [N^2 m^2 s]; max_defect; max_boundary; max_bound_violation [N m];
    converged; iterations;
    param_<name> for every AcrobotParams field and param_names / param_units
    (SI units, see :data:`PARAM_UNITS`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    params = {f"param_{k}": np.asarray(v) for k, v in problem.params._asdict().items()}
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:  # written whole, then renamed: never a half-written file
        _savez(fh, problem, sol, params)
    os.replace(tmp, path)
    return path


def _savez(fh, problem: Problem, sol: Solution, params: dict) -> None:
    np.savez(
        fh,
        t=np.asarray(sol.t),
        x=np.asarray(sol.x),
        u=np.asarray(sol.u),
        x0=np.asarray(problem.x0),
        xF=np.asarray(problem.xf),
        T=np.asarray(problem.horizon),
        N=np.asarray(sol.t.shape[0]),
        u_min=np.asarray(problem.u_min),
        u_max=np.asarray(problem.u_max),
        release_torque=np.asarray(problem.release_torque),
        release_time=np.asarray(problem.release_time),
        approach_time=np.asarray(problem.approach_time),
        approach_margin=np.asarray(problem.approach_margin),
        approach_slope=np.asarray(problem.approach_slope),
        objective=np.asarray(sol.objective),
        max_defect=np.asarray(sol.max_defect),
        max_boundary=np.asarray(sol.max_boundary),
        max_bound_violation=np.asarray(sol.max_bound_violation),
        max_path_violation=np.asarray(sol.max_path_violation),
        converged=np.asarray(sol.converged),
        iterations=np.asarray(sol.iterations),
        param_names=np.asarray(list(PARAM_UNITS)),
        param_units=np.asarray([PARAM_UNITS[k] for k in PARAM_UNITS]),
        **params,
    )


def load_solution(path: str | Path) -> tuple[Problem, dict]:
    """Read a :func:`save_solution` file: (Problem, dict of the arrays)."""
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    params = AcrobotParams(
        **{k: jnp.asarray(data.get(f"param_{k}", _PARAM_DEFAULTS.get(k))) for k in PARAM_UNITS}
    )
    problem = Problem(
        params=params,
        x0=jnp.asarray(data["x0"]),
        xf=jnp.asarray(data["xF"]),
        u_min=jnp.asarray(data["u_min"]),
        u_max=jnp.asarray(data["u_max"]),
        horizon=jnp.asarray(data["T"]),
        # files written before the release floor existed had none
        release_torque=jnp.asarray(data.get("release_torque", np.zeros_like(data["u_max"]))),
        release_time=jnp.asarray(data.get("release_time", np.zeros_like(data["T"]))),
        approach_time=jnp.asarray(data.get("approach_time", np.zeros_like(data["T"]))),
        approach_margin=jnp.asarray(data.get("approach_margin", np.zeros_like(data["T"]))),
        approach_slope=jnp.asarray(data.get("approach_slope", np.zeros_like(data["T"]))),
    )
    return problem, data


# ---------------------------------------------------------------------------
# Command line: python -m brachx.trajopt [--N 41] [--T 0.8] [--u_max 12] [--hand_b M]
#               [--release_torque U --release_time T] [--out F]
# ---------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Solve the nominal problem (or a variant), print the report, write the npz."""
    from brachx import swing_model  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="python -m brachx.trajopt", description=main.__doc__)
    ap.add_argument("--N", type=int, default=DEFAULT_NUM_NODES, help="collocation nodes")
    ap.add_argument("--T", type=float, default=DEFAULT_HORIZON, help="horizon [s]")
    ap.add_argument("--u_max", type=float, default=None, help="torque bound [N m]")
    ap.add_argument("--target_deg", type=float, nargs=2, default=None, help="(q1, q2) [deg]")
    ap.add_argument("--out", type=str, default="", help="write the solution here (.npz)")
    ap.add_argument("--float32", action="store_true", help="solve in float32")
    ap.add_argument(
        "--max_iterations", type=int, default=400, help="solver iterations (servo: ~180 needed)"
    )
    ap.add_argument(
        "--hand_b",
        choices=swing_model.HAND_B_MODES,
        default="rigid",
        help="swing model of the swinging hand (servo: as the full model moves it)",
    )
    ap.add_argument("--release_torque", type=float, default=None, help="release floor u_r [N m]")
    ap.add_argument(
        "--release_time",
        type=float,
        default=None,
        help="release floor t_r [s]; both default to swing_model.release_floor(hand_b)",
    )
    ap.add_argument("--approach_time", type=float, default=None, help="approach window t_a [s]")
    ap.add_argument(
        "--approach_margin",
        type=float,
        default=None,
        help="approach overshoot m_a [m]",
    )
    ap.add_argument(
        "--approach_slope",
        type=float,
        default=None,
        help="approach wedge s_a [-]; the three default to swing_model.approach_side(hand_b)",
    )
    args = ap.parse_args(argv)
    if not args.float32:
        enable_float64()
    from brachx.config import default_robot  # noqa: PLC0415

    cfg = default_robot()
    try:
        check_request(args.N, args.T, -(args.u_max or 1.0), args.u_max or 1.0)

        def given_or(defaults: tuple[float, ...], *flags: float | None) -> tuple[float, ...]:
            return tuple(d if v is None else v for d, v in zip(defaults, flags, strict=True))

        release = given_or(
            swing_model.release_floor(args.hand_b), args.release_torque, args.release_time
        )
        approach = given_or(
            swing_model.approach_side(args.hand_b),
            args.approach_time,
            args.approach_margin,
            args.approach_slope,
        )
        problem = default_problem(
            cfg,
            horizon=args.T,
            u_max=args.u_max,
            hand_b=args.hand_b,
            release=release,
            approach=approach,
        )
        if args.target_deg is not None:
            problem = problem._replace(
                xf=jnp.asarray(rest_state(np.radians(args.target_deg)), problem.xf.dtype)
            )
        sol = solve_checked(
            problem, SolverOptions(num_nodes=args.N, max_iterations=args.max_iterations)
        )
    except (TrajoptInputError, ValueError) as err:
        print(f"trajopt: {err}", file=sys.stderr)
        return 1
    print(f"trajopt: N = {args.N}, T = {args.T} s: {report(sol)}")
    if args.out and bool(sol.converged):
        print(f"trajopt: wrote {save_solution(args.out, problem, sol)}")
    elif args.out:
        print("trajopt: nothing written (did not converge)", file=sys.stderr)
    return 0 if bool(sol.converged) else 1


if __name__ == "__main__":
    sys.exit(main())
