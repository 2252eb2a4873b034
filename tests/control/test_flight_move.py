"""A ricochetal move on the full model in MuJoCo C: the let-go, the flight with both hands
open and the friction catch of a bar beyond reach (``brachx.control.ricochet`` and the
brachiation controller's ``let_go``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from brachx.control import brachiation as br
from brachx.control import grasp
from brachx.control import ricochet as moves
from brachx.robot import mjcf
from brachx.robot.config import default_robot
from brachx.trajopt import ricochet

GAP = 0.75  # 1.25 x the reach l1 + l2


@pytest.fixture(scope="module")
def move():
    """The nominal robot's move over the gap, its wrists locked at the planned release
    (the reference solver, as :func:`brachx.trajopt.ricochet.plan_flights` iterates)."""
    pytest.importorskip("casadi", reason="needs casadi (pip install brachx[bench])")
    from brachx.trajopt import ricochet_ipopt

    cfg = default_robot()
    r = ricochet_ipopt.plan_flight(cfg, GAP)
    assert r["success"]
    prob = ricochet.make_problem(cfg, gap=GAP, locks=r["locks"], dtype=np.float32)
    sol = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), ricochet_ipopt.as_solution(r))
    return cfg, prob, sol


def test_the_reference_follows_the_swing_then_the_flight(move):
    _, prob, sol = move
    ref = moves.move_reference(prob, sol)
    t1, t2 = float(sol.t1), float(sol.t2)
    assert float(ref.t[-1]) == pytest.approx(t1 + t2, rel=1e-6)
    np.testing.assert_allclose(ref.x[0], sol.x1[0], atol=1e-6)
    np.testing.assert_allclose(ref.x[-1], sol.y2[-1][moves.FLIGHT_ANGLES], atol=1e-5)
    # across the release the angles and rates are continuous (theta = q1 at the release)
    k = int(np.searchsorted(np.asarray(ref.t), t1))
    assert np.max(np.abs(ref.x[k] - ref.x[k - 1])) < 0.15  # one 2 ms sample at <= 20 rad/s^2
    # the samples' derivatives are the phases' models: their angle rates integrate to the
    # angles (the rates' own derivatives jump at the release, where the pivot lets go)
    steps = np.diff(np.asarray(ref.t))
    angles = ref.x[:-1, :2] + 0.5 * (ref.dx[:-1, :2] + ref.dx[1:, :2]) * steps[:, None]
    np.testing.assert_allclose(angles, ref.x[1:, :2], atol=3e-3)  # the rule's own error


def test_gains_let_go_in_the_move_only(move):
    _, _, sol = move
    g = moves.move_gains(br.default_gains(), sol)
    assert float(g.let_go[0]) == pytest.approx(float(sol.t1) - moves.LET_GO_LEAD, abs=1e-6)
    assert np.isinf(float(g.let_go[1]))
    assert float(g.swing_time) == pytest.approx(float(sol.t1 + sol.t2), abs=1e-6)
    assert float(g.trigger_radius) == pytest.approx(moves.TRIGGER_RADIUS)


def test_the_robot_flies_catches_the_bar_beyond_reach_and_holds_it(move):
    cfg, prob, sol = move
    s = cfg.spacing
    bars = np.array([[-s, 1.6], [0.0, 1.6], [GAP, 1.6], [GAP + s, 1.6]])
    with pytest.raises(Exception, match="out of reach"):
        mjcf.build_full_model(cfg.replace(bar_count=4), bars)
    m = mjcf.build_full_model(cfg.replace(bar_count=4), bars, flight=True)
    g = moves.move_gains(br.default_gains(), sol)
    teacher = lambda q, dq: grasp.close_torques(q, dq, cfg.finger_torque_limit)  # noqa: E731
    hold_end = float(sol.t1 + sol.t2) + float(g.hold_time)
    n = int((hold_end + 1.0) / m.opt.timestep)
    policy = br.pd_swing(moves.move_reference(prob, sol), g)
    qs, phases = br.c_episode(
        m, policy, g, teacher, grasp.closed_start_qpos(cfg), n, cfg.first_bar + 1
    )
    assert np.all(np.isfinite(qs))
    d = mujoco.MjData(m)

    def grasp_points(i):
        d.qpos[:] = qs[i]
        mujoco.mj_kinematics(m, d)
        return d.site("grasp_a").xpos[[0, 2]], d.site("grasp_b").xpos[[0, 2]]

    trig = next(i for i, p in enumerate(phases) if p[3])
    a, _ = grasp_points(trig)
    assert np.linalg.norm(a - bars[1]) > 0.05, "hand A still on its bar: no flight"
    assert phases[-1][1] == 1 and phases[-1][2] == 1, "the move ended with hand B holding"
    # hand B on the target bar at the end of the hold and 1 s after hand A let go
    last_hold = max(i for i, p in enumerate(phases) if p[0] == br.HOLD and p[1] == 0)
    for i in (last_hold, n - 1):
        _, b = grasp_points(i)
        assert np.linalg.norm(b - bars[2]) < 0.02, f"step {i}: hand B {b} off its bar"


def test_the_controller_opens_the_holding_hand_at_let_go_only_in_its_swing():
    cfg = default_robot()
    m = mjcf.build_full_model(cfg)
    lay = br.layout(m)
    sites, bars = br.sites_and_bars(m)
    g = br.default_gains()._replace(let_go=jnp.array([0.2, jnp.inf], jnp.float32))
    d = mujoco.MjData(m)
    d.qpos[:] = grasp.closed_start_qpos(cfg)
    mujoco.mj_kinematics(m, d)
    gp = jnp.asarray(d.site_xpos[sites], jnp.float32)
    q, v = jnp.asarray(d.qpos, jnp.float32), jnp.zeros(m.nv, jnp.float32)
    teacher = lambda q_, dq: grasp.close_torques(q_, dq, cfg.finger_torque_limit)  # noqa: E731
    step = jax.jit(
        lambda cs: br.control(lay, g, teacher, cs, q, v, gp, bars, 0.002, jnp.float32(0.0))
    )
    fingers_a = lay.finger_act[0]
    before = br.initial_state(2)._replace(t_swing=jnp.float32(0.1))
    ctrl, cs = step(before)
    assert not bool(cs.flying) and np.all(np.asarray(ctrl)[fingers_a][1:3] > 0)  # gripping
    ctrl, cs = step(before._replace(t_swing=jnp.float32(0.2)))
    assert bool(cs.flying) and np.all(np.asarray(ctrl)[fingers_a][1:3] < 0)  # opening
    assert float(cs.wrist_lock) == pytest.approx(float(q[lay.wrist[0]]))
    later = before._replace(swing=jnp.int32(1), t_swing=jnp.float32(0.5))
    _, cs = step(later)
    assert not bool(cs.flying), "let_go[1] = inf: the next swing holds on"
