"""The eval and Table 1 jobs at tiny size, with the shipped GAIL policy on the full model.

One :class:`Runner` serves every test here, so the full-model GAIL rollout (batch 6, one
swing) is compiled once.  10 episodes per cell in chunks of 6 run a padded last chunk.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from brachx.eval import rollouts
from brachx.eval.runner import Runner
from brachx.jobs import eval as eval_job
from brachx.jobs import table1
from brachx.learn import gail
from brachx.robot.batch import take
from brachx.utils.configs import load_config
from brachx.utils.paths import CHECKPOINTS_DIR, CONFIGS_DIR
from brachx.utils.stats import fmt_rate

EPISODES, CHUNK = 10, 6
# Seed 7 is not the evaluation's (0) nor a fine-tune round's (1, 1001, ...).
SEED = 7


def _config(name: str):
    c = load_config(CONFIGS_DIR / name)
    c.controllers, c.episodes, c.chunk, c.seed = "gail", EPISODES, CHUNK, SEED
    c.swings = 1
    c.gail_checkpoint = str(CHECKPOINTS_DIR / "gail")
    c.grasp_checkpoint = str(CHECKPOINTS_DIR / "grasp_net")
    return c


@pytest.fixture(scope="module")
def runner():
    return Runner(_config("table1.py"))


@pytest.fixture(scope="module")
def table(runner, tmp_path_factory):
    c = _config("table1.py")
    c.scales, c.recovery_scales = "1", "2"
    out = tmp_path_factory.mktemp("table1")
    doc = table1.run(c, out, runner)
    return doc, out


def test_shipped_gail_policy_swings_the_full_model(table):
    """The shipped policy in the Table 1 job on 10 in-distribution robots and 10 starts at
    twice the training range: at least 8 of 10 caught and held in each cell.  Its documented
    rates are 95.3 % [92.0, 97.3] and 100 % [98.5, 100], so fewer than 8 of 10 has
    probability 1.0 % in distribution; checkpoints/gail_plain (1.6 % and 2.7 % in Table 1)
    passes with probability below 1e-10."""
    doc, _ = table
    cells = doc["results"]["gail"]["cells"]
    for name in ("in_distribution", "recovery_2x"):
        s = cells[name]
        assert s["episodes"] == EPISODES and s["faults"] == 0
        k = round(s["swing_success"][0] * EPISODES)
        assert k >= 8, (name, k, s["causes"])
    assert 15.0 < cells["in_distribution"]["energy_J"][0] < 40.0


def test_table1_job_writes_its_table_and_metrics(table):
    doc, out = table
    text = (out / "table1.md").read_text()
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["meta"]["config"]["episodes"] == EPISODES
    s = on_disk["results"]["gail"]["cells"]["in_distribution"]
    ran = doc["results"]["gail"]["cells"]["in_distribution"]
    assert s["swing_success"] == pytest.approx(ran["swing_success"])
    head = text.splitlines()[0]
    assert head.count("(paper)") == 1 and "GAIL (ours)" in head
    row = next(r for r in text.splitlines() if r.startswith("| grasp success, in distribution"))
    assert fmt_rate(s["swing_success"]) in row and "58%" in row  # ours, then the paper's
    rec = next(r for r in text.splitlines() if r.startswith("| recovery: success at 2x"))
    assert fmt_rate(on_disk["results"]["gail"]["cells"]["recovery_2x"]["swing_success"]) in rec
    compute = float(re.search(r"\| compute time per trajectory \| ([\d.]+) ms", text).group(1))
    assert 0.0 < compute < 100.0  # the policy's inference over one swing


def test_eval_job_writes_rows_metrics_and_plot(runner, tmp_path):
    c = _config("eval.py")
    c.scales = "1"
    doc = eval_job.run(c, tmp_path, runner)
    s = doc["results"]["gail"]["1"]
    table = (tmp_path / "table.md").read_text().splitlines()
    assert table[0] == eval_job.TABLE_HEAD.splitlines()[0]
    assert table[2].startswith(f"| gail | 1 | {fmt_rate(s['swing_success'])} |")
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["results"]["gail"]["1"]["episode_success"] == pytest.approx(s["episode_success"])
    png = (tmp_path / "success.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    # a runner does not serve a config whose cells it would run differently
    c.episodes = CHUNK
    with pytest.raises(ValueError, match="runner was built for episodes = 10"):
        eval_job.run(c, tmp_path / "other", runner)
    assert not (tmp_path / "other").exists()


def test_padded_chunks_give_every_episode_its_own_result(runner):
    """10 episodes in chunks of 6: the last chunk is padded by wrapping.  Rotating the
    episodes by 5 puts each one in another chunk and lane (and others in the padding); every
    episode's statistics are bit for bit the same."""
    cell = runner.setup.cell(EPISODES, 1.0, SEED)
    pol, ctx = runner.gail("gail"), gail.contexts(cell.cfgs)

    def run(order):
        res, _ = rollouts.run(
            cell.env, pol, ctx[order], 0, runner.gains, take(cell.mx, cell.axes, order),
            cell.axes, cell.q0[order], 1, CHUNK,
        )  # fmt: skip
        return res

    base = run(np.arange(EPISODES))
    perm = np.roll(np.arange(EPISODES), 5)
    moved = run(perm)
    assert all(v.shape[0] == EPISODES for v in base.values())
    for f, v in base.items():
        np.testing.assert_array_equal(moved[f], v[perm], f)
    assert len({float(e) for e in base["energy"][:, 0]}) > EPISODES // 2  # distinct robots
