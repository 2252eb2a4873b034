"""The MJX brachiation environment: one compiled, vmapped rollout over four episodes.

Episode 0 is the nominal robot under PD for two swings (the third starts and is left
unfinished); the other four must fail, each for its own reason, without touching
episode 0's numbers: a NaN start state (fault), fingers far too weak to hold (dropped),
a trigger radius of zero (missed), fingers at an eighth of their torque (the hold slides
and rolls beyond its limits: slipped, and the episode goes on).  The same compiled rollout
runs again with episode 1 nominal, and episode 0 must come out bit for bit the same.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from brachx.control import brachiation as br
from brachx.control import pd
from brachx.envs import brachiation as E
from brachx.eval import rollouts as ev
from brachx.robot.config import default_robot
from brachx.robot.perturb import sample_robots, start_angles

SPEC = E.EnvSpec(max_swings=3, swing_timeout=1.5)


@pytest.fixture(scope="module")
def batch():
    cfg = default_robot().replace(bar_count=5)
    from brachx.robot import mjcf

    m = mjcf.build_full_model(cfg)
    env = E.BrachiationEnv(m, SPEC, cfg=cfg)
    g = br.default_gains()
    policy = br.pd_swing(pd.load_reference(), g)
    q_nom = start_angles(cfg)
    q0 = jnp.asarray(np.stack([q_nom, [np.nan, np.nan], q_nom, q_nom, q_nom]), jnp.float32)
    gains = jax.tree.map(lambda a: jnp.stack([a] * 5), g)
    gains = gains._replace(
        finger_limit=gains.finger_limit.at[2].set(0.02).at[4].set(0.15),
        trigger_radius=gains.trigger_radius.at[3].set(0.0),
    )
    n = E.steps_for(2, g, SPEC, m.opt.timestep)
    mx = mjx.put_model(m)
    roll = jax.jit(
        jax.vmap(lambda q, gg: env.rollout(policy, E.EnvParams(mx, q), gg, n, record_every=5))
    )
    state, trace = roll(q0, gains)
    res = ev.Result({f: np.asarray(getattr(state.stats, f)) for f in E.SwingStats._fields})
    res["fault"] = np.asarray(state.fault)
    # The same program with a finite neighbour in place of the NaN start.
    alone, _ = roll(q0.at[1].set(q0[0]), gains)
    return res, state, trace, (m, cfg, g, policy), alone


def test_nominal_swing_succeeds_with_physical_metrics(batch):
    res, state, _, _, _ = batch
    assert res["success"][0, 0], f"cause {E.CAUSES[res['cause'][0, 0]]}"
    assert res["caught"][0, 0] and res["triggered"][0, 0]
    assert 0.5 < res["t_trigger"][0, 0] < 0.8 + 1e-3  # 0.10 m before the bar, within T
    assert 1.8 <= res["cycle_time"][0, 0] <= 2.0  # 0.8 s swing + 1 s hold (+ catch)
    assert 0 < res["energy_elbow"][0, 0] < res["energy"][0, 0]
    assert 0 < res["peak_torque"][0, 0] <= 12.0 + 1e-4
    assert res["slip"][0, 0] < SPEC.max_slip and res["offset"][0, 0] < SPEC.fall_distance
    assert not res["fault"][0]


def test_two_swings_in_a_row_alternate_hands_and_the_third_is_unfinished(batch):
    """Swing 2 hangs from hand B (caught in swing 1) and catches with hand A on the bar
    after; the rollout ends during swing 3, which is counted as started but unfinished."""
    res, state, trace, _, _ = batch
    assert res["success"][0, :2].all(), [E.CAUSES[c] for c in res["cause"][0]]
    assert res["started"][0].all() and not res["decided"][0, 2]
    assert res["cause"][0, 2] == E.UNFINISHED and not res["success"][0, 2]
    for k in (0, 1):
        assert 1.8 <= res["cycle_time"][0, k] <= 2.0 and 0 < res["energy"][0, k]
        assert res["slip"][0, k] < SPEC.max_slip
    sw = np.asarray(trace.swing)[0]
    assert set(np.unique(sw)) == {0, 1, 2}
    assert int(state.holder_bar[0]) == default_robot().first_bar + 2  # two bars forward
    s = ev.summarize(ev.Result({k: v[:1] for k, v in res.items()}), 3)
    assert s["causes"]["unfinished"] == 1 and s["swing_success"][0] == pytest.approx(2 / 3)


def test_faults_and_failures_have_their_causes(batch):
    res, state, trace, _, _ = batch
    assert res["fault"][1] and res["cause"][1, 0] == E.FAULT and res["decided"][1, 0]
    assert res["cause"][2, 0] in (E.DROPPED, E.FELL), E.CAUSES[res["cause"][2, 0]]
    assert not res["success"][2, 0]
    assert res["cause"][3, 0] == E.MISSED and not res["triggered"][3, 0]
    # Measured at 0.15 N m (4 ms contacts; 0.3 N m slipped with 10 ms ones and holds now):
    # 4.2 cm of travel and 0.63 rad of roll in swing 1 (limits 3 cm, 1 rad), 5.7 cm off the
    # bar's axis (dropped beyond 8 cm); a slip fails the swing but not the episode, whose
    # next swing starts.
    assert res["cause"][4, 0] == E.SLIPPED and res["caught"][4, 0], E.CAUSES[res["cause"][4, 0]]
    assert res["slip"][4, 0] > SPEC.max_slip or res["slip_roll"][4, 0] > SPEC.max_slip_roll
    assert res["offset"][4, 0] < SPEC.fall_distance and res["started"][4, 1]
    # The faulted episode is frozen at its last finite state: nothing non-finite is carried.
    for f in ("energy", "energy_elbow", "u2", "cycle_time"):
        assert np.all(np.isfinite(res[f])), f
    assert np.all(np.isfinite(np.asarray(trace.qpos)[[0, 2, 3, 4]]))


def test_summary_counts_faults_without_poisoning_means(batch):
    res, _, _, _, _ = batch
    s = ev.summarize(res, 1)
    assert s["faults"] == 1 and s["causes"]["fault"] == 1 and s["causes"]["missed"] == 1
    assert s["causes"]["slipped"] == 1 and s["causes"]["dropped"] + s["causes"]["fell"] == 1
    assert s["swing_success"][0] == pytest.approx(0.2)
    # Means are over successful swings only, hence episode 0's values.
    assert s["energy_J"][0] == pytest.approx(float(res["energy"][0, 0]), rel=1e-6)


def test_a_nan_neighbour_leaves_the_nominal_episode_bit_for_bit_unchanged(batch):
    res, _, _, _, alone = batch
    assert not bool(alone.fault[1]) and bool(res["fault"][1])
    for f in E.SwingStats._fields:
        np.testing.assert_array_equal(res[f][0], np.asarray(getattr(alone.stats, f))[0], f)


def test_mjx_episode_agrees_with_mujoco_c(batch):
    """The same nominal episode in MuJoCo C (float64) follows the MJX one through the swing."""
    from brachx.control import grasp

    _, _, trace, (m, cfg, g, policy), _ = batch
    n = 5 * 250  # 2.5 s: swing, catch and most of the hold
    teacher = lambda q, dq: grasp.close_torques(q, dq, cfg.finger_torque_limit)  # noqa: E731
    env = E.BrachiationEnv(m, SPEC, cfg=cfg)
    qpos0 = np.asarray(env.qpos_template, np.float64)
    lay = env.lay
    q0 = start_angles(cfg)
    qpos0[lay.wrist[0]], qpos0[lay.elbow] = q0
    qpos0[lay.wrist[1]] = np.remainder(-q0.sum(), 2 * np.pi) - np.pi
    qs, phases = br.c_episode(m, policy, g, teacher, qpos0, n, cfg.first_bar + 1)
    q_mjx = np.asarray(trace.qpos)[0, : n // 5]  # every 5th step, after steps 5, 10, ...
    q_c = qs[4::5][: n // 5]
    arm = [lay.wrist[0], lay.elbow]
    err = np.abs(q_mjx[:, arm] - q_c[:, arm]).max(axis=0)
    assert np.all(err < 0.05), f"MJX vs C arm angles differ by up to {err} rad"
    assert br.HOLD in {p[0] for p in phases}  # C caught the bar too


def test_old_bar_is_seated_in_the_released_hand():
    """Perturbed lengths and start angles put hand B inside its nominal old bar for many
    draws; seated where hand B let go, no start touches it (and the bar holds the hand)."""
    import mujoco

    from brachx.control import brachiation as br
    from brachx.control import grasp
    from brachx.robot import mjcf

    base = default_robot()
    cfgs, q0, _ = sample_robots(24, 2.0, 0, base)
    template = jnp.asarray(grasp.closed_start_qpos(base))
    inside = {False: 0, True: 0}
    for cfg, q in zip(cfgs, q0, strict=True):
        for seat in (False, True):
            m = mjcf.build_full_model(cfg)
            if seat:
                xz = E.seat_old_bar(m, cfg, q)
            d = mujoco.MjData(m)
            d.qpos[:] = np.asarray(E.start_qpos(br.layout(m), template, jnp.asarray(q)))
            mujoco.mj_forward(m, d)
            old = m.geom(f"bar{cfg.first_bar - 1}").id
            depth = [d.contact[k].dist for k in range(d.ncon) if old in d.contact[k].geom[:2]]
            inside[seat] += bool(depth) and min(depth) < -1e-3
            if seat:
                np.testing.assert_allclose(d.site("grasp_b").xpos[[0, 2]], xz, atol=1e-9)
    assert inside[False] >= 5 and inside[True] == 0, inside


def test_run_until_returns_the_first_state_that_meets_its_stop(batch, quick_compile):
    """An episode run in segments (:meth:`BrachiationEnv.run_until`): stopped where swing 1
    begins, it is there at the step the rollout's swing 0 ended, with the same swing
    metrics; a segment whose stop never holds runs its ``max_steps``."""
    res, _, _, (m, cfg, g, policy), _ = batch
    env = E.BrachiationEnv(m, SPEC, cfg=cfg)
    p = E.EnvParams(mjx.put_model(m), jnp.asarray(start_angles(cfg), jnp.float32))

    def go(max_steps):
        s0 = env.reset(jax.random.key(0), p, g)
        return env.run_until(policy, p, g, s0, lambda s: s.ctrl.swing >= 1, max_steps)

    seg = jax.jit(go).lower(jnp.int32(0)).compile(quick_compile)
    out = seg(jnp.int32(3000))
    dt = float(m.opt.timestep)
    assert int(out.ctrl.swing) == 1 and float(out.ctrl.t_swing) == 0.0
    assert int(out.steps) % 50 != 0  # stopped inside a chunk, not at its end
    assert abs(int(out.steps) * dt - res["cycle_time"][0, 0]) <= 1.5 * dt
    np.testing.assert_allclose(float(out.stats.swing_time[0]), res["swing_time"][0, 0], atol=dt)
    assert bool(out.stats.caught[0]) and not bool(out.stats.decided[0])  # its check runs on
    short = seg(jnp.int32(100))
    assert int(short.steps) == 100 and int(short.ctrl.swing) == 0


def test_an_episode_is_settled_once_it_ended_or_decided_its_measured_swings(batch):
    """``settled(n)``, the early stop of the evaluation rollouts: the nominal episode has
    decided its two swings (not its third, still open); the missed one has ended."""
    _, state, _, _, _ = batch
    ep = lambda i: jax.tree.map(lambda a: a[i], state)  # noqa: E731
    assert bool(ev.settled(2)(ep(0))) and not bool(ev.settled(3)(ep(0)))
    assert bool(ep(3).done) and bool(ev.settled(3)(ep(3)))
