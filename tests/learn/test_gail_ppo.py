"""The PPO generator of GAIL (``generator="ppo"``): settings, brax's GAE, the clipped
surrogate on a fixed batch, and a resumed PPO run = the uninterrupted one.

Tiny sizes (8 swings of 0.4 s, a pool of 2 robots); the runs of one settings share one
compiled program (``brachx.jobs.gail._compiled_run`` caches it).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_gail import _rows, small_experts_path, tiny_config

from brachx.datasets import experts
from brachx.jobs import ablation
from brachx.jobs import gail as gail_job
from brachx.learn import gail
from brachx.learn.gail import ppo as ppo_lib
from brachx.utils.errors import CheckpointError


def ppo_config(**over):
    return tiny_config(**({"generator": "ppo", "ppo_minibatch": 128, "ppo_epochs": 2} | over))


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("generator", "a2c", r"config.generator='a2c': choose one of"),
        ("ppo_clip", 0.0, r"config.ppo_clip=0.0: must be > 0 and < 1"),
        ("ppo_clip", float("nan"), r"config.ppo_clip=nan: must be finite"),
        ("ppo_lambda", 1.5, r"config.ppo_lambda=1.5: must be >= 0 and <= 1"),
        ("ppo_value_coef", float("inf"), r"config.ppo_value_coef=inf: must be finite"),
        ("value_lr", -1e-3, r"config.value_lr=-0.001: must be > 0"),
        ("ppo_epochs", 0, r"config.ppo_epochs=0: must be >= 1"),
        ("ppo_minibatch", 0, r"config.ppo_minibatch=0: must be >= 1"),
        ("value_hidden", (), r"config.value_hidden=\(\): must be a non-empty tuple"),
    ],
)
def test_bad_generator_settings_are_refused(field, value, match):
    with pytest.raises(ValueError, match=match) as err:
        gail.Settings.from_config(ppo_config(**{field: value}))
    assert "\n" not in str(err.value)


def test_defaults_keep_reinforce():
    s = gail.Settings()
    assert s.generator == "reinforce" and s.validate() is s
    assert gail.Settings.from_config(ppo_config()).generator == "ppo"


def test_gae_is_brax_and_matches_a_python_loop():
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=(3, 7)), rng.normal(size=(3, 7))
    gamma, lam = 0.9, 0.8
    target, adv = ppo_lib.gae(jnp.asarray(r), jnp.asarray(v), gamma, lam)
    want = np.zeros_like(r)
    for b in range(3):
        acc = 0.0
        for t in reversed(range(7)):
            v_next = v[b, t + 1] if t + 1 < 7 else 0.0  # the last step is terminal
            acc = r[b, t] + gamma * v_next - v[b, t] + gamma * lam * acc
            want[b, t] = acc
    vs = want + v  # the lambda-returns: brax's value targets
    np.testing.assert_allclose(np.asarray(target), vs, rtol=1e-5, atol=1e-5)
    # brax's advantage: r_t + gamma vs_(t+1) - V(s_t), vs_T = 0 (terminal)
    vs_next = np.concatenate([vs[:, 1:], np.zeros((3, 1))], axis=1)
    np.testing.assert_allclose(np.asarray(adv), r + gamma * vs_next - v, rtol=1e-5, atol=1e-5)


def test_running_statistics_match_numpy():
    x = np.random.default_rng(1).normal(2.0, 3.0, size=(500, 3)).astype(np.float32)
    st = ppo_lib.stats_init(np.zeros(3), np.ones(3), 0)
    st = ppo_lib.stats_update(st, jnp.asarray(x[:300]), jnp.ones(300))
    w = np.r_[np.ones(150), np.zeros(50)].astype(np.float32)  # weight-0 samples are ignored
    st = ppo_lib.stats_update(st, jnp.asarray(x[300:]), jnp.asarray(w))
    keep = x[:450]
    np.testing.assert_allclose(np.asarray(st["mean"]), keep.mean(0), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(st["std"]), keep.std(0), rtol=1e-3)


@pytest.fixture(scope="module")
def ppo_parts():
    """A tiny PPO trainer without DAgger (fast to build), its initial state and one fixed
    batch of swings with a reward that prefers small torques late in the swing."""
    s = gail.Settings.from_config(
        ppo_config(dagger_rounds=0, dagger_coef=0.0, ppo_epochs=4, ppo_minibatch=64)
    )
    data = experts.load_experts(small_experts_path())
    tr = gail.make_trainer(s, gail.build_pool(s), gail.expert_pairs(data, s.robot_inputs))
    state = tr.init(jax.random.key(0))
    p = tr.ppo

    @jax.jit
    def batch_of(state):
        rec, _ = p["rollouts"](state.pi, jax.random.key(3), 1.0, s.num_envs)
        r = -jnp.abs(rec["action"][..., 0] - 0.5)  # a reward the policy can improve
        return p["samples"](state, rec, r)

    return s, tr, state, batch_of(state)


def test_ppo_steps_lower_the_surrogate_within_the_clip(ppo_parts):
    s, tr, state, b = ppo_parts
    p = tr.ppo
    full = jax.jit(lambda pi, vp: p["loss"](pi, vp, b)[1])
    before = full(state.pi, state.value)
    # at the rollout's own policy the ratio is 1: surrogate = -mean(normalised advantage) = 0
    assert abs(float(before["surrogate"])) < 1e-4
    assert float(before["ratio_max_dev"]) < 1e-4
    assert float(jnp.sum(b.w)) == b.w.shape[0]  # the tiny swings stay finite
    (pi, _, vp, _), aux = jax.jit(lambda st: p["update"](st, b, jax.random.key(5)))(state)
    assert aux["loss"].shape == (s.ppo_epochs, b.obs.shape[0] // s.ppo_minibatch)
    after = full(pi, vp)
    assert float(after["surrogate"]) < float(before["surrogate"]) - 1e-3
    # the clip keeps the new policy near the rollout's: ratios stay about within 1 +- eps
    assert float(after["clip_frac"]) < 0.5
    assert 0.0 <= float(after["approx_kl"]) < 0.05
    # the value network fits the GAE targets: its loss falls
    assert float(after["value_loss"]) < float(before["value_loss"])
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves((pi, vp)))


@pytest.mark.slow
def test_ppo_run_is_finite_and_resumes_exactly(tmp_path):
    """A PPO run halted after its first checkpoint and resumed ends with the uninterrupted
    run's policy and metrics, bit for bit (running input statistics and the R1 penalty
    included); a REINFORCE run is refused in its workdir.  The run is the ablation's PPO row
    at tiny size (tests/learn/test_ablation.py trains the same), so the two compile one
    program and the persistent compilation cache serves it to the second."""
    over = dict(epochs=4, checkpoint_every=2, **ablation.ROWS["gail_ppo"][1])
    straight = gail_job.run(ppo_config(**over), tmp_path / "a")
    assert straight["epochs_done"] == 4
    rows = _rows(tmp_path / "a" / "metrics.csv")
    assert len(rows) == 4 and all(np.isfinite(float(v)) for r in rows for v in r.values())
    assert "ppo/value_loss" in rows[0]
    halted = gail_job.run(ppo_config(**over, halt_after_epochs=2), tmp_path / "b")
    assert halted["halted"] and halted["epochs_done"] == 2
    assert gail_job.run(ppo_config(**over), tmp_path / "b")["epochs_done"] == 4
    assert _rows(tmp_path / "b" / "metrics.csv") == rows
    pa, pb = (gail.load_policy(tmp_path / w / "policy") for w in ("a", "b"))
    for x, y in zip(jax.tree.leaves(pa), jax.tree.leaves(pb), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # a checkpoint of the other generator is refused, naming the directory and the field
    with pytest.raises(CheckpointError, match=r"checkpoints holds a run .*'generator'"):
        gail_job.run(tiny_config(**(over | {"generator": "reinforce"})), tmp_path / "a")


def test_ppo_state_holds_the_value_net_and_statistics(ppo_parts):
    s, tr, state, _ = ppo_parts
    assert isinstance(state, ppo_lib.PpoState)
    assert set(state.obs_stats) == {"count_hi", "count_lo", "mean", "summed_variance", "std"}
    # with running statistics the exported policy carries them as its normalisation
    sn = dataclasses.replace(s, ppo_normalize_obs=True)
    st = state._replace(obs_stats=ppo_lib.stats_init(jnp.ones(9), jnp.full(9, 2.0), 10))
    pol = gail.make_trainer(sn, gail.build_pool(sn), tr.expert).policy(st)
    np.testing.assert_array_equal(np.asarray(pol.obs_mean), np.ones(9))
    np.testing.assert_array_equal(np.asarray(pol.obs_std), np.full(9, 2.0))


def test_gradient_penalty_flattens_the_discriminator_on_expert_pairs(quick_compile):
    """Twenty discriminator steps of one epoch with and without the R1 penalty, from the same
    start: the penalty is logged only when on, and it leaves the logit's gradient on expert
    pairs several times smaller."""
    data = experts.load_experts(small_experts_path())
    grads = {}
    for w in (0.0, 100.0):
        s = gail.Settings.from_config(
            ppo_config(dagger_rounds=0, dagger_coef=0.0, disc_steps=20, disc_grad_penalty=w)
        )
        expert = gail.expert_pairs(data, s.robot_inputs)
        tr = gail.make_trainer(s, gail.build_pool(s), expert)
        init, epoch = (jax.jit(f, compiler_options=quick_compile) for f in (tr.init, tr.epoch))
        state, m = epoch(init(jax.random.key(0)), jax.random.key(1))  # each run once
        assert ("disc/grad_penalty" in m) == (w > 0)
        obs, tau = expert.obs[:512], expert.torque[:512]
        one = lambda o, t, dp=state.disc, tr=tr: tr.disc_logit(dp, o, t)  # noqa: E731
        g = jax.vmap(jax.grad(one, argnums=(0, 1)))(obs, tau)
        grads[w] = float(jnp.mean(sum(jnp.sum(x**2, axis=-1) for x in g)))
        if w > 0:
            assert np.isfinite(float(m["disc/grad_penalty"])) and float(m["disc/grad_penalty"]) > 0
    assert grads[100.0] < 0.3 * grads[0.0], grads
