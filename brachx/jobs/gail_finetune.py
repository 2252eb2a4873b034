"""The ``gail_finetune`` job (``configs/gail_finetune.py``): DAgger on the full model for a
GAIL policy (:mod:`brachx.learn.gail.finetune`).

Every field not set in its config is the eval job's (``configs/eval.py``), so the episodes
are the ones ``eval.py`` runs.  Outputs in the workdir: ``policy/`` (the fine-tuned policy,
the GAIL checkpoint format, loadable by :func:`brachx.learn.gail.load_policy` and as
``gail@DIR`` in ``eval.py``), ``rounds.csv``, ``metrics.json`` and, with ``save_labels``,
``labels.npz`` (the aggregate: inputs ``x`` (N, D), PD's torques ``y`` (N,) [N m]).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from brachx.envs.episodes import EpisodeSetup
from brachx.jobs import eval as eval_job
from brachx.jobs.checks import MAX_SEED, Flag, Int, Names, Real
from brachx.learn.gail import load_policy, save_policy
from brachx.learn.gail.finetune import Labelled, collect, fit
from brachx.learn.grasp_net import grasp_controller
from brachx.robot.config import RobotConfig
from brachx.utils.configs import config_dict
from brachx.utils.files import atomic_path

# The domain of every field: the eval job's (brachx.jobs.eval.FIELDS), narrowed where the
# fine-tune needs it, and the fit's own.  Upper bounds: sizes that end in reasonable time.
FIELDS: dict[str, Any] = {
    **eval_job.FIELDS,
    "controllers": Names(("gail",), note="the fine-tune job runs 'gail'"),
    "swings": Int(1, 1, note="the fine-tune job rolls out 1 swing"),
    "seed": Int(1, MAX_SEED, note="seed 0 draws the evaluation's robots"),
    "rounds": Int(1, 1000),
    "fit_steps": Int(1, 1_000_000),
    "fit_batch": Int(1, 1_048_576),
    "fit_lr": Real(lo=0, lo_open=True, hi=1),
    "save_labels": Flag(),
}
FREE = eval_job.FREE


def validate(config) -> dict[str, Any]:
    """Checked settings (one-line errors naming the field and value)."""
    return eval_job.validate_with(config, FIELDS, FREE)


def run(config, workdir: str | Path) -> dict[str, Any]:
    """The job: ``rounds`` of roll out, label, aggregate, refit; then export the policy."""
    settings = validate(config)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    grasp_fn = grasp_controller(
        str(config.grasp), RobotConfig.finger_torque_limit, config.grasp_checkpoint or None
    )
    setup = EpisodeSetup.from_config(config, grasp_fn)
    net = load_policy(config.gail_checkpoint)
    scales = settings["scales"]
    n = int(config.episodes)
    rows: list[dict[str, Any]] = []
    agg: list[Labelled] = []
    record = None
    key = jax.random.key(int(config.seed))
    print(
        f"gail_finetune: {config.rounds} rounds x {n} episodes at scales {scales};"
        f" policy {config.gail_checkpoint}"
    )
    for r in range(int(config.rounds)):
        t0 = time.perf_counter()
        succ = {}
        for j, scale in enumerate(scales):
            seed = int(config.seed) + 1000 * r + j
            data, rate, record = collect(
                setup,
                net,
                n,
                scale,
                seed,
                float(config.gail_handover),
                str(config.plan_model),
                int(config.chunk),
                record,
            )
            agg.append(data)
            succ[f"success_{scale:g}x"] = rate
        t_roll = time.perf_counter() - t0
        all_data = Labelled(*(np.concatenate(a) for a in zip(*agg, strict=True)))
        key, k_fit = jax.random.split(key)
        net, loss = fit(
            net, all_data, int(config.fit_steps), int(config.fit_batch), float(config.fit_lr), k_fit
        )
        row = {
            "round": r,
            **succ,
            "samples": int(all_data.x.shape[0]),
            "fit_mse": loss,
            "rollout_s": t_roll,
            "round_s": time.perf_counter() - t0,
        }
        rows.append(row)
        print(
            "  "
            + ", ".join(
                f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()
            ),
            flush=True,
        )
    info = {
        "finetuned_from": str(config.gail_checkpoint),
        "rounds": rows,
        "config": config_dict(config),
    }
    out = save_policy(workdir / "policy", net, info)
    if config.save_labels:
        with atomic_path(workdir / "labels.npz") as tmp:
            np.savez(tmp, x=all_data.x, y=all_data.y)
    with atomic_path(workdir / "rounds.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    metrics = {
        f"round{row['round']}/{k}": v for row in rows for k, v in row.items() if k != "round"
    }
    metrics["policy"] = str(out)
    metrics["seconds"] = time.perf_counter() - t_start
    print(f"gail_finetune: wrote {out} in {metrics['seconds']:.0f} s")
    return metrics
