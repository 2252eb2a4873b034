"""The ``pipeline`` job at tiny size: experts -> GAIL -> fine-tune -> Table 1 in one process,
each stage on the one before's output, float64 switched back off after the experts, and a
second run that finds every stage done."""

from __future__ import annotations

import json

import jax
import pytest
from test_gail import TINY_GAIL

from brachx.app import cli
from brachx.jobs import pipeline
from brachx.utils.configs import load_config
from brachx.utils.paths import CONFIGS_DIR


def _config(**over):
    c = load_config(CONFIGS_DIR / "pipeline.py")
    c.update(over)
    return c


@pytest.mark.parametrize(
    "over, words",
    [
        (dict(num_experts=0), "config.num_experts=0: must be >= 1"),
        (dict(eval_controllers="gail@x"), "config.eval_controllers='gail@x'"),
        (dict(swing_time=0.9, horizon=0.8), "stage gail: config.swing_time=0.9"),
    ],
)
def test_bad_fields_are_refused_before_anything_runs(tmp_path, capsys, over, words):
    assert cli.train(_config(**over), tmp_path / "run") == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and words in err, err
    assert not (tmp_path / "run").exists()


def test_stages_read_the_outputs_before_them(tmp_path):
    c = _config(epochs=7)
    out = pipeline.outputs(tmp_path)
    gail = pipeline.stage_config(c, "gail", tmp_path)
    assert gail.experts_path == str(out["experts"]) and gail.epochs == 7
    assert pipeline.stage_config(c, "finetune", tmp_path).gail_checkpoint == str(out["gail"])
    t1 = pipeline.stage_config(c, "table1", tmp_path)
    assert t1.gail_checkpoint == str(out["finetune"]) and t1.controllers == "pd,gail"
    assert pipeline.stage_config(c, "experts", tmp_path).num_experts == 1024


@pytest.mark.slow
def test_the_pipeline_runs_every_stage_from_nothing_and_resumes(tmp_path, monkeypatch):
    c = _config(
        **TINY_GAIL,
        num_experts=6,
        finetune_rounds=1,
        finetune_episodes=2,
        eval_controllers="gail",
        eval_episodes=2,
        eval_chunk=2,
    )
    cli.validate(c)
    doc = pipeline.run(c, tmp_path)
    assert not jax.config.jax_enable_x64  # the experts' float64 did not leak into the rest
    out = pipeline.outputs(tmp_path)
    assert all(p.exists() for p in out.values())
    assert list(doc["stages"]) == list(pipeline.STAGES)
    assert all(d["seconds"] > 0 for d in doc["stages"].values())
    gail_meta = json.loads((out["gail"] / "meta.json").read_text())
    assert gail_meta["info"]["config"]["experts_path"] == str(out["experts"])
    ft_meta = json.loads((out["finetune"] / "meta.json").read_text())
    assert ft_meta["info"]["finetuned_from"] == str(out["gail"])
    cells = doc["stages"]["table1"]["results"]["gail"]["cells"]
    assert cells["in_distribution"]["episodes"] == 2
    assert "| all |" in (tmp_path / "pipeline.md").read_text()

    def refuse(*args, **kwargs):
        raise AssertionError("ran again")

    for job in pipeline.JOBS.values():
        monkeypatch.setattr(job, "run", refuse)
    again = pipeline.run(c, tmp_path)
    assert again["stages"] == json.loads(json.dumps(doc["stages"]))
