"""The handover of the brachiation controller: timed (the paper's, the default) or secure
(the old hand waits for the new grip to be seated), on the state machine alone."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import pytest

from brachx.control import brachiation as br
from brachx.control import grasp, pd
from brachx.robot import mjcf

DT = 0.002


@pytest.fixture(scope="module")
def machine():
    m = mjcf.build_full_model()
    lay = br.layout(m)
    qpos = jnp.asarray(m.key_qpos[0], jnp.float32)
    qvel = jnp.zeros(m.nv)
    bars = jnp.asarray([[0.0, 1.6], [0.4, 1.6], [0.8, 1.6]])
    close = lambda q, dq: grasp.close_torques(q, dq, 1.2)  # noqa: E731

    @functools.partial(jax.jit, static_argnums=1)
    def release_time(g, offset_of_t):
        """Seconds into the hold at which the old hand starts to let go, with the new hand's
        grasp point ``offset_of_t(t)`` [m] from its bar (hand B catching bar 2)."""
        cs0 = br.initial_state(2)._replace(phase=jnp.int32(br.HOLD), triggered=jnp.array(True))

        def step(cs, k):
            t = k * DT
            gp = jnp.stack([jnp.array([0.4, 0.0, 1.6]), jnp.array([0.8 + offset_of_t(t), 0, 1.6])])
            _, nxt = br.control(lay, g, close, cs, qpos, qvel, gp, bars, DT, jnp.float32(0.0))
            return nxt, (nxt.phase == br.RELEASE) & (cs.phase == br.HOLD)

        _, rel = jax.lax.scan(step, cs0, jnp.arange(1500))
        return jnp.argmax(rel) * DT

    return release_time


def test_the_timed_handover_lets_go_after_hold_time_whatever_the_grip(machine):
    g = br.default_gains()._replace(hold_time=jnp.float32(0.5))
    assert float(machine(g, lambda t: 0.05)) == pytest.approx(0.5, abs=2 * DT)


def test_a_secure_handover_waits_for_a_seated_grip_and_gives_up_after_its_wait(machine):
    g = br.default_gains()._replace(
        hold_time=jnp.float32(0.5),
        secure_offset=jnp.float32(0.02),
        secure_time=jnp.float32(0.1),
        secure_wait=jnp.float32(0.8),
    )
    # seated all along: released at hold_time
    assert float(machine(g, lambda t: 0.0)) == pytest.approx(0.5, abs=2 * DT)
    # seated from 0.9 s on: released 0.1 s later
    late = lambda t: jnp.where(t < 0.9, 0.05, 0.0)  # noqa: E731
    assert float(machine(g, late)) == pytest.approx(1.0, abs=2 * DT)
    # never seated: released after hold_time + secure_wait
    assert float(machine(g, lambda t: 0.05)) == pytest.approx(1.3, abs=2 * DT)
    # a grip that comes loose restarts the count
    flicker = lambda t: jnp.where((t > 0.45) & (t < 0.48), 0.05, 0.0)  # noqa: E731
    assert float(machine(g, flicker)) == pytest.approx(0.58, abs=2 * DT)


def test_the_pd_trackers_hold_with_their_own_stiffness_once_the_swing_has_ended():
    ref = pd.load_reference()
    g = br.default_gains()._replace(hold_kp=jnp.float32(0.0))
    policy = br.pd_swing(ref, g)
    obs = jnp.array([0.9, 0.1, 1.0, 0.5, -2.0])  # past the plan, q2 off its final angle
    swing = br.initial_state(2)
    hold = swing._replace(phase=jnp.int32(br.HOLD))
    release = swing._replace(phase=jnp.int32(br.RELEASE))
    # in the swing: Eq. (7) on the plan's final pose; in HOLD and RELEASE: damping alone
    tracked = pd.elbow_command(ref, g, g.elbow_limit, obs[0], obs[1:3], obs[3:5])[0]
    assert float(policy(obs, swing)) == pytest.approx(float(tracked))
    assert abs(float(tracked) - float(g.kd) * 2.0) > 1.0  # the stiffness term is there
    for cs in (hold, release):
        assert float(policy(obs, cs)) == pytest.approx(float(g.kd) * 2.0)
    # the default keeps the paper's hold: the same law in every phase
    paper = br.pd_swing(ref, br.default_gains())
    assert float(paper(obs, hold)) == pytest.approx(float(paper(obs, swing)))


@pytest.mark.parametrize("holding", [0, 1])
def test_the_roll_servo_brakes_a_rolling_holding_hand_and_is_passive_when_off(holding):
    """The holding wrist gives no torque with roll gains 0 (the paper's passive wrist); with
    roll damping it decelerates that hand's world roll (MuJoCo's own accelerations of the
    full model, both holding hands), and it pushes no harder than the wrist motor can."""
    import mujoco
    import numpy as np

    m = mjcf.build_full_model()
    lay = br.layout(m)
    d = mujoco.MjData(m)
    d.qpos[:] = m.key_qpos[0]
    # the holding hand rolls at 1.5 rad/s in the world; the links do not turn
    if holding == 0:  # hand A is the root body: tilt = root angle, link 1 = root + wrist_a
        d.qvel[lay.root[2]], d.qvel[lay.wrist_d[0]] = 1.5, -1.5
    else:  # hand B's tilt = link 2 + pi + wrist_b
        d.qvel[lay.wrist_d[1]] = 1.5
    mujoco.mj_forward(m, d)
    close = lambda q, dq: grasp.close_torques(q, dq, 1.2)  # noqa: E731
    cs = br.initial_state(2)._replace(holding=jnp.int32(holding))
    gp = jnp.asarray(d.site_xpos[[m.site("grasp_a").id, m.site("grasp_b").id]], jnp.float32)
    bars = jnp.asarray([[0.0, 1.6], [0.4, 1.6], [0.8, 1.6]])
    qpos, qvel = jnp.asarray(d.qpos, jnp.float32), jnp.asarray(d.qvel, jnp.float32)

    def roll_rate_change(g):
        ctrl, _ = br.control(lay, g, close, cs, qpos, qvel, gp, bars, DT, jnp.float32(0.0))
        wrist = np.asarray(ctrl)[lay.act_wrist[holding]]
        d.ctrl[:] = 0.0
        d.ctrl[lay.act_wrist[holding]] = wrist
        mujoco.mj_forward(m, d)
        _, _, _, dtilt = br.holding_frame(lay, qpos, jnp.asarray(d.qacc, jnp.float32), cs.holding)
        return wrist, float(dtilt[holding])  # the hand's roll acceleration [rad/s^2]

    off, acc_off = roll_rate_change(br.default_gains())
    assert off == 0.0
    on, acc_on = roll_rate_change(br.default_gains()._replace(roll_kd=jnp.float32(0.5)))
    assert abs(on) == pytest.approx(0.75, rel=1e-5)  # kd x the roll rate
    assert acc_on < acc_off  # the roll is braked
    wild, _ = roll_rate_change(br.default_gains()._replace(roll_kd=jnp.float32(100.0)))
    assert abs(wild) <= m.actuator_ctrlrange[lay.act_wrist[holding], 1] + 1e-6
