"""The handover of the brachiation controller: timed (the paper's, the default) or secure
(the old hand waits for the new grip to be seated), on the state machine alone."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import pytest

from brachx.control import brachiation as br
from brachx.control import grasp, pd
from brachx.robot import mjcf, servo

DT = 0.002


@pytest.fixture(scope="module")
def hold():
    m = mjcf.build_full_model()
    lay = br.layout(m)
    qpos = jnp.asarray(m.key_qpos[0], jnp.float32)
    qvel = jnp.zeros(m.nv)
    bars = jnp.asarray([[0.0, 1.6], [0.4, 1.6], [0.8, 1.6]])
    close = lambda q, dq: grasp.close_torques(q, dq, 1.2)  # noqa: E731

    @functools.partial(jax.jit, static_argnums=1)
    def hold(g, offset_of_t):
        """The hold step by step, with the new hand's grasp point ``offset_of_t(t)`` [m]
        from its bar (hand B catching bar 2): the seconds into the hold at which the old
        hand starts to let go, and per step whether hand B's fingers open, whether a
        re-grasp is under way and whether this step re-closed hand B."""
        cs0 = br.initial_state(2)._replace(phase=jnp.int32(br.HOLD), triggered=jnp.array(True))
        fb = jnp.asarray(lay.finger_q[1]), jnp.asarray(lay.finger_d[1])
        opening = grasp.open_torques(qpos[fb[0]], qvel[fb[1]], g.finger_limit)

        def step(cs, k):
            t = k * DT
            gp = jnp.stack([jnp.array([0.4, 0.0, 1.6]), jnp.array([0.8 + offset_of_t(t), 0, 1.6])])
            ctrl, nxt = br.control(lay, g, close, cs, qpos, qvel, gp, bars, DT, jnp.float32(0.0))
            opened = jnp.allclose(ctrl[jnp.asarray(lay.finger_act[1])], opening)
            let_go = (nxt.phase == br.RELEASE) & (cs.phase == br.HOLD)
            return nxt, (let_go, opened, br.regrasping(g, cs), br.reclosed(cs, nxt))

        _, (rel, opened, regrasping, reclosed) = jax.lax.scan(step, cs0, jnp.arange(1500))
        return jnp.argmax(rel) * DT, opened, regrasping, reclosed

    return hold


@pytest.fixture(scope="module")
def machine(hold):
    return lambda g, offset_of_t: hold(g, offset_of_t)[0]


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


def test_a_regrasp_reopens_an_unseated_grip_recloses_it_and_holds_again(hold):
    """Past hold_time a grip that is not seated opens for regrasp_open and closes again; the
    hold starts again at the re-close; after the last try the secure wait applies; a seated
    grip, or a re-grasp without the secure handover, never opens."""
    import numpy as np

    g = br.default_gains()._replace(
        hold_time=jnp.float32(0.5),
        secure_offset=jnp.float32(0.02),
        secure_time=jnp.float32(0.1),
        secure_wait=jnp.float32(0.8),
        regrasp_open=jnp.float32(0.1),
        regrasp_tries=jnp.float32(1),
    )
    t = np.arange(1500) * DT
    # never seated: open over [0.5, 0.6) s, re-closed at 0.6 s, the elbow stiff until 0.7 s;
    # then a whole hold and the secure wait: released at 0.6 + 0.5 + 0.8 s
    rel, opened, regrasping, reclosed = (np.asarray(a) for a in hold(g, lambda t: 0.05))
    assert float(rel) == pytest.approx(1.9, abs=4 * DT)  # three thresholds in float32
    assert t[opened].min() == pytest.approx(0.5, abs=2 * DT)
    assert t[opened].max() == pytest.approx(0.6, abs=2 * DT)
    assert opened.sum() == pytest.approx(0.1 / DT, abs=2)  # one re-grasp only
    assert t[regrasping].max() == pytest.approx(0.7, abs=2 * DT)
    assert reclosed.sum() == 1 and t[reclosed][0] == pytest.approx(0.6, abs=2 * DT)
    # seated by the re-grasp: released a hold after the re-close
    seats = lambda t: jnp.where(t < 0.55, 0.05, 0.0)  # noqa: E731
    assert float(hold(g, seats)[0]) == pytest.approx(1.1, abs=4 * DT)
    # two tries on a grip that never seats: two openings, then the wait
    rel2, opened2, _, reclosed2 = (
        np.asarray(a) for a in hold(g._replace(regrasp_tries=jnp.float32(2)), lambda t: 0.05)
    )
    assert reclosed2.sum() == 2 and float(rel2) == pytest.approx(0.6 + 0.6 + 0.5 + 0.8, abs=6 * DT)
    # seated all along, or no secure handover: the fingers never open
    rel3, opened3, _, _ = hold(g, lambda t: 0.0)
    assert float(rel3) == pytest.approx(0.5, abs=2 * DT) and not np.asarray(opened3).any()
    rel4, opened4, _, _ = hold(g._replace(secure_offset=jnp.float32(0.0)), lambda t: 0.05)
    assert float(rel4) == pytest.approx(0.5, abs=2 * DT) and not np.asarray(opened4).any()


def test_a_regrasp_holds_the_elbow_stiff_on_the_plans_final_pose():
    ref = pd.load_reference()
    g = br.default_gains()._replace(hold_kp=jnp.float32(0.0), regrasp_open=jnp.float32(0.1))
    policy = br.pd_swing(ref, g)
    obs = jnp.array([1.5, 0.1, 1.0, 0.5, -2.0])  # q2 off the plan's final angle
    hold = br.initial_state(2)._replace(phase=jnp.int32(br.HOLD))
    assert float(policy(obs, hold)) == pytest.approx(float(g.kd) * 2.0)  # compliant
    # Eq. (7) at stiffness kp on the plan's final elbow angle, at rest
    stiff = float(servo.pd_law(g.kp, g.kd, ref.x[-1, pd.ELBOW], obs[2], 0.0, obs[4], g.elbow_limit))
    for t_regrasp in (0.0, 0.15):  # open, then re-closing
        cs = hold._replace(t_regrasp=jnp.float32(t_regrasp))
        assert float(policy(obs, cs)) == pytest.approx(stiff)
    done = hold._replace(t_regrasp=jnp.float32(0.2))  # past 2 x regrasp_open: compliant again
    assert float(policy(obs, done)) == pytest.approx(float(g.kd) * 2.0)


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


@pytest.mark.parametrize("holding", [0, 1])
def test_the_roll_servo_stiffness_acts_only_beyond_its_dead_band(holding):
    """With a dead band the holding wrist's stiffness pulls a hand that has turned past it
    back to the band's edge, and gives no torque to a hand inside it (at rest); dead band 0
    is the servo to upright.  The wrist's sign is each hand's (hand A's turns link 1 against
    the hand)."""
    import numpy as np

    m = mjcf.build_full_model()
    lay = br.layout(m)
    close = lambda q, dq: grasp.close_torques(q, dq, 1.2)  # noqa: E731
    cs = br.initial_state(2)._replace(holding=jnp.int32(holding))
    bars = jnp.asarray([[0.0, 1.6], [0.4, 1.6], [0.8, 1.6]])
    gp = jnp.zeros((2, 3), jnp.float32)
    qvel = jnp.zeros(m.nv, jnp.float32)
    joint = lay.root[2] if holding == 0 else lay.wrist[1]  # turns the holding hand alone
    sign = -1.0 if holding == 0 else 1.0

    def wrist_torque(turn, deadband, kp=2.0):
        qpos = jnp.asarray(m.key_qpos[0], jnp.float32).at[joint].add(turn)
        tilt = float(br.holding_frame(lay, qpos, qvel, cs.holding)[2][holding])
        g = br.default_gains()._replace(
            roll_kp=jnp.float32(kp), roll_deadband=jnp.float32(deadband)
        )
        ctrl, _ = br.control(lay, g, close, cs, qpos, qvel, gp, bars, DT, jnp.float32(0.0))
        return sign * float(np.asarray(ctrl)[lay.act_wrist[holding]]), tilt

    tau, tilt = wrist_torque(0.7, 0.0)
    assert abs(tilt) > 0.5 and tau == pytest.approx(-2.0 * tilt, rel=1e-5)  # to upright
    tau, tilt = wrist_torque(0.7, 0.4)
    edge = float(np.clip(tilt, -0.4, 0.4))
    assert abs(edge) == pytest.approx(0.4) and tau == pytest.approx(-2.0 * (tilt - edge), rel=1e-4)
    tau, tilt = wrist_torque(-0.7, 0.4)
    assert tilt < -0.4 and tau == pytest.approx(-2.0 * (tilt + 0.4), rel=1e-4) and tau > 0
    inside, tilt = wrist_torque(0.0, abs(wrist_torque(0.0, 0.0)[1]) + 0.2)
    assert inside == 0.0  # a hand inside the band, at rest: no torque


def test_the_hold_check_judges_the_grip_a_regrasp_reclosed():
    """The success test's hold check of the new hand starts again at a re-close: its travel,
    roll and offset from before (the first, unseated grip) are forgotten, the check settles
    anew, and the swing counts its re-grasp (the C path's ``advance``, no physics)."""
    import mujoco

    from brachx.envs.brachiation import BrachiationEnv, Sensed

    m = mjcf.build_full_model()
    env = BrachiationEnv(m)
    d = mujoco.MjData(m)
    d.qpos[:] = m.key_qpos[0]
    mujoco.mj_forward(m, d)
    f = jnp.float32
    sensed = Sensed(jnp.asarray(d.qpos, f), jnp.asarray(d.qvel, f), jnp.asarray(d.site_xpos, f))
    state = env.start(sensed)
    k, hand_b = 0, 1
    cs = state.ctrl._replace(phase=jnp.int32(br.HOLD), t_phase=f(0.6), t_regrasp=f(0.098))
    st = state.stats._replace(
        slip=state.stats.slip.at[k].set(0.02), offset=state.stats.offset.at[k].set(0.03)
    )
    ch = state.check._replace(
        active=jnp.array([False, True]),
        settled=jnp.array([False, True]),
        t_hold=f(jnp.array([0.0, 0.6])),
    )
    state = state._replace(ctrl=cs, stats=st, check=ch)
    advance = jax.jit(env.advance)
    ctrl = jnp.zeros(m.nu)
    # the re-close: the hold restarts (t_phase back to 0)
    nxt = cs._replace(t_phase=f(0.0), t_regrasp=f(0.1))
    after = advance(state, ctrl, nxt, sensed)
    assert float(after.stats.slip[k]) == 0.0 and float(after.stats.offset[k]) == 0.0
    assert float(after.stats.regrasps[k]) == 1.0
    assert not bool(after.check.settled[hand_b]) and float(after.check.t_hold[hand_b]) == 0.0
    # an ordinary step of the hold: the check goes on, nothing is forgotten
    on = advance(state, ctrl, cs._replace(t_phase=f(0.602)), sensed)
    assert float(on.stats.slip[k]) >= 0.02 and float(on.stats.regrasps[k]) == 0.0
    assert bool(on.check.settled[hand_b]) and float(on.check.t_hold[hand_b]) > 0.6


@pytest.mark.parametrize("swing, end", [(0, 0.8), (1, 1.4), (3, 1.4)])
def test_a_swing_ends_at_its_own_swing_time_once_triggered(swing, end):
    """``Gains.swing_time`` swing by swing (a course plan's horizon each): a triggered swing
    begins its hold at its own entry (the last entry for the swings after)."""
    m = mjcf.build_full_model()
    lay = br.layout(m)
    qpos, qvel = jnp.asarray(m.key_qpos[0], jnp.float32), jnp.zeros(m.nv)
    bars = jnp.asarray([[0.0, 1.6], [0.4, 1.6], [0.8, 1.6]])
    g = br.default_gains()._replace(swing_time=jnp.asarray([0.8, 1.4], jnp.float32))
    gp = jnp.asarray([[0.4, 0.0, 1.6], [0.8, 0.0, 1.6]])  # the swinging hand on its bar
    close = lambda q, dq: grasp.close_torques(q, dq, 1.2)  # noqa: E731
    cs0 = br.initial_state(2)._replace(swing=jnp.int32(swing))

    @jax.jit
    def hold_starts():
        def step(cs, _):
            _, nxt = br.control(lay, g, close, cs, qpos, qvel, gp, bars, DT, jnp.float32(0.0))
            return nxt, (nxt.phase == br.HOLD) & (cs.phase == br.SWING)

        return jnp.argmax(jax.lax.scan(step, cs0, None, length=1000)[1])

    assert float(hold_starts()) * DT == pytest.approx(end, abs=2 * DT)


@pytest.mark.parametrize("window, armed", [(br.TRIGGER_WINDOW, 0.0), (0.4, 1.0)])
def test_the_trigger_arms_its_window_before_the_swing_ends(window, armed):
    """With the swinging hand on its bar from the start, the grasp triggers at once (the
    default: armed all swing) or only ``trigger_window`` before a 1.4 s swing's end."""
    m = mjcf.build_full_model()
    lay = br.layout(m)
    qpos, qvel = jnp.asarray(m.key_qpos[0], jnp.float32), jnp.zeros(m.nv)
    bars = jnp.asarray([[0.0, 1.6], [0.4, 1.6], [0.8, 1.6]])
    g = br.default_gains()._replace(swing_time=jnp.float32(1.4), trigger_window=jnp.float32(window))
    gp = jnp.asarray([[0.4, 0.0, 1.6], [0.8, 0.0, 1.6]])
    close = lambda q, dq: grasp.close_torques(q, dq, 1.2)  # noqa: E731

    @jax.jit
    def trigger_at():
        def step(cs, _):
            _, nxt = br.control(lay, g, close, cs, qpos, qvel, gp, bars, DT, jnp.float32(0.0))
            return nxt, nxt.triggered & ~cs.triggered

        return jnp.argmax(jax.lax.scan(step, br.initial_state(2), None, length=800)[1])

    assert float(trigger_at()) * DT == pytest.approx(armed, abs=2 * DT)


def test_a_per_swing_release_time_delays_only_the_swing_it_belongs_to():
    """With ``release_time`` swing by swing (the course job's ``fold_release_s``) the release
    before swing k keeps the old hand open for entry k, then the next swing starts; the
    default releases at once."""
    m = mjcf.build_full_model()
    lay = br.layout(m)
    qpos = jnp.asarray(m.key_qpos[0], jnp.float32)
    qvel = jnp.zeros(m.nv)
    bars = jnp.asarray([[0.0, 1.6], [0.4, 1.6], [0.8, 1.6], [1.2, 1.6]])
    gp = jnp.asarray([[0.4, 0.0, 1.6], [0.8, 0.0, 1.6]])
    close = lambda q, dq: grasp.close_torques(q, dq, 1.2)  # noqa: E731
    fa = jnp.asarray(lay.finger_q[0]), jnp.asarray(lay.finger_d[0])

    @jax.jit
    def release(g, swing):
        """Seconds in RELEASE before the next swing starts, after swing ``swing``; whether
        the old hand (A) opened on every one of those steps."""
        cs0 = br.initial_state(2)._replace(phase=jnp.int32(br.RELEASE), swing=swing)
        opening = grasp.open_torques(qpos[fa[0]], qvel[fa[1]], g.finger_limit)

        def step(cs, _):
            ctrl, nxt = br.control(lay, g, close, cs, qpos, qvel, gp, bars, DT, jnp.float32(0.0))
            opened = jnp.allclose(ctrl[jnp.asarray(lay.finger_act[0])], opening)
            return nxt, (nxt.phase == br.SWING, opened | (cs.phase != br.RELEASE))

        _, (swinging, opened) = jax.lax.scan(step, cs0, None, length=200)
        return jnp.argmax(swinging) * DT, opened.all()

    g = br.default_gains()
    assert float(release(g, jnp.int32(1))[0]) == 0.0  # the paper's: the swing starts at once
    per = g._replace(release_time=jnp.asarray([0.0, 0.0, 0.12, 0.0], jnp.float32))
    t_fold, opened = release(per, jnp.int32(1))  # the release before swing 2
    assert float(t_fold) == pytest.approx(0.12, abs=2 * DT) and bool(opened)
    assert float(release(per, jnp.int32(0))[0]) == 0.0  # before swing 1
    assert float(release(per, jnp.int32(2))[0]) == 0.0  # before swing 3
