"""Scripted hook grasp of one hand: the closing synergy and the closed posture.

The teacher is a saturated PD law towards a hook (wrap) posture: index,
middle and ring flex all three flexion joints towards their upper limits
while abduction is held at zero; the thumb is parked at its rest posture,
out of the way of the bar.  With the PD gains high enough that the flexion
joints saturate, each finger presses with the torque limit until the bar
blocks it, so the hand conforms to any bar radius it can wrap.

Joint order (16,) is ``brachx.robot.hand.finger_joint_names``: ff j0-j3, mf j0-j3,
rf j0-j3, th j0-j3.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from brachx.robot import hand, mjcf, servo
from brachx.robot.config import RobotConfig, default_robot

# Target of the closing synergy [rad] (16,).
HOOK_TARGET = np.array([0.0, 1.61, 1.709, 1.618] * 3 + [0.263, 0.0, 0.0, 0.0])
# Open hand [rad] (16,): straight fingers, thumb at rest.
OPEN_TARGET = np.array([0.0] * 12 + [0.263, 0.0, 0.0, 0.0])
KP = 4.0  # [N m / rad]
KD = 0.05  # [N m s / rad]
CLOSE_TIME = 0.8  # the hand closes on its bar for this long, the robot held [s]


def pd_torques(
    q: jax.Array, dq: jax.Array, target: jax.Array, limit: float | jax.Array
) -> jax.Array:
    """Saturated PD torques (16,) [N m] towards ``target`` (16,) [rad] at rest
    (:func:`brachx.robot.servo.pd_law`; NumPy in, NumPy out for MuJoCo C loops)."""
    return servo.pd_law(KP, KD, target, q, 0.0, dq, limit)


def close_torques(q: jax.Array, dq: jax.Array, limit: float | jax.Array) -> jax.Array:
    """Teacher torques (16,) [N m] of the hook grasp for hand joint state q, dq (16,)."""
    return pd_torques(q, dq, HOOK_TARGET.astype(q.dtype), limit)


def open_torques(q: jax.Array, dq: jax.Array, limit: float | jax.Array) -> jax.Array:
    """Torques (16,) [N m] that open the hand."""
    return pd_torques(q, dq, OPEN_TARGET.astype(q.dtype), limit)


def hand_indices(m: mujoco.MjModel, prefix: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """qpos addresses, dof addresses and actuator ids (each (16,)) of one hand."""
    names = hand.finger_joint_names(prefix)
    qadr = np.array([mjcf.joint_qpos_index(m, n) for n in names])
    dadr = np.array([mjcf.joint_dof_index(m, n) for n in names])
    act = np.array([m.actuator(n).id for n in names])
    return qadr, dadr, act


def closed_start_qpos(cfg: RobotConfig | None = None, close_time: float = CLOSE_TIME) -> np.ndarray:
    """Full-model qpos (nq,) of keyframe ``start`` with hand A closed on its bar.

    Hand A is held still (root joints removed) while the teacher closes it for
    ``close_time`` [s] in MuJoCo C; hand B stays open.  The returned posture
    is the state from which the hold tests and episodes start.
    """
    cfg = cfg or default_robot()
    full = mjcf.build_full_model(cfg)
    fixed = mjcf.held_spec(cfg).compile()
    d_full = mujoco.MjData(full)
    mujoco.mj_resetDataKeyframe(full, d_full, full.key("start").id)
    d = mujoco.MjData(fixed)
    d.qpos[:] = d_full.qpos[3:]
    qa, da, aa = hand_indices(fixed, "a_")
    qb, db, ab = hand_indices(fixed, "b_")
    arm = [mjcf.joint_qpos_index(fixed, n) for n in mjcf.ARM_JOINTS]
    arm_d = [mjcf.joint_dof_index(fixed, n) for n in mjcf.ARM_JOINTS]
    arm0 = d.qpos[arm].copy()
    for _ in range(int(round(close_time / fixed.opt.timestep))):
        d.ctrl[aa] = close_torques(d.qpos[qa], d.qvel[da], cfg.finger_torque_limit)
        d.ctrl[ab] = open_torques(d.qpos[qb], d.qvel[db], cfg.finger_torque_limit)
        mujoco.mj_step(fixed, d)
        d.qpos[arm] = arm0  # keep the arm in the start posture while the hand closes
        d.qvel[arm_d] = 0.0
    qpos = d_full.qpos.copy()
    qpos[3:] = d.qpos
    return qpos


def hold_policy(m: mujoco.MjModel, holding: str = "a_", limit: float | None = None):
    """Controller that closes hand ``holding`` and opens the other; arm passive.

    Returns ``policy(model, data) -> ctrl (nu,)`` usable with MuJoCo C data
    and with MJX data (see :mod:`brachx.robot.sim`).
    """
    other = "b_" if holding == "a_" else "a_"
    qh, dh, ah = hand_indices(m, holding)
    qo, do, ao = hand_indices(m, other)
    lim = float(m.actuator_ctrlrange[int(ah[0]), 1]) if limit is None else limit
    nu = m.nu

    def policy(_, d):
        if isinstance(d, mujoco.MjData):  # MuJoCo C: plain NumPy, no dispatch cost
            ctrl = np.zeros(nu)
            ctrl[ah] = close_torques(d.qpos[qh], d.qvel[dh], lim)
            ctrl[ao] = open_torques(d.qpos[qo], d.qvel[do], lim)
            return ctrl
        ctrl = jnp.zeros(nu, d.qpos.dtype)
        ctrl = ctrl.at[ah].set(close_torques(d.qpos[qh], d.qvel[dh], lim))
        return ctrl.at[ao].set(open_torques(d.qpos[qo], d.qvel[do], lim))

    return policy


def grasp_record(m: mujoco.MjModel, holding: str = "a_"):
    """Recorder of the holding hand's grasp point (3,) [m] and roll angle () [rad].

    The roll angle is the hand's rotation about the bar (world -y), read from
    its body frame; slip around the bar is its change.
    """
    site = m.site("grasp_" + holding[0]).id
    body = m.body("hand_" + holding[0]).id

    def record(_, d):
        if isinstance(d, mujoco.MjData):
            xmat = d.xmat[body].reshape(3, 3)
            return {"grasp": d.site_xpos[site].copy(), "roll": np.arctan2(xmat[0, 2], xmat[2, 2])}
        xmat = d.xmat[body]
        # Rotation about -y takes the body z axis (0, 0, 1) to (sin a, 0, cos a).
        return {"grasp": d.site_xpos[site], "roll": jnp.arctan2(xmat[0, 2], xmat[2, 2])}

    return record
