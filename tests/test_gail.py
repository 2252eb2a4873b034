"""GAIL swing policy: returns, behaviour cloning, checkpoints, resume = uninterrupted run.

Sizes are tiny (8 swings per epoch, a pool of 2 robots); the full-size numbers
are in docs/gail.md.  The three tiny training runs share one compiled program
(``gail._compiled_run`` caches it in the process), so the file runs in about a minute.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from brachx import experts, gail, gail_env, model

sys.path.insert(0, str(model.REPO_ROOT / "configs"))
import gail as gail_config  # noqa: E402  (configs/gail.py)

SHIPPED = model.REPO_ROOT / "checkpoints" / "gail"


def tiny_config(**over):
    c = gail_config.get_config()
    c.update(
        dict(
            epochs=4,
            checkpoint_every=2,
            num_envs=8,
            pool_size=2,
            horizon=0.4,
            swing_time=0.32,
            bc_steps=20,
            bc_batch=128,
            disc_batch=64,
            pg_batch=256,
            disc_steps=2,
            pg_steps=2,
            eval_envs=0,
            progress=False,
            # switch on the optional terms so that the tiny runs exercise them too
            curriculum_epochs=3,
            energy_weight=0.01,
        )
    )
    c.update(over)
    return c


@pytest.fixture(scope="module")
def expert_data():
    return gail.expert_pairs(experts.load_experts(gail_env.default_experts_path()))


def test_config_is_gail_job():
    c = gail_config.get_config()
    assert c.job == "gail"
    s = gail.Settings.from_config(c)
    assert s.hidden == (128, 128) and s.epochs == 400 and s.num_envs >= 1024
    assert s.env.num_steps == 125


def test_discounted_returns_match_python_loop():
    r = np.random.default_rng(0).normal(size=(3, 7))
    want = np.zeros_like(r)
    for i in range(3):
        g = 0.0
        for t in reversed(range(7)):
            g = r[i, t] + 0.9 * g
            want[i, t] = g
    got = np.asarray(gail.discounted_returns(jnp.asarray(r), 0.9))
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_shipped_experts_cover_the_paper_distribution():
    data = experts.load_experts(gail_env.default_experts_path())
    assert data.states.shape[0] >= 60 and data.states.shape[2] == 5
    assert np.all(np.abs(data.arrays["mass_scale"] - 1) <= 0.2 + 1e-9)
    assert np.all(np.abs(data.arrays["length_offset"]) <= 0.03 + 1e-9)


def test_behaviour_cloning_fits_expert_torques(expert_data):
    s = gail.Settings.from_config(tiny_config(bc_steps=300, bc_batch=512))
    pool = gail_env.build_pool(1, 0, s.sim_dt, 0.0, 0.0)
    tr = gail.make_trainer(s, pool, expert_data)
    policy = tr.policy(jax.jit(tr.init)(jax.random.key(0)))
    mu = np.asarray(jax.jit(policy.mean)(expert_data.obs))
    y = np.asarray(expert_data.torque)
    assert np.mean((mu - y) ** 2) < 0.25 * y.var()


def _random_policy(hidden=(128, 128)) -> gail.GailPolicy:
    k1, k2 = jax.random.split(jax.random.key(3))
    params = gail.MLP(hidden).init(k1, jnp.zeros((1, 5)))["params"]
    mean = jax.random.normal(k2, (5,))
    return gail.GailPolicy(params, mean, jnp.ones(5) * 0.5, jnp.zeros(1), hidden, 8.0, 12.0)


def test_policy_round_trip_jit_vmap_and_clip(tmp_path):
    p = _random_policy()
    gail.save_policy(tmp_path / "pol", p, {"note": "test"})
    q = gail.load_policy(tmp_path / "pol")
    obs = jax.random.normal(jax.random.key(5), (64, 5)) * 3.0
    a = np.asarray(jax.jit(jax.vmap(p))(obs))
    b = np.asarray(jax.jit(jax.vmap(q))(obs))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(np.asarray(q(obs)), b, rtol=1e-5, atol=1e-5)  # eager = jit
    assert a.shape == (64, 1) and np.all(np.abs(b) <= 12.0)
    assert np.any(np.abs(np.asarray(q.mean(obs))) > 12.0)  # the clip is active here
    meta = json.loads((tmp_path / "pol" / "meta.json").read_text())
    assert meta["hidden"] == [128, 128] and meta["torque_limit"] == 12.0


def test_load_policy_refuses_bad_paths(tmp_path):
    with pytest.raises(gail.CheckpointError, match="does not exist"):
        gail.load_policy(tmp_path / "nothing")
    gail.save_policy(tmp_path / "pol", _random_policy())
    (tmp_path / "pol" / "meta.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(gail.CheckpointError, match="not a GAIL policy"):
        gail.load_policy(tmp_path / "pol")
    gail.save_policy(tmp_path / "pol2", _random_policy())
    meta = json.loads((tmp_path / "pol2" / "meta.json").read_text())
    (tmp_path / "pol2" / "meta.json").write_text(json.dumps(meta | {"hidden": [64, 64]}))
    with pytest.raises(gail.CheckpointError, match="does not match"):
        gail.load_policy(tmp_path / "pol2")


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_resumed_run_equals_uninterrupted_run(tmp_path):
    straight = gail.train_from_config(tiny_config(), tmp_path / "a")
    assert straight["epochs_done"] == 4 and not straight["halted"]

    halted = gail.train_from_config(tiny_config(halt_after_epochs=2), tmp_path / "b")
    assert halted["halted"] and halted["epochs_done"] == 2
    assert not (tmp_path / "b" / "policy").exists()
    # the "killed" run left a latest checkpoint; a second call resumes from it
    resumed = gail.train_from_config(tiny_config(), tmp_path / "b")
    assert resumed["epochs_done"] == 4

    pa, pb = (
        gail.load_policy(tmp_path / "a" / "policy"),
        gail.load_policy(tmp_path / "b" / "policy"),
    )
    for x, y in zip(jax.tree.leaves(pa), jax.tree.leaves(pb), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    ra, rb = _rows(tmp_path / "a" / "metrics.csv"), _rows(tmp_path / "b" / "metrics.csv")
    assert [int(float(r["epoch"])) for r in rb] == [0, 1, 2, 3]
    assert ra == rb  # every logged metric of every epoch, bit for bit

    # the training checkpoint directory loads as a policy too (its latest step)
    pc = gail.load_policy(tmp_path / "a" / "checkpoints")
    obs = jnp.asarray([[0.1, -0.7, -1.5, 0.5, 1.0]])
    np.testing.assert_array_equal(np.asarray(pc(obs)), np.asarray(pa(obs)))
    for name in ("curves.png", "summary.json", "metrics.csv"):
        assert (tmp_path / "a" / name).is_file()
    assert any((tmp_path / "a" / "tb").iterdir())
    keys = set(ra[0])
    scales = [float(r["curriculum/scale"]) for r in ra]
    assert scales[0] == pytest.approx(0.3) and scales[-1] == pytest.approx(1.0)
    for k in (
        "disc/loss",
        "gen/loss",
        "disc/acc_expert",
        "disc/acc_policy",
        "reward/disc",
        "swing/success",
    ):
        assert k in keys

    # a different config in the same workdir is refused rather than mixed
    with pytest.raises(gail.CheckpointError, match="different config"):
        gail.train_from_config(tiny_config(policy_lr=1e-2), tmp_path / "a")


@pytest.mark.skipif(not (SHIPPED / "meta.json").is_file(), reason="no shipped GAIL checkpoint")
def test_shipped_policy_loads_and_acts():
    p = gail.load_policy(SHIPPED)
    obs = jnp.asarray([[0.0, -np.pi / 4, -np.pi / 2, 0.0, 0.0], [0.4, 0.0, 0.0, 3.0, 5.0]])
    tau = np.asarray(jax.jit(jax.vmap(p))(obs))
    assert tau.shape == (2, 1) and np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= 12.0)


def test_old_bar_contact_strikes_and_the_window_hands_over_the_state():
    """With ``old_bar_contact`` the released palm strikes its old bar early in the swing
    (the trajectory departs from the contact-free model by 0.1 s), and simulating the contact
    only for ``contact_time`` gives the same swing as simulating it throughout (the state is
    handed to the contact-free model unchanged, and nothing touches that bar later)."""
    env = gail_env.EnvSettings(horizon=0.4, swing_time=0.32, contact_time=0.12)
    free = gail_env.build_pool(1, 0, env.sim_dt, 0.0, 0.0)
    contact = gail_env.build_pool(1, 0, env.sim_dt, 0.0, 0.0, old_bar_contact=True)
    assert not gail_env.has_contacts(free.mx) and gail_env.has_contacts(contact.mx)
    x0 = jnp.concatenate([free.q_start[0], jnp.zeros(2)])
    noise = jnp.zeros((env.num_steps, 1))

    def act(obs, eps):  # flexing the elbow first drives the palm into the old bar
        return jnp.where(obs[0] < 0.06, -1.5, 0.5)[None]

    def run(pool, e):
        mx = gail_env.select(pool, jnp.zeros((), jnp.int32))
        return jax.jit(lambda m: gail_env.rollout(m, x0, act, noise, e, pool.hand_site))(mx)

    r_free = run(free, env)
    r_window = run(contact, env)
    r_all = run(contact, dataclasses.replace(env, contact_time=env.horizon))
    k = int(round(0.1 / env.control_dt))
    gap = float(jnp.max(jnp.abs(r_free["obs"][k, 1:3] - r_window["obs"][k, 1:3])))
    assert gap > np.radians(0.5), gap  # the strike changes the swing
    np.testing.assert_allclose(r_window["obs"], r_all["obs"], atol=1e-4)
