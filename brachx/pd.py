"""PD tracking of an optimised swing (paper Eq. 7) and interpolation of the reference.

    tau = clip(Kp (q_des - q) + Kd (dq_des - dq), -tau_max, tau_max)

Only the elbow is actuated, so the law acts on q2; the passive q1 follows
through the dynamics.  ``q_des(t)``, ``dq_des(t)`` come from the collocation
solution: trapezoidal collocation implies a piecewise-linear control and a
piecewise-quadratic state (Kelly 2017, Sec. 3.4),

    x(t) = x_k + f_k s + (f_{k+1} - f_k) s^2 / (2 h),   s = t - t_k,  h = t_{k+1} - t_k,

with ``f_k`` the model's dx/dt at node k.  Past the last node the reference
holds the final state.  Every function is pure and works on one trajectory;
``jax.vmap`` it for batches.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

ELBOW = 1  # index of q2 in qpos / qvel of the swing model


class Reference(NamedTuple):
    """A collocation solution to track (a pytree; a batch adds a leading axis)."""

    t: jax.Array  # (N,) node times [s], uniformly spaced
    x: jax.Array  # (N, 4) node states [rad, rad/s]
    dx: jax.Array  # (N, 4) dx/dt of the model at the nodes [rad/s, rad/s^2]
    u: jax.Array  # (N, 1) node torques [N m]


class PDGains(NamedTuple):
    """Gains of Eq. (7) (a pytree, so they can be swept)."""

    kp: jax.Array  # () [N m / rad]
    kd: jax.Array  # () [N m s / rad]


def reference_at(ref: Reference, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """State (4,) [rad, rad/s] and torque (1,) [N m] of the reference at time t [s]."""
    n = ref.t.shape[0]
    h = ref.t[1] - ref.t[0]
    tc = jnp.clip(t, ref.t[0], ref.t[-1])
    k = jnp.clip(jnp.floor((tc - ref.t[0]) / h).astype(jnp.int32), 0, n - 2)
    s = tc - ref.t[k]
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
    """Eq. (7) clipped to [-limit, limit] [N m]; q, dq of the actuated joint (any shape)."""
    tau = gains.kp * (q_des - q) + gains.kd * (dq_des - dq)
    return jnp.clip(tau, -limit, limit)


def elbow_command(
    ref: Reference, gains: PDGains, limit: jax.Array, t: jax.Array, qpos: jax.Array, qvel: jax.Array
) -> jax.Array:
    """Elbow torque (1,) [N m] at time t for swing-model qpos, qvel (2,) each."""
    x_des, _ = reference_at(ref, t)
    tau = pd_torque(gains, qpos[ELBOW], qvel[ELBOW], x_des[ELBOW], x_des[2 + ELBOW], limit)
    return tau[None]
