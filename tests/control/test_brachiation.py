"""Multi-swing brachiation in MuJoCo C with the PD swing controller and the scripted grasp,
and the holding frame the swing controllers read."""

from __future__ import annotations

import mujoco
import numpy as np

from brachx.control import brachiation, grasp, pd
from brachx.robot import mjcf
from brachx.robot.config import default_robot


def test_two_consecutive_swings_catch_their_bars():
    cfg = default_robot().replace(bar_count=7)
    m = mjcf.build_full_model(cfg)
    ref = pd.load_reference()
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
    bars = mjcf.bar_positions(cfg)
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
    # The root turns a full circle every two swings; the holding frame must not show it, or a
    # policy that reads q1 sees a new angle on swing 3 (GAIL's second catch slipped so).
    lay = brachiation.layout(m)
    start = {}
    for i, (_, swing, holding, _) in enumerate(phases):
        start.setdefault(swing, (i, holding))
    i2, h2 = start[2]
    assert h2 == 0
    q_first, _, _, _ = brachiation.holding_frame(lay, qs[0], np.zeros(m.nv), 0)
    q_third, _, _, _ = brachiation.holding_frame(lay, qs[i2], np.zeros(m.nv), 0)
    assert abs(float(q_third[0] - q_first[0])) < 0.1, (q_first, q_third)


def test_holding_frame_ignores_full_turns_of_the_root():
    m = mjcf.build_full_model(default_robot())
    lay = brachiation.layout(m)
    qpos = grasp.closed_start_qpos(default_robot())
    turned = qpos.copy()
    turned[lay.root[2]] += 2 * np.pi
    for holding in (0, 1):
        q, _, tilt, _ = brachiation.holding_frame(lay, qpos, np.zeros(m.nv), holding)
        q2, _, tilt2, _ = brachiation.holding_frame(lay, turned, np.zeros(m.nv), holding)
        np.testing.assert_allclose(np.asarray(q2), np.asarray(q), atol=1e-5)
        np.testing.assert_allclose(np.asarray(tilt2), np.asarray(tilt), atol=1e-5)
        assert -np.pi <= float(q[0]) < np.pi
