"""The flight model: the two-link robot with both hands open, floating in the x-z plane.

Once the holding hand lets go, nothing pins the robot: its pivot (hand A's grasp point)
moves, and the simplified model is the acrobot of :mod:`brachx.robot.acrobot` on a free
planar base.  This module derives that model from the full MJCF and integrates it.

Generalised coordinates (the same as the full model's root joints plus the elbow)::

    s   (4,)  [x, z, theta, q2]      pivot position [m] (world), link-1 angle from the
                                      downward vertical [rad], elbow angle [rad]
    ds  (4,)  their rates [m/s, m/s, rad/s, rad/s]
    y   (8,)  the state [s, ds]
    u   (1,)  elbow torque [N m], the only actuator (B = [0, 0, 0, 1]^T)

``theta = root_rot + wrist_a`` and ``(x, z)`` = hand A's body origin, so the full model's
``(root_x, root_z, root_rot, elbow)`` map onto ``s`` by a constant shift: mass matrix and
bias forces are the same in both.  With ``(x, z)`` fixed this is exactly the acrobot
(``theta = q1``), which is what :func:`from_swing` uses at the release.

The wrists are locked at given angles (``FlightLocks``): :func:`derive_flight_spec`
deletes the finger and wrist joints of the full model, turns each wrist's child body by
its lock angle, fuses the rigid bodies (hand A and its fingers into link 1, hand B and
its fingers into link 2) and keeps the three root joints and the elbow; contacts are off.
:func:`flight_params` reads :class:`~brachx.robot.acrobot.AcrobotParams` of that model
(link 1 now carries hand A; ``armature`` and ``damping`` are those of ``root_rot`` and the
elbow).  The full model's brachiation controller holds the wrists by servos, so the locked
hands are the rigid-hand limit of that (the swing model's ``"rigid"`` mode, for flight).

Dynamics: :func:`mass_matrix`, :func:`bias_force` and :func:`forward_dynamics_autodiff`
come from the kinetic and potential energy by automatic differentiation, like the acrobot's
reference; :func:`forward_dynamics` is the same in closed form (cheaper to differentiate,
equal to round-off).  ``tests/robot/test_flight.py`` checks M and the bias forces
against MuJoCo's ``mj_fullM`` and ``qfrc_bias`` of the derived model, a rollout against
MuJoCo's RK4, and that the centre of mass flies a parabola and the angular momentum about
it stays constant under any elbow torque.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from brachx.robot import acrobot, hand, mjcf
from brachx.robot.acrobot import AcrobotParams
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.swing_model import fuse_rigid_bodies, link_params, planar_composite

FLIGHT_JOINTS = (*mjcf.ROOT_JOINTS, "elbow")  # the derived model's qpos order
STATE_DIM = 8  # [x, z, theta, q2, dx, dz, dtheta, dq2]


class FlightLocks(NamedTuple):
    """Wrist angles [rad] held through the flight (the full model's servos hold them)."""

    wrist_a: float
    wrist_b: float

    @classmethod
    def at_release(cls, q1: float, q2: float, tilt: float = 0.0) -> FlightLocks:
        """The wrists as the swing leaves them: hand A at the world tilt ``tilt`` [rad] on its
        bar (wrist_a = q1 - tilt; 0, upright, where it closed at the start; a hand that has
        swung the robot on its bar has rolled around it), hand B upright by its servo
        (:func:`brachx.robot.mjcf.upright_wrist_b`)."""
        return cls(float(q1) - float(tilt), mjcf.upright_wrist_b(float(q1), float(q2)))


def check_locks(locks: FlightLocks) -> FlightLocks:
    """``locks`` if both angles are finite, else a ValueError naming the field and value."""
    for name, value in zip(FlightLocks._fields, locks, strict=True):
        if not math.isfinite(float(value)):
            raise ValueError(f"flight locks: {name} = {value!r} rad must be finite")
    return locks


def _turn_about_minus_y(body: mujoco._specs.MjsBody, angle: float) -> None:
    """Compose the body's frame with a hinge rotation of ``angle`` about -y (a locked joint)."""
    turn = np.array([math.cos(angle / 2), 0.0, -math.sin(angle / 2), 0.0])
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, np.asarray(body.quat, float), turn)
    body.quat = quat


def derive_flight_spec(full_xml: str, locks: FlightLocks) -> mujoco.MjSpec:
    """MjSpec of the flight model (nq = 4: root_x, root_z, root_rot, elbow; one motor)."""
    check_locks(locks)
    spec = mujoco.MjSpec.from_string(full_xml)
    removed = {"wrist_a", "wrist_b"}
    for prefix in mjcf.HANDS:
        removed |= set(hand.finger_joint_names(prefix))
    for act in list(spec.actuators):
        if act.target in removed:
            spec.delete(act)
    for name, child in (("wrist_a", "link1"), ("wrist_b", "hand_b")):
        _turn_about_minus_y(spec.body(child), float(getattr(locks, name)))
    for name in sorted(removed):
        spec.delete(spec.joint(name))
    for key in list(spec.keys):
        spec.delete(key)
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    spec.modelname = "brachx_flight"
    fuse_rigid_bodies(spec)
    return spec


def build_flight_model(cfg: RobotConfig | None = None, locks: FlightLocks | None = None):
    """Compiled flight model of ``cfg``; ``locks`` default to the start posture's release."""
    cfg = cfg or default_robot()
    locks = locks or FlightLocks.at_release(*mjcf.start_posture(cfg))
    return derive_flight_spec(mjcf.mjcf_xml(cfg), locks).compile()


def flight_params(m: mujoco.MjModel, dtype=np.float64) -> AcrobotParams:
    """:class:`AcrobotParams` of the compiled flight model ``m`` (no servoed hand).

    Read with link 1 hanging straight down (``root_rot = -wrist_a``) and the elbow straight,
    where a link's "along" axis is world -z and its "across" axis world +x.
    """
    d = mujoco.MjData(m)
    d.qpos[:] = 0.0
    link1 = m.body("hand_a").id
    group1, group2 = _rigid_groups(m)
    # theta = root_rot + wrist_a: undo the lock so that link 1 hangs down.
    elbow0 = _elbow_direction(m, d)
    d.qpos[mjcf.joint_qpos_index(m, "root_rot")] = -math.atan2(elbow0[0], -elbow0[1])
    mujoco.mj_kinematics(m, d)
    pivot = d.xpos[link1].copy()
    elbow = d.joint("elbow").xanchor.copy()
    grasp = d.site("grasp_b").xpos.copy()
    links = (planar_composite(m, d, group1), planar_composite(m, d, group2))
    dofs = [mjcf.joint_dof_index(m, n) for n in ("root_rot", "elbow")]
    return link_params(m, (pivot, elbow, grasp), links, dofs, dtype)


def _rigid_groups(m: mujoco.MjModel) -> tuple[list[int], list[int]]:
    """Bodies that move with the root (link 1 and hand A) and with the elbow (link 2, hand B)."""
    has_joint = np.zeros(m.nbody, bool)
    has_joint[m.jnt_bodyid] = True
    groups: dict[int, list[int]] = {}
    for b in range(1, m.nbody):
        a = b
        while not has_joint[a]:
            a = int(m.body_parentid[a])
        groups.setdefault(a, []).append(b)
    return groups[m.body("hand_a").id], groups[int(m.jnt_bodyid[m.joint("elbow").id])]


def _elbow_direction(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """(x, z) unit vector from the pivot to the elbow at d.qpos."""
    mujoco.mj_kinematics(m, d)
    v = d.joint("elbow").xanchor - d.xpos[m.body("hand_a").id]
    return v[[0, 2]] / np.linalg.norm(v[[0, 2]])


def params_for(
    cfg: RobotConfig | None = None, locks: FlightLocks | None = None, dtype=np.float64
) -> AcrobotParams:
    """Build the flight model of ``cfg`` with ``locks`` and read its parameters."""
    return flight_params(build_flight_model(cfg, locks), dtype=dtype)


def to_qpos(m: mujoco.MjModel, s: np.ndarray) -> np.ndarray:
    """The derived model's qpos (4,) for coordinates s (4,) (the constant shift above)."""
    d = mujoco.MjData(m)
    d.qpos[:] = 0.0
    mujoco.mj_kinematics(m, d)
    origin = d.xpos[m.body("hand_a").id][[0, 2]]
    e = _elbow_direction(m, d)
    theta0 = math.atan2(e[0], -e[1])  # link-1 angle at root_rot = 0: the wrist_a lock
    return np.array([s[0] - origin[0], s[1] - origin[1], s[2] - theta0, s[3]])


# ---------------------------------------------------------------------------
# Dynamics (one robot; jax.vmap over AcrobotParams and states for batches).
# ---------------------------------------------------------------------------


def com_positions(p: AcrobotParams, s: jax.Array) -> jax.Array:
    """Link centres of mass (2, 2) [m], world (x, z), for coordinates s (4,)."""
    return s[:2] + acrobot.com_positions(p, s[2:])


def hand_b_position(p: AcrobotParams, s: jax.Array) -> jax.Array:
    """Hand B's grasp point (2,) [m], world (x, z)."""
    return s[:2] + acrobot.hand_position(p, s[2:])


def hand_b_velocity(p: AcrobotParams, y: jax.Array) -> jax.Array:
    """Hand B's grasp-point velocity (2,) [m/s] for the state y (8,)."""
    return jax.jvp(lambda s: hand_b_position(p, s), (y[:4],), (y[4:],))[1]


def mass_matrix(p: AcrobotParams, s: jax.Array) -> jax.Array:
    """M(s) (4, 4) [kg, kg m, kg m^2]: links, their rotation and the joints' armature."""
    jv = jax.jacfwd(com_positions, argnums=1)(p, s)  # (2 bodies, 2 xz, 4)
    jw = jnp.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 1.0, 1.0]], s.dtype)
    m_lin = jnp.einsum("b,bki,bkj->ij", p.mass, jv, jv)
    m_rot = jnp.einsum("b,bi,bj->ij", p.inertia, jw, jw)
    return m_lin + m_rot + jnp.diag(jnp.concatenate([jnp.zeros(2, s.dtype), p.armature]))


def potential_energy(p: AcrobotParams, s: jax.Array) -> jax.Array:
    """Gravitational potential energy [J] relative to z = 0."""
    return p.gravity * jnp.sum(p.mass * com_positions(p, s)[:, 1])


def kinetic_energy(p: AcrobotParams, s: jax.Array, ds: jax.Array) -> jax.Array:
    """0.5 ds^T M ds [J]."""
    return 0.5 * ds @ mass_matrix(p, s) @ ds


def bias_force(p: AcrobotParams, s: jax.Array, ds: jax.Array) -> jax.Array:
    """C(s, ds) ds + G(s) (4,) [N, N, N m, N m]; equals MuJoCo's ``qfrc_bias``."""
    _, mdot = jax.jvp(lambda ss: mass_matrix(p, ss), (s,), (ds,))
    dk = jax.grad(kinetic_energy, argnums=1)(p, s, ds)
    return mdot @ ds - dk + jax.grad(potential_energy, argnums=1)(p, s)


def forward_dynamics(p: AcrobotParams, y: jax.Array, u: jax.Array) -> jax.Array:
    """dy/dt (8,) for the state y (8,) and elbow torque u (1,) [N m], in closed form.

    Equal to :func:`forward_dynamics_autodiff` to round-off, and about a tenth of its
    cost to differentiate twice (the collocation solver's Hessians).  With the link unit
    vectors d(a) = (sin a, -cos a), e(a) = d'(a), a1 = theta, a2 = theta + q2, the centres
    of mass c1 = base + r1 and c2 = base + l1 d(a1) + r2 have the Jacobians
    J1 = [I, r1', 0] and J2 = [I, l1 e(a1) + r2', r2'] (r' = dr/da), so
    M = sum_b m_b J_b^T J_b + I_b w_b w_b^T + diag(0, 0, armature) and the bias is
    sum_b m_b J_b^T (dJ_b/dt ds + (0, g)) with dJ1/dt ds = -|w1|^2 r1 and
    dJ2/dt ds = -l1 w1^2 d(a1) - w2^2 r2 (planar links: no rotational Coriolis terms).
    The base rows are eliminated by the Schur complement of the total mass.
    """
    s, ds = y[:4], y[4:]
    a1, a2 = s[2], s[2] + s[3]
    w1, w2 = ds[2], ds[2] + ds[3]
    unit, across = acrobot.link_direction, acrobot.link_across
    d1, e1, d2, e2 = unit(a1), across(a1), unit(a2), across(a2)
    r1 = p.com[0, 0] * d1 + p.com[0, 1] * e1
    r1p = p.com[0, 0] * e1 - p.com[0, 1] * d1
    r2 = p.com[1, 0] * d2 + p.com[1, 1] * e2
    r2p = p.com[1, 0] * e2 - p.com[1, 1] * d2
    m1, m2 = p.mass[0], p.mass[1]
    j1t = r1p  # d c1 / d theta (d c1 / d q2 = 0)
    j2t, j2q = p.length1 * e1 + r2p, r2p
    mt = m1 + m2
    b = jnp.stack([m1 * j1t + m2 * j2t, m2 * j2q], axis=1)  # (2 xz, 2 [theta, q2])
    d11 = m1 * j1t @ j1t + m2 * j2t @ j2t + p.inertia[0] + p.inertia[1] + p.armature[0]
    d12 = m2 * j2t @ j2q + p.inertia[1]
    d22 = m2 * j2q @ j2q + p.inertia[1] + p.armature[1]
    g = jnp.stack([jnp.zeros_like(p.gravity), p.gravity])
    acc1 = -(w1**2) * r1 + g
    acc2 = -p.length1 * w1**2 * d1 - w2**2 * r2 + g
    q_t = -(m1 * acc1 + m2 * acc2)
    q_r = -jnp.stack([m1 * j1t @ acc1 + m2 * j2t @ acc2, m2 * j2q @ acc2])
    q_r = q_r - p.damping * ds[2:] + jnp.stack([jnp.zeros_like(u[0]), u[0]])
    s11 = d11 - b[:, 0] @ b[:, 0] / mt
    s12 = d12 - b[:, 0] @ b[:, 1] / mt
    s22 = d22 - b[:, 1] @ b[:, 1] / mt
    rhs = q_r - b.T @ q_t / mt
    det = s11 * s22 - s12**2
    ddr = jnp.stack([s22 * rhs[0] - s12 * rhs[1], s11 * rhs[1] - s12 * rhs[0]]) / det
    dd_base = (q_t - b @ ddr) / mt
    return jnp.concatenate([ds, dd_base, ddr])


def forward_dynamics_autodiff(p: AcrobotParams, y: jax.Array, u: jax.Array) -> jax.Array:
    """Reference dy/dt (8,) from the autodiff :func:`mass_matrix` and :func:`bias_force`."""
    s, ds = y[:4], y[4:]
    damping = jnp.concatenate([jnp.zeros(2, y.dtype), p.damping])
    tau = jnp.zeros(4, y.dtype).at[3].set(u[0]) - damping * ds - bias_force(p, s, ds)
    return jnp.concatenate([ds, jnp.linalg.solve(mass_matrix(p, s), tau)])


def center_of_mass(p: AcrobotParams, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Whole-body centre of mass (2,) [m] and its velocity (2,) [m/s]."""

    def com(s: jax.Array) -> jax.Array:
        return p.mass @ com_positions(p, s) / jnp.sum(p.mass)

    return jax.jvp(com, (y[:4],), (y[4:],))


def angular_momentum(p: AcrobotParams, y: jax.Array) -> jax.Array:
    """Angular momentum () [kg m^2/s] about the centre of mass, positive like the hinges.

    Conserved in flight whatever the elbow does (gravity acts at the centre of mass;
    the elbow torque is internal).  Joint armature (rotor inertia) is left out.
    """
    s, ds = y[:4], y[4:]
    pos, vel = jax.jvp(lambda ss: com_positions(p, ss), (s,), (ds,))
    c, v = center_of_mass(p, y)
    r, w = pos - c, vel - v
    # The hinges turn about -y: with x right and z up, L.(-y) = x vz - z vx per unit mass.
    orbital = jnp.sum(p.mass * (r[:, 0] * w[:, 1] - r[:, 1] * w[:, 0]))
    spin = p.inertia[0] * ds[2] + p.inertia[1] * (ds[2] + ds[3])
    return orbital + spin


def from_swing(x: jax.Array, pivot: jax.Array) -> jax.Array:
    """Flight state y (8,) at the release of a swing in state x (4,) [q1, q2, dq1, dq2]
    about a bar at ``pivot`` (2,) [m]: the pivot at rest, theta = q1."""
    zero = jnp.zeros(2, x.dtype)
    return jnp.concatenate([pivot, x[:2], zero, x[2:]])


def rollout(p: AcrobotParams, y0: jax.Array, u: jax.Array, dt: float) -> jax.Array:
    """States (K + 1, 8) from y0 under torques u (K, 1) held for dt [s] each (classic RK4)."""
    f = lambda y, uk: forward_dynamics(p, y, uk)  # noqa: E731

    def step(y, uk):
        k1 = f(y, uk)
        k2 = f(y + 0.5 * dt * k1, uk)
        k3 = f(y + 0.5 * dt * k2, uk)
        k4 = f(y + dt * k3, uk)
        y1 = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return y1, y1

    _, ys = jax.lax.scan(step, y0, u)
    return jnp.concatenate([y0[None], ys])
