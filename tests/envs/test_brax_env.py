"""The environments behind brax's ``Env`` interface, run by brax's own wrappers.

The swing adapter: ``brax.envs.wrappers.training.wrap`` with domain randomization over
four robots of a pool runs one jitted program (reset, then steps through an episode's end),
whose states are :func:`brachx.envs.swing.rollout`'s under the same torques (the same
physics), and whose auto-reset restarts the episode.  The full-model adapter: reset and
PD steps under ``VmapWrapper`` + ``EpisodeWrapper`` in one compiled program (the full
model's MJX compile is the cost of this file), its metrics summed back to the brachx
state's :class:`~brachx.envs.brachiation.SwingStats`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training
from mujoco import mjx

from brachx.envs import brax_env as B
from brachx.envs import swing

HORIZON_STEPS = 6  # control steps per swing episode
N_STEPS = 8  # the episode, then two steps of the next one
IDX = np.array([1, 2, 3, 4])  # the pool robots of the four environments
# The programs here run a few dozen steps, so they are compiled with ``quick_compile``.


@pytest.fixture(scope="module")
def swing_run(quick_compile):
    s = swing.EnvSettings(horizon=HORIZON_STEPS * swing.EnvSettings().control_dt)
    assert s.num_steps == HORIZON_STEPS
    pool = swing.build_pool(5, 0, s.sim_dt)
    env = B.SwingBraxEnv(pool, s)
    wrapped = training.wrap(
        env,
        episode_length=100,
        action_repeat=1,
        randomization_fn=B.randomization_fn(pool, jnp.asarray(IDX)),
    )
    # Torques per step and environment [N m], beyond the +-12 N m clip on some steps.
    taus = jnp.asarray([20.0, -3.0, 5.0, -20.0, 1.0, 2.0, 0.5, -0.5])[:, None, None]
    taus = taus * jnp.asarray([1.0, 0.5, -1.0, 2.0])[None, :, None]

    def run(rng):
        s0 = wrapped.reset(jax.random.split(rng, len(IDX)))

        def body(st, a):
            st = wrapped.step(st, a)
            return st, (st.obs, st.done, st.reward, st.metrics, st.info["episode_metrics"])

        _, rec = jax.lax.scan(body, s0, taus)
        # The same swings by the pure rollout, from the starts that reset drew.
        d0 = s0.pipeline_state
        x0 = jnp.concatenate([d0.qpos[:, :2], d0.qvel[:, :2]], axis=1)
        one = lambda m, x, e, c: swing.rollout(m, x, lambda o, eps: eps, e, s, pool.hand_site, c)  # noqa: E731
        ref = jax.vmap(one, in_axes=(pool.in_axes, 0, 0, 0))(
            swing.select(pool, jnp.asarray(IDX)),
            x0,
            jnp.moveaxis(taus[:HORIZON_STEPS], 0, 1),
            pool.context[jnp.asarray(IDX)],
        )
        # One control period from the reset's full forward pass and from poses only (what
        # the rollout starts from): mjx.step recomputes everything else, to the bit.
        mxs = swing.select(pool, jnp.asarray(IDX))
        poses = jax.vmap(lambda m, x: swing.initial_data(m, x, kinematics_only=True),
                         in_axes=(pool.in_axes, 0))(mxs, x0)  # fmt: skip
        period = jax.vmap(lambda m, d: swing.control_step(m, d, jnp.ones(1), s)[0],
                          in_axes=(pool.in_axes, 0))  # fmt: skip
        return s0, rec, ref | {"from_forward": period(mxs, d0), "from_poses": period(mxs, poses)}

    s0, rec, ref = jax.jit(run, compiler_options=quick_compile)(jax.random.PRNGKey(0))
    return env, pool, s, jax.device_get((s0, rec, ref))


def test_wrap_with_domain_randomization_runs_four_robots(swing_run):
    env, pool, s, (s0, (obs, done, reward, _, _), _) = swing_run
    assert env.backend == "mjx" and env.action_size == 1
    assert obs.shape == (N_STEPS, len(IDX), env.observation_size) == (N_STEPS, 4, 9)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
    # Each environment runs its own pool robot: its start posture and its robot inputs.
    np.testing.assert_array_equal(s0.info["robot"], IDX)
    np.testing.assert_array_equal(s0.obs[:, 5:], np.asarray(pool.context)[IDX])
    q_start = np.asarray(pool.q_start)[IDX]
    assert np.all(np.abs(s0.obs[:, 1:3] - q_start) <= np.radians(10.0) + 1e-6)
    assert len({tuple(np.round(c, 6)) for c in s0.obs[:, 5:]}) == 4  # four different robots
    assert np.all(reward[:HORIZON_STEPS] < 0) and not done[: HORIZON_STEPS - 1].any()


def test_a_step_from_poses_only_equals_one_from_the_full_forward_pass(swing_run):
    *_, (_, _, ref) = swing_run
    a, b = ref["from_forward"], ref["from_poses"]
    for name in ("qpos", "qvel", "qacc", "site_xpos", "time"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_steps_are_the_rollouts_physics(swing_run):
    """Under fixed torques the adapter's observations, torques' work and catch test are
    those of swing.rollout (one control period per step, obs at the step's start there)."""
    _, pool, s, (s0, (obs, _, reward, metrics, _), ref) = swing_run
    H = HORIZON_STEPS
    mine = np.concatenate([s0.obs[None], obs[: H - 1]], axis=0)  # (H, 4, 9)
    np.testing.assert_allclose(np.moveaxis(mine, 0, 1), ref["obs"], atol=2e-5, rtol=1e-5)
    np.testing.assert_allclose(metrics["energy"][:H].T, ref["work"], atol=1e-6, rtol=1e-4)
    bars = pool.target_xz[jnp.asarray(IDX)]
    met = jax.vmap(lambda r, bar: swing.swing_metrics(r, bar, s))(ref, bars)
    np.testing.assert_array_equal(metrics["success"][:H].sum(0) > 0, np.asarray(met["success"]))
    dist, _ = jax.vmap(lambda h, h0, bar: swing.hand_kinematics(h, h0, bar, s.control_dt))(
        ref["hand"], ref["hand0"], bars
    )
    np.testing.assert_allclose(-reward[:H].T, dist, atol=1e-5)


def test_auto_reset_restarts_the_episode_at_the_horizon(swing_run):
    _, _, s, (s0, (obs, done, _, _, episode), _) = swing_run
    last = HORIZON_STEPS - 1
    assert done[last].all() and not done[last + 1 :].any()
    np.testing.assert_array_equal(obs[last], s0.obs)  # the first obs again
    np.testing.assert_allclose(obs[last + 1, :, 0], s.control_dt, rtol=1e-6)  # t restarts
    np.testing.assert_array_equal(episode["length"][last], HORIZON_STEPS)
    np.testing.assert_array_equal(episode["length"][last + 1], 1)
    assert np.all(episode["energy"][last] > 0)


def test_randomization_fn_draws_robots_as_brax_training_passes_its_keys(swing_run):
    """brax's agents call ``randomization_fn(sys, rng=keys)``: one pool robot per key, drawn
    as swing.sample_starts draws them, and found again by pool_index under vmap."""
    env, pool, _, _ = swing_run
    keys = jax.random.split(jax.random.PRNGKey(3), 6)

    @jax.jit
    def draw(keys):
        mx, axes = B.randomization_fn(pool)(env.sys, rng=keys)
        drawn, _ = swing.sample_starts(keys[0], pool, 6, jnp.float32(1.0), 0.0)
        found = jax.vmap(lambda m: B.pool_index(pool, m), in_axes=(axes,))(mx)
        everyone = B.randomization_fn(pool)(env.sys)[0]
        return found, drawn, mx.body_mass, everyone.body_mass, B.pool_index(pool, env.sys)

    found, drawn, mass, mass_all, own = draw(keys)
    np.testing.assert_array_equal(found, drawn)
    assert mass.shape[0] == 6 and mass_all.shape[0] == 5  # one per key; all of the pool
    assert int(own) == 0  # the env's own robot: the nominal one
    assert B.SwingBraxEnv(pool, robot_inputs=False).observation_size == 5


@pytest.mark.slow
def test_full_model_under_vmap_and_episode_wrappers(quick_compile):
    from brachx.control import brachiation as br
    from brachx.control import pd
    from brachx.envs import brachiation as E
    from brachx.robot import mjcf
    from brachx.robot.config import default_robot
    from brachx.robot.perturb import start_angles

    cfg = default_robot().replace(bar_count=3)  # one swing's bars: the cheapest compile
    m = mjcf.build_full_model(cfg)
    spec = E.EnvSpec(max_swings=2)
    g = br.default_gains()
    params = E.EnvParams(mjx.put_model(m), jnp.asarray(start_angles(cfg), jnp.float32))
    env = B.BrachiationBraxEnv(
        E.BrachiationEnv(m, spec, cfg=cfg),
        params,
        g,
        base_policy=br.pd_swing(pd.load_reference(), g),
    )
    assert env.n_swings == 1 and env.observation_size == 5 and env.backend == "mjx"
    wrapped = training.EpisodeWrapper(
        training.VmapWrapper(env), episode_length=1000, action_repeat=1
    )
    n, batch = 40, 2

    def run(rng):
        s0 = wrapped.reset(jax.random.split(rng, batch))
        step = lambda st, _: (wrapped.step(st, jnp.zeros((batch, 1))), None)  # noqa: E731
        return s0, jax.lax.scan(step, s0, None, length=n)[0]

    s0, sn = jax.device_get(jax.jit(run, compiler_options=quick_compile)(jax.random.PRNGKey(0)))
    assert sn.obs.shape == (batch, 5) and np.all(np.isfinite(sn.obs))
    assert np.all(sn.obs[:, 0] == pytest.approx(n * env.dt, rel=1e-4))  # t of swing 0
    np.testing.assert_array_equal(sn.pipeline_state.steps, n)  # the brachx state is carried
    assert not sn.done.any() and np.all(sn.reward == 0)
    names = {f"swing{k}_{f}" for f in E.SwingStats._fields for k in range(spec.max_swings)}
    names |= {"swings_started", "swings_success", "swings_decided", "failed_fell", "fault"}
    assert names <= set(sn.metrics) and set(s0.metrics) == set(sn.metrics)
    # The episode sums of the metrics are the brachx state's per-swing statistics.
    back = B.stats_from_metrics(sn.info["episode_metrics"], spec.max_swings)
    for f in E.SwingStats._fields:
        np.testing.assert_allclose(
            np.asarray(getattr(back, f)), getattr(sn.pipeline_state.stats, f), atol=1e-5, err_msg=f
        )
    assert np.all(sn.pipeline_state.stats.energy[:, 0] > 0)
    assert sn.info["episode_metrics"]["swings_started"] == pytest.approx([1.0, 1.0])
