"""Time-varying LQR tracking of a swing plan: feedback on the whole swing state through the
one actuated joint.

Eq. (7) (:mod:`brachx.control.pd`) servos only the elbow to its planned angle; the passive
q1 then follows the plan only as far as the full model's dynamics agree with the swing
model's.  On the equal row they agree well enough (the hand arrives within 3 mm of its
bar); on a course, where a swing goes from one gap's posture to another's, q1 drifts by
0.1-1 rad and the hand arrives centimetres off or not at all.  Time-varying LQR
(Tedrake, *Underactuated Robotics*, ch. 8) linearises the swing model along the plan and
feeds the error of all four states back through the elbow:

    tau = clip(u_plan(t) + K(t) (x_plan(t) - x), -tau_max, tau_max)

``K(t)`` (1 x 4) comes from the backward discrete Riccati recursion of the linearised
dynamics on ``SUBSTEPS`` steps per collocation interval, with state cost ``Q``, torque cost
``R`` and terminal cost ``QF`` (:class:`LQRWeights`, in the units of the state: rad and
rad/s).  Past the plan's end the tracker is Eq. (7) holding the final pose (the grip then
constrains q1).  Everything is a pure function of one plan; ``jax.vmap`` it for batches.

This is written here rather than taken from a library: the LQR packages on the registries
(python-control, ``scipy.linalg.solve_discrete_are``) are for time-invariant systems in
NumPy, and the recursion is ten lines of ``lax.scan`` that jit and vmap with the solver.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from brachx import trajopt
from brachx.control import pd
from brachx.robot import servo

SUBSTEPS = 8  # Riccati steps per collocation interval [-]


class LQRWeights(NamedTuple):
    """Costs of the tracking LQR (a pytree)."""

    q: jax.Array  # (4,) state cost [1/rad^2, 1/rad^2, s^2/rad^2, s^2/rad^2]
    r: jax.Array  # () torque cost [1/(N m)^2]
    qf: jax.Array  # (4,) terminal state cost, same units as q


def default_weights(dtype=jnp.float32) -> LQRWeights:
    """The weights measured on course swings (docs/courses.md)."""
    return LQRWeights(
        q=jnp.array([20.0, 10.0, 1.0, 0.5], dtype),
        r=jnp.asarray(0.02, dtype),
        qf=jnp.array([200.0, 100.0, 10.0, 5.0], dtype),
    )


class Tracker(NamedTuple):
    """A plan and its feedback gains (a pytree; a batch adds leading axes)."""

    ref: pd.Reference
    k: jax.Array  # (N, 4) feedback gains at the node times [N m/rad, N m s/rad]


def gains(problem: trajopt.Problem, ref: pd.Reference, w: LQRWeights) -> jax.Array:
    """K (N, 4) at the node times of ``ref``, the plan of ``problem``'s swing model."""
    n = ref.t.shape[0]
    h = (ref.t[1] - ref.t[0]) / SUBSTEPS
    times = jnp.linspace(ref.t[0], ref.t[-1], (n - 1) * SUBSTEPS + 1)

    def linear(t):
        x, u = pd.reference_at(ref, t)
        f = lambda x_, u_: trajopt.dynamics(x_, u_, t, problem.params)  # noqa: E731
        a, b = jax.jacfwd(f, argnums=(0, 1))(x, u)
        eye = jnp.eye(4, dtype=a.dtype)
        # second-order discretisation of x' = A x + B u over one step
        ad = eye + h * a + 0.5 * h * h * a @ a
        bd = h * b + 0.5 * h * h * a @ b
        return ad, bd

    ads, bds = jax.vmap(linear)(times[:-1])
    qm, rm = jnp.diag(w.q) * h, jnp.reshape(w.r, (1, 1)) * h

    def back(p, ab):
        ad, bd = ab
        s = rm + bd.T @ p @ bd
        k = jnp.linalg.solve(s, bd.T @ p @ ad)  # (1, 4)
        p_new = qm + ad.T @ p @ (ad - bd @ k)
        return 0.5 * (p_new + p_new.T), k[0]

    pf = jnp.diag(w.qf)
    _, ks = jax.lax.scan(back, pf, (ads, bds), reverse=True)  # (steps, 4), gain at each step
    ks = jnp.concatenate([ks, ks[-1:]], axis=0)
    return ks[::SUBSTEPS]


def tracker(problem: trajopt.Problem, ref: pd.Reference, w: LQRWeights) -> Tracker:
    """The :class:`Tracker` of one plan (vmap for batches; float64 inside ``enable_x64``
    as the plans are solved, then cast)."""
    k = gains(problem, jax.tree.map(lambda a: a.astype(problem.x0.dtype), ref), w)
    return Tracker(ref, k.astype(ref.x.dtype))


def elbow_command(
    tr: Tracker, pd_gains, limit: jax.Array, t: jax.Array, q: jax.Array, dq: jax.Array
) -> jax.Array:
    """Elbow torque (1,) [N m] at time t [s] into the swing for the state q, dq (2,) each
    (holding frame); Eq. (7) with ``pd_gains`` (kp, kd) holding the final pose past the plan."""
    ref = tr.ref
    x_des, u_des = pd.reference_at(ref, t)
    i, s = pd.node_interval(ref, t)
    frac = s / (ref.t[1] - ref.t[0])
    k = tr.k[i] * (1.0 - frac) + tr.k[i + 1] * frac
    err = jnp.concatenate([x_des[:2] - q, x_des[2:] - dq])
    err = err.at[0].set(servo.wrap_angle(err[0]))
    tau_lqr = u_des[0] + k @ err
    tau_pd = pd.elbow_command(ref, pd_gains, jnp.inf, t, q, dq)[0]  # the final pose, past T
    tau = jnp.where(t <= ref.t[-1], tau_lqr, tau_pd)
    return jnp.clip(tau, -limit, limit)[None]
