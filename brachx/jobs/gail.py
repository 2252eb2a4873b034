"""The ``gail`` job (``configs/gail.py``): train the GAIL swing policy, log, export, evaluate.

The run is :func:`brachx.learn.gail.make_trainer`'s pure epoch, scanned in jitted chunks of
``checkpoint_every`` epochs; after each chunk the job writes the Orbax checkpoint, the CSV
log, TensorBoard events and the progress (a tqdm bar on a terminal, a line per checkpoint
elsewhere). A killed run restarted with the same command resumes from its latest checkpoint
and ends bit-identical to an uninterrupted one; a different config in the same workdir is
refused.
"""

from __future__ import annotations

import csv
import functools
import os
import sys
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from brachx.datasets import experts
from brachx.envs.swing import RobotPool
from brachx.learn.gail import (
    ExpertPairs,
    Settings,
    Trainer,
    build_pool,
    evaluate,
    expert_pairs,
    experts_path,
    make_dagger,
    make_trainer,
    policy_meta,
    save_policy,
)
from brachx.learn.gail.checkpoint import REMAKE, manager, policy_arrays
from brachx.learn.gail.inputs import course_spec
from brachx.learn.gail.settings import GENERATOR_FIELDS, REWARD_TYPES
from brachx.robot.course import CourseSpec
from brachx.robot.perturb import PAPER_RANGES
from brachx.utils.checkpoints import committed
from brachx.utils.checks import (
    MAX_SEED,
    MAX_TORQUE,
    PERTURBATION_FIELDS,
    Choice,
    ConflictError,
    Flag,
    Int,
    Real,
    Widths,
    check_fields,
    check_order,
)
from brachx.utils.configs import config_dict, settings_from
from brachx.utils.errors import CheckpointError
from brachx.utils.files import atomic_path, write_json_atomic
from brachx.utils.progress import Progress

# Config fields that may change between a run and its resumption (they do not affect results).
RESUMABLE_FIELDS = ("halt_after_epochs", "checkpoint_dir", "progress", "eval_envs")
# The job's own fields; every other field of configs/gail.py is a field of Settings.
JOB_FIELDS = {
    "job": "gail",  # which job train.py runs
    "experts_path": "",  # expert dataset (.npz); "" = the shipped brachx/data/experts.npz (1024)
    "checkpoint_every": 20,  # epochs per jitted chunk, Orbax checkpoint and log flush [-]
    "checkpoint_dir": "",  # exported policy; "" = <workdir>/policy
    "halt_after_epochs": 0,  # stop as if killed after this many epochs (tests); 0 = never
    "progress": True,  # progress: a bar on a terminal, else a line per checkpoint
    "eval_envs": 1024,  # deterministic evaluation swings after training (0 = none) [-]
}


# The domain of every field (brachx.learn.gail.settings.Settings for the meaning and unit
# of each).  Upper bounds: sizes (robots, batches, steps, widths) that fit in memory and end
# in reasonable time; times of at most 10 s; Adam step sizes <= 1; loss weights <= 1000.
# Lower bounds above 0 where a value divides or is logged in float32.
FIELDS: dict[str, Any] = {
    "seed": Int(0, MAX_SEED),
    "epochs": Int(0, 100_000),
    "num_envs": Int(1, 65_536),
    "pool_size": Int(1, 16_384),
    "pool_seed": Int(0, MAX_SEED),
    **PERTURBATION_FIELDS,
    "curriculum_epochs": Int(0, 100_000),
    "curriculum_start": Real(lo=0, hi=1),
    "sim_dt": Real(lo=1e-4, hi=0.02),  # [s]
    "substeps": Int(1, 100),
    "horizon": Real(lo=0, lo_open=True, hi=10),  # [s]
    "swing_time": Real(lo=0, lo_open=True, hi=10),  # [s]; at most horizon
    "torque_limit": Real(lo=0, lo_open=True, hi=MAX_TORQUE),
    "success_radius": Real(lo=0, lo_open=True, hi=1),  # [m]
    "success_speed": Real(lo=0, lo_open=True, hi=10),  # [m/s]
    "success_early": Real(lo=0, hi=10),  # [s]; at most swing_time
    "hidden": Widths(),
    "robot_inputs": Flag(),
    "bar_inputs": Flag(),
    "disc_hidden": Widths(),
    "init_std": Real(lo=1e-6, hi=10),  # [N m]; its log is a parameter
    "noise_corr_time": Real(lo=0, hi=10),  # [s]
    "min_std": Real(lo=1e-6, hi=10),  # [N m]; its log is the floor
    "policy_lr": Real(lo=0, lo_open=True, hi=1),
    "disc_lr": Real(lo=0, lo_open=True, hi=1),
    "disc_steps": Int(1, 1000),
    "disc_batch": Int(1, 1_048_576),
    "disc_grad_penalty": Real(lo=0, hi=1000),
    "pg_steps": Int(1, 1000),
    "pg_batch": Int(1, 4_194_304),
    "gamma": Real(lo=0, hi=1),
    "entropy_coef": Real(lo=0, hi=1000),
    **GENERATOR_FIELDS,
    "reward_type": Choice(REWARD_TYPES),
    "gail_weight": Real(lo=0, hi=1000),
    "arrival_weight": Real(lo=0, hi=1000),
    "arrival_radius": Real(lo=1e-3, hi=1),  # [m]; divides a distance
    "arrival_speed": Real(lo=1e-3, hi=10),  # [m/s]; divides a speed
    "energy_weight": Real(lo=0, hi=1000),  # [1/J]
    "bc_steps": Int(0, 1_000_000),
    "bc_batch": Int(1, 1_048_576),
    "bc_lr": Real(lo=0, lo_open=True, hi=1),
    "bc_coef": Real(lo=0, hi=1000),
    "dagger_rounds": Int(0, 1000),
    "dagger_envs": Int(0, 65_536),  # >= 1 with DAgger
    "dagger_steps": Int(0, 1_000_000),
    "dagger_coef": Real(lo=0, hi=1000),
    "dagger_loop_envs": Int(0, 65_536),  # >= 1 with DAgger
    # the job's own
    "checkpoint_every": Int(1, 100_000),
    "halt_after_epochs": Int(0, 100_000),
    "progress": Flag(),
    "eval_envs": Int(0, 65_536),
}
FREE = ("job", "experts_path", "checkpoint_dir")
MAX_CONTROL_STEPS = 10_000  # control steps of one rollout (horizon / (sim_dt * substeps))


def validate(config: Any) -> None:
    """Every field against its domain (:data:`FIELDS`), then the combinations (one line
    naming the fields otherwise)."""
    check_fields(config, FIELDS, FREE)
    check_order(config, "swing_time", "horizon")
    check_order(config, "success_early", "swing_time")
    if config.dagger_rounds > 0 or config.dagger_coef > 0:
        for key in ("dagger_envs", "dagger_loop_envs"):
            if config[key] < 1:
                raise ConflictError(
                    f"config.{key}={config[key]!r}: must be >= 1 with DAgger on"
                    f" (config.dagger_rounds={config.dagger_rounds!r},"
                    f" config.dagger_coef={config.dagger_coef!r})"
                )
    steps = settings_from(Settings, config).env.num_steps
    if not 2 <= steps <= MAX_CONTROL_STEPS:
        raise ConflictError(
            f"config.horizon={config.horizon!r} over config.sim_dt={config.sim_dt!r} x"
            f" config.substeps={config.substeps!r} is {steps} control steps;"
            f" must be >= 2 and <= {MAX_CONTROL_STEPS}"
        )
    try:
        Settings.from_config(config)  # its own checks, all covered above
    except (TypeError, ValueError) as err:
        raise ConflictError(str(err)) from None


def _plot_curves(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    ax[0].plot(ep, [r["disc/loss"] for r in rows], label="discriminator loss")
    ax[0].plot(ep, [r["gen/loss"] for r in rows], label="generator loss  -log D(policy)")
    ax[0].set_xlabel("epoch")
    ax[0].legend()
    ax[0].set_title("GAIL losses (cf. paper Fig. 5)")
    ax[1].plot(ep, [r["disc/acc_expert"] for r in rows], label="D accuracy, expert")
    ax[1].plot(ep, [r["disc/acc_policy"] for r in rows], label="D accuracy, policy")
    ax[1].plot(ep, [r["reward/disc"] for r in rows], label="mean disc. reward")
    ax[1].set_xlabel("epoch")
    ax[1].legend()
    ax[2].plot(ep, [r["swing/success"] for r in rows], label="swing success (stochastic)")
    ax[2].plot(ep, [r["policy/std"] for r in rows], label="policy std [N m]")
    ax[2].set_xlabel("epoch")
    ax[2].set_ylim(0, 1.05)
    ax[2].legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


class _Run(NamedTuple):
    pool: RobotPool
    expert: ExpertPairs
    trainer: Trainer
    chunk: Callable  # jitted: ``every`` epochs
    chunk_tail: Callable  # jitted: ``every`` epochs of which the first n_left count
    init: Callable  # jitted trainer.init
    swings: CourseSpec | None  # the experts' course distribution (None: the row)


@functools.lru_cache(maxsize=2)
def _compiled_run(s: Settings, experts_file: str, every: int) -> _Run:
    """Pool, experts, trainer and the jitted chunks of a run; cached so that a run resumed in
    the same process (or the same settings trained again) builds and compiles nothing twice."""
    data = experts.load_experts(experts_file)
    expert = expert_pairs(data, s.robot_inputs, s.bar_inputs)
    swings = course_spec(data)  # course experts: every pool robot on a swing of a course
    pool = build_pool(s, swings=swings)
    dagger = make_dagger(s, data) if s.uses_dagger else None
    tr = make_trainer(s, pool, expert, dagger)

    @jax.jit
    def chunk(state, rng):
        return jax.lax.scan(lambda st, _: tr.epoch(st, rng), state, None, length=every)

    @jax.jit
    def chunk_tail(state, rng, n_left):  # a final partial chunk (epochs % every != 0)
        def body(st, i):
            new, m = tr.epoch(st, rng)
            keep = i < n_left
            st = jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, st)
            return st, m

        return jax.lax.scan(body, state, jnp.arange(every))

    return _Run(pool, expert, tr, chunk, chunk_tail, jax.jit(tr.init), swings)


def run(config: Any, workdir: str | os.PathLike) -> dict[str, Any]:
    """The ``gail`` job: train (resuming from ``<workdir>/checkpoints``), log, export, evaluate.

    Writes ``<workdir>/metrics.csv`` (one row per epoch), TensorBoard events
    in ``<workdir>/tb``, ``<workdir>/curves.png``, checkpoints every
    ``checkpoint_every`` epochs, the exported policy (``checkpoint_dir``, default
    ``<workdir>/policy``) and ``<workdir>/summary.json``; returns the summary.
    ``halt_after_epochs > 0`` stops after that many epochs as if killed (tests).
    """
    import orbax.checkpoint as ocp
    from tensorboardX import SummaryWriter

    t_start = time.perf_counter()
    workdir = Path(workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    s = Settings.from_config(config)
    cfg_dict = config_dict(config)
    every = max(1, int(config.checkpoint_every))

    # a checkpoint of another config is refused before anything is built
    mgr = manager(workdir / "checkpoints")
    ckpt_cfg = {k: v for k, v in cfg_dict.items() if k not in RESUMABLE_FIELDS}
    step = mgr.latest_step()
    if step is not None:
        meta = mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        old = {k: v for k, v in meta["info"]["config"].items() if k not in RESUMABLE_FIELDS}
        if old != ckpt_cfg:
            diff = sorted(k for k in set(old) | set(ckpt_cfg) if old.get(k) != ckpt_cfg.get(k))
            raise CheckpointError(
                f"{workdir / 'checkpoints'} holds a run with a different config ({diff});"
                " use another workdir"
            )

    t0 = time.perf_counter()
    compiled = _compiled_run(s, str(experts_path(config)), every)
    pool, expert, tr = compiled.pool, compiled.expert, compiled.trainer
    t_pool = time.perf_counter() - t0
    print(
        f"gail: {expert.obs.shape[0]} expert pairs, pool of {s.pool_size} robots built in"
        f" {pool.build_s:.1f} s; {s.num_envs} swings/epoch, {s.env.num_steps} control steps"
        f" of {s.env.control_dt * 1e3:.0f} ms",
        flush=True,
    )
    rng = jax.random.key(s.seed)

    if step is not None:
        abstract = compiled.init.eval_shape(rng)  # the jit's own trace, when it has one
        restore = ocp.args.Composite(state=ocp.args.StandardRestore(abstract))
        state = committed(mgr.restore(step, args=restore)["state"])
        print(f"gail: resumed from epoch {int(state.epoch)}", flush=True)
    else:
        t0 = time.perf_counter()
        state = jax.block_until_ready(committed(compiled.init(rng)))
        dag = f", DAgger {s.dagger_rounds} rounds x {s.dagger_envs} swings" * (s.dagger_rounds > 0)
        took = time.perf_counter() - t0
        print(f"gail: init (behaviour cloning {s.bc_steps} steps{dag}) {took:.1f} s")
    start = int(state.epoch)

    csv_path = workdir / "metrics.csv"
    rows: list[dict] = []
    if csv_path.is_file() and start > 0:
        with csv_path.open() as f:
            rows = [
                {k: int(float(v)) if k == "epoch" else float(v) for k, v in r.items()}
                for r in csv.DictReader(f)
                if int(float(r["epoch"])) < start
            ]
    keys: list[str] | None = None

    chunk, chunk_tail = compiled.chunk, compiled.chunk_tail

    halt = int(config.halt_after_epochs)
    writer = SummaryWriter(str(workdir / "tb"))
    bar = Progress(
        s.epochs, "epoch", "gail", initial=start, enabled=None if config.progress else False
    )
    t_train = time.perf_counter()
    epoch_times = []
    halted = False
    e = start
    while e < s.epochs:
        n = min(every, s.epochs - e)
        t0 = time.perf_counter()
        if n == every:
            state, m = chunk(state, rng)
        else:
            state, m = chunk_tail(state, rng, n)
        m = {k: np.asarray(v)[:n] for k, v in m.items()}
        epoch_times.append((time.perf_counter() - t0, n))
        for i in range(n):
            row = {"epoch": e + i} | {k: float(v[i]) for k, v in m.items()}
            rows.append(row)
            for k, v in row.items():
                if k != "epoch":
                    writer.add_scalar(k, v, e + i)
        e += n
        keys = list(rows[-1].keys())
        # the rows go to disk before the checkpoint that covers them: a kill between the two
        # then leaves rows ahead of the newest checkpoint (a resume drops them and recomputes
        # them), never a checkpoint whose rows were lost
        _write_csv(csv_path, rows, keys)
        policy = tr.policy(state)
        info = {"config": cfg_dict, "epoch": e, "remake": REMAKE}
        mgr.save(
            e,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state),
                policy=ocp.args.StandardSave(policy_arrays(policy)),
                meta=ocp.args.JsonSave(policy_meta(policy, info)),
            ),
        )
        mgr.wait_until_finished()
        last = rows[-1]
        bar.update(
            f"D {last['disc/loss']:.3f}, acc_e {last['disc/acc_expert']:.2f},"
            f" acc_p {last['disc/acc_policy']:.2f}, succ {last['swing/success']:.2f}",
            n,
        )
        if halt and e >= halt and e < s.epochs:
            halted = True
            break
    bar.close()
    writer.close()
    t_train = time.perf_counter() - t_train
    if rows:
        _plot_curves(rows, workdir / "curves.png")
    summary: dict[str, Any] = {
        "epochs_done": int(state.epoch),
        "halted": halted,
        "time/pool_s": t_pool,
        "time/train_s": t_train,
    }
    if len(epoch_times) > 1:  # the first chunk includes compilation
        tt = sum(t for t, _ in epoch_times[1:])
        nn_ = sum(n for _, n in epoch_times[1:])
        summary["time/epoch_s"] = tt / nn_
        summary["time/first_chunk_s"] = epoch_times[0][0]
    if rows:
        summary |= {f"final/{k}": v for k, v in rows[-1].items() if k != "epoch"}
    if halted:
        mgr.close()
        return summary

    policy = tr.policy(state)
    out = Path(config.checkpoint_dir or workdir / "policy")
    n_eval = int(config.eval_envs)
    if n_eval > 0:
        t0 = time.perf_counter()
        # held-out robots (other pool seeds) at the paper's ranges and at 1.5x them
        for name, scale, k in (("eval_in", 1.0, 1), ("eval_1.5x", 1.5, 2)):
            held = build_pool(
                s, range_scale=scale, seed=s.pool_seed + 1000 * k, swings=compiled.swings
            )
            ev = evaluate(
                policy,
                held,
                s,
                n_eval,
                jax.random.key(s.seed + 1000 * k),
                scale * PAPER_RANGES.angle_deg,
            )
            summary |= {f"{name}/{kk}": v for kk, v in ev.items()}
        summary["time/eval_s"] = time.perf_counter() - t0
    summary["time/total_s"] = time.perf_counter() - t_start
    info = {
        "remake": REMAKE,
        "argv": sys.argv[1:],
        "config": cfg_dict,
        "versions": {p: metadata.version(p) for p in ("jax", "flax", "optax", "mujoco")},
        "summary": summary,
    }
    save_policy(out, policy, info)
    mgr.close()
    write_json_atomic(workdir / "summary.json", summary)
    for k, v in summary.items():
        print(f"gail: {k} = {v:.4g}" if isinstance(v, float) else f"gail: {k} = {v}")
    print(f"gail: policy written to {out}")
    return summary


def _write_csv(path: Path, rows: list[dict], keys: list[str]) -> None:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
