"""PD tracking of an optimised swing (paper Eq. 7) and the one interpolant of its reference.

    tau = clip(Kp (q_des - q) + Kd (dq_des - dq), -tau_max, tau_max)

Only the elbow is actuated, so the law acts on q2; the passive q1 follows through the
dynamics.  The law is :func:`brachx.robot.servo.pd_law`.  ``q_des(t)``, ``dq_des(t)`` come
from the collocation solution.  Trapezoidal collocation implies a piecewise-linear control
and a piecewise-quadratic state (Kelly 2017, Sec. 3.4),

    x(t) = x_k + f_k s + (f_{k+1} - f_k) s^2 / (2 h),   s = t - t_k,  h = t_{k+1} - t_k,

with ``f_k`` the model's dx/dt at node k.  That interpolant is the one used everywhere
(the experts, the per-episode plans and the full model): it is the trajectory the solver's
defect constraints describe, its velocity is the derivative of its position, and it is
exact for a state that is quadratic in time, where a linear interpolant of the nodes is
off by up to h^2/8 times the acceleration.  Past the last node the reference holds the
final state.  Every function is pure and works on one trajectory; ``jax.vmap`` it for
batches.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import enable_x64

from brachx import trajopt
from brachx.robot import servo
from brachx.utils.paths import DATA_DIR

ELBOW = 1  # index of q2 in the swing state
# The shipped nominal plan: ``python -m brachx.trajopt --out brachx/data/nominal_reference.npz``
# (servo swing model, T = 0.8 s, N = 41).
NOMINAL_REFERENCE = DATA_DIR / "nominal_reference.npz"


class Reference(NamedTuple):
    """A collocation solution to track (a pytree; a batch adds leading axes)."""

    t: jax.Array  # (N,) node times, t[0] = 0, uniformly spaced [s]
    x: jax.Array  # (N, 4) node states [q1, q2 (rad), dq1, dq2 (rad/s)]
    dx: jax.Array  # (N, 4) dx/dt of the model at the nodes [rad/s, rad/s^2]
    u: jax.Array  # (N, 1) node torques of the simplified model [N m] (not applied by PD)


class PDGains(NamedTuple):
    """Gains of Eq. (7) (a pytree, so they can be swept)."""

    kp: jax.Array  # () [N m / rad]
    kd: jax.Array  # () [N m s / rad]


def node_interval(ref: Reference, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The collocation interval k (int, 0 .. N-2) holding time t [s], clipped to the plan,
    and the time s [s] into it (0 .. h)."""
    n = ref.t.shape[0]
    h = ref.t[1] - ref.t[0]
    tc = jnp.clip(t, ref.t[0], ref.t[-1])
    k = jnp.clip(jnp.floor((tc - ref.t[0]) / h).astype(jnp.int32), 0, n - 2)
    return k, tc - ref.t[k]


def reference_at(ref: Reference, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """State (4,) [rad, rad/s] and torque (1,) [N m] of the reference at time t [s]."""
    h = ref.t[1] - ref.t[0]
    k, s = node_interval(ref, t)
    f0, f1 = ref.dx[k], ref.dx[k + 1]
    x = ref.x[k] + f0 * s + (f1 - f0) * s * s / (2.0 * h)
    u = ref.u[k] + (ref.u[k + 1] - ref.u[k]) * s / h
    return x, u


def pd_torque(
    gains: PDGains,
    q: jax.Array,
    dq: jax.Array,
    q_des: jax.Array,
    dq_des: jax.Array,
    limit: jax.Array,
) -> jax.Array:
    """Eq. (7) clipped to [-limit, limit] [N m]; q, dq of the actuated joint (any shape).

    ``gains`` is anything with ``kp`` and ``kd`` (:class:`PDGains`, the brachiation
    controller's ``Gains``)."""
    return servo.pd_law(gains.kp, gains.kd, q_des, q, dq_des, dq, limit)


def elbow_command(
    ref: Reference,
    gains: PDGains,
    limit: jax.Array,
    t: jax.Array,
    q: jax.Array,
    dq: jax.Array,
    feedforward: jax.Array | float = 0.0,
) -> jax.Array:
    """Elbow torque (1,) [N m] at time t [s] for the swing state q, dq (2,) each.

    ``feedforward`` scales the plan's own torque ``u(t)`` added to Eq. (7) before the clip
    (0: the paper's pure PD; 1: PD around the plan's torque) while the plan runs; past its
    end (the hold, both hands on their bars) Eq. (7) alone holds the final pose."""
    x_des, u_des = reference_at(ref, t)
    tau = pd_torque(gains, q[ELBOW], dq[ELBOW], x_des[ELBOW], x_des[2 + ELBOW], jnp.inf)
    ff = jnp.where(t <= ref.t[-1], feedforward * u_des[0], 0.0)
    return jnp.clip(tau + ff, -limit, limit)[None]


def from_solution(problem: trajopt.Problem, sol: trajopt.Solution, dtype=jnp.float32) -> Reference:
    """The :class:`Reference` of a solution (one, or a batch with its batch of problems)."""
    derivative = trajopt.node_derivative
    for _ in range(sol.x.ndim - 2):
        derivative = jax.vmap(derivative)
    dx = derivative(problem, sol)
    cast = lambda a: jnp.asarray(np.asarray(a), dtype)  # noqa: E731
    return Reference(t=cast(sol.t), x=cast(sol.x), dx=cast(dx), u=cast(sol.u))


def load_reference(path: Path | str = NOMINAL_REFERENCE) -> Reference:
    """The float32 :class:`Reference` of a solution file (:func:`brachx.trajopt.save_solution`).

    The node derivatives are those of the simplified model stored with the solution.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no reference trajectory at {path}")
    with enable_x64():
        problem, data = trajopt.load_solution(path)
        problem = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), problem)
        x = jnp.asarray(data["x"], jnp.float64)
        u = jnp.asarray(data["u"], jnp.float64)
        f = jax.vmap(lambda xk, uk: trajopt.dynamics(xk, uk, 0.0, problem.params))
        dx = np.asarray(f(x, u))
    f32 = jnp.float32
    return Reference(
        t=jnp.asarray(data["t"], f32),
        x=jnp.asarray(data["x"], f32),
        dx=jnp.asarray(dx, f32),
        u=jnp.asarray(data["u"], f32),
    )
