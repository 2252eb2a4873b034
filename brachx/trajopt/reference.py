"""A reference solver for the swing NLP: scipy's SLSQP or trust-constr on the identical problem.

Dense and slow; it exists to check the augmented-Lagrangian solver (the tests compare the
two on small problems).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from brachx.trajopt.problem import (
    NODE_DIM,
    STATE_DIM,
    Problem,
    equality_constraints,
    lower_bounds,
    objective,
    path_constraints,
    path_window,
)
from brachx.trajopt.solver import initial_guess


class _Functions(NamedTuple):
    """The NLP's objective, constraints and derivatives as jitted ``f(z, pr)``."""

    obj: Callable
    grad: Callable
    con: Callable
    jac: Callable
    app: Callable  # the path constraints of every node (scipy takes the windows')
    app_jac: Callable


@functools.cache
def _functions(n: int) -> _Functions:
    """:class:`_Functions` for ``n`` nodes, jitted once per node count (the problem is an
    argument, not a constant baked into each program, so that a comparison over many
    problems compiles them once)."""

    def split(z):
        w = z.reshape(n, NODE_DIM)
        return w[:, :STATE_DIM], w[:, STATE_DIM:]

    def obj(z, pr):
        return objective(*split(z), pr)

    def con(z, pr):
        return equality_constraints(*split(z), pr)

    def app(z, pr):
        return path_constraints(split(z)[0], pr)

    fns = (obj, jax.grad(obj), con, jax.jacfwd(con), app, jax.jacfwd(app))
    return _Functions(*map(jax.jit, fns))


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
    f = _functions(n)
    obj, grad, con, jac = (functools.partial(g, pr=pr) for g in (f.obj, f.grad, f.con, f.jac))
    x_init, u_init = initial_guess(pr, n) if init is None else init
    z0 = np.asarray(np.concatenate([np.asarray(x_init), np.asarray(u_init)], 1).ravel())
    lo, hi = np.asarray(lower_bounds(pr, n)), float(pr.u_max)
    bounds = [b for k in range(n) for b in [(None, None)] * STATE_DIM + [(float(lo[k]), hi)]]
    for g in (obj, grad, con, jac):  # compile outside the timed region
        jax.block_until_ready(g(z0))
    eq = {"type": "eq", "fun": lambda z: np.asarray(con(z)), "jac": lambda z: np.asarray(jac(z))}
    window = np.asarray(path_window(pr, n))
    # scipy wants the window's constraints only (>= 0); its rows are taken outside the jit
    app = lambda z: -np.asarray(f.app(z, pr))[window]  # noqa: E731
    ineq = {"type": "ineq", "fun": app}
    ineq["jac"] = lambda z: -np.asarray(f.app_jac(z, pr))[window]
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
            nlc.append(scipy.optimize.NonlinearConstraint(app, 0.0, np.inf, jac=ineq["jac"]))
        res = scipy.optimize.minimize(
            lambda z: float(obj(z)),
            z0,
            jac=lambda z: np.asarray(grad(z)),
            constraints=nlc,
            bounds=scipy.optimize.Bounds(
                [-np.inf if b[0] is None else b[0] for b in bounds],
                [np.inf if b[1] is None else b[1] for b in bounds],
            ),
            method="trust-constr",
            options={"maxiter": maxiter, "gtol": 1e-10, "xtol": 1e-12},
        )
    seconds = time.perf_counter() - t0
    w = np.asarray(res.x).reshape(n, NODE_DIM)
    x, u = w[:, :STATE_DIM], w[:, STATE_DIM:]
    c = np.asarray(con(res.x))
    return {
        "x": x,
        "u": u,
        "objective": float(obj(res.x)),
        "max_defect": float(np.abs(c[: 4 * (n - 1)]).max()),
        "max_boundary": float(np.abs(c[4 * (n - 1) :]).max()),
        "max_path_violation": float(max(0.0, -app(res.x).min(initial=0.0))),
        "success": bool(res.success),
        "message": str(res.message),
        "iterations": int(getattr(res, "nit", -1)),
        "seconds": seconds,
    }
