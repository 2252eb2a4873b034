"""The ``gail_finetune`` job (``configs/gail_finetune.py``): DAgger on the full model for a
GAIL policy (:mod:`brachx.learn.gail.finetune`).

Every field not set in its config is the eval job's (``configs/eval.py``), so the episodes
are the ones ``eval.py`` runs.  Outputs in the workdir: ``policy/`` (the fine-tuned policy,
the GAIL checkpoint format, loadable by :func:`brachx.learn.gail.load_policy` and as
``gail@DIR`` in ``eval.py``), ``rounds.csv``, ``metrics.json`` and, with ``save_labels``,
``labels.npz`` (the aggregate: inputs ``x`` (N, D), PD's torques ``y`` (N,) [N m]).
With ``handholds`` > 0 every episode runs a course of that many handholds, drawn from the
gap and height-step ranges with the round's seed (for a policy conditioned on the next bar).

After every round the policy, the aggregate and the round's row are kept in
``<workdir>/rounds/`` (the row last, atomically: a round is done when its row is there), so
a killed run restarted with the same command goes on from its last finished round and ends
with the same policy and ``rounds.csv`` as an uninterrupted run (times aside).  Each
round's fit draws from the key the uninterrupted run would have at that round.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from brachx.envs.episodes import EpisodeSetup
from brachx.eval.courses import fold_release, plan_settings
from brachx.jobs import course as course_job
from brachx.jobs import eval as eval_job
from brachx.learn.gail import load_policy, save_policy
from brachx.learn.gail.finetune import Labelled, collect, fit
from brachx.learn.grasp_net import grasp_controller
from brachx.robot.config import RobotConfig
from brachx.robot.course import CourseSpec, draw_courses
from brachx.utils.checks import MAX_SEED, Flag, Int, Names, Real
from brachx.utils.configs import config_dict
from brachx.utils.files import atomic_path
from brachx.utils.progress import Progress, Stages
from brachx.utils.resume import UnitStore

ROUNDS = "rounds"  # <workdir>/rounds: the finished rounds of a run
# The course job's fields the rollouts on courses read (configs/course.py): the plans'
# horizons and departure wedge, and the release tilt and time of the swings that fold.
COURSE_FIELDS = (
    "plan_horizons",
    "departure_time",
    "departure_margin",
    "departure_slope",
    "fold_tilt_deg",
    "fold_release_s",
)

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
    # courses (the policy conditioned on the next bar): handholds per episode, 0 = one swing
    # of the row; the gap and height-step ranges, plans and fold tilt are the course job's
    "handholds": Int(0, 100),
    **{k: course_job.FIELDS[k] for k in (*course_job.RANGE_FIELDS, *COURSE_FIELDS)},
}
FREE = eval_job.FREE


def validate(config) -> dict[str, Any]:
    """Checked settings (one-line errors naming the field and value)."""
    settings = eval_job.validate_with(config, FIELDS, FREE)
    if int(config.handholds) > 0:
        course_job.check_ranges(config, _spec(config))
        course_job.check_windows(config, plan_settings(config)[0])
    return settings


def _spec(config) -> CourseSpec:
    return CourseSpec(
        int(config.handholds), config.gap_min, config.gap_max, config.step_min, config.step_max
    )


def _round_dir(store: UnitStore, r: int) -> Path:
    return store.folder / f"round_{r}"


def _keep_round(store: UnitStore, r: int, net, data: Labelled, row: dict) -> dict:
    """Store round ``r`` (its policy and aggregate, then its row); returns the row as stored."""
    where = _round_dir(store, r)
    save_policy(where / "policy", net, {"round": r})
    with atomic_path(where / "labels.npz") as tmp:
        np.savez(tmp, x=data.x, y=data.y)
    stored = store.put(f"round_{r}", row)
    if r > 0:  # the aggregate of the round before is part of this one
        (_round_dir(store, r - 1) / "labels.npz").unlink(missing_ok=True)
    return stored


def _resume(store: UnitStore, net, rounds: int) -> tuple[list[dict], list[Labelled], Any]:
    """The rows, aggregate and policy after the finished rounds in ``store`` (none: the
    starting policy and nothing aggregated)."""
    rows = []
    for r in range(rounds):
        row = store.get(f"round_{r}")
        if row is None:
            break
        rows.append(row)
    if not rows:
        return [], [], net
    last = _round_dir(store, len(rows) - 1)
    with np.load(last / "labels.npz") as f:
        data = Labelled(f["x"], f["y"])
    return rows, [data], load_policy(last / "policy")


_EPISODES: dict[str, dict[str, Any]] = {}  # the last config's setup and recorder


def _episodes(config) -> dict[str, Any]:
    """``{"setup": EpisodeSetup, "record": Recorder | None}`` of ``config``, kept for the last
    config run in this process: a run of the same config again (a resume) rolls out on the
    recorder compiled by the run before, instead of tracing and compiling it again."""
    key = json.dumps(config_dict(config), sort_keys=True, default=str)
    if key not in _EPISODES:
        grasp_fn = grasp_controller(
            str(config.grasp), RobotConfig.finger_torque_limit, config.grasp_checkpoint or None
        )
        _EPISODES.clear()
        _EPISODES[key] = {"setup": EpisodeSetup.from_config(config, grasp_fn), "record": None}
    return _EPISODES[key]


def run(config, workdir: str | Path) -> dict[str, Any]:
    """The job: ``rounds`` of roll out, label, aggregate, refit; then export the policy."""
    settings = validate(config)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    episodes = _episodes(config)
    setup = episodes["setup"]
    net = load_policy(config.gail_checkpoint)
    scales = settings["scales"]
    n = int(config.episodes)
    store = UnitStore(workdir / ROUNDS, config_dict(config))
    horizons, departure = plan_settings(config)
    fold = config.get("fold_tilt_deg")
    fold_tilt = None if fold is None else float(np.radians(float(fold)))
    rows, agg, net = _resume(store, net, int(config.rounds))
    record = episodes["record"]
    key = jax.random.key(int(config.seed))
    for _ in rows:  # the key the uninterrupted run has after these rounds
        key, _ = jax.random.split(key)
    print(
        f"gail_finetune: {config.rounds} rounds x {n} episodes at scales {scales};"
        f" policy {config.gail_checkpoint}"
        + (f"; {len(rows)} rounds done before, in {store.folder}" if rows else "")
    )
    bar = Progress(int(config.rounds), "round", "gail_finetune", initial=len(rows))
    for r in range(len(rows), int(config.rounds)):
        t0 = time.perf_counter()
        succ = {}
        for j, scale in enumerate(scales):
            seed = int(config.seed) + 1000 * r + j
            courses = draw_courses(_spec(config), n, seed) if int(config.handholds) else None
            with Stages("plan", f"gail_finetune round {r} {scale:g}x plans") as stages:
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
                    courses,
                    fold_tilt,
                    fold_release(config),
                    horizons,
                    departure,
                    stages.stage,
                )
            episodes["record"] = record
            agg.append(data)
            succ[f"success_{scale:g}x"] = rate
        t_roll = time.perf_counter() - t0
        all_data = Labelled(*(np.concatenate(a) for a in zip(*agg, strict=True)))
        agg = [all_data]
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
        rows.append(_keep_round(store, r, net, all_data, row))
        bar.update(", ".join(f"{k} {v:.3g}" for k, v in succ.items()) + f", mse {loss:.3g}")
    bar.close()
    all_data = agg[0]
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
