"""The ``ablation`` job: each row's gail config, its environment steps, refused bad rows, and
the job at tiny size end to end (two rows trained, evaluated in one Table 1 on the full
model, a second run resuming every row and cell instead of redoing it)."""

from __future__ import annotations

import json

import pytest
from test_gail import TINY_GAIL, small_experts_path

from brachx.app import cli
from brachx.envs.brachiation import steps_for
from brachx.envs.episodes import EpisodeSetup
from brachx.eval import rollouts
from brachx.eval.runner import Runner
from brachx.jobs import ablation
from brachx.jobs import gail as gail_job
from brachx.learn.gail.settings import PAPER_VERSION, Settings
from brachx.utils.configs import load_config, settings_from
from brachx.utils.paths import CHECKPOINTS_DIR, CONFIGS_DIR

# the tiny GAIL run of tests/learn/test_gail.py, with the PPO rows and the ablation's own
# fields tiny too
TINY = dict(
    **TINY_GAIL,
    ppo_minibatch=128,
    ppo_epochs=2,
    eval_episodes=2,
    eval_chunk=2,
    eval_scales="1",
    eval_recovery_scales="2",
)


def _config(**over):
    c = load_config(CONFIGS_DIR / "ablation.py")
    c.update(over)
    return c


def test_each_row_sets_its_own_fields_over_the_shared_ones():
    c = _config(bc_steps=77, seed=5)
    rows = {r: ablation.row_config(c, r) for r in ablation.ROWS}
    for r, rc in rows.items():
        assert rc.seed == 5 and rc.job == "gail", r  # shared: the same seeds in every row
        gail_job.validate(rc)
    assert rows["bc"].bc_steps == 77 and rows["bc"].epochs == 0 and rows["bc"].dagger_rounds == 0
    assert rows["dagger"].epochs == 0 and rows["dagger"].dagger_rounds > 0
    assert all(rows["gail_reinforce"][k] == v for k, v in PAPER_VERSION.items())
    ppo = rows["gail_ppo"]
    assert ppo.generator == "ppo" and ppo.bc_steps == 0 and ppo.bc_coef == 0
    assert ppo.dagger_rounds == 0 and ppo.dagger_coef == 0
    assert rows["gail_ppo_bc"].generator == "ppo" and rows["gail_ppo_bc"].bc_steps == 77
    assert rows["shipped"].generator == "reinforce" and rows["shipped"].dagger_rounds > 0
    # the evaluation is Table 1's, on its own seed, over every row's policy
    ev = ablation.eval_config(c, ablation.policy_columns(["a", "b"]))
    assert ev.job == "table1" and ev.controllers == "gail@a,gail@b" and ev.seed == c.eval_seed


def test_environment_steps_count_every_rollout_of_a_run():
    c = _config(**TINY)
    s = settings_from(Settings, ablation.row_config(c, "shipped"))
    per = s.env.num_steps  # 50 control steps of 8 ms in 0.4 s
    want = (1 * 4 + 4 * (8 + 4)) * per  # DAgger warm start, then 4 epochs of 8 + 4 swings
    assert per == 50 and ablation.swing_model_steps(s) == want
    assert ablation.swing_model_steps(settings_from(Settings, ablation.row_config(c, "bc"))) == 0
    ft = ablation.finetune_config(c, str(CHECKPOINTS_DIR / "gail_pre_finetune"))
    setup = EpisodeSetup.from_config(ft, None)
    one = steps_for(1, setup.gains, setup.spec, setup.base.timestep)
    assert ablation.full_model_steps(ft) == ft.rounds * 2 * ft.episodes * one  # scales 1, 1.5


@pytest.mark.parametrize(
    "over, words",
    [
        (dict(rows="bc,bc"), "config.rows='bc,bc': a row is listed twice"),
        (dict(rows="bc,nosuch"), "config.rows='bc,nosuch'"),
        (dict(swing_time=0.9, horizon=0.8), "row 'bc': config.swing_time=0.9"),
        (dict(eval_scales="1,9"), "config.eval_scales='1,9'"),
    ],
)
def test_bad_rows_and_fields_are_refused_before_anything_runs(tmp_path, capsys, over, words):
    workdir = tmp_path / "run"
    assert cli.train(_config(**over), workdir) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and words in err, err
    assert not workdir.exists()


def test_the_job_trains_its_rows_evaluates_them_in_one_program_and_resumes(tmp_path, monkeypatch):
    c = _config(**TINY, experts_path=small_experts_path(), rows="bc,gail_ppo")
    cli.validate(c)
    programs = len(rollouts._ROLLOUTS)
    doc = ablation.run(c, tmp_path)
    # both rows' networks have one structure: their four cells ran one compiled rollout
    assert len(rollouts._ROLLOUTS) - programs == 2  # the program and what keeps it alive
    rows = doc["rows"]
    assert list(rows) == ["bc", "gail_ppo"]
    assert rows["bc"]["swing_model_steps"] == 0 and rows["gail_ppo"]["swing_model_steps"] > 0
    for r in rows.values():
        assert r["train_s"] > 0
        assert (tmp_path / "rows" / r["row"] / "policy" / "meta.json").is_file()
        cells = doc["results"][f"gail@{r['policy']}"]["cells"]
        assert set(cells) == {"in_distribution", "recovery_2x"}
        assert cells["in_distribution"]["episodes"] == 2
    table = (tmp_path / "ablation.md").read_text()
    assert table.count("\n| `") == 2 and "GAIL, PPO, no BC, no DAgger" in table
    assert json.loads((tmp_path / "metrics.json").read_text())["rows"]["bc"]["row"] == "bc"

    # a second run trains nothing and runs no cell: every unit is read back
    def refuse(*args, **kwargs):
        raise AssertionError("ran again")

    monkeypatch.setattr(gail_job, "run", refuse)
    monkeypatch.setattr(Runner, "cell", refuse)
    again = ablation.run(c, tmp_path)
    assert again["rows"] == json.loads(json.dumps(rows))
    assert (tmp_path / "ablation.md").read_text() == table
