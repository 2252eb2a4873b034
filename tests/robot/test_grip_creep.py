"""The grip at the end of the arm (hand B) creeps round its bar where hand A's, at the root of
the tree, does not: MuJoCo's constraints leave out the J'(q) qdot part of a contact point's
acceleration, which is zero for the root hand and about omega^2 l for hand B.  The contact's
velocity feedback (2 / ``contact_timeconst``) pulls the error back; these tests hang the
robot from either hand, in states that are the same in the world with the hands exchanged,
and show the creep scaling with the time constant (docs/model.md, "Contacts")."""

from __future__ import annotations

import mujoco
import numpy as np

from brachx.control import brachiation as br
from brachx.control import grasp
from brachx.envs.episodes import LEGACY_CONTACT_TIMECONST
from brachx.robot import mjcf, servo
from brachx.robot.config import default_robot

HANG_S = 1.5  # [s]


def _link_angle(v: np.ndarray) -> float:
    """World angle about -y [rad] of a link pointing along ``v`` (x, z) (0: hanging down)."""
    return float(np.arctan2(v[0], -v[1]))


def _points(m: mujoco.MjModel, lay: br.Layout, q: np.ndarray):
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    pa, pb = (d.site(s).xpos[[0, 2]].copy() for s in ("grasp_a", "grasp_b"))
    elbow = d.body("link2").xpos[[0, 2]].copy()
    tilt = np.asarray(br.holding_frame(lay, d.qpos, d.qvel, 0)[2])
    return pa, elbow, pb, tilt


def exchanged(m: mujoco.MjModel, lay: br.Layout, q: np.ndarray) -> np.ndarray:
    """qpos of the same robot in the world with the hands' roles exchanged (hand B where hand
    A was, with A's fingers, and so on); the same state for equal links and masses."""
    pa, elbow, pb, tilt = _points(m, lay, q)
    phi1, phi2 = _link_angle(elbow - pb), _link_angle(pa - elbow)
    out = q.copy()
    out[lay.root[:2]] = pb - m.body("hand_a").pos[[0, 2]]
    out[lay.root[2]] = tilt[1]
    out[lay.wrist[0]] = phi1 - tilt[1]
    out[lay.elbow] = phi2 - phi1
    out[lay.wrist[1]] = tilt[0] - phi2 - np.pi
    out[lay.finger_q[0]], out[lay.finger_q[1]] = q[lay.finger_q[1]], q[lay.finger_q[0]]
    return out


def hang_roll(timeconst: float, hand: int) -> float:
    """|roll| [deg] of the holding hand ``hand`` (0 A, 1 B) after ``HANG_S`` of a passive
    swing from the start posture (elbow held by PD, wrists free, the other hand open)."""
    cfg = default_robot().replace(contact_timeconst=timeconst)
    m = mjcf.build_full_model(cfg)
    lay = br.layout(m)
    q0 = np.asarray(grasp.closed_start_qpos(cfg))
    if hand == 1:
        q0 = exchanged(m, lay, q0)
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    mujoco.mj_forward(m, d)
    e0 = d.qpos[lay.elbow]
    tilt0 = float(br.holding_frame(lay, d.qpos, d.qvel, hand)[2][hand])
    lim = cfg.finger_torque_limit
    for _ in range(int(round(HANG_S / m.opt.timestep))):
        fq, fd = d.qpos[lay.finger_q], d.qvel[lay.finger_d]
        u = np.zeros(m.nu)
        u[lay.finger_act[hand]] = grasp.close_torques(fq[hand], fd[hand], lim)
        u[lay.finger_act[1 - hand]] = grasp.open_torques(fq[1 - hand], fd[1 - hand], lim)
        u[lay.act_elbow] = servo.pd_law(
            br.PD_KP, br.PD_KD, e0, d.qpos[lay.elbow], 0.0, d.qvel[lay.elbow_d],
            cfg.elbow_torque_limit,
        )  # fmt: skip
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
    tilt = float(br.holding_frame(lay, d.qpos, d.qvel, hand)[2][hand])
    return abs(np.degrees(tilt - tilt0))


def test_exchanged_state_is_the_same_robot_in_the_world():
    cfg = default_robot()
    m = mjcf.build_full_model(cfg)
    lay = br.layout(m)
    q = np.asarray(grasp.closed_start_qpos(cfg))
    pa, elbow, pb, tilt = _points(m, lay, q)
    pa2, elbow2, pb2, tilt2 = _points(m, lay, exchanged(m, lay, q))
    np.testing.assert_allclose(pa2, pb, atol=1e-12)
    np.testing.assert_allclose(pb2, pa, atol=1e-12)
    np.testing.assert_allclose(elbow2, elbow, atol=1e-12)
    np.testing.assert_allclose(tilt2, tilt[::-1], atol=1e-6)  # float32 tilts


def test_hand_b_creeps_in_proportion_to_the_contact_time_constant():
    """The error the feedback leaves is about J'qdot x timeconst / 2: 2.5x less creep at 4 ms
    than at 10 ms, predicted; the root hand barely turns at either."""
    old, new = LEGACY_CONTACT_TIMECONST, default_robot().contact_timeconst
    a_old, b_old = hang_roll(old, 0), hang_roll(old, 1)
    a_new, b_new = hang_roll(new, 0), hang_roll(new, 1)
    print(f"roll [deg] at {old} s: A {a_old:.2f}, B {b_old:.2f}")
    print(f"roll [deg] at {new} s: A {a_new:.2f}, B {b_new:.2f}")
    assert max(a_old, a_new) < 6.0, (a_old, a_new)
    assert b_old > 3 * a_old, (b_old, a_old)  # the creep of the 10 ms contacts of earlier runs
    assert b_new < 0.6 * b_old, (b_new, b_old)
