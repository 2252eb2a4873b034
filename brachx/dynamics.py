"""Simplified planar two-link acrobot (paper Eq. 1), parameters read from the MJCF.

    M(q) ddq + C(q, dq) dq + G(q) + D dq = B u

Conventions (the same as the MJCF, see ``docs/model.md``):

* The plane of motion is world x (along the bar row) and z (up).  Every
  hinge turns about world -y, so a positive angle swings a link that hangs
  straight down towards +x.
* ``q1`` [rad] is the absolute angle of link 1 (pivot -> elbow) from the
  downward vertical; it is the passive "shoulder" (the holding hand's wrist,
  whose axis passes through the bar).  ``q2`` [rad] is the elbow angle of
  link 2 relative to link 1 and is the only actuated joint, so B = [0, 1]^T.
* Each link is one rigid body: mass ``m`` [kg]; centre of mass at
  ``com = (a, b)`` [m] in the link frame, ``a`` along the link (pivot towards
  its far end) and ``b`` perpendicular to it (towards +x when the link hangs
  down); rotational inertia ``inertia`` [kg m^2] about the axis through the
  centre of mass parallel to the hinges.  Link 2 carries the rigid swinging
  hand, so its centre of mass need not lie on the link axis.
* ``armature`` [kg m^2] adds to the diagonal of M and ``damping``
  [N m s/rad] gives the viscous joint torque -D dq, as in MuJoCo.

The state is ``x = [q1, q2, dq1, dq2]`` (shape (..., 4)) and the control is
the elbow torque ``u`` [N m] (shape (..., 1)).  M, the Coriolis term and G
are obtained by automatic differentiation of the kinetic and potential
energy, so nothing is derived by hand.  All functions work on one robot;
use ``jax.vmap`` over :class:`AcrobotParams` for perturbed batches.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class AcrobotParams(NamedTuple):
    """Parameters of the simplified model (a pytree; every leaf may be traced).

    Shapes are for one robot; a batch adds leading axes to every leaf.
    """

    length1: jax.Array  # () pivot-to-elbow distance of link 1 [m]
    length2: jax.Array  # () elbow-to-grasp-point distance of link 2 [m]
    mass: jax.Array  # (2,) link masses, hands included where they move [kg]
    com: jax.Array  # (2, 2) (along, across) centre of mass in link frames [m]
    inertia: jax.Array  # (2,) inertia about the centre of mass, hinge axis [kg m^2]
    armature: jax.Array  # (2,) rotor inertia added to M's diagonal [kg m^2]
    damping: jax.Array  # (2,) viscous joint damping [N m s/rad]
    gravity: jax.Array  # () gravitational acceleration, positive down [m/s^2]


def _direction(angle: jax.Array) -> jax.Array:
    """Unit vector (x, z) of a link at ``angle`` [rad] from the downward vertical."""
    return jnp.stack([jnp.sin(angle), -jnp.cos(angle)])


def _across(angle: jax.Array) -> jax.Array:
    """Unit vector (x, z) perpendicular to ``_direction`` (its derivative)."""
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)])


def com_positions(p: AcrobotParams, q: jax.Array) -> jax.Array:
    """Centres of mass (2, 2) [m] in the (x, z) plane, relative to the pivot."""
    a1 = q[0]
    a2 = q[0] + q[1]
    c1 = p.com[0, 0] * _direction(a1) + p.com[0, 1] * _across(a1)
    elbow = p.length1 * _direction(a1)
    c2 = elbow + p.com[1, 0] * _direction(a2) + p.com[1, 1] * _across(a2)
    return jnp.stack([c1, c2])


def elbow_position(p: AcrobotParams, q: jax.Array) -> jax.Array:
    """Elbow axis (2,) [m] in the (x, z) plane, relative to the pivot."""
    return p.length1 * _direction(q[0])


def hand_position(p: AcrobotParams, q: jax.Array) -> jax.Array:
    """Grasp point of the swinging hand (2,) [m] in (x, z), relative to the pivot."""
    return elbow_position(p, q) + p.length2 * _direction(q[0] + q[1])


def _link_angular_jacobian() -> jax.Array:
    # Link 1 turns with q1; link 2 with q1 + q2.
    return jnp.array([[1.0, 0.0], [1.0, 1.0]])


def mass_matrix(p: AcrobotParams, q: jax.Array) -> jax.Array:
    """Joint-space inertia M(q) (2, 2) [kg m^2], armature included."""
    jv = jax.jacfwd(com_positions, argnums=1)(p, q)  # (2 bodies, 2 xz, 2 q)
    jw = _link_angular_jacobian().astype(q.dtype)
    m_lin = jnp.einsum("b,bki,bkj->ij", p.mass, jv, jv)
    m_rot = jnp.einsum("b,bi,bj->ij", p.inertia, jw, jw)
    return m_lin + m_rot + jnp.diag(p.armature)


def potential_energy(p: AcrobotParams, q: jax.Array) -> jax.Array:
    """Gravitational potential energy [J] relative to the pivot height."""
    return p.gravity * jnp.sum(p.mass * com_positions(p, q)[:, 1])


def kinetic_energy(p: AcrobotParams, q: jax.Array, dq: jax.Array) -> jax.Array:
    """Kinetic energy 0.5 dq^T M dq [J]."""
    return 0.5 * dq @ mass_matrix(p, q) @ dq


def gravity_torque(p: AcrobotParams, q: jax.Array) -> jax.Array:
    """G(q) (2,) [N m]: gradient of the potential energy."""
    return jax.grad(potential_energy, argnums=1)(p, q)


def coriolis_torque(p: AcrobotParams, q: jax.Array, dq: jax.Array) -> jax.Array:
    """C(q, dq) dq (2,) [N m]: dM/dt dq - 0.5 d(dq^T M dq)/dq."""
    _, mdot = jax.jvp(lambda qq: mass_matrix(p, qq), (q,), (dq,))
    dk_dq = jax.grad(kinetic_energy, argnums=1)(p, q, dq)
    return mdot @ dq - dk_dq


def bias_torque(p: AcrobotParams, q: jax.Array, dq: jax.Array) -> jax.Array:
    """C dq + G (2,) [N m]; equals MuJoCo's ``qfrc_bias`` (damping excluded)."""
    return coriolis_torque(p, q, dq) + gravity_torque(p, q)


def actuation_matrix(dtype: jnp.dtype = jnp.float32) -> jax.Array:
    """B (2, 1): the elbow is the only actuated joint."""
    return jnp.array([[0.0], [1.0]], dtype=dtype)


def forward_dynamics(p: AcrobotParams, x: jax.Array, u: jax.Array) -> jax.Array:
    """State derivative dx/dt (4,) for state x (4,) and elbow torque u (1,) [N m]."""
    q, dq = x[:2], x[2:]
    tau = actuation_matrix(x.dtype) @ u - p.damping * dq - bias_torque(p, q, dq)
    ddq = jnp.linalg.solve(mass_matrix(p, q), tau)
    return jnp.concatenate([dq, ddq])


def total_energy(p: AcrobotParams, x: jax.Array) -> jax.Array:
    """Kinetic plus potential energy [J] of state x (4,)."""
    return kinetic_energy(p, x[:2], x[2:]) + potential_energy(p, x[:2])
