"""Swing trackers: Eq. (7) with the plan's feedforward torque, and time-varying LQR
(brachx.control.pd, brachx.control.lqr), run in the MuJoCo swing model (the MJCF's two-link
robot, simulated by MuJoCo rather than by the JAX dynamics the gains were computed on)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from brachx import trajopt
from brachx.control import brachiation as br
from brachx.control import lqr, pd, plans
from brachx.robot import course, servo, swing_model
from brachx.robot.config import default_robot
from brachx.robot.perturb import start_angles


def test_feedforward_adds_the_plans_torque_before_the_clip():
    ref = pd.load_reference()
    g = br.default_gains()
    t, q, dq = jnp.float32(0.3), ref.x[10, :2] + 0.1, ref.x[10, 2:]
    x_des, u_des = pd.reference_at(ref, t)
    plain = pd.elbow_command(ref, g, jnp.inf, t, q, dq)
    fed = pd.elbow_command(ref, g, jnp.inf, t, q, dq, 1.0)
    np.testing.assert_allclose(fed - plain, u_des, rtol=1e-5)
    clipped = pd.elbow_command(ref, g, jnp.float32(0.5), t, q, dq, 1.0)
    assert abs(float(clipped[0])) <= 0.5
    # past the plan (the hold, both hands on bars) Eq. (7) alone holds the final pose
    late = ref.t[-1] + 0.2
    np.testing.assert_array_equal(
        pd.elbow_command(ref, g, jnp.inf, late, q, dq, 1.0),
        pd.elbow_command(ref, g, jnp.inf, late, q, dq),
    )


@pytest.fixture(scope="module")
def short_gap():
    """A course swing from the row's start posture to a 0.32 m gap 0.06 m up: its plan and
    LQR tracker, as the course job makes them."""
    cfg = default_robot()
    bars = course.row_course(cfg, 1)
    bars[2] = bars[1] + np.array([0.32, 0.06])
    q0 = start_angles(cfg)
    refs, conv, _ = plans.course_references([cfg], q0[None], bars[None], 1)
    assert conv.all()
    # the course job compiles its PD rollout from nominal plans of the same types
    stand_in = plans.nominal_references(pd.load_reference(), 1, 1)
    assert jax.tree.structure(stand_in) == jax.tree.structure(refs)
    assert [jax.typeof(a) for a in jax.tree.leaves(stand_in)] == [
        jax.typeof(a) for a in jax.tree.leaves(refs)
    ]
    trs = plans.course_trackers([cfg], q0[None], bars[None], refs)
    assert trs.k.shape == (1, 1, trajopt.DEFAULT_NUM_NODES, 4)
    tr = jax.tree.map(lambda a: a[0, 0], trs)
    return cfg, tr


def _track(cfg, tr, mode: str, kick: np.ndarray) -> float:
    """Largest |q - q_plan| [rad] at the plan's end, tracked in MuJoCo from the plan's start
    plus ``kick`` (4,)."""
    m = swing_model.build_swing_model(cfg, "servo")
    g = br.default_gains()
    limit = float(g.elbow_limit)
    ref, trk = tr.ref, tr
    if mode == "lqr":
        cmd = jax.jit(lambda t, q, dq: lqr.elbow_command(trk, g, limit, t, q, dq))
    else:
        ff = 1.0 if mode == "ff" else 0.0
        cmd = jax.jit(lambda t, q, dq: pd.elbow_command(ref, g, limit, t, q, dq, ff))
    d = mujoco.MjData(m)
    x0 = np.asarray(tr.ref.x[0]) + kick
    d.qpos[:2], d.qvel[:2] = x0[:2], x0[2:]
    mujoco.mj_forward(m, d)
    ctl = jax.jit(servo.controls)  # the elbow, and the swinging hand's wrist servo
    steps = int(round(float(tr.ref.t[-1]) / m.opt.timestep))
    for _ in range(steps):
        q = jnp.asarray(d.qpos[:2], jnp.float32)
        dq = jnp.asarray(d.qvel[:2], jnp.float32)
        u = cmd(jnp.float32(d.time), q, dq)
        d.ctrl[:] = np.asarray(
            ctl(jnp.asarray(d.qpos), jnp.asarray(d.qvel), u, jnp.float32(d.time))
        )
        mujoco.mj_step(m, d)
    return float(np.abs(d.qpos[:2] - np.asarray(tr.ref.x[-1, :2])).max())


def test_lqr_gains_are_finite_and_feed_back_every_state(short_gap):
    _, tr = short_gap
    k = np.asarray(tr.k)
    assert k.shape == (trajopt.DEFAULT_NUM_NODES, 4) and np.isfinite(k).all()
    assert (np.abs(k).max(axis=0) > 0.1).all()


@pytest.mark.parametrize("kick", [(0.05, 0.0, 0.0, 0.0), (0.0, 0.0, 0.3, 0.0)])
def test_lqr_brings_a_kicked_swing_back_to_its_plan_where_pd_does_not(short_gap, kick):
    cfg, tr = short_gap
    kick = np.array(kick)
    e_lqr = _track(cfg, tr, "lqr", kick)
    e_pd = _track(cfg, tr, "pd", kick)
    assert e_lqr < 0.02, e_lqr
    assert e_lqr < 0.5 * e_pd, (e_lqr, e_pd)


def test_feedforward_follows_an_unkicked_plan_closer_than_pd(short_gap):
    # measured: 0.037 rad against 0.049 (the MuJoCo swing model is not the JAX one)
    cfg, tr = short_gap
    e_ff = _track(cfg, tr, "ff", np.zeros(4))
    e_pd = _track(cfg, tr, "pd", np.zeros(4))
    assert e_ff < e_pd, (e_ff, e_pd)


def test_the_course_lqr_policy_tracks_the_current_swing_and_holds_like_pd(short_gap):
    _, tr = short_gap
    g = br.default_gains()._replace(hold_kp=jnp.float32(0.0))
    two = jax.tree.map(lambda a: jnp.stack([a, a + 0.5 * (a != 0)]), tr)  # two "swings"
    policy = plans.course_lqr_policy(g)
    obs = jnp.array([0.4, 0.2, 0.3, 1.0, -1.0])
    cs = br.initial_state(2)
    for k in (0, 1, 5):  # past the last swing: the last plan
        trk = jax.tree.map(lambda a, k=k: a[min(k, 1)], two)
        want = lqr.elbow_command(trk, g, g.elbow_limit, obs[0], obs[1:3], obs[3:5])[0]
        got = policy(two, obs, cs._replace(swing=jnp.int32(k)))
        assert float(got) == pytest.approx(float(want))
    hold = policy(two, obs, cs._replace(phase=jnp.int32(br.HOLD)))
    assert float(hold) == pytest.approx(float(g.kd) * 1.0)  # damping alone with hold_kp 0
