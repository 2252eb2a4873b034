"""Multi-phase collocation NLPs on a chain of nodes, and their augmented-Lagrangian solver.

Owns :class:`Phase`, :class:`Chain` and :func:`solve_chain`.  A chain NLP has N nodes
w_k (b,), in phases of trapezoidal collocation, and every constraint couples at most two
neighbouring nodes::

    min  sum_k phi_p(k, w_k)
    s.t. x_{k+1} - x_k - T_k / (2 (n_p - 1)) (f_p(w_k) + f_p(w_{k+1})) = 0,
         T_{k+1} - T_k = 0                         links inside phase p
         j_p(w_last of p, w_first of p+1) = 0      joints between phases
         g_p(k, w_k) <= 0                          node inequalities (bounds)
         e_0(w_0) = 0, e_N(w_{N-1}) = 0

A free phase duration T is carried by every node of its phase with the links
``T_{k+1} = T_k``, which keeps the Newton system block tridiagonal instead of bordering it
with dense rows.  An inequality at an end node is posed as an equality of ``e_N`` with a
slack of that node bounded by its ``g`` (what :mod:`brachx.trajopt.ricochet` does at the
catch).

The method is :func:`brachx.trajopt.solver.solve`'s (primal-dual augmented Lagrangian, the
bounds in the PHR term, Levenberg-Marquardt-damped Newton steps on the merit
``M(w, y) = L_A(w) + rho/2 |c + (lam - y)/rho|^2`` with a backtracking line search, the
multipliers updated when the inner problem is solved), with the same options, the same
damping rule and the same convergence test (``max|c|``, the largest bound violation
``<= tol_constraint`` and the Lagrangian's gradient ``<= tol_stationarity``).  Only the
derivatives differ: the swing solver has the swing NLP's Jacobians and Hessian blocks
written out; here each phase's dynamics are differentiated once per node
(``jax.jacfwd``, and ``jax.hessian`` of ``v_k . f`` with the two defects' multipliers
combined in v_k), the objective, bounds and joints by ``jax.hessian`` of their scalar
terms, so that a new phase or constraint needs only its function.  The Hessian blocks
are ``rho J^T J`` plus the constraint curvature weighted by the dual variable y, plus the
objective's and the active bounds' generalised Hessian; the block-tridiagonal system is
solved by :func:`brachx.trajopt.newton.damped_newton_step`.

Rows are padded: every link to the most rows of any link, every node to the most
inequalities of any node.  A padded row is identically zero and never moves a multiplier.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from brachx.trajopt.newton import damped_newton_step
from brachx.trajopt.solver import (
    DEFAULT_OPTIONS,
    SolverOptions,
    armijo_pick,
    carried,
    next_damping,
    outer_update,
    print_iteration,
)

Array = jax.Array


@dataclasses.dataclass(frozen=True, eq=False)
class Phase:
    """``nodes`` nodes of one phase of trapezoidal collocation with a free duration.

    A node's state is ``w[:state_dim]`` and its copy of the phase's duration T [s]
    ``w[duration]``; the chain links consecutive nodes by the
    trapezoid defects ``x_{k+1} - x_k - T_k / (2 (n - 1)) (f_k + f_{k+1})`` and
    ``T_{k+1} - T_k``.  ``dynamics(data, w) -> (state_dim,)`` must not read the duration;
    ``objective(data, k, w) -> ()`` and ``inequalities(data, k, w) -> (m,)`` (``<= 0``),
    with k the node's index inside the phase and ``data`` the problem's pytree.
    """

    nodes: int
    state_dim: int
    duration: int
    dynamics: Callable[[Any, Array], Array]
    objective: Callable[[Any, Array, Array], Array]
    inequalities: Callable[[Any, Array, Array], Array]


@dataclasses.dataclass(frozen=True, eq=False)
class Chain:
    """The NLP's structure (module docstring): phases, the joints between them
    (``joint(data, w_a, w_b) -> (m,)``, one fewer than the phases; derivatives by
    autodiff) and the equalities of the first and the last node."""

    node_dim: int
    phases: tuple[Phase, ...]
    joints: tuple[Callable[[Any, Array, Array], Array], ...]
    first: Callable[[Any, Array], Array]
    last: Callable[[Any, Array], Array]


class ChainSolution(NamedTuple):
    """Result of :func:`solve_chain` (a pytree; a batch adds a leading axis)."""

    w: Array  # (N, b) nodes
    objective: Array  # () sum of the node objectives
    max_equality: Array  # () max |c| over links, joints, first and last [units of c]
    max_inequality: Array  # () max(0, g) over every inequality
    stationarity: Array  # () |grad of the Lagrangian|_inf at the last check
    iterations: Array  # () int: Newton steps
    outer_iterations: Array  # () int: multiplier updates
    converged: Array  # () bool
    lam: Array  # (L*mc + m0 + mN,) equality multipliers
    nu: Array  # (N*mg,) inequality multipliers >= 0
    penalty: Array  # () final rho


class _Eval(NamedTuple):
    """Values and first derivatives at one iterate."""

    c_link: Array  # (L, mc)
    ja: Array  # (L, mc, b) d link / d w_k
    jb: Array  # (L, mc, b) d link / d w_{k+1}
    c_first: Array  # (m0,)
    j_first: Array  # (m0, b)
    c_last: Array  # (mN,)
    j_last: Array  # (mN, b)
    g_node: Array  # (N, mg)
    jg: Array  # (N, mg, b)
    objective: Array  # ()
    grad_obj: Array  # (N, b)


def _pad(v: Array, m: int) -> Array:
    return jnp.concatenate([v, jnp.zeros((m - v.shape[0],), v.dtype)])


def _sizes(chain: Chain, data: Any, w: Array) -> tuple[int, int]:
    """(mc, mg): the most rows of any link and of any node's inequalities."""
    z = jnp.zeros((chain.node_dim,), w.dtype)
    k = jnp.zeros((), jnp.int32)
    mc = max(ph.state_dim + 1 for ph in chain.phases)
    mg = max(jax.eval_shape(ph.inequalities, data, k, z).shape[0] for ph in chain.phases)
    for j in chain.joints:
        mc = max(mc, jax.eval_shape(j, data, z, z).shape[0])
    return mc, mg


def _starts(chain: Chain) -> list[int]:
    """Index of each phase's first node."""
    out, start = [], 0
    for ph in chain.phases:
        out.append(start)
        start += ph.nodes
    return out


def _value_and_jac(fn: Callable[[Array], Array], z: Array) -> tuple[Array, Array]:
    """(fn(z), d fn / dz) in one forward-mode pass."""
    jac, val = jax.jacfwd(lambda v: (fn(v),) * 2, has_aux=True)(z)
    return val, jac


def _defects(ph: Phase, w: Array, f: Array, mc: int) -> Array:
    """(n - 1, mc) trapezoid defects and duration links of one phase's nodes w (n, b)."""
    n, sd = ph.nodes, ph.state_dim
    x, t = w[:, :sd], w[:, ph.duration]
    h = t[:-1, None] / (n - 1)
    d = x[1:] - x[:-1] - 0.5 * h * (f[1:] + f[:-1])
    rows = jnp.concatenate([d, (t[1:] - t[:-1])[:, None]], axis=1)
    return jnp.pad(rows, ((0, 0), (0, mc - sd - 1)))


def _joint_values(chain: Chain, data: Any, w: Array, mc: int) -> list[Array]:
    starts = _starts(chain)
    return [
        _pad(j(data, w[starts[i + 1] - 1], w[starts[i + 1]]), mc)[None]
        for i, j in enumerate(chain.joints)
    ]


def _nodes(chain: Chain, data: Any, w: Array, mg: int) -> tuple[Array, Array]:
    """(objective (), inequalities (N, mg)) of every node."""
    obj, gs = jnp.zeros((), w.dtype), []
    for start, ph in zip(_starts(chain), chain.phases, strict=True):
        k, ws = jnp.arange(ph.nodes), w[start : start + ph.nodes]
        obj = obj + jnp.sum(jax.vmap(lambda kk, ww, ph=ph: ph.objective(data, kk, ww))(k, ws))
        gs.append(jax.vmap(lambda kk, ww, ph=ph: _pad(ph.inequalities(data, kk, ww), mg))(k, ws))
    return obj, jnp.concatenate(gs)


def _links(chain: Chain, data: Any, w: Array, fs: list[Array], mc: int) -> Array:
    """(L, mc) every link in chain order: each phase's defects, then its joint."""
    joints = _joint_values(chain, data, w, mc)
    out = []
    for i, (start, ph) in enumerate(zip(_starts(chain), chain.phases, strict=True)):
        out.append(_defects(ph, w[start : start + ph.nodes], fs[i], mc))
        if i < len(joints):
            out.append(joints[i])
    return jnp.concatenate(out)


def _values(chain: Chain, data: Any, w: Array, mc: int, mg: int) -> tuple[Array, Array, Array]:
    """(c (L*mc + m0 + mN,), g (N*mg,), objective ()) at w (N, b) (no derivatives)."""
    fs = [
        jax.vmap(lambda ww, ph=ph: ph.dynamics(data, ww))(w[start : start + ph.nodes])
        for start, ph in zip(_starts(chain), chain.phases, strict=True)
    ]
    obj, gn = _nodes(chain, data, w, mg)
    c = jnp.concatenate(
        [_links(chain, data, w, fs, mc).ravel(), chain.first(data, w[0]), chain.last(data, w[-1])]
    )
    return c, gn.ravel(), obj


class _Phase(NamedTuple):
    """One phase's dynamics at its nodes."""

    f: Array  # (n, sd)
    jac: Array  # (n, sd, b) df/dw


def _evaluate(chain: Chain, data: Any, w: Array, mc: int, mg: int) -> tuple[_Eval, list[_Phase]]:
    b = chain.node_dim
    starts = _starts(chain)
    phases = []
    for start, ph in zip(starts, chain.phases, strict=True):
        ws = w[start : start + ph.nodes]
        f, jac = jax.vmap(lambda ww, ph=ph: _value_and_jac(lambda q: ph.dynamics(data, q), ww))(ws)
        phases.append(_Phase(f, jac))
    c_link = _links(chain, data, w, [p.f for p in phases], mc)
    ja, jb = [], []
    for i, (start, ph) in enumerate(zip(starts, chain.phases, strict=True)):
        n, sd, ti = ph.nodes, ph.state_dim, ph.duration
        ws, f, jac = w[start : start + n], phases[i].f, phases[i].jac
        sel = jnp.eye(sd, b, dtype=w.dtype)
        e_t = jnp.zeros((b,), w.dtype).at[ti].set(1.0)
        h = ws[:-1, ti, None, None] / (n - 1)
        dfa = -sel - 0.5 * h * jac[:-1]
        dfa = dfa - (0.5 / (n - 1)) * jnp.einsum("ki,j->kij", f[1:] + f[:-1], e_t)
        dfb = sel - 0.5 * h * jac[1:]
        t_row = jnp.broadcast_to(e_t, (n - 1, 1, b))
        pad = jnp.zeros((n - 1, mc - sd - 1, b), w.dtype)
        ja.append(jnp.concatenate([dfa, -t_row, pad], axis=1))
        jb.append(jnp.concatenate([dfb, t_row, pad], axis=1))
        if i < len(chain.joints):
            z = jnp.concatenate([w[start + n - 1], w[start + n]])
            fn = chain.joints[i]
            _, jj = _value_and_jac(lambda q, fn=fn: _pad(fn(data, q[:b], q[b:]), mc), z)
            ja.append(jj[None, :, :b])
            jb.append(jj[None, :, b:])
    gn, jg, obj, go = [], [], jnp.zeros((), w.dtype), []
    for start, ph in zip(starts, chain.phases, strict=True):
        k, ws = jnp.arange(ph.nodes), w[start : start + ph.nodes]

        def fg(kk, q, ph=ph):
            return _pad(ph.inequalities(data, kk, q), mg)

        v, j = jax.vmap(lambda kk, ww, fg=fg: _value_and_jac(lambda q: fg(kk, q), ww))(k, ws)
        gn.append(v)
        jg.append(j)
        o, grad = jax.vmap(jax.value_and_grad(lambda kk, q, ph=ph: ph.objective(data, kk, q), 1))(
            k, ws
        )
        obj = obj + jnp.sum(o)
        go.append(grad)
    c0, j0 = _value_and_jac(lambda q: chain.first(data, q), w[0])
    cn, jn = _value_and_jac(lambda q: chain.last(data, q), w[-1])
    cat = jnp.concatenate
    e = _Eval(c_link, cat(ja), cat(jb), c0, j0, cn, jn, cat(gn), cat(jg), obj, cat(go))
    return e, phases


def _flat(e: _Eval) -> tuple[Array, Array]:
    """(c, g) flat from an evaluation, in :func:`_values`' order."""
    c = jnp.concatenate([e.c_link.ravel(), e.c_first, e.c_last])
    return c, e.g_node.ravel()


def _split_eq(v: Array, e: _Eval) -> tuple[Array, Array, Array]:
    n_link = e.c_link.size
    m0 = e.c_first.shape[0]
    return (
        v[:n_link].reshape(e.c_link.shape),
        v[n_link : n_link + m0],
        v[n_link + m0 :],
    )


def _gradient(e: _Eval, lam_t: Array, nu_t: Array) -> Array:
    """grad_w (N, b) of objective + lam_t . c + nu_t . g."""
    ll, l0, ln = _split_eq(lam_t, e)
    grad = e.grad_obj + jnp.einsum("kij,ki->kj", e.jg, nu_t.reshape(e.g_node.shape))
    grad = grad.at[:-1].add(jnp.einsum("kij,ki->kj", e.ja, ll))
    grad = grad.at[1:].add(jnp.einsum("kij,ki->kj", e.jb, ll))
    grad = grad.at[0].add(e.j_first.T @ l0)
    return grad.at[-1].add(e.j_last.T @ ln)


def _jvp(e: _Eval, dw: Array) -> Array:
    """J_c dw, flat like c."""
    dl = jnp.einsum("kij,kj->ki", e.ja, dw[:-1]) + jnp.einsum("kij,kj->ki", e.jb, dw[1:])
    return jnp.concatenate([dl.ravel(), e.j_first @ dw[0], e.j_last @ dw[-1]])


def _hessian(
    chain: Chain,
    data: Any,
    w: Array,
    e: _Eval,
    phases: list[_Phase],
    y: Array,
    nu_t: Array,
    active: Array,
    rho: Array,
    mc: int,
    mg: int,
) -> tuple[Array, Array]:
    """Block-tridiagonal generalised Hessian (diag (N, b, b), upper (N-1, b, b)):
    rho J^T J of the equalities, their curvature weighted by y, the objective's and the
    inequalities' (weighted by nu_t) curvature and rho grad g grad g^T of the active ones.

    A phase's dynamics enter its defects k-1 and k, so each node needs one Hessian,
    Hess (v_k . f)(w_k) with v_k = -(T_{k-1} mu_{k-1} + T_k mu_k) / (2 (n - 1)); the
    duration's products with f add -(grad(mu_k . f) e_T^T + e_T grad^T) / (2 (n - 1)) to
    node k's block and -e_T grad(mu_k . f_{k+1})^T / (2 (n - 1)) to the link's.
    """
    b = chain.node_dim
    yl, y0, yn = _split_eq(y, e)
    nn, an = nu_t.reshape(e.g_node.shape), active.reshape(e.g_node.shape)
    diag = jnp.zeros((w.shape[0], b, b), w.dtype)
    upper = jnp.zeros((w.shape[0] - 1, b, b), w.dtype)
    for i, (start, ph) in enumerate(zip(_starts(chain), chain.phases, strict=True)):
        n, sd, ti = ph.nodes, ph.state_dim, ph.duration
        ws, jac = w[start : start + n], phases[i].jac
        mu = yl[start : start + n - 1, :sd]  # the phase's defect multipliers (n-1, sd)
        zero = jnp.zeros((1, sd), w.dtype)
        tm = ws[:-1, ti, None] * mu
        v = -(jnp.concatenate([zero, tm]) + jnp.concatenate([tm, zero])) / (2 * (n - 1))

        def node_hess(kk, ww, vv, mm, ph=ph):
            def scalar(q):
                g = _pad(ph.inequalities(data, kk, q), mg)
                return ph.objective(data, kk, q) + vv @ ph.dynamics(data, q) + mm @ g

            return jax.hessian(scalar)(ww)

        hd = jax.vmap(node_hess)(jnp.arange(n), ws, v, nn[start : start + n])
        e_t = jnp.zeros((b,), w.dtype).at[ti].set(1.0)
        ga = jnp.einsum("kij,ki->kj", jac[:-1], mu)  # grad (mu_k . f)(w_k)
        gb = jnp.einsum("kij,ki->kj", jac[1:], mu)  # grad (mu_k . f)(w_{k+1})
        cross = jnp.einsum("ki,j->kij", ga, e_t) + jnp.einsum("i,kj->kij", e_t, ga)
        hd = hd.at[:-1].add(-cross / (2 * (n - 1)))
        diag = diag.at[start : start + n].add(hd)
        up = -jnp.einsum("i,kj->kij", e_t, gb) / (2 * (n - 1))
        upper = upper.at[start : start + n - 1].add(up)
        if i < len(chain.joints):
            fn, at = chain.joints[i], start + n - 1
            z = jnp.concatenate([w[at], w[at + 1]])
            hj = jax.hessian(lambda q, fn=fn, at=at: yl[at] @ _pad(fn(data, q[:b], q[b:]), mc))(z)
            diag = diag.at[at].add(hj[:b, :b]).at[at + 1].add(hj[b:, b:])
            upper = upper.at[at].add(hj[:b, b:])
    diag = diag + rho * jnp.einsum("ki,kij,kil->kjl", an, e.jg, e.jg)
    diag = diag.at[:-1].add(rho * jnp.einsum("kij,kil->kjl", e.ja, e.ja))
    diag = diag.at[1:].add(rho * jnp.einsum("kij,kil->kjl", e.jb, e.jb))
    upper = upper + rho * jnp.einsum("kij,kil->kjl", e.ja, e.jb)

    def end_hess(fn, q, mu):
        return jax.hessian(lambda v: mu @ fn(data, v))(q)

    diag = diag.at[0].add(end_hess(chain.first, w[0], y0) + rho * e.j_first.T @ e.j_first)
    last = end_hess(chain.last, w[-1], yn) + rho * e.j_last.T @ e.j_last
    return diag.at[-1].add(last), upper


def _augmented(obj, c, g, lam, nu, rho):
    """L_A = J + lam.c + rho/2 |c|^2 + PHR(g)."""
    phr = jnp.sum(jnp.maximum(0.0, nu + rho * g) ** 2 - nu**2) / (2.0 * rho)
    return obj + lam @ c + 0.5 * rho * (c @ c) + phr


class _State(NamedTuple):
    w: Array
    y: Array
    lam: Array
    nu: Array
    rho: Array
    damping: Array
    inner_tol: Array
    inner_count: Array
    last_violation: Array
    kkt: Array
    iterations: Array
    outer: Array
    done: Array
    failed: Array


def solve_chain(
    chain: Chain, data: Any, w0: Array, options: SolverOptions = DEFAULT_OPTIONS
) -> ChainSolution:
    """Solve one chain NLP from the nodes ``w0`` (N, b); ``jax.vmap`` it over ``data`` and
    ``w0`` for batches.  ``options.num_nodes`` and ``velocity_guess`` are not used (the
    chain gives N).  Only a ``converged`` solution may be used."""
    dtype = w0.dtype
    eps = jnp.finfo(dtype).eps
    tol_c, tol_s = options.tolerances(dtype)
    mc, mg = _sizes(chain, data, w0)
    values = jax.vmap(lambda wt: _values(chain, data, wt, mc, mg))

    def merit(c, g, obj, y, lam, nu, rho):
        r = c + (lam - y) / rho
        return _augmented(obj, c, g, lam, nu, rho) + 0.5 * rho * (r @ r)

    def body(s: _State) -> _State:
        e, phases = _evaluate(chain, data, s.w, mc, mg)
        c, g = _flat(e)
        obj = e.objective
        nu_t = jnp.maximum(0.0, s.nu + s.rho * g)
        kkt = jnp.max(jnp.abs(_gradient(e, s.y, nu_t)))
        viol = jnp.maximum(jnp.max(jnp.abs(c)), jnp.max(jnp.maximum(0.0, g)))
        finite = jnp.all(jnp.isfinite(s.w)) & jnp.isfinite(kkt) & jnp.isfinite(viol)
        converged = (viol <= tol_c) & (kkt <= tol_s) & finite
        r_y = c + (s.lam - s.y) / s.rho
        grad_m = _gradient(e, 2 * s.lam - s.y + 2 * s.rho * c, nu_t)
        inner = jnp.maximum(jnp.max(jnp.abs(grad_m)), s.rho * jnp.max(jnp.abs(r_y)))
        update, rho, lam, y, nu, inner_tol, last_violation = outer_update(
            s, c, nu_t, viol, inner, converged, options, tol_s
        )
        nu_t = jnp.maximum(0.0, nu + rho * g)
        active = (nu + rho * g > 0).astype(dtype)
        grad_la = _gradient(e, lam + rho * c, nu_t)
        diag, upper = _hessian(chain, data, s.w, e, phases, y, nu_t, active, rho, mc, mg)
        dw, ok, damping = damped_newton_step(diag, upper, grad_la, s.damping, options)
        dy = rho * (c + _jvp(e, dw)) + lam - y
        grad_mw = _gradient(e, 2 * lam - y + 2 * rho * c, nu_t)
        slope = jnp.sum(grad_mw * dw) - jnp.sum((c + (lam - y) / rho) * dy)
        ok &= slope < 0
        alphas = 0.5 ** jnp.arange(options.line_search_steps, dtype=dtype)
        w_try = s.w[None] + alphas[:, None, None] * dw[None]
        y_try = y[None] + alphas[:, None] * dy[None]
        c_t, g_t, o_t = values(w_try)
        m0 = merit(c, g, obj, y, lam, nu, rho)
        m1 = jax.vmap(lambda ct, gt, ot, yt: merit(ct, gt, ot, yt, lam, nu, rho))(
            c_t, g_t, o_t, y_try
        )
        pick, accept = armijo_pick(m0, m1, alphas, slope, ok & ~converged, eps)
        if options.verbose:
            print_iteration(
                s.iterations,
                (update, rho, viol, kkt, inner, m0),
                (alphas, pick, accept),
                damping,
                ok,
                obj,
            )
        damping = next_damping(damping, accept, pick, options)
        keep = ~accept
        return _State(
            w=jnp.where(keep, s.w, w_try[pick]),
            y=jnp.where(keep, y, y_try[pick]),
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

    def cond(s: _State) -> Array:
        return ~s.done & ~s.failed & (s.iterations < options.max_iterations)

    c0, g0, _ = _values(chain, data, w0, mc, mg)
    state = _State(
        w=w0,
        y=jnp.zeros_like(c0),
        lam=jnp.zeros_like(c0),
        nu=jnp.zeros_like(g0),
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
    s = jax.lax.while_loop(cond, body, state)
    c, g, obj = _values(chain, data, s.w, mc, mg)
    max_eq = jnp.max(jnp.abs(c))
    max_in = jnp.max(jnp.maximum(0.0, g))
    finite = jnp.all(jnp.isfinite(s.w))
    return ChainSolution(
        w=s.w,
        objective=obj,
        max_equality=max_eq,
        max_inequality=max_in,
        stationarity=s.kkt,
        iterations=s.iterations,
        outer_iterations=s.outer,
        converged=s.done & finite & (max_eq <= tol_c) & (max_in <= tol_c),
        lam=s.y,
        nu=jnp.maximum(0.0, s.nu + s.rho * g),
        penalty=s.rho,
    )
