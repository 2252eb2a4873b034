"""The ``pipeline`` job (``configs/pipeline.py``): the whole training pipeline from nothing in
one command: experts -> GAIL -> full-model fine-tune -> Table 1.

Each stage is its own job, run in this process on the outputs of the one before:

1. ``experts`` (:mod:`brachx.jobs.experts`, ``configs/experts.py``, ``num_experts``
   robots): ``<workdir>/experts/experts.npz``;
2. ``gail`` (:mod:`brachx.jobs.gail`, the config's training fields, on those experts):
   ``<workdir>/gail/policy``;
3. ``finetune`` (:mod:`brachx.jobs.gail_finetune`, ``finetune_rounds`` x
   ``finetune_episodes``): ``<workdir>/finetune/policy``, the pipeline's policy;
4. ``table1`` (:mod:`brachx.jobs.table1`, the ``eval_*`` fields, the fine-tuned policy as
   ``gail``): ``<workdir>/table1/table1.md``.

Every stage resumes on its own (expert chunks, GAIL checkpoints, fine-tune rounds, Table 1
cells), and a finished stage is kept in ``<workdir>/stages/`` with its wall-clock, so a
killed pipeline restarted with the same command goes on where it stopped.  Writes
``<workdir>/pipeline.md`` (the stages and their times) and ``<workdir>/metrics.json``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import jax

from brachx.jobs import experts as experts_job
from brachx.jobs import gail as gail_job
from brachx.jobs import gail_finetune, table1
from brachx.jobs.ablation import (
    OWN_FIELDS,
    TRAINING_FIELDS,
    eval_config,
    finetune_config,
    gail_config,
)
from brachx.utils.checks import ConflictError, Names, check_fields
from brachx.utils.configs import config_dict, load_config
from brachx.utils.files import write_text_atomic
from brachx.utils.paths import CHECKPOINTS_DIR, CONFIGS_DIR
from brachx.utils.progress import Progress
from brachx.utils.resume import UnitStore

# the ablation job's own fields that the pipeline has too, with their domains
_SHARED = ("finetune_rounds", "finetune_episodes", "eval_episodes", "eval_seed", "eval_chunk")
FIELDS: dict[str, Any] = {
    **{k: gail_job.FIELDS[k] for k in TRAINING_FIELDS},
    "num_experts": experts_job.FIELDS["num_experts"],
    **{k: OWN_FIELDS[k] for k in _SHARED},
    "eval_controllers": Names(("pd", "pd_nominal", "gail"), note="gail: the pipeline's policy"),
}
FREE = ("job",)


def outputs(workdir: Path) -> dict[str, Path]:
    """Where each stage writes what the next one reads."""
    w = Path(workdir)
    return {
        "experts": w / "experts" / "experts.npz",
        "gail": w / "gail" / "policy",
        "finetune": w / "finetune" / "policy",
        "table1": w / "table1" / "table1.md",
    }


def stage_config(config: Any, stage: str, workdir: Path | None) -> Any:
    """The config of ``stage``: its config file with the pipeline's fields (and, with a
    ``workdir``, the previous stage's output; without, the shipped stand-ins, to validate)."""
    out = outputs(workdir) if workdir is not None else None
    if stage == "experts":
        c = load_config(CONFIGS_DIR / "experts.py")
        c.num_experts = int(config.num_experts)
        return c
    if stage == "gail":
        c = gail_config(config)
        c.experts_path = str(out["experts"]) if out else ""
        c.checkpoint_dir = str(out["gail"]) if out else ""
        return c
    if stage == "finetune":
        start = out["gail"] if out else CHECKPOINTS_DIR / "gail_pre_finetune"
        return finetune_config(config, str(start))
    c = eval_config(config, str(config.eval_controllers))
    c.gail_checkpoint = str(out["finetune"] if out else CHECKPOINTS_DIR / "gail")
    return c


# stage -> the job module that runs it
JOBS: dict[str, Any] = {
    "experts": experts_job,
    "gail": gail_job,
    "finetune": gail_finetune,
    "table1": table1,
}
STAGES = tuple(JOBS)  # in the order they run


def validate(config: Any) -> None:
    """Every field against its domain, then every stage's config as its own job checks it
    (one line naming the stage and the field)."""
    check_fields(config, FIELDS, FREE)
    for stage in STAGES:
        try:
            JOBS[stage].validate(stage_config(config, stage, None))
        except ValueError as err:
            raise ConflictError(f"stage {stage}: {err}") from None


def _run_stage(stage: str, c: Any, workdir: Path) -> dict[str, Any]:
    # the experts job solves in float64 and switches it on for the process: switch it back,
    # so that the stages after it run their float32 programs as they do on their own
    x64 = bool(jax.config.jax_enable_x64)
    try:
        return JOBS[stage].run(c, workdir)
    finally:
        jax.config.update("jax_enable_x64", x64)


def run(config: Any, workdir: str | Path) -> dict[str, Any]:
    """The job: every stage that is not done yet, in order, then the report."""
    validate(config)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    done = UnitStore(workdir / "stages", config_dict(config))
    before = [s for s in STAGES if done.get(s) is not None]
    if before:
        print(f"pipeline: stages {before} done before, in {done.folder}", flush=True)
    stages: dict[str, dict] = {}
    with Progress(len(STAGES), "stage", "pipeline", initial=len(before)) as bar:
        for stage in STAGES:
            doc = done.get(stage)
            if doc is None:
                t0 = time.perf_counter()
                c = stage_config(config, stage, workdir)
                metrics = _run_stage(stage, c, workdir / stage)
                doc = {"seconds": time.perf_counter() - t0, "output": str(outputs(workdir)[stage])}
                if stage == "table1":
                    doc["results"] = metrics["results"]
                doc = done.put(stage, doc)
                bar.update(f"{stage} in {doc['seconds']:.0f} s")
            stages[stage] = doc
    total = sum(d["seconds"] for d in stages.values())
    lines = ["| stage | wall-clock | output |", "|---|---|---|"]
    lines += [f"| {s} | {d['seconds'] / 60:.1f} min | `{d['output']}` |" for s, d in stages.items()]
    lines.append(f"| all | {total / 60:.1f} min | |")
    text = "\n".join(lines) + (
        "\n\nWall-clock of the process that finished each stage (a resumed stage counts only"
        f" its last process). Table 1: `{outputs(workdir)['table1']}`.\n"
    )
    print(text)
    write_text_atomic(workdir / "pipeline.md", text)
    doc = {"meta": {"config": config_dict(config)}, "stages": stages, "total_s": total}
    write_text_atomic(workdir / "metrics.json", json.dumps(doc, indent=2, default=float))
    return doc
