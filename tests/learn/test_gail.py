"""GAIL swing policy: returns, behaviour cloning, checkpoints, resume = uninterrupted run.

Sizes are tiny (8 swings per epoch, a pool of 2 robots); the full-size numbers
are in docs/gail.md.  The three tiny training runs share one compiled program
(``brachx.jobs.gail._compiled_run`` caches it in the process), so the file runs in about a minute.
"""

from __future__ import annotations

import csv
import json
import re
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from brachx.app import cli
from brachx.control import brachiation as br
from brachx.datasets import experts
from brachx.envs import swing as swing_env
from brachx.jobs import gail as gail_job
from brachx.learn import gail
from brachx.robot import course as course_lib
from brachx.robot.config import default_robot
from brachx.robot.course import CourseSpec
from brachx.robot.perturb import Ranges
from brachx.utils.configs import config_dict, load_config
from brachx.utils.errors import CheckpointError
from brachx.utils.paths import CONFIGS_DIR, REPO_ROOT

REPO = REPO_ROOT

_SMALL: dict[int, str] = {}


def small_experts_path(k: int = 16) -> str:
    """The first k shipped experts in a temporary file, so that tiny runs with DAgger build
    k expert robots rather than all of them."""
    if k not in _SMALL:
        data = experts.load_experts(experts.SHIPPED_EXPERTS)
        arrays = {
            n: (v[:k] if experts.SCHEMA[n][0].startswith("(K") else v)
            for n, v in data.arrays.items()
        }
        path = Path(tempfile.mkdtemp(prefix="brachx_experts_")) / "experts.npz"
        _SMALL[k] = str(experts.save_experts(path, arrays, data.config))
    return _SMALL[k]


# A tiny GAIL run's fields (8 swings of 0.4 s, a pool of 2): the experts aside, which
# tiny_config adds (a temporary file); test_ablation and test_pipeline start from these too.
TINY_GAIL = dict(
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
    dagger_rounds=1,
    dagger_envs=4,
    dagger_steps=5,
    dagger_coef=0.5,
    dagger_loop_envs=4,
)


def tiny_config(**over):
    c = load_config(CONFIGS_DIR / "gail.py")
    c.update(dict(experts_path=small_experts_path(), **TINY_GAIL))
    c.update(over)
    return c


@pytest.fixture(scope="module")
def expert_data():
    """The shipped experts as 9-D pairs (with the robot inputs, as in the default config)."""
    return gail.expert_pairs(experts.load_experts(experts.SHIPPED_EXPERTS), True)


def test_config_is_gail_job():
    c = load_config(CONFIGS_DIR / "gail.py")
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


def test_behaviour_cloning_fits_expert_torques(expert_data):
    s = gail.Settings.from_config(
        tiny_config(bc_steps=300, bc_batch=512, dagger_rounds=0, dagger_coef=0.0)
    )
    pool = swing_env.build_pool(1, 0, s.sim_dt, Ranges(0.0, 0.0))
    tr = gail.make_trainer(s, pool, expert_data)
    policy = tr.policy(jax.jit(tr.init)(jax.random.key(0)))
    assert policy.context == swing_env.CONTEXT_NAMES and policy.in_dim == 9
    mu = np.asarray(jax.jit(policy.mean)(expert_data.obs))
    y = np.asarray(expert_data.torque)
    assert np.mean((mu - y) ** 2) < 0.25 * y.var()


def test_robot_inputs_reach_experts_pool_and_rollout():
    """The context columns are each expert's own robot, the pool's are its robots', and the
    rollout appends them to every observation; the paper's input stays 5-D."""
    data = experts.load_experts(experts.SHIPPED_EXPERTS)
    e9 = gail.expert_pairs(data, robot_inputs=True)
    e5 = gail.expert_pairs(data, robot_inputs=False)
    assert e9.obs.shape[1] == 9 and e5.obs.shape[1] == 5
    np.testing.assert_array_equal(np.asarray(e9.obs[:, :5]), np.asarray(e5.obs))
    steps = data.states.shape[1] - 1
    want = np.concatenate([data.arrays["link_length"], data.arrays["link_mass"]], axis=1)
    got = np.asarray(e9.obs[::steps, 5:])  # the first pair of every expert
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert np.all(np.asarray(e9.obs_std[5:7]) >= 0.005)  # floors keep z finite

    pool = swing_env.build_pool(3, 0, 0.004, Ranges(0.2, 0.03))
    np.testing.assert_allclose(
        np.asarray(pool.context[0]), swing_env.robot_context(default_robot()), rtol=1e-6
    )
    assert len(np.unique(np.asarray(pool.context[:, 0]))) == 3  # perturbed lengths differ
    env = swing_env.EnvSettings(horizon=0.08, swing_time=0.08)
    mx = swing_env.select(pool, jnp.asarray(1))
    x0 = jnp.concatenate([pool.q_start[1], jnp.zeros(2)])
    noise = jnp.zeros((env.num_steps, 1))
    rec = swing_env.rollout(
        mx, x0, lambda o, e: jnp.zeros(1), noise, env, pool.hand_site, pool.context[1]
    )
    assert rec["obs"].shape == (env.num_steps, 9)
    np.testing.assert_array_equal(
        np.asarray(rec["obs"][:, 5:]), np.broadcast_to(np.asarray(pool.context[1]), (10, 4))
    )

    s = gail.Settings.from_config(tiny_config(dagger_rounds=0, dagger_coef=0.0))
    with pytest.raises(ValueError, match="robot_inputs = True needs 9"):
        gail.make_trainer(s, pool, e5)


def test_expert_law_and_pool_are_the_experts_own():
    """DAgger's labeller gives each expert's recorded torque in its recorded states, corrects
    toward its swing elsewhere (Eq. 7 gains), and its pool robot k starts where expert k did."""
    data = experts.load_experts(experts.SHIPPED_EXPERTS)
    law = gail.expert_law(data, 12.0)
    assert law.kp == data.config["kp"] and law.dt == pytest.approx(0.002)
    k = 5
    obs = jnp.asarray(data.states[k, :-1])
    lab = np.asarray(jax.vmap(lambda o: gail.expert_torque(law, k, o))(obs))
    np.testing.assert_allclose(lab, data.torques[k], atol=1e-5)
    off = obs.at[:, 2].add(0.01)  # elbow 0.01 rad beyond the expert's
    lab_off = np.asarray(jax.vmap(lambda o: gail.expert_torque(law, k, o))(off))
    np.testing.assert_allclose(lab_off - lab, -law.kp * 0.01, atol=1e-4)  # nowhere near the clip
    # from T on, PD holds the plan's terminal state: no torque there, Kp per radian off it
    xf = data.arrays["xF"][k]
    at_end = jnp.asarray([0.95, xf[0], xf[1], xf[2], xf[3]])
    np.testing.assert_allclose(np.asarray(gail.expert_torque(law, k, at_end)), 0.0, atol=1e-5)
    off_end = np.asarray(gail.expert_torque(law, k, at_end.at[2].add(-0.02)))
    np.testing.assert_allclose(off_end, law.kp * 0.02, rtol=1e-4)
    # ... and continues the recorded swing's law there (the last recorded torque is PD on it)
    last = jnp.asarray(data.states[k, -2])
    near_t = np.asarray(gail.expert_torque(law, k, last.at[0].set(0.8)))
    assert abs(float(near_t[0]) - float(data.torques[k, -1, 0])) < 0.5

    s = gail.Settings.from_config(tiny_config())
    data = experts.load_experts(small_experts_path())
    dg = gail.make_dagger(s, data)
    assert dg.pool.q_start.shape[0] == 16
    np.testing.assert_allclose(np.asarray(dg.pool.q_start), data.arrays["x0"][:, :2], atol=1e-6)
    ctx = np.concatenate([data.arrays["link_length"], data.arrays["link_mass"]], axis=1)
    np.testing.assert_allclose(np.asarray(dg.pool.context), ctx, rtol=1e-6)
    with pytest.raises(ValueError, match="need make_trainer"):
        gail.make_trainer(
            s, swing_env.build_pool(1, 0, s.sim_dt, Ranges(0.0, 0.0)), gail.expert_pairs(data, True)
        )


def test_holding_context_swaps_the_links_while_hand_b_holds():
    c = jnp.asarray([0.31, 0.29, 0.5, 0.4])
    np.testing.assert_array_equal(np.asarray(swing_env.holding_context(c, 0)), np.asarray(c))
    np.testing.assert_array_equal(
        np.asarray(swing_env.holding_context(c, jnp.int32(1))), np.asarray(c)[[1, 0, 3, 2]]
    )


def _random_policy(hidden=(128, 128), context=(), torque_scale=8.0) -> gail.GailPolicy:
    k1, k2 = jax.random.split(jax.random.key(3))
    d = 5 + len(context)
    params = gail.MLP(hidden).init(k1, jnp.zeros((1, d)))["params"]
    mean = jax.random.normal(k2, (d,))
    return gail.GailPolicy(
        params, mean, jnp.ones(d) * 0.5, jnp.zeros(1), hidden, torque_scale, 12.0, tuple(context)
    )


def test_robot_input_policy_round_trip_and_full_model_wrapper(tmp_path):
    """A 9-D policy keeps its input names through save/load; the full-model wrapper feeds it
    the episode's robot in the holding frame, and a policy with unknown inputs is refused."""
    p = _random_policy(context=swing_env.CONTEXT_NAMES, torque_scale=0.1)  # never clipped
    gail.save_policy(tmp_path / "pol", p)
    q = gail.load_policy(tmp_path / "pol")
    assert q.context == swing_env.CONTEXT_NAMES and q.in_dim == 9
    obs9 = jax.random.normal(jax.random.key(6), (16, 9))
    np.testing.assert_array_equal(np.asarray(jax.vmap(p)(obs9)), np.asarray(jax.vmap(q)(obs9)))

    pol = gail.gail_policy(str(tmp_path / "pol"))
    obs = jnp.asarray([0.3, -0.5, -1.2, 1.0, 2.0])
    ca, cb = jnp.asarray([0.30, 0.30, 0.45, 0.45]), jnp.asarray([0.33, 0.27, 0.55, 0.36])
    hand_a = br.initial_state(2)
    ta = float(pol(ca, obs, hand_a))
    tb = float(pol(cb, obs, hand_a))
    assert ta != tb  # the robot changes the torque
    assert float(q(jnp.concatenate([obs, cb]))[0]) == pytest.approx(tb, abs=1e-6)
    swapped = jnp.asarray([0.27, 0.33, 0.36, 0.55])
    assert float(pol(swapped, obs, hand_a._replace(holding=jnp.int32(1)))) == pytest.approx(
        tb, abs=1e-6
    )
    base = default_robot()
    cfgs = [base, base.replace(link_length1=0.32, bar_spacing=base.spacing)]
    np.testing.assert_allclose(gail.contexts(cfgs)[1, 0], 0.32, rtol=1e-6)

    meta = json.loads((tmp_path / "pol" / "meta.json").read_text())
    assert meta["obs_names"][5:] == list(swing_env.CONTEXT_NAMES) and meta["in_dim"] == 9
    meta["obs_names"][5] = "wingspan"
    (tmp_path / "pol" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="robot inputs"):
        gail.load_policy(tmp_path / "pol")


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


def test_unit_scale_keeps_the_torques_and_one_structure_for_every_scale():
    """The scale folded into the output layer: the same torques (clip included) up to float32
    rounding, torque_scale 1, and policies of other scales share one pytree structure (so
    one compiled program) while the originals do not."""
    p, q = _random_policy(torque_scale=8.0), _random_policy(torque_scale=0.3)
    up, uq = gail.unit_scale(p), gail.unit_scale(q)
    obs = jax.random.normal(jax.random.key(5), (64, 5)) * 3.0
    for orig, unit in ((p, up), (q, uq)):
        np.testing.assert_allclose(unit.mean(obs), orig.mean(obs), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(unit(obs), orig(obs), rtol=1e-5, atol=1e-5)
        assert unit.torque_scale == 1.0
    assert np.any(np.abs(np.asarray(p.mean(obs))) > 12.0)  # the clip acts on p's torques
    assert jax.tree.structure(p) != jax.tree.structure(q)
    assert jax.tree.structure(up) == jax.tree.structure(uq)


def test_load_policy_refuses_bad_paths(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        gail.load_policy(tmp_path / "nothing")
    gail.save_policy(tmp_path / "pol", _random_policy())
    (tmp_path / "pol" / "meta.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(CheckpointError, match="not a GAIL policy"):
        gail.load_policy(tmp_path / "pol")
    gail.save_policy(tmp_path / "pol2", _random_policy())
    meta = json.loads((tmp_path / "pol2" / "meta.json").read_text())
    (tmp_path / "pol2" / "meta.json").write_text(json.dumps(meta | {"hidden": [64, 64]}))
    with pytest.raises(CheckpointError, match="does not match"):
        gail.load_policy(tmp_path / "pol2")


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_resumed_run_equals_uninterrupted_run(tmp_path, kill_when, capsys, monkeypatch):
    """train.py killed (SIGKILL) after its first checkpoint and its run resumed with the same
    config ends with the policy and metrics.csv of the uninterrupted run, bit for bit."""
    over = dict(epochs=12)
    straight = gail_job.run(tiny_config(**over), tmp_path / "a")
    assert straight["epochs_done"] == 12 and not straight["halted"]

    work = tmp_path / "b"
    default = config_dict(load_config(CONFIGS_DIR / "gail.py"))
    cmd = ["train.py", "--config=configs/gail.py", f"--workdir={work}"] + [
        f"--config.{k}={v}" for k, v in config_dict(tiny_config(**over)).items() if v != default[k]
    ]
    kill_when(cmd, (work / "checkpoints" / "2").is_dir, cwd=REPO)
    assert not (work / "policy").exists()  # killed mid-run
    # resumed here, through the same entry as train.py, on the chunks this process compiled
    # for the uninterrupted run: the epochs the killed process stored are read back as they
    # are, so they are compared with this process's bit for bit below
    assert cli.train(tiny_config(**over), work) == 0
    printed = capsys.readouterr().out
    assert re.search(r"gail: resumed from epoch (2|4|6|8|10)", printed), printed[-2000:]
    # the job's own halt (a stop at a checkpoint, without a signal) resumes the same way;
    # every checkpoint is committed only once metrics.csv holds the epochs it covers, so a
    # kill between the two never loses rows (SIGKILL's timing above cannot be chosen)
    at_save, manager = [], gail_job.manager

    def watched(directory):
        mgr = manager(directory)
        save = mgr.save

        def save_after_rows(step, *a, **k):
            at_save.append(
                (step, [int(float(r["epoch"])) for r in _rows(directory.parent / "metrics.csv")])
            )
            return save(step, *a, **k)

        mgr.save = save_after_rows
        return mgr

    with monkeypatch.context() as mp:
        mp.setattr(gail_job, "manager", watched)
        halted = gail_job.run(tiny_config(**over, halt_after_epochs=4), tmp_path / "c")
    assert at_save == [(2, [0, 1]), (4, [0, 1, 2, 3])]
    assert halted["halted"] and halted["epochs_done"] == 4
    assert gail_job.run(tiny_config(**over), tmp_path / "c")["epochs_done"] == 12
    assert _rows(tmp_path / "c" / "metrics.csv") == _rows(tmp_path / "a" / "metrics.csv")

    pa, pb = (
        gail.load_policy(tmp_path / "a" / "policy"),
        gail.load_policy(tmp_path / "b" / "policy"),
    )
    for x, y in zip(jax.tree.leaves(pa), jax.tree.leaves(pb), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    ra, rb = _rows(tmp_path / "a" / "metrics.csv"), _rows(tmp_path / "b" / "metrics.csv")
    assert [int(float(r["epoch"])) for r in rb] == list(range(12))
    assert ra == rb  # every logged metric of every epoch, bit for bit

    # the training checkpoint directory loads as a policy too (its latest step)
    pc = gail.load_policy(tmp_path / "a" / "checkpoints")
    ctx = swing_env.robot_context(default_robot())
    obs = jnp.asarray([[0.1, -0.7, -1.5, 0.5, 1.0, *ctx]])
    assert pa.in_dim == 9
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
    with pytest.raises(CheckpointError, match="different config"):
        gail_job.run(tiny_config(policy_lr=1e-2), tmp_path / "a")


def test_bad_dagger_and_handover_settings_are_refused():
    with pytest.raises(ValueError, match="dagger_rounds = -1"):
        gail.Settings.from_config(tiny_config(dagger_rounds=-1))
    with pytest.raises(ValueError, match="dagger_loop_envs = 0"):
        gail.Settings.from_config(tiny_config(dagger_loop_envs=0))
    from brachx.jobs import eval as eval_job

    c = load_config(CONFIGS_DIR / "eval.py")
    c.gail_handover = 0.0
    with pytest.raises(ValueError, match="config.gail_handover=0.0"):
        eval_job.validate(c)


def test_after_the_handover_the_elbow_is_damped(tmp_path):
    gail.save_policy(
        tmp_path / "pol", _random_policy(context=swing_env.CONTEXT_NAMES, torque_scale=0.1)
    )
    ctx = jnp.asarray(gail.contexts([default_robot()])[0])
    obs = jnp.asarray([0.9, -0.5, -1.2, 1.0, 2.0])
    damp = gail.gail_policy(str(tmp_path / "pol"), kd=2.0, handover=0.8)
    assert float(damp(ctx, obs, br.initial_state(2))) == pytest.approx(-2.0 * 2.0)
    assert float(damp(ctx, obs.at[0].set(0.5), br.initial_state(2))) != pytest.approx(
        -2.0 * 2.0, abs=1e-6
    )


def test_bar_inputs_reach_experts_pool_and_the_full_model_policy(tmp_path):
    """A policy conditioned on the next bar: the experts' pairs carry each expert's own bar
    after the robot context, a course pool gives each robot its own swing and bar, and in the
    full model the policy reads the bar of the swing under way."""
    data = experts.load_experts(small_experts_path())
    bars = np.stack([np.linspace(0.3, 0.5, 16), np.linspace(-0.08, 0.08, 16)], 1)
    data = data._replace(arrays={**data.arrays, "bar_offset": bars})
    e11 = gail.expert_pairs(data, robot_inputs=True, bar_inputs=True)
    e9 = gail.expert_pairs(data, robot_inputs=True)
    assert e11.obs.shape[1] == 11
    np.testing.assert_array_equal(np.asarray(e11.obs[:, :9]), np.asarray(e9.obs))
    steps = data.states.shape[1] - 1
    np.testing.assert_allclose(np.asarray(e11.obs[::steps, 9:]), bars, rtol=1e-6)
    with pytest.raises(ValueError, match="config.bar_inputs=True needs config.robot_inputs=True"):
        gail.Settings.from_config(tiny_config(bar_inputs=True, robot_inputs=False))

    spec = CourseSpec(gap_min=0.35, gap_max=0.45)
    pool = swing_env.build_pool(6, 2, 0.004, Ranges(0.2, 0.03), swings=spec)
    b = np.asarray(pool.bar)
    assert np.all((b[:, 0] >= 0.35) & (b[:, 0] <= 0.45)) and len(np.unique(b[:, 0])) == 6
    np.testing.assert_allclose(np.asarray(pool.target_xz), b + [0, default_robot().bar_height])
    idx = jnp.asarray([4, 1])
    full = np.asarray(swing_env.pool_inputs(pool, idx, 6))
    np.testing.assert_array_equal(full[:, :4], np.asarray(pool.context)[[4, 1]])
    np.testing.assert_array_equal(full[:, 4:], b[[4, 1]])
    assert swing_env.pool_inputs(pool, idx, 0).shape == (2, 0)
    row = swing_env.build_pool(2, 2, 0.004, Ranges(0.2, 0.03))  # the row: one spacing ahead
    np.testing.assert_allclose(np.asarray(row.bar), [[default_robot().spacing, 0.0]] * 2)

    p = _random_policy(context=swing_env.INPUT_NAMES, torque_scale=0.1)  # never clipped
    gail.save_policy(tmp_path / "pol", p)
    q = gail.load_policy(tmp_path / "pol")
    assert q.context == swing_env.INPUT_NAMES and q.in_dim == 11
    meta = json.loads((tmp_path / "pol" / "meta.json").read_text())
    assert meta["obs_names"][9:] == ["bar_dx", "bar_dz"] and "target bar" in meta["inputs"]
    courses = course_lib.draw_courses(CourseSpec(handholds=3), 2, 5)
    ctx = gail.contexts([default_robot()] * 2, courses)
    assert ctx.shape == (2, 4 + 2 * 3)
    np.testing.assert_allclose(ctx[1, 4:].reshape(3, 2), course_lib.gaps(courses[1])[1:], rtol=1e-6)
    pol = gail.gail_policy(str(tmp_path / "pol"))
    obs = jnp.asarray([0.3, -0.5, -1.2, 1.0, 2.0])
    torques = []
    for k in range(4):  # swing 3 and after: the last bar
        ctrl = br.initial_state(2)._replace(swing=jnp.int32(k))
        tk = float(pol(jnp.asarray(ctx[1]), obs, ctrl))
        want = jnp.concatenate(
            [obs, jnp.asarray(ctx[1, :4]), jnp.asarray(ctx[1, 4 + 2 * min(k, 2) :][:2])]
        )
        assert float(q(want)[0]) == pytest.approx(tk, abs=1e-6)
        torques.append(tk)
    assert torques[0] != torques[1] and torques[3] == torques[2]
    # along the row every swing reads (spacing, 0)
    row_ctx = gail.contexts([default_robot()])[0]
    np.testing.assert_allclose(row_ctx[4:], [default_robot().spacing, 0.0], rtol=1e-6)


def test_a_bar_policy_regrasps_on_the_pose_that_reaches_its_bar():
    """During a re-grasp the conditioned policy's elbow is held stiff on the inverse
    kinematics of the swing's bar (the pose a plan ends in); outside one, and for a row
    policy, the torque is the network's."""
    cfg = default_robot()
    bars = course_lib.draw_courses(CourseSpec(handholds=2), 1, 3)
    ctx = jnp.asarray(gail.contexts([cfg], bars)[0])
    g = br.default_gains()._replace(regrasp_open=0.1, kp=40.0, kd=2.0)
    dx, dz = course_lib.gaps(bars[0])[2]  # swing 1's bar
    q_f = course_lib.reach_posture(cfg.link_length1, cfg.link_length2, dx, dz)[1]
    obs = jnp.asarray([1.2, 0.3, q_f - 0.1, 0.0, 0.5])
    hold = br.initial_state(2)._replace(phase=jnp.int32(br.HOLD), swing=jnp.int32(1))
    during = hold._replace(t_regrasp=jnp.asarray(0.05))
    p = _random_policy(context=swing_env.INPUT_NAMES, torque_scale=0.1)
    pol = gail.net_policy(kd=2.0, handover=2.0, gains=g)
    want = 40.0 * 0.1 + 2.0 * (0.0 - 0.5)
    assert float(pol((p, ctx), obs, during)) == pytest.approx(want, abs=1e-4)
    free = float(gail.net_policy(kd=2.0, handover=2.0)((p, ctx), obs, during))
    assert float(pol((p, ctx), obs, hold._replace(t_regrasp=jnp.asarray(-1.0)))) == pytest.approx(
        free
    )
    row = _random_policy(context=swing_env.CONTEXT_NAMES, torque_scale=0.1)
    row_free = float(gail.net_policy(kd=2.0, handover=2.0)((row, ctx), obs, during))
    assert float(pol((row, ctx), obs, during)) == pytest.approx(row_free)
