"""A closed hand carries the whole robot by friction for 2 s (MuJoCo C; MJX: test_env.py).

No weld or equality constraint exists in the model (checked in test_model);
the robot hangs from hand A alone while it swings from the start posture
(hand B open), which loads the grip more than hanging still.
"""

from __future__ import annotations

import mujoco
import numpy as np

from brachx.control import grasp
from brachx.robot import mjcf, sim
from brachx.robot.config import default_robot

HOLD_S = 2.0
MAX_SLIP_M = 0.01


def _slip(rec) -> tuple[float, float]:
    g = np.asarray(rec["grasp"])
    return float(np.linalg.norm(g - g[0], axis=1).max()), float(np.ptp(np.asarray(rec["roll"])))


def _c_hold(m, qpos, seconds=HOLD_S):
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    n = int(round(seconds / m.opt.timestep))
    rec = sim.c_rollout(m, d, n, grasp.hold_policy(m), grasp.grasp_record(m))
    return rec, d


def test_closed_hand_holds_robot_in_mujoco_c(full_model, closed_qpos):
    rec, d = _c_hold(full_model, closed_qpos)
    slip, roll = _slip(rec)
    assert np.all(np.isfinite(d.qpos))
    assert slip < MAX_SLIP_M, f"grip slipped {slip * 1000:.1f} mm"
    assert roll < 0.3, f"hand rolled {roll:.2f} rad around the bar"
    # The arm really swung (the hold is dynamic) and the hand still touches its bar.
    q1 = d.qpos[mjcf.joint_qpos_index(full_model, "wrist_a")]
    assert abs(q1 - closed_qpos[mjcf.joint_qpos_index(full_model, "wrist_a")]) > 0.1
    bar = full_model.geom(f"bar{default_robot().first_bar}").id
    assert any(bar in (c.geom1, c.geom2) for c in d.contact[: d.ncon])


def test_weak_fingers_drop_the_robot(full_model):
    """Negative control: with 0.02 N m fingers the same test must fail (the robot falls)."""
    cfg = default_robot().replace(finger_torque_limit=0.02)
    m = mjcf.build_full_model(cfg)
    rec, _ = _c_hold(m, grasp.closed_start_qpos(cfg), seconds=1.0)
    slip, _ = _slip(rec)
    assert slip > 5 * MAX_SLIP_M


# The MJX side of the hold (the robot carried by friction through a swing, a hold and 1 s
# after the release) is tested in test_env.py, together with MJX-vs-C agreement.
