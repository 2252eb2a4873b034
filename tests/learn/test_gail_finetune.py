"""DAgger on the full model (brachx.learn.gail.finetune, brachx.jobs.gail_finetune): labels,
refit and the job, at tiny size."""

from __future__ import annotations

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from brachx.app import cli
from brachx.control import brachiation as br
from brachx.envs import swing as swing_env
from brachx.jobs import gail_finetune as finetune_job
from brachx.learn import gail
from brachx.learn.gail import finetune as gail_finetune
from brachx.utils.configs import load_config
from brachx.utils.paths import CONFIGS_DIR, REPO_ROOT

REPO = REPO_ROOT


def _config(**kw):
    c = load_config(CONFIGS_DIR / "gail_finetune.py")
    for k, v in kw.items():
        setattr(c, k, v)
    return c


def test_fit_regresses_the_mean_on_the_labels():
    p = gail.GailPolicy(
        gail.MLP((32, 32)).init(jax.random.key(0), jnp.zeros((1, 9)))["params"],
        jnp.zeros(9),
        jnp.ones(9),
        jnp.zeros(1),
        hidden=(32, 32),
        context=swing_env.CONTEXT_NAMES,
    )
    x = np.asarray(jax.random.normal(jax.random.key(1), (2048, 9)), np.float32)
    y = (2.0 * x[:, 2] - x[:, 4]).astype(np.float32)
    data = gail_finetune.Labelled(x, y)
    before = float(np.mean((np.asarray(p.mean(jnp.asarray(x)))[:, 0] - y) ** 2))
    q, loss = gail_finetune.fit(p, data, steps=300, batch=256, lr=3e-3, key=jax.random.key(2))
    after = float(np.mean((np.asarray(q.mean(jnp.asarray(x)))[:, 0] - y) ** 2))
    assert after < 0.1 * before and loss < 0.2 * before
    assert q.context == p.context and q.hidden == p.hidden  # only the weights change


@pytest.mark.parametrize(
    "override, words",
    [
        ({"seed": 0}, "config.seed=0"),
        ({"swings": 2}, "config.swings=2"),
        ({"rounds": 0}, "config.rounds=0"),
        ({"fit_lr": 0.0}, "config.fit_lr=0.0"),
        ({"controllers": "pd"}, "config.controllers='pd'"),
        ({"handholds": -1}, "config.handholds=-1"),
        ({"handholds": 3, "gap_min": 0.5, "gap_max": 0.4}, "config.gap_min=0.5 must not exceed"),
        ({"handholds": 3, "gap_max": 0.6}, "config.gap_max=0.6, config.step_min=-0.08"),
    ],
)
def test_bad_settings_are_refused(override, words):
    with pytest.raises(ValueError, match=words.replace("(", r"\(")):
        finetune_job.validate(_config(**override))


TINY = dict(
    rounds=2,
    episodes=2,
    chunk=2,
    scales="1",
    fit_steps=5,
    fit_batch=64,
    save_labels=True,
    gail_checkpoint=str(REPO / "checkpoints" / "gail_pre_finetune"),
    grasp_checkpoint=str(REPO / "checkpoints" / "grasp_net"),
)


@pytest.fixture(scope="module")
def finetuned(tmp_path_factory):
    """The job at tiny size (two rounds of two episodes), uninterrupted, in this process."""
    c = _config(**TINY)
    cli.validate(c)
    out = tmp_path_factory.mktemp("finetune")
    return c, cli.run_one(c, out), out


def test_job_rolls_out_on_the_full_model_labels_both_hands_and_exports(finetuned):
    """Two rounds of two episodes with the shipped policy through the train.py job: the
    labelled states cover the swing (hand A holding) and the next swing's first second
    (hand B holding), the aggregate grows, and the exported policy loads."""
    c, metrics, tmp_path = finetuned
    with open(tmp_path / "rounds.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["round"]) for r in rows] == [0, 1]
    n0, n1 = int(rows[0]["samples"]), int(rows[1]["samples"])
    # about 1 s of policy steps (2 ms) per swing, two swings per episode, two episodes per round
    assert 1500 < n0 < 4200 and n1 > 1.8 * n0
    # Round 0 is the pre-fine-tune policy on two in-distribution robots: both swings caught
    # and held (it catches 84.8 % in Table 1; an untrained policy catches none).
    assert metrics["round0/success_1x"] == 1.0
    q = gail.load_policy(tmp_path / "policy")
    assert q.context == swing_env.CONTEXT_NAMES
    meta = json.loads((tmp_path / "policy" / "meta.json").read_text())
    assert meta["info"]["finetuned_from"].endswith("checkpoints/gail_pre_finetune")

    # The labels: the holding frame swaps the links, so hand B's swing reads l2 first.
    from brachx.control import plans
    from brachx.envs.episodes import EpisodeSetup
    from brachx.robot.config import default_robot
    from brachx.robot.perturb import sample_robots, swapped

    z = np.load(tmp_path / "labels.npz")
    x, y = z["x"], z["y"]
    assert x.shape == (n1, 9) and y.shape == (n1,)
    assert np.all(x[:, 0] <= float(c.gail_handover) + 1e-6)
    cfgs, q0, _ = sample_robots(2, 1.0, int(c.seed), default_robot())
    for r in cfgs:
        assert np.any(np.isclose(x[:, 5], r.link_length1, atol=1e-6))  # hand A holds
        assert np.any(np.isclose(x[:, 5], r.link_length2, atol=1e-6))  # hand B holds
    assert np.std(y) > 0.1  # PD's torques along real swings, not a constant

    # Every round-0 label is PD's torque there, recomputed here from the robot's own plan
    # (re-planned for the robot and the holding hand that the state's context names).
    x0, y0 = x[:n0], y[:n0]
    refs, conv, _ = plans.plan_references(cfgs, q0, hand_b=str(c.plan_model))
    assert conv.all()
    ctx = gail.contexts(cfgs)[:, :4]  # hand A holding; hand B holding swaps the links
    robot, holding = np.full(n0, -1), np.full(n0, -1)
    for i in range(2):
        for h, cx in enumerate((ctx[i], swing_env.robot_context(swapped(cfgs[i])))):
            hit = np.all(np.isclose(x0[:, 5:], cx, atol=1e-6), axis=1)
            robot[hit], holding[hit] = i, h
    assert np.all(robot >= 0) and set(holding) == {0, 1}
    gains = EpisodeSetup.from_config(c, None).gains
    pd_law = plans.pd_policy(gains)
    law = jax.jit(jax.vmap(lambda r, o, h: pd_law(r, o, br.initial_state(0)._replace(holding=h))))
    pick = jax.tree.map(lambda a: a[robot], refs)
    y_hat = np.asarray(law(pick, jnp.asarray(x0[:, :5]), jnp.asarray(holding)))
    np.testing.assert_allclose(y0, y_hat, atol=2e-4)


def test_killed_job_resumes_from_its_last_round_and_ends_the_same(
    finetuned, kill_when, tmp_path, capsys
):
    """train.py killed (SIGKILL) once its first round is stored, then resumed with the same
    config: it runs the second round only and ends with the uninterrupted run's policy,
    labels and rounds.csv (times aside), bit for bit.  The resume goes through the job's
    entry in this process, whose uninterrupted run compiled the recorder it reuses; the
    round it reads back is the killed process's, as that process stored it."""
    config, _, straight = finetuned
    work = tmp_path / "run"
    cmd = ["train.py", "--config=configs/gail_finetune.py", f"--workdir={work}"]
    cmd += [f"--config.{k}={v}" for k, v in TINY.items()]
    kill_when(cmd, (work / "rounds" / "round_0.json").exists, cwd=REPO)
    assert not (work / "rounds" / "round_1.json").exists() and not (work / "policy").exists()
    stored = (work / "rounds" / "round_0.json").read_bytes()
    capsys.readouterr()
    assert cli.train(config, work) == 0
    printed = capsys.readouterr().out
    assert "1 rounds done before" in printed, printed[-2000:]
    assert (work / "rounds" / "round_0.json").read_bytes() == stored  # read back, not re-run
    times = ("rollout_s", "round_s")

    def rows(d):
        with open(d / "rounds.csv") as f:
            return [{k: v for k, v in r.items() if k not in times} for r in csv.DictReader(f)]

    assert rows(work) == rows(straight)
    a, b = gail.load_policy(straight / "policy"), gail.load_policy(work / "policy")
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    la, lb = np.load(straight / "labels.npz"), np.load(work / "labels.npz")
    np.testing.assert_array_equal(la["x"], lb["x"])
    np.testing.assert_array_equal(la["y"], lb["y"])


def test_course_rollouts_label_each_swing_with_pd_on_its_own_plan():
    """``collect`` on two drawn courses of two handholds with the shipped policy conditioned
    on the next bar (``checkpoints/gail_course``): each labelled state reads the bar of the
    swing under way, both hands hold, and every label is PD's torque on the plan of that
    swing of that course (re-planned here), not on the row's plan."""
    from brachx.control import plans
    from brachx.envs.episodes import EpisodeSetup
    from brachx.learn.grasp_net import grasp_controller
    from brachx.robot.config import RobotConfig, default_robot
    from brachx.robot.course import draw_courses, gaps
    from brachx.robot.perturb import sample_robots

    c = _config(
        **{**TINY, "handholds": 2, "gail_checkpoint": str(REPO / "checkpoints" / "gail_course")}
    )
    finetune_job.validate(c)
    grasp_fn = grasp_controller(str(c.grasp), RobotConfig.finger_torque_limit, c.grasp_checkpoint)
    setup = EpisodeSetup.from_config(c, grasp_fn)
    net = gail.load_policy(c.gail_checkpoint)
    assert net.reads_bars
    seed, n, h = 7, 2, 2
    courses = draw_courses(finetune_job._spec(c), n, seed)
    args = (float(c.gail_handover), str(c.plan_model), n, None, courses)
    data, rate, record = gail_finetune.collect(setup, net, n, 1.0, seed, *args)
    x, y = data
    assert x.shape[1] == 11 and len(x) == len(y) > 2000  # about 1 s per swing, 4 swings
    assert 0.0 <= rate <= 1.0

    cfgs, q0, _ = sample_robots(n, 1.0, seed, default_robot())
    for r in cfgs:
        assert np.any(np.isclose(x[:, 5], r.link_length1, atol=1e-6))  # hand A holds
        assert np.any(np.isclose(x[:, 5], r.link_length2, atol=1e-6))  # hand B holds
    # (episode, swing) of each state, from the bar it reads: swing k of course i aims at
    # gaps(courses[i])[k + 1] (the swings after the last read the last bar, as PD's plan)
    ep, swing = np.full(len(x), -1), np.full(len(x), -1)
    for i in range(n):
        for k, bar in enumerate(gaps(courses[i])[1:]):
            hit = np.all(np.isclose(x[:, 9:], bar, atol=1e-6), axis=1)
            ep[hit], swing[hit] = i, k
    assert np.all(ep >= 0) and set(swing) == {0, 1} and set(ep) == {0, 1}
    refs, conv, _ = plans.course_references(cfgs, q0, courses, h, hand_b=str(c.plan_model))
    assert conv.all()
    law = plans.course_pd_policy(setup.gains)
    ctrl = lambda k: br.initial_state(0)._replace(swing=k)  # noqa: E731
    label = jax.jit(jax.vmap(lambda r, o, k: law(r, o, ctrl(k))))
    pick = jax.tree.map(lambda a: a[ep], refs)
    y_hat = np.asarray(label(pick, jnp.asarray(x[:, :5]), jnp.asarray(swing, jnp.int32)))
    np.testing.assert_allclose(y, y_hat, atol=2e-4)
    # the row's plan would label them otherwise
    row, _, _ = plans.plan_references(cfgs, q0, hand_b=str(c.plan_model))
    row_law = plans.pd_policy(setup.gains)
    y_row = np.asarray(
        jax.jit(jax.vmap(lambda r, o: row_law(r, o, br.initial_state(0))))(
            jax.tree.map(lambda a: a[ep], row), jnp.asarray(x[:, :5])
        )
    )
    assert np.abs(y_row - y).max() > 0.1
    # the swings that fold get the fold tilt, as in the course job: on seed 13's courses the
    # second episode's first swing folds and the first episode's none, so only the second's
    # states change with it (the same compiled recorder)
    seed = 13
    courses = draw_courses(finetune_job._spec(c), n, seed)
    cfgs, q0, _ = sample_robots(n, 1.0, seed, default_robot())
    assert plans.course_folding(cfgs, q0, courses, h).tolist() == [[0, 0], [1, 0]]
    runs = [
        gail_finetune.collect(setup, net, n, 1.0, seed, *args[:3], record, courses, fold_tilt=tilt)[
            0
        ].x
        for tilt in (None, np.radians(75.0))
    ]
    for i, x in enumerate(runs):  # the states of each episode, told apart by the bars read
        bars = [gaps(courses[e])[1:] for e in range(n)]
        mine = [
            np.any([np.all(np.isclose(x[:, 9:], b, atol=1e-6), axis=1) for b in bars[e]], 0)
            for e in range(n)
        ]
        runs[i] = [x[m] for m in mine]
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1].shape != runs[1][1].shape or np.abs(runs[0][1] - runs[1][1]).max() > 1e-3
