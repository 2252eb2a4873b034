"""Multi-swing brachiation in MuJoCo C with the PD swing controller and the scripted grasp.

Work in progress towards issue 4: the MJX batch version, the learned grasp
controller and the per-swing metrics inside the rollout come next.
"""

from __future__ import annotations

import mujoco
import numpy as np

from brachx import brachiation, grasp, model
from brachx.config import default_robot


def test_two_consecutive_swings_catch_their_bars():
    cfg = default_robot().replace(bar_count=7)
    m = model.build_full_model(cfg)
    ref = brachiation.load_reference()
    gains = brachiation.default_gains()
    teacher = lambda q, dq: grasp.close_torques(q, dq, cfg.finger_torque_limit)  # noqa: E731
    seconds = 2 * (float(ref.t[-1]) + 1.0) + 1.0
    n = int(seconds / m.opt.timestep)
    qs, phases = brachiation.c_episode(
        m,
        brachiation.pd_swing(ref, gains),
        gains,
        teacher,
        grasp.closed_start_qpos(cfg),
        n,
        cfg.first_bar + 1,
    )
    assert np.all(np.isfinite(qs))
    assert max(p[1] for p in phases) >= 2, "both swings should finish and a third begin"
    bars = model.bar_positions(cfg)
    d = mujoco.MjData(m)
    last_hold = {}
    for i, (phase, swing, _, _) in enumerate(phases):
        if phase == brachiation.HOLD:
            last_hold[swing] = i
    assert {0, 1} <= set(last_hold)
    for swing in (0, 1):
        i = last_hold[swing]
        d.qpos[:] = qs[i]
        mujoco.mj_kinematics(m, d)
        site = "grasp_b" if swing % 2 == 0 else "grasp_a"
        err = np.linalg.norm(d.site(site).xpos[[0, 2]] - bars[cfg.first_bar + 1 + swing])
        assert err < 0.01, f"swing {swing}: hand {err * 1000:.1f} mm from its bar"
    # Over 1 s after the second release, hand A still holds the bar it caught in swing 1.
    d.qpos[:] = qs[-1]
    mujoco.mj_kinematics(m, d)
    err = np.linalg.norm(d.site("grasp_a").xpos[[0, 2]] - bars[cfg.first_bar + 2])
    assert err < 0.01
