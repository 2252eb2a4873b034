"""The ``ablation`` job (``configs/ablation.py``): what each ingredient of the GAIL recipe buys,
trained and evaluated on the same seeds and robots, in one command.

Every row of :data:`ROWS` is a run of the ``gail`` job (:mod:`brachx.jobs.gail`) on the
config's training fields with the row's own fields set over them; the ``shipped`` row adds
the full-model DAgger fine-tune (:mod:`brachx.jobs.gail_finetune`, with
``configs/gail_finetune.py``'s settings and ``finetune_rounds`` x ``finetune_episodes``).
Then every row's policy is evaluated as a ``gail@DIR`` column of one Table 1
(:mod:`brachx.jobs.table1`, with ``configs/table1.py``'s settings and the ``eval_*``
fields): in distribution, at ``eval_scales`` x the ranges and recovery at
``eval_recovery_scales``, with 95 % intervals.  The rows' networks of one architecture share
one compiled full-model rollout (:class:`brachx.eval.runner.Runner`).

Writes ``<workdir>/ablation.md`` (one line per row: training wall-clock, environment steps,
success per cell, energy), ``<workdir>/metrics.json``, each row's run under
``<workdir>/rows/<row>/`` and the evaluation's cells under ``<workdir>/eval/``.  Resumable:
a finished row is kept in ``<workdir>/rows/done/`` (its wall-clock, steps and policy), an
unfinished row's ``gail`` run resumes from its own checkpoints, and finished evaluation cells
are kept as Table 1 keeps them; a killed run restarted with the same command goes on.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from brachx.envs.brachiation import steps_for
from brachx.envs.episodes import EpisodeSetup
from brachx.eval.runner import Runner
from brachx.jobs import eval as eval_job
from brachx.jobs import gail as gail_job
from brachx.jobs import gail_finetune, table1
from brachx.learn.gail.settings import PAPER_VERSION, Settings
from brachx.utils.checks import MAX_SEED, ConflictError, Int, Names, check_fields
from brachx.utils.configs import config_dict, load_config, names, settings_from
from brachx.utils.files import write_text_atomic
from brachx.utils.paths import CHECKPOINTS_DIR, CONFIGS_DIR
from brachx.utils.progress import Progress
from brachx.utils.resume import UnitStore
from brachx.utils.stats import fmt_mean, fmt_rate

NO_DAGGER = {"dagger_rounds": 0, "dagger_coef": 0.0}
NO_BC = {"bc_steps": 0, "bc_coef": 0.0}
# The PPO rows' settings (docs/gail.md, "The PPO generator"): a larger step than REINFORCE's,
# running input statistics, the R1 penalty on the discriminator and a wider arrival bonus.
PPO = {
    "generator": "ppo",
    "policy_lr": 3e-4,
    "ppo_normalize_obs": True,
    "disc_grad_penalty": 10.0,
    "arrival_radius": 0.1,
}
# row -> (what it is, the gail fields it sets over the config's)
ROWS: dict[str, tuple[str, dict[str, Any]]] = {
    "bc": ("behaviour cloning only", {"epochs": 0, **NO_DAGGER}),
    "dagger": ("BC + DAgger warm start, no discriminator", {"epochs": 0}),
    "gail_reinforce": ("GAIL, REINFORCE, the paper's version", dict(PAPER_VERSION)),
    "gail_ppo": ("GAIL, PPO, no BC, no DAgger", {**PPO, **NO_BC, **NO_DAGGER}),
    "gail_ppo_bc": ("GAIL, PPO, BC warm start, no DAgger", {**PPO, **NO_DAGGER}),
    "shipped": ("BC + DAgger + GAIL (REINFORCE) + full-model fine-tune", {}),
}
FINETUNED = ("shipped",)  # rows whose policy goes through the full-model fine-tune

# The gail job's fields that are not the ablation's: each row writes its own policy and runs
# to its end.
_NOT_TRAINING = ("job", "checkpoint_dir", "halt_after_epochs")
TRAINING_FIELDS = tuple(k for k in gail_job.FIELDS if k not in _NOT_TRAINING)
OWN_FIELDS: dict[str, Any] = {
    "rows": Names(tuple(ROWS)),
    "eval_episodes": Int(1, 1_000_000),  # per cell
    "eval_seed": Int(0, MAX_SEED),
    "eval_chunk": Int(1, 8192),
    "eval_scales": table1.FIELDS["scales"],
    "eval_recovery_scales": table1.FIELDS["recovery_scales"],
    "finetune_rounds": gail_finetune.FIELDS["rounds"],
    "finetune_episodes": Int(1, 1_000_000),
}
FIELDS: dict[str, Any] = {**{k: gail_job.FIELDS[k] for k in TRAINING_FIELDS}, **OWN_FIELDS}
FREE = ("job", "experts_path")
# ablation field -> the Table 1 field it sets
_EVAL = {
    "eval_episodes": "episodes",
    "eval_seed": "seed",
    "eval_chunk": "chunk",
    "eval_scales": "scales",
    "eval_recovery_scales": "recovery_scales",
}


def composed_defaults(job: str) -> Any:
    """The defaults a job made of the others starts from (``configs/ablation.py``,
    ``configs/pipeline.py``): the gail job's training fields, the fine-tune's size and the
    evaluation's episodes, seed and chunk, each read from its own config file."""
    import ml_collections

    gail = load_config(CONFIGS_DIR / "gail.py")
    table1_c = load_config(CONFIGS_DIR / "table1.py")
    finetune = load_config(CONFIGS_DIR / "gail_finetune.py")
    c = ml_collections.ConfigDict()
    c.job = job  # which job train.py runs
    for k in TRAINING_FIELDS:
        c[k] = gail[k]
    c.finetune_rounds = finetune.rounds  # full-model DAgger rounds [-]
    c.finetune_episodes = finetune.episodes  # episodes per scale per round [-]
    c.eval_episodes = table1_c.episodes  # full-model episodes per cell [-]
    c.eval_seed = table1_c.seed  # the evaluation's robots and starts (no training seed) [-]
    c.eval_chunk = table1_c.chunk  # episodes per compiled batch [-]
    return c


def gail_config(config: Any) -> Any:
    """``configs/gail.py`` with the training fields of ``config`` (an ablation or pipeline
    config)."""
    c = load_config(CONFIGS_DIR / "gail.py")
    for k in TRAINING_FIELDS:
        c[k] = config[k]
    return c


def row_config(config: Any, row: str, workdir: Path | None = None) -> Any:
    """The ``gail`` job's config of ``row``: :func:`gail_config`, the config's experts, then
    the row's own fields (its policy in ``<workdir>/rows/<row>/policy``)."""
    c = gail_config(config)
    c.experts_path = config.experts_path
    for k, v in ROWS[row][1].items():
        c[k] = v
    c.checkpoint_dir = str(row_dir(workdir, row) / "policy") if workdir else ""
    return c


def row_dir(workdir: Path, row: str) -> Path:
    return Path(workdir) / "rows" / row


def finetune_config(config: Any, start: str) -> Any:
    """The fine-tune of a row's policy ``start``: ``configs/gail_finetune.py`` with the
    ablation's rounds and episodes."""
    c = load_config(CONFIGS_DIR / "gail_finetune.py")
    c.gail_checkpoint = start
    c.rounds = int(config.finetune_rounds)
    c.episodes = int(config.finetune_episodes)
    return c


def eval_config(config: Any, controllers: str) -> Any:
    """Table 1 of ``controllers``: ``configs/table1.py`` with those of the ``eval_*`` fields
    that ``config`` has (an ablation config has all, a pipeline config some)."""
    c = load_config(CONFIGS_DIR / "table1.py")
    c.controllers = controllers
    for mine, theirs in _EVAL.items():
        if mine in config:
            c[theirs] = config[mine]
    return c


def policy_columns(policies: list[str]) -> str:
    """The rows' policies as Table 1 controllers (``gail@DIR,...``)."""
    return ",".join(f"gail@{p}" for p in policies)


def _conflict(where: str, err: Exception) -> ConflictError:
    return ConflictError(f"{where}: {err}")


def validate(config: Any) -> list[str]:
    """The rows, once every field is in its domain and each row's gail config, the
    fine-tune's and the evaluation's pass their own jobs' checks (one line naming the row
    and the field otherwise)."""
    check_fields(config, FIELDS, FREE)
    rows = names(config, "rows")
    if len(set(rows)) != len(rows):
        raise ConflictError(f"config.rows={config.rows!r}: a row is listed twice")
    for row in rows:
        try:
            gail_job.validate(row_config(config, row))
        except ValueError as err:
            raise _conflict(f"row {row!r}", err) from None
    if any(r in FINETUNED for r in rows):
        try:
            start = str(CHECKPOINTS_DIR / "gail_pre_finetune")  # any policy: its fields
            gail_finetune.validate(finetune_config(config, start))
        except ValueError as err:
            raise _conflict("the fine-tune", err) from None
    ev = eval_config(config, policy_columns([str(CHECKPOINTS_DIR / "gail")]))  # rows' later
    try:
        table1.validate(ev)
    except ValueError as err:
        raise _conflict("the evaluation", err) from None
    return rows


def swing_model_steps(s: Settings) -> int:
    """Control steps of the training model a gail run of ``s`` rolls out to train: the
    DAgger warm start's rounds and every epoch's swings (and its DAgger-loss swings)."""
    per_epoch = s.num_envs + (s.dagger_loop_envs if s.dagger_coef > 0 else 0)
    rollouts = s.dagger_rounds * s.dagger_envs + s.epochs * per_epoch
    return int(rollouts * s.env.num_steps)


def full_model_steps(ft: Any) -> int:
    """Physics steps of the full model that the fine-tune ``ft`` rolls out (every round,
    every scale, one swing per episode with its hold check)."""
    setup = EpisodeSetup.from_config(ft, grasp_fn=None)
    per_episode = steps_for(1, setup.gains, setup.spec, setup.base.timestep)
    scales = eval_job.FIELDS["scales"].values(ft, "scales")
    return int(ft.rounds) * len(scales) * int(ft.episodes) * per_episode


def train_row(config: Any, row: str, workdir: Path) -> dict[str, Any]:
    """Train ``row`` (resuming its own runs): its policy, wall-clock and environment steps."""
    t0 = time.perf_counter()
    rc = row_config(config, row, workdir)
    summary = gail_job.run(rc, row_dir(workdir, row))
    policy = rc.checkpoint_dir
    s = settings_from(Settings, rc)
    doc: dict[str, Any] = {
        "row": row,
        "swing_model_steps": swing_model_steps(s),
        "full_model_steps": 0,
        "gail_summary": summary,
    }
    if row in FINETUNED:
        ft = finetune_config(config, policy)
        gail_finetune.run(ft, row_dir(workdir, row) / "finetune")
        policy = str(row_dir(workdir, row) / "finetune" / "policy")
        doc["full_model_steps"] = full_model_steps(ft)
    doc["policy"] = policy
    doc["train_s"] = time.perf_counter() - t0  # this process's share, if a run resumed
    return doc


def _steps(n: int) -> str:
    return f"{n / 1e6:.1f} M" if n else "0"


def render(trained: dict[str, dict], results: dict[str, Any], ev: dict[str, Any]) -> str:
    """The markdown table: one line per row."""
    cells = table1.cell_plan("gail@x", ev["recovery"], ev["scales"])
    head = [
        "row",
        "what",
        "training wall-clock",
        "swing-model steps (8 ms)",
        "full-model steps (2 ms)",
        *[name.replace("_", " ") for name, _, _ in cells],
        "energy per swing, all actuators [J]",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row, doc in trained.items():
        res = results[f"gail@{doc['policy']}"]["cells"]
        vals = [
            f"`{row}`",
            ROWS[row][0],
            f"{doc['train_s'] / 60:.1f} min",
            _steps(doc["swing_model_steps"]),
            _steps(doc["full_model_steps"]),
            *[fmt_rate(res[name]["swing_success"]) for name, _, _ in cells],
            fmt_mean(res["in_distribution"]["energy_J"], 1),
        ]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def run(config: Any, workdir: str | Path) -> dict[str, Any]:
    """The job: train every row (resuming), then evaluate their policies in one Table 1."""
    rows = validate(config)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    training = {k: v for k, v in config_dict(config).items() if k not in (*_EVAL, "rows")}
    done = UnitStore(workdir / "rows" / "done", training)
    trained: dict[str, dict] = {}
    before = [r for r in rows if done.get(r) is not None]
    if before:
        print(f"ablation: rows {before} trained before, in {done.folder}", flush=True)
    with Progress(len(rows), "row", "ablation", initial=len(before)) as bar:
        for row in rows:
            doc = done.get(row)
            if doc is None:
                doc = done.put(row, train_row(config, row, workdir))
                bar.update(f"{row} trained in {doc['train_s']:.0f} s")
            trained[row] = doc
    ev = eval_config(config, policy_columns([d["policy"] for d in trained.values()]))
    settings = table1.validate(ev)  # the rows' policies as the controllers, checked
    runner = Runner(ev)
    store = eval_job.cell_store(ev, workdir / "eval")
    results = table1.evaluate(runner, settings, int(ev.episodes), store, "ablation")
    table = render(trained, results, settings)
    note = (
        f"\n{int(ev.episodes)} full-model episodes per cell (seed {int(ev.seed)}), one swing"
        " each, 95 % intervals (Wilson for rates, normal for the energy over successful"
        " swings). Training wall-clock is this machine's, of the process that finished the"
        " row (a resumed row counts only its last process).\n"
    )
    print(table + note)
    write_text_atomic(workdir / "ablation.md", table + note)
    doc = {"meta": {"config": config_dict(config)}, "rows": trained, "results": results}
    write_text_atomic(workdir / "metrics.json", json.dumps(doc, indent=2, default=float))
    return doc
