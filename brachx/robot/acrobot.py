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
* :func:`dynamics_derivatives` writes out the first derivatives of that closed form
  and its second derivatives contracted with multipliers, which the collocation
  solver needs at every node of every Newton step; the same test checks them
  against automatic differentiation of the reference.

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


def dynamics_derivatives(
    p: AcrobotParams, x: jax.Array, u: jax.Array, weights: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """f, df/dw and Hess_w (weights . f) at w = (x, u), in closed form.

    Args:
      p: one robot; x: state (4,) [rad, rad/s]; u: elbow torque (1,) [N m];
      weights: (4,) multipliers of the four components of f.

    Returns:
      f (4,) as :func:`forward_dynamics`, its Jacobian (4, 5) with respect to
      w = (q1, q2, dq1, dq2, u), and the (5, 5) Hessian of ``weights . f``.

    The collocation solver needs exactly these at every node of every Newton step;
    written out they are a few hundred scalar operations, several times cheaper than
    the same numbers by nested automatic differentiation of :func:`forward_dynamics`
    (``tests/robot/test_acrobot.py`` checks that the two agree to round-off).  With
    ``A(q) ddq = tau(q, dq, u)`` (``A`` the mass matrix plus the servoed hand's
    reaction, as in :func:`forward_dynamics`), implicit differentiation gives

        d_i ddq = A^-1 (d_i tau - d_i A ddq)
        d_ij (m . ddq) = lam . (d_ij tau - d_ij A ddq - d_i A d_j ddq - d_j A d_i ddq)

    with ``m = weights[2:]`` and ``lam = A^-T m``; ``A`` depends on q only, and the
    first two components of f (the velocities) are linear in w.
    """
    q1, q2, v1, v2 = x[0], x[1], x[2], x[3]
    (a1, b1), (a2, b2) = p.com[0], p.com[1]
    m1, m2 = p.mass[0], p.mass[1]
    l1, l2, g, mh = p.length1, p.length2, p.gravity, p.hand_mass
    rx, rz = p.hand_offset[0], p.hand_offset[1]
    s1, c1 = jnp.sin(q1), jnp.cos(q1)
    sp, cp = jnp.sin(q1 + q2), jnp.cos(q1 + q2)
    sq, cq = jnp.sin(q2), jnp.cos(q2)
    vw = v1 + v2
    # Coupling h(q2) and its derivative (h'' = -h), the hand's lever arms (k_e' = -k_d,
    # k_d' = k_e along the link's own angle), gravity terms (G'' = -G).
    h = l1 * (a2 * cq - b2 * sq)
    dh = -l1 * (a2 * sq + b2 * cq)
    ke1, ke2 = rx * s1 - rz * c1, rx * sp - rz * cp
    kd1, kd2 = -rx * c1 - rz * s1, -rx * cp - rz * sp
    g1a = g * (m1 * (a1 * s1 + b1 * c1) + m2 * l1 * s1)
    dg1a = g * (m1 * (a1 * c1 - b1 * s1) + m2 * l1 * c1)
    g2 = g * m2 * (a2 * sp + b2 * cp)
    dg2 = g * m2 * (a2 * cp - b2 * sp)
    # A(q) and its derivatives in q1 and q2 (entries a11, a12, a21, a22).
    m22c = m2 * (a2 * a2 + b2 * b2) + p.inertia[1]
    m11 = m1 * (a1 * a1 + b1 * b1) + p.inertia[0] + m2 * (l1 * l1 + 2.0 * h) + m22c
    r1 = mh * (l1 * ke1 + l2 * ke2)
    r2 = mh * l2 * ke2
    dr1_q1 = -mh * (l1 * kd1 + l2 * kd2)
    dr2 = -mh * l2 * kd2  # d r2 / d q1 = d r2 / d q2 = d r1 / d q2
    m12 = m22c + m2 * h
    amat = (m11 + p.armature[0] + r1, m12 + r2, m12 + r1, m22c + p.armature[1] + r2)
    da = (
        (dr1_q1, dr2, dr1_q1, dr2),
        (2.0 * m2 * dh + dr2, m2 * dh + dr2, m2 * dh + dr2, dr2),
    )
    d2a = {
        (0, 0): (-r1, -r2, -r1, -r2),
        (0, 1): (-r2, -r2, -r2, -r2),
        (1, 1): (-2.0 * m2 * h - r2, -m2 * h - r2, -m2 * h - r2, -r2),
    }
    # tau(q, dq, u) and its Jacobian (2 x 5).
    pv = 2.0 * v1 * v2 + v2 * v2
    tau0 = mh * (rx * g - l1 * v1 * v1 * kd1 - l2 * vw * vw * kd2)
    dtau0_q1 = -mh * (l1 * v1 * v1 * ke1 + l2 * vw * vw * ke2)
    dtau0_q2 = -mh * l2 * vw * vw * ke2
    dtau0_v1 = -2.0 * mh * (l1 * v1 * kd1 + l2 * vw * kd2)
    dtau0_v2 = -2.0 * mh * l2 * vw * kd2
    tau1 = -p.damping[0] * v1 - m2 * dh * pv - g1a - g2 - tau0
    tau2 = u[0] - p.damping[1] * v2 + m2 * dh * v1 * v1 - g2 - tau0
    zero, one = jnp.zeros_like(q1), jnp.ones_like(q1)
    dtau = (
        (
            -dg1a - dg2 - dtau0_q1,
            m2 * h * pv - dg2 - dtau0_q2,
            -p.damping[0] - 2.0 * m2 * dh * v2 - dtau0_v1,
            -2.0 * m2 * dh * vw - dtau0_v2,
            zero,
        ),
        (
            -dg2 - dtau0_q1,
            -m2 * h * v1 * v1 - dg2 - dtau0_q2,
            2.0 * m2 * dh * v1 - dtau0_v1,
            -p.damping[1] - dtau0_v2,
            one,
        ),
    )
    # ddq = A^-1 tau and its derivatives.
    a11, a12, a21, a22 = amat
    det = a11 * a22 - a12 * a21

    def solve(r1_: jax.Array, r2_: jax.Array) -> tuple[jax.Array, jax.Array]:
        return (a22 * r1_ - a12 * r2_) / det, (a11 * r2_ - a21 * r1_) / det

    def times(mat: tuple, vec: tuple) -> tuple[jax.Array, jax.Array]:
        return mat[0] * vec[0] + mat[1] * vec[1], mat[2] * vec[0] + mat[3] * vec[1]

    ddq = solve(tau1, tau2)
    dd = []
    for i in range(5):
        rhs = (dtau[0][i], dtau[1][i])
        if i < 2:
            corr = times(da[i], ddq)
            rhs = (rhs[0] - corr[0], rhs[1] - corr[1])
        dd.append(solve(*rhs))
    # lam = A^-T m.
    wm1, wm2 = weights[2], weights[3]
    lam1, lam2 = (a22 * wm1 - a21 * wm2) / det, (a11 * wm2 - a12 * wm1) / det
    lsum = lam1 + lam2
    # lam . d_ij tau (u enters tau linearly, so its row and column are zero).
    t_ll = lsum * mh * l2 * vw * vw * kd2
    hq11 = lam1 * g1a + lsum * g2 - lsum * mh * l1 * v1 * v1 * kd1 - t_ll
    hq12 = lsum * g2 - t_ll
    hq22 = m2 * dh * (lam1 * pv - lam2 * v1 * v1) + lsum * g2 - t_ll
    t_qv = 2.0 * lsum * mh * l2 * vw * ke2
    t_vv = 2.0 * lsum * mh * l2 * kd2
    htau = {
        (0, 0): hq11,
        (0, 1): hq12,
        (1, 1): hq22,
        (0, 2): 2.0 * lsum * mh * l1 * v1 * ke1 + t_qv,
        (0, 3): t_qv,
        (1, 2): 2.0 * m2 * h * (lam1 * v2 - lam2 * v1) + t_qv,
        (1, 3): 2.0 * lam1 * m2 * h * vw + t_qv,
        (2, 2): 2.0 * lam2 * m2 * dh + 2.0 * lsum * mh * l1 * kd1 + t_vv,
        (2, 3): -2.0 * lam1 * m2 * dh + t_vv,
        (3, 3): -2.0 * lam1 * m2 * dh + t_vv,
    }

    def lam_dot(vec: tuple) -> jax.Array:
        return lam1 * vec[0] + lam2 * vec[1]

    hess = [[zero] * 5 for _ in range(5)]
    for i in range(5):
        for j in range(i, 5):
            hij = htau.get((i, j), zero)
            if i < 2 and j < 2:
                hij = hij - lam_dot(times(d2a[(i, j)], ddq))
            if i < 2:
                hij = hij - lam_dot(times(da[i], dd[j]))
            if j < 2:
                hij = hij - lam_dot(times(da[j], dd[i]))
            hess[i][j] = hess[j][i] = hij
    f = jnp.stack([v1, v2, ddq[0], ddq[1]])
    jac = jnp.stack(
        [
            jnp.stack([zero, zero, one, zero, zero]),
            jnp.stack([zero, zero, zero, one, zero]),
            jnp.stack([d[0] for d in dd]),
            jnp.stack([d[1] for d in dd]),
        ]
    )
    return f, jac, jnp.stack([jnp.stack(row) for row in hess])
