"""The eval and Table 1 jobs at tiny size, with the shipped GAIL policy on the full model.

One :class:`Runner` serves every test here, so the full-model GAIL rollout (batch 2, one
swing) is compiled once.  9 episodes per cell in chunks of 2 run a padded last chunk.  The
batch is that of the ablation's, the pipeline's and the eval replay's tiny evaluations, so
the persistent compilation cache serves this program to whichever of them runs later.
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

EPISODES, CHUNK = 9, 2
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
    """The shipped policy in the Table 1 job on 9 in-distribution robots and 9 starts at
    twice the training range: at least 7 of 9 caught and held in each cell.  Its documented
    rates are 95.3 % [92.0, 97.3] and 100 % [98.5, 100], so fewer than 7 of 9 has
    probability 0.7 % in distribution; checkpoints/gail_plain (1.6 % and 2.7 % in Table 1)
    passes with probability below 1e-9."""
    doc, _ = table
    cells = doc["results"]["gail"]["cells"]
    for name in ("in_distribution", "recovery_2x"):
        s = cells[name]
        assert s["episodes"] == EPISODES and s["faults"] == 0
        k = round(s["swing_success"][0] * EPISODES)
        assert k >= 7, (name, k, s["causes"])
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


@pytest.fixture(scope="module")
def evaluated(runner, tmp_path_factory):
    """The eval job, uninterrupted, in this process: two cells (scales 1 and 2)."""
    c = _config("eval.py")
    c.scales = "1,2"
    out = tmp_path_factory.mktemp("eval")
    return c, eval_job.run(c, out, runner), out


def test_eval_job_writes_rows_metrics_and_plot(evaluated, runner, tmp_path):
    c, doc, out = evaluated
    s = doc["results"]["gail"]["1"]
    table = (out / "table.md").read_text().splitlines()
    assert table[0] == eval_job.TABLE_HEAD.splitlines()[0]
    assert table[2].startswith(f"| gail | 1 | {fmt_rate(s['swing_success'])} |")
    assert table[3].startswith("| gail | 2 | ")
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["results"]["gail"]["1"]["episode_success"] == pytest.approx(s["episode_success"])
    png = (out / "success.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    # each cell is kept with every episode's outcome, which agrees with the summary
    cell = json.loads((out / "cells" / "gail_robots_1x.json").read_text())
    per = cell["per_episode"]
    assert len(per["success"]) == EPISODES and "per_episode" not in s
    k = sum(map(sum, per["success"]))
    assert k == round(s["swing_success"][0] * EPISODES)
    failed = [c for row in per["cause"] for c in row if c != "ok"]
    assert len(failed) == EPISODES - k and sum(s["causes"].values()) == EPISODES - k
    # a runner does not serve a config whose cells it would run differently
    c = _config("eval.py")
    c.episodes = CHUNK
    with pytest.raises(ValueError, match="runner was built for episodes = 9"):
        eval_job.run(c, tmp_path / "other", runner)
    assert not (tmp_path / "other").exists()


def test_padded_chunks_give_every_episode_its_own_result(runner):
    """9 episodes in chunks of 2: the last chunk is padded by wrapping.  Rotating the
    episodes by 3 puts each one in another chunk (six in another lane, one in the padding
    beside it); every episode's statistics are bit for bit the same.  The jobs' own program
    runs them (the runner's switched PD/GAIL rollout, compiled once for this file)."""
    cell = runner.setup.cell(EPISODES, 1.0, SEED)
    pol, pp, axes = runner._one_program("gail", None, gail.contexts(cell.cfgs), cell)

    def run(order):
        res, _ = rollouts.run(
            cell.env, pol, rollouts._take_params(pp, axes, order), axes, runner.gains,
            take(cell.mx, cell.axes, order), cell.axes, cell.q0[order], 1, CHUNK,
        )  # fmt: skip
        return res

    base = run(np.arange(EPISODES))
    perm = np.roll(np.arange(EPISODES), 3)
    moved = run(perm)
    assert all(v.shape[0] == EPISODES for v in base.values())
    for f, v in base.items():
        np.testing.assert_array_equal(moved[f], v[perm], f)
    assert len({float(e) for e in base["energy"][:, 0]}) > EPISODES // 2  # distinct robots


def test_same_cell_in_two_jobs_is_bit_identical(evaluated, table, without_timings):
    """The Table 1 job's in-distribution cell and the eval job's scale-1 cell are the same
    config, seed and robots, run at different times in this process: identical to the bit."""
    ours = evaluated[1]["results"]["gail"]["1"]
    theirs = table[0]["results"]["gail"]["cells"]["in_distribution"]
    assert without_timings(ours) == without_timings(theirs)


def _eval_cli(workdir) -> list[str]:
    """``eval.py`` with the fields of :func:`_config` ("eval.py", scales 1 and 2)."""
    c = _config("eval.py")
    return ["eval.py", "--config=configs/eval.py", f"--workdir={workdir}"] + [
        f"--config.{k}={getattr(c, k)}"
        for k in ("controllers", "episodes", "chunk", "seed", "swings", "gail_checkpoint",
                  "grasp_checkpoint")
    ] + ["--config.scales=1,2"]  # fmt: skip


def test_killed_eval_resumes_and_ends_bit_identical(
    evaluated, runner, kill_when, without_timings, tmp_path, capsys
):
    """eval.py killed (SIGKILL) once its first cell is stored, then resumed in the same
    workdir with the same config: it runs only the second cell, and its metrics.json equals
    the uninterrupted in-process run's to the bit (timings aside).  The resume goes through
    the job in this process, on this file's runner (whose rollout is compiled already); the
    cell it reads back is the killed process's, as that process stored it."""
    from brachx.utils.paths import REPO_ROOT

    work = tmp_path / "run"
    first = work / "cells" / "gail_robots_1x.json"
    printed = kill_when(_eval_cli(work), first.exists, cwd=REPO_ROOT)
    assert (
        not (work / "metrics.json").exists()
        and not (work / "cells" / "gail_robots_2x.json").exists()
    ), printed
    stored = first.read_bytes()
    eval_job.run(evaluated[0], work, runner)  # the uninterrupted run's config
    assert "1 of 2 cells done before" in capsys.readouterr().out
    assert first.read_bytes() == stored  # read back, not run again
    resumed = json.loads((work / "metrics.json").read_text())
    uninterrupted = json.loads((evaluated[2] / "metrics.json").read_text())
    assert without_timings(resumed) == without_timings(uninterrupted)
    assert (work / "table.md").read_text() == (evaluated[2] / "table.md").read_text()
