"""Servo laws of the robot's joints, pure and traceable: one saturated PD law for every joint
controller, the swinging wrist's tilt servo and its release motion, and the swing model's
controls.

:func:`pd_law` is the one PD law in brachx::

    tau = clip(kp (q_des - q) + kd (dq_des - dq), -limit, limit)

It is paper Eq. (7) on the elbow (:mod:`brachx.control.pd`), the finger synergy of the
scripted grasp (:mod:`brachx.control.grasp`) and the wrist servo below.  NumPy in, NumPy
out (for MuJoCo C loops); JAX arrays or tracers otherwise.

The swinging wrist keeps its hand at a world tilt target (0 = upright, fingers up).  Right
after a release the target tilts the hand forward (+x, away from the bar it left) and back
to upright over the first part of the swing (:func:`release_tilt`), so that its palm and
fingers clear the bar instead of striking it: measured in the full model on the nominal
robot, the impulse from the old bar is 1.89 N s without it and 0.26 N s with it.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from brachx.robot.config import RobotConfig

WRIST_KP = 20.0  # tilt servo stiffness [N m/rad]
WRIST_KD = 0.5  # tilt servo damping [N m s/rad]
WRIST_LIMIT = RobotConfig.wrist_torque_limit  # the wrist motor's limit [N m]
RELEASE_TILT_DEG = 30.0  # forward tilt of the released hand [deg]
RELEASE_TILT = math.radians(RELEASE_TILT_DEG)  # [rad]
RELEASE_RAMP = 0.05  # the tilt ramps up over this [s]
RELEASE_HOLD = 0.15  # is held until this [s]
RELEASE_END = 0.3  # and is back to 0 at this time into the swing [s]


def pd_law(kp, kd, q_des, q, dq_des, dq, limit):
    """Saturated PD torque [N m] (any shape): ``clip(kp (q_des - q) + kd (dq_des - dq))``
    to ``[-limit, limit]``.  NumPy when every array input is NumPy, JAX otherwise."""
    xp = jnp if any(isinstance(v, jax.Array) for v in (kp, kd, q_des, q, dq_des, dq)) else np
    return xp.clip(kp * (q_des - q) + kd * (dq_des - dq), -limit, limit)


def wrap_angle(a: jax.Array) -> jax.Array:
    """Angle(s) [rad] wrapped to [-pi, pi)."""
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def wrist_servo(
    tilt: jax.Array,
    rate: jax.Array,
    target: jax.Array,
    kp: jax.Array | float = WRIST_KP,
    kd: jax.Array | float = WRIST_KD,
) -> jax.Array:
    """Swinging-wrist torque [N m] driving the hand's world tilt [rad] (rate [rad/s]) to
    ``target``: :func:`pd_law` with zero target rate, clipped to +-WRIST_LIMIT (the law of the
    full model's controller and of the servo swing model)."""
    return pd_law(kp, kd, target, tilt, 0.0, rate, WRIST_LIMIT)


def release_tilt(
    t: jax.Array,
    tilt: float = RELEASE_TILT,
    ramp: float = RELEASE_RAMP,
    hold: float = RELEASE_HOLD,
    end: float = RELEASE_END,
) -> jax.Array:
    """Tilt target [rad] of the swinging hand at time ``t`` [s] into the swing."""
    up = jnp.clip(t / ramp, 0.0, 1.0)
    down = jnp.clip((end - t) / (end - hold), 0.0, 1.0)
    return tilt * jnp.minimum(up, down)


def full_state(nq: int, q: jax.Array, dq: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(qpos, qvel) of a swing model with ``nq`` positions from the arm state q, dq (2,).

    The ``"servo"`` model's wrist (nq = 3) starts with hand B upright and not turning.
    """
    if nq == 2:
        return q, dq
    q3 = wrap_angle(-jnp.pi - (q[0] + q[1]))
    return jnp.concatenate([q, q3[None]]), jnp.concatenate([dq, -(dq[0] + dq[1])[None]])


def controls(qpos: jax.Array, qvel: jax.Array, elbow: jax.Array, t: jax.Array) -> jax.Array:
    """ctrl of a swing model: the elbow torque (1,) [N m], plus for nq = 3 the wrist servo
    (tracking :func:`release_tilt` at time ``t`` [s] into the swing)."""
    if qpos.shape[-1] == 2:
        return elbow
    tilt = wrap_angle(qpos[0] + qpos[1] + qpos[2] + jnp.pi)
    servo = wrist_servo(tilt, qvel[0] + qvel[1] + qvel[2], release_tilt(t))
    return jnp.concatenate([elbow, servo[None].astype(elbow.dtype)])
