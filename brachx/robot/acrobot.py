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
the elbow torque ``u`` [N m] (shape (..., 1)).

Two implementations of the same equations:

* The reference (:func:`mass_matrix`, :func:`bias_torque`,
  :func:`forward_dynamics_autodiff`) obtains M, the Coriolis term and G by
  automatic differentiation of the kinetic and potential energy, so nothing
  is derived by hand.
* :func:`forward_dynamics` (used everywhere else) evaluates the closed form
  of the same Lagrangian (derived in :func:`closed_form_terms`) with an
  explicit 2 x 2 inverse.  It is purely elementwise, so its first and second
  derivatives vectorise over batches of robots and collocation nodes; it is
  about an order of magnitude cheaper to differentiate twice than the nested
  autodiff of the reference.  ``tests/robot/test_acrobot.py`` checks that the two
  agree to round-off for random robots and states.

All functions work on one robot; use ``jax.vmap`` over
:class:`AcrobotParams` for perturbed batches.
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
    # A servoed swinging hand (swing model "servo"): a body of this mass that keeps its
    # world orientation, hinged at the grasp point, with its centre of mass ``hand_offset``
    # (x, z) [m] from the hinge in the world frame.  Its mass is also counted in
    # ``mass[1]``/``com[1]``/``inertia[1]`` as a point mass at the grasp point (the exact
    # kinetic and potential energy of a hand that only translates); the servo torque that
    # keeps it from turning reacts on the arm, see :func:`servo_reaction`.  Zero for rigid
    # or point-mass hands.
    hand_mass: jax.Array  # () [kg]
    hand_offset: jax.Array  # (2,) [m]


def link_direction(angle: jax.Array) -> jax.Array:
    """Unit vector (x, z) of a link at ``angle`` [rad] from the downward vertical."""
    return jnp.stack([jnp.sin(angle), -jnp.cos(angle)])


def link_across(angle: jax.Array) -> jax.Array:
    """Unit vector (x, z) perpendicular to ``link_direction`` (its derivative)."""
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)])


def com_positions(p: AcrobotParams, q: jax.Array) -> jax.Array:
    """Centres of mass (2, 2) [m] in the (x, z) plane, relative to the pivot."""
    a1 = q[0]
    a2 = q[0] + q[1]
    c1 = p.com[0, 0] * link_direction(a1) + p.com[0, 1] * link_across(a1)
    elbow = p.length1 * link_direction(a1)
    c2 = elbow + p.com[1, 0] * link_direction(a2) + p.com[1, 1] * link_across(a2)
    return jnp.stack([c1, c2])


def elbow_position(p: AcrobotParams, q: jax.Array) -> jax.Array:
    """Elbow axis (2,) [m] in the (x, z) plane, relative to the pivot."""
    return p.length1 * link_direction(q[0])


def hand_position(p: AcrobotParams, q: jax.Array) -> jax.Array:
    """Grasp point of the swinging hand (2,) [m] in (x, z), relative to the pivot."""
    return elbow_position(p, q) + p.length2 * link_direction(q[0] + q[1])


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


def servo_reaction(p: AcrobotParams, q: jax.Array, dq: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The servoed hand's wrist torque as ``c . ddq + tau0`` (c (2,) [kg m^2], tau0 () [N m]).

    The hand translates with the grasp point W, so the wrist joint must supply
    ``tau_w = [r x m_h (a_W - g)]`` about the hinge axis (-y) to keep it from
    turning, ``r = hand_offset``.  Eliminating the wrist angle (kept at
    ``-(q1 + q2)`` plus a constant) adds the generalised force ``-(1, 1) tau_w``
    to the arm; the point-mass energies carry the rest of the hand's dynamics
    (the wrist's armature and damping cancel out, they act inside the servo).
    Autodiff version (the reference); the closed form is in :func:`forward_dynamics`.
    """
    jac = jax.jacfwd(hand_position, argnums=1)(p, q)  # (2 xz, 2 q)
    _, jdot_dq = jax.jvp(lambda qq: jax.jacfwd(hand_position, argnums=1)(p, qq) @ dq, (q,), (dq,))
    rx, rz = p.hand_offset[0], p.hand_offset[1]
    c = p.hand_mass * (rx * jac[1] - rz * jac[0])
    tau0 = p.hand_mass * (rx * (jdot_dq[1] + p.gravity) - rz * jdot_dq[0])
    return c, tau0


def forward_dynamics_autodiff(p: AcrobotParams, x: jax.Array, u: jax.Array) -> jax.Array:
    """Reference dx/dt (4,) from the autodiff energies (state x (4,), torque u (1,) [N m])."""
    q, dq = x[:2], x[2:]
    c, tau0 = servo_reaction(p, q, dq)
    ones = jnp.ones(2, x.dtype)
    tau = actuation_matrix(x.dtype) @ u - p.damping * dq - bias_torque(p, q, dq) - ones * tau0
    ddq = jnp.linalg.solve(mass_matrix(p, q) + jnp.outer(ones, c), tau)
    return jnp.concatenate([dq, ddq])


class ClosedFormTerms(NamedTuple):
    """M(q) and the joint torques other than inertia, in closed form (see below)."""

    m11: jax.Array  # () [kg m^2]
    m12: jax.Array  # () [kg m^2]
    m22: jax.Array  # () [kg m^2]
    bias: jax.Array  # (2,) C(q, dq) dq + G(q) [N m]


def closed_form_terms(p: AcrobotParams, q: jax.Array, dq: jax.Array) -> ClosedFormTerms:
    """M, C dq and G of the Lagrangian above, written out.

    With ``r_i^2 = a_i^2 + b_i^2`` (``com[i] = (a_i, b_i)``), link angles
    ``phi1 = q1``, ``phi2 = q1 + q2`` and the coupling
    ``h(q2) = l1 (a2 cos q2 - b2 sin q2)`` (from ``e(phi1).e(phi2) = cos q2``,
    ``e(phi1).d(phi2) = sin q2`` for the unit vectors of ``link_direction`` d and
    ``link_across`` e):

        T = 1/2 (m1 r1^2 + I1) dq1^2
            + 1/2 m2 (l1^2 dq1^2 + r2^2 w^2 + 2 h dq1 w) + 1/2 I2 w^2,   w = dq1 + dq2
        M11 = m1 r1^2 + I1 + m2 (l1^2 + r2^2 + 2 h) + I2 + armature1
        M12 = m2 (r2^2 + h) + I2,   M22 = m2 r2^2 + I2 + armature2
        C dq = m2 h' (2 dq1 dq2 + dq2^2,  -dq1^2),  h' = -l1 (a2 sin q2 + b2 cos q2)
        G1 = g [m1 (a1 sin phi1 + b1 cos phi1) + m2 (l1 sin phi1 + a2 sin phi2 + b2 cos phi2)]
        G2 = g m2 (a2 sin phi2 + b2 cos phi2)
    """
    (a1, b1), (a2, b2) = p.com[0], p.com[1]
    m1, m2 = p.mass[0], p.mass[1]
    i1, i2 = p.inertia[0], p.inertia[1]
    l1 = p.length1
    phi1, phi2 = q[0], q[0] + q[1]
    c2, s2 = jnp.cos(q[1]), jnp.sin(q[1])
    r1sq, r2sq = a1 * a1 + b1 * b1, a2 * a2 + b2 * b2
    h = l1 * (a2 * c2 - b2 * s2)
    dh = -l1 * (a2 * s2 + b2 * c2)
    m22 = m2 * r2sq + i2
    m12 = m22 + m2 * h
    m11 = m1 * r1sq + i1 + m2 * (l1 * l1 + 2.0 * h) + m22 + p.armature[0]
    m22 = m22 + p.armature[1]
    dq1, dq2 = dq[0], dq[1]
    s_phi2, c_phi2 = jnp.sin(phi2), jnp.cos(phi2)
    g2 = p.gravity * m2 * (a2 * s_phi2 + b2 * c_phi2)
    g1 = p.gravity * (m1 * (a1 * jnp.sin(phi1) + b1 * jnp.cos(phi1)) + m2 * l1 * jnp.sin(phi1)) + g2
    cor1 = m2 * dh * (2.0 * dq1 * dq2 + dq2 * dq2)
    cor2 = -m2 * dh * dq1 * dq1
    return ClosedFormTerms(m11, m12, m22, jnp.stack([cor1 + g1, cor2 + g2]))


def forward_dynamics(p: AcrobotParams, x: jax.Array, u: jax.Array) -> jax.Array:
    """State derivative dx/dt (4,) for state x (4,) and elbow torque u (1,) [N m].

    Closed form with an explicit 2 x 2 inverse; equal to
    :func:`forward_dynamics_autodiff` to round-off.  The servoed hand's reaction
    (:func:`servo_reaction`) with ``k(v) = r_x v_z - r_z v_x`` and the link unit
    vectors d_i, e_i: ``c = m_h (l1 k(e1) + l2 k(e2), l2 k(e2))``,
    ``tau0 = m_h (r_x g - l1 dq1^2 k(d1) - l2 (dq1 + dq2)^2 k(d2))``.
    """
    q, dq = x[:2], x[2:]
    t = closed_form_terms(p, q, dq)
    phi1, phi2 = q[0], q[0] + q[1]
    s1, c1, s2, c2 = jnp.sin(phi1), jnp.cos(phi1), jnp.sin(phi2), jnp.cos(phi2)
    rx, rz = p.hand_offset[0], p.hand_offset[1]
    k_e1, k_e2 = rx * s1 - rz * c1, rx * s2 - rz * c2  # e = (cos, sin)
    k_d1, k_d2 = -rx * c1 - rz * s1, -rx * c2 - rz * s2  # d = (sin, -cos)
    w = dq[0] + dq[1]
    mh = p.hand_mass
    r1 = mh * (p.length1 * k_e1 + p.length2 * k_e2)
    r2 = mh * p.length2 * k_e2
    tau0 = mh * (rx * p.gravity - p.length1 * dq[0] ** 2 * k_d1 - p.length2 * w * w * k_d2)
    tau1 = -p.damping[0] * dq[0] - t.bias[0] - tau0
    tau2 = u[0] - p.damping[1] * dq[1] - t.bias[1] - tau0
    a11, a12 = t.m11 + r1, t.m12 + r2
    a21, a22 = t.m12 + r1, t.m22 + r2
    det = a11 * a22 - a12 * a21
    ddq1 = (a22 * tau1 - a12 * tau2) / det
    ddq2 = (a11 * tau2 - a21 * tau1) / det
    return jnp.stack([dq[0], dq[1], ddq1, ddq2])


def total_energy(p: AcrobotParams, x: jax.Array) -> jax.Array:
    """Kinetic plus potential energy [J] of state x (4,)."""
    return kinetic_energy(p, x[:2], x[2:]) + potential_energy(p, x[:2])
