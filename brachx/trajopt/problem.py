"""The swing NLP (paper Eq. 3-6): trapezoidal direct collocation of the simplified acrobot.

The nonlinear program, exactly as Eq. (6) of the paper::

    min_{X, U}  J = sum_k w_k u_k^2 dt               w_1 = w_N = 1/2, else 1
    s.t.        x_{k+1} - x_k - dt/2 (f_k + f_{k+1}) = 0      k = 1 .. N-1
                x_1 = x0,  x_N = xF
                u_min <= u_k <= u_max                           k = 1 .. N
                u_k >= u_r                            t_k <= t_r  (release, below)
                dx_h(q_k) <= m_a + s_a dz_h(q_k)      t_k >= T - t_a  (approach, below)
                ex_h(q_k) <= m_d - s_d ez_h(q_k)      t_k <= t_d      (departure, below)

with ``t_k = (k - 1) T / (N - 1)``, ``dt = T / (N - 1)`` and ``f`` the simplified
acrobot model :func:`brachx.robot.acrobot.forward_dynamics`.

Shapes (one problem; a batch adds a leading axis to every leaf)::

    X  (N, 4)   states [q1, q2, dq1, dq2] at the nodes [rad, rad/s]
    U  (N, 1)   elbow torque at the nodes [N m]
    t  (N,)     node times [s]
    c  (4 N + 4,)  equality constraints: defects (N-1, 4) raveled, then x_1 - x0, x_N - xF
    g  (3 N,)   inequality constraints g <= 0: U - u_max, then lo - U, then the path
                constraints (the departure wedge at the first nodes, the approach wedge at
                the last ones, -1 at the nodes between)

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

Departure side (beyond the paper): over the first ``t_d = Problem.departure_time``
seconds the released hand leaves its old bar downwards before it moves ahead: with
``ex_h, ez_h`` the grasp point's offsets from where it starts (the old bar),
``ex_h <= m_d - s_d ez_h`` (``departure_margin``, ``departure_slope``; ``ez_h < 0`` as
the hand drops, so it may move ahead by ``s_d`` per metre of drop).  The released
fingers are still wrapped round the bar for the first tenths of a second; a plan that
sweeps the hand ahead at the bar's height (a swing that starts wide, after a long gap, to
end folded before a short one) hooks them on it and the robot hangs there (docs/courses.md).
Both wedges are the same function of the node, so they share the path constraint's row of
each node: the windows may not overlap (``t_d + t_a < T``).

As in trajax, the optimal-control problem is two pure functions,
:func:`dynamics` ``(x, u, t, params)`` and :func:`cost` ``(x, u, t, params)``;
everything else (defects, gradients, Hessians) is built from them with
``jax.jacfwd``/``jax.grad``/``jax.vmap``.


Float64: call :func:`enable_float64` (or set ``jax_enable_x64``) before building
problems; :func:`make_problem` casts to the requested dtype.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from brachx.robot import acrobot
from brachx.robot.acrobot import AcrobotParams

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
    departure_time: jax.Array  # () t_d: departure-side window after 0; 0 = none [s]
    departure_margin: jax.Array  # () m_d: allowed travel ahead at the old bar's height [m]
    departure_slope: jax.Array  # () s_d: travel ahead allowed per metre of drop [-]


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


def departure_window(problem: Problem, num_nodes: int) -> jax.Array:
    """(N,) bool: the nodes ``0 < t_k <= t_d`` of the departure-side constraint."""
    t = node_times(problem.horizon, num_nodes)
    slack = 1e-6 * problem.horizon
    return (problem.departure_time > 0) & (t > slack) & (t <= problem.departure_time + slack)


def path_window(problem: Problem, num_nodes: int) -> jax.Array:
    """(N,) bool: the nodes with a path constraint (either wedge's window)."""
    return approach_window(problem, num_nodes) | departure_window(problem, num_nodes)


def _wedges(problem: Problem, num_nodes: int):
    """Per node (N,): the wedge's anchor state (N, 4), margin and slope k of the path
    constraint ``dx - m - k dz <= 0`` (offsets from the anchor's hand position), and
    whether the node has one.  Approach: anchor xF, (m_a, s_a); departure: anchor x0,
    (m_d, -s_d)."""
    app = approach_window(problem, num_nodes)
    dep = departure_window(problem, num_nodes)
    anchor = jnp.where(dep[:, None], problem.x0[None], problem.xf[None])
    margin = jnp.where(dep, problem.departure_margin, problem.approach_margin)
    slope = jnp.where(dep, -problem.departure_slope, problem.approach_slope)
    return anchor, margin, slope, app | dep


def path_constraints(x: jax.Array, problem: Problem) -> jax.Array:
    """(N,) <= 0 the path constraints [m]: ``dx_h - m_a - s_a dz_h`` in the approach window,
    ``ex_h - m_d + s_d ez_h`` in the departure window, -1 (inactive) elsewhere."""
    anchor, margin, slope, on = _wedges(problem, x.shape[0])
    d = hand_xz(x[:, :2], problem.params) - hand_xz(anchor[:, :2], problem.params)
    value = d[:, 0] - margin - slope * d[:, 1]
    return jnp.where(on, value, -1.0)


def path_derivatives(w: jax.Array, problem: Problem) -> tuple[jax.Array, jax.Array]:
    """Gradient (N, 5) and Hessian (N, 5, 5) of the path constraints in w (closed form)."""
    n = w.shape[0]
    p = problem.params
    q1, q12 = w[:, 0], w[:, 0] + w[:, 1]
    c1, c12 = p.length1 * jnp.cos(q1), p.length2 * jnp.cos(q12)
    s1, s12 = p.length1 * jnp.sin(q1), p.length2 * jnp.sin(q12)
    _, _, k, on = _wedges(problem, n)
    on = on.astype(w.dtype)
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
    return jnp.concatenate([bound_constraints(u, problem), path_constraints(x, problem)])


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
    departure: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Problem:
    """One :class:`Problem` from concrete values (checked; ``u_min`` defaults to -u_max).

    ``release = (u_r [N m], t_r [s])``: the release floor ``u_k >= u_r`` for
    ``t_k <= t_r``; ``approach = (t_a [s], m_a [m], s_a [-])``: the approach wedge over
    the last t_a; ``departure = (t_d [s], m_d [m], s_d [-])``: the departure wedge over the
    first t_d (module docstring); a zero time turns any of them off.  See
    :func:`brachx.trajopt.swing.release_floor`, :func:`brachx.trajopt.swing.approach_side`
    and :func:`brachx.trajopt.swing.departure_side` for the ones the full model needs.
    """
    u_min = -u_max if u_min is None else u_min
    check_request(3, float(horizon), float(u_min), float(u_max))
    check_release(release, float(horizon), float(u_min), float(u_max))
    check_approach(approach, float(horizon))
    check_departure(departure, approach, float(horizon))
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
        departure_time=cast(departure[0]),
        departure_margin=cast(departure[1]),
        departure_slope=cast(departure[2]),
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


def _check_wedge(
    name: str, sub: str, wedge: tuple[float, float, float], end: float, end_text: str
) -> None:
    """Raise :class:`TrajoptInputError` for a wedge ``name`` (symbols with subscript ``sub``)
    that is not three finite numbers, with its time in [0, ``end``) (``end_text`` names that
    end) and its margin and slope >= 0."""
    if len(wedge) != 3:
        raise TrajoptInputError(
            f"did not converge: {name} {wedge!r} must be (t_{sub}, m_{sub}, s_{sub})"
        )
    t, m, k = (float(v) for v in wedge)
    if not (math.isfinite(t) and math.isfinite(m) and math.isfinite(k)):
        raise TrajoptInputError(f"did not converge: {name} {wedge!r} must be finite")
    if not 0.0 <= t < end:
        raise TrajoptInputError(
            f"did not converge: {name} time t_{sub} = {t} s must be in [0, {end_text})"
        )
    if m < 0:
        raise TrajoptInputError(f"did not converge: {name} margin m_{sub} = {m} m must be >= 0")
    if k < 0:
        raise TrajoptInputError(f"did not converge: {name} slope s_{sub} = {k} must be >= 0")


def check_approach(approach: tuple[float, float, float], horizon: float) -> None:
    """Raise :class:`TrajoptInputError` for an approach wedge outside the swing."""
    _check_wedge("approach", "a", approach, horizon, f"T = {horizon} s")


def check_departure(
    departure: tuple[float, float, float], approach: tuple[float, float, float], horizon: float
) -> None:
    """Raise :class:`TrajoptInputError` for a departure wedge outside the swing or over the
    approach wedge's window (the two share each node's path constraint)."""
    end = horizon - float(approach[0])
    text = f"T - t_a = {end} s) (its window may not meet the approach window"
    _check_wedge("departure", "d", departure, end, text)


def rest_state(q: tuple[float, float]) -> np.ndarray:
    """State (4,) at rest at joint angles q = (q1, q2) [rad]."""
    return np.array([q[0], q[1], 0.0, 0.0])
