"""The ``grasp`` job (``configs/grasp.py``): teacher data, the grasp regressor, its evaluation.

Collects the scripted teacher's grasp scenarios in MuJoCo C
(:mod:`brachx.datasets.grasp_data`), trains the MLP regressor
(:mod:`brachx.learn.grasp_net`), writes its checkpoint and compares the two on held-out
scenarios.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import jax
import numpy as np

from brachx.datasets import grasp_data as gd
from brachx.learn import grasp_net as gn
from brachx.robot.config import default_robot
from brachx.utils.checks import MAX_SEED, Int, Real, Widths, check_fields, check_order
from brachx.utils.configs import config_dict
from brachx.utils.files import atomic_path, write_json_atomic
from brachx.utils.progress import Progress
from brachx.utils.stats import fmt_count, wilson


def default_config_fields() -> dict[str, Any]:
    """The job's settings fields with their defaults (``configs/grasp.py`` is built from
    these): :class:`~brachx.datasets.grasp_data.ScenarioRanges`,
    :class:`~brachx.datasets.grasp_data.EpisodeSettings` and
    :class:`~brachx.learn.grasp_net.TrainSettings`, flattened to one number per field."""
    r, e, t = gd.ScenarioRanges(), gd.EpisodeSettings(), gn.TrainSettings()
    return {
        "bar_radius_min": r.bar_radius[0],
        "bar_radius_max": r.bar_radius[1],
        "offset_x_min": r.offset_x[0],
        "offset_x_max": r.offset_x[1],
        "offset_z": r.offset_z[1],
        "finger_q_noise": r.finger_q_noise,
        "finger_dq_noise": r.finger_dq_noise,
        "arm_q_noise_deg": r.arm_q_noise_deg,
        "arm_dq_range": r.arm_dq_range,
        **dataclasses.asdict(e),
        **dataclasses.asdict(t),
    }


def settings_of(config: Any) -> tuple[gd.ScenarioRanges, gd.EpisodeSettings, gn.TrainSettings]:
    """The three settings objects of a grasp config (the inverse of
    :func:`default_config_fields`)."""
    ranges = gd.ScenarioRanges(
        bar_radius=(float(config.bar_radius_min), float(config.bar_radius_max)),
        offset_x=(float(config.offset_x_min), float(config.offset_x_max)),
        offset_z=(-float(config.offset_z), float(config.offset_z)),
        finger_q_noise=float(config.finger_q_noise),
        finger_dq_noise=float(config.finger_dq_noise),
        arm_q_noise_deg=float(config.arm_q_noise_deg),
        arm_dq_range=float(config.arm_dq_range),
    )
    episode = gd.EpisodeSettings(
        close_time=float(config.close_time),
        hold_time=float(config.hold_time),
        settle_time=float(config.settle_time),
        max_slip=float(config.max_slip),
        record_every=int(config.record_every),
        chunk=int(config.chunk),
    )
    train = gn.TrainSettings(
        hidden=tuple(int(h) for h in config.hidden),
        learning_rate=float(config.learning_rate),
        epochs=int(config.epochs),
        batch_size=int(config.batch_size),
    )
    return ranges, episode, train


# The domain of every field.  Upper bounds: the bar fits the hand (radius <= 10 cm, offsets
# <= 10 cm), noise stays within the joints' reach, an episode phase lasts at most 10 s
# (MuJoCo steps of 2 ms), a chunk of scenarios at most 1024 (~16 MB each), and training
# sizes end in reasonable time.
FIELDS = {
    "seed": Int(0, MAX_SEED),
    "num_train_scenarios": Int(1, 1_000_000),
    "num_val_scenarios": Int(1, 1_000_000),
    "bar_radius_min": Real(lo=0, lo_open=True, hi=0.1),  # [m]
    "bar_radius_max": Real(lo=0, lo_open=True, hi=0.1),  # [m]
    "offset_x_min": Real(lo=0, hi=0.1),  # [m]
    "offset_x_max": Real(lo=0, hi=0.1),  # [m]
    "offset_z": Real(lo=0, hi=0.1),  # [m]
    "finger_q_noise": Real(lo=0, hi=math.pi),  # [rad]; clipped to the joint ranges anyway
    "finger_dq_noise": Real(lo=0, hi=100),  # [rad/s]
    "arm_q_noise_deg": Real(lo=0, hi=90),  # [deg]
    "arm_dq_range": Real(lo=0, hi=100),  # [rad/s]
    "close_time": Real(lo=0, lo_open=True, hi=10),  # [s]
    "hold_time": Real(lo=0, lo_open=True, hi=10),  # [s]
    "settle_time": Real(lo=0, hi=10),  # [s]; at most hold_time
    "max_slip": Real(lo=0, lo_open=True, hi=1),  # [m]
    "record_every": Int(1, 1000),
    "chunk": Int(1, 1024),
    "hidden": Widths(),
    "learning_rate": Real(lo=0, lo_open=True, hi=1),
    "epochs": Int(1, 100_000),
    "batch_size": Int(1, 1_048_576),
}
FREE = ("job", "checkpoint_dir")


def validate(c: Any) -> None:
    """Every field against its domain (:data:`FIELDS`), then the ranges' order."""
    check_fields(c, FIELDS, FREE)
    check_order(c, "bar_radius_min", "bar_radius_max")
    check_order(c, "offset_x_min", "offset_x_max")
    check_order(c, "settle_time", "hold_time")


def run(config: Any, workdir: str | os.PathLike) -> dict[str, Any]:
    """Collect teacher data, train, checkpoint and evaluate the grasp regressor.

    ``config`` is ``configs/grasp.py`` (an ``ml_collections`` ConfigDict or anything with
    the same attributes).  Writes the checkpoint
    (``config.checkpoint_dir``, default ``<workdir>/grasp_net``) and
    ``<workdir>/metrics.json`` and ``<workdir>/held_out.npz`` (every held-out
    scenario with the teacher's and the regressor's outcome); returns the
    metrics (flat dict, ``group/name``).
    """
    t_start = time.perf_counter()
    workdir = Path(workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    ranges, episode, settings = settings_of(config)
    robot = default_robot()
    lim = robot.finger_torque_limit
    k_train, k_val, k_net = jax.random.split(jax.random.key(int(config.seed)), 3)
    sc_train = gd.sample_scenarios(k_train, int(config.num_train_scenarios), ranges, robot)
    sc_val = gd.sample_scenarios(k_val, int(config.num_val_scenarios), ranges, robot)
    teacher = gd.teacher(lim)

    n_tr, n_val = int(config.num_train_scenarios), int(config.num_val_scenarios)
    # the scenarios simulated: teacher data (training, held out), then the regressor held out
    bar = Progress(n_tr + 2 * n_val, "scenario", "grasp")
    tick = lambda k: bar.update("", k)  # noqa: E731
    t0 = time.perf_counter()
    out_train = gd.run_scenarios(sc_train, teacher, robot, episode, record=True, progress=tick)
    out_val = gd.run_scenarios(sc_val, teacher, robot, episode, record=True, progress=tick)
    t_collect = time.perf_counter() - t0
    d_train, d_val = gd.to_dataset(out_train), gd.to_dataset(out_val)
    bar.write(
        f"teacher data: {int(out_train.success.sum())}/{n_tr} training and"
        f" {int(out_val.success.sum())}/{n_val} held-out scenarios succeeded;"
        f" {len(d_train.q)} + {len(d_val.q)} samples ({t_collect:.0f} s)"
    )
    if len(d_train.q) == 0 or len(d_val.q) == 0:
        raise ValueError("no successful teacher scenario to train or validate on")

    data = gn.train_data(d_train, d_val)
    t0 = time.perf_counter()
    net, hist = jax.jit(gn.make_train(settings, lim))(k_net, data)
    hist = jax.tree.map(np.asarray, hist)
    t_train = time.perf_counter() - t0
    every = max(1, settings.epochs // 10)
    for e in range(every - 1, settings.epochs, every):
        bar.write(
            f"epoch {e + 1:4d}  train MSE {hist['train/mse'][e]:.3e}"
            f"  val MSE {hist['val/mse'][e]:.3e} N^2 m^2"
        )
    y_val = np.asarray(data.y_val)
    q_val, dq_val = data.x_val[:, : gn.HAND_DOF], data.x_val[:, gn.HAND_DOF :]
    pred_val = np.asarray(jax.jit(jax.vmap(net))(q_val, dq_val))
    metrics: dict[str, Any] = {
        "data/train_scenarios": n_tr,
        "data/val_scenarios": n_val,
        "data/train_teacher_successes": int(out_train.success.sum()),
        "data/train_samples": len(d_train.q),
        "data/val_samples": len(d_val.q),
        "train/mse": float(hist["train/mse"][-1]),
        "val/mse": float(hist["val/mse"][-1]),
        "val/mse_clipped": float(np.mean((pred_val - y_val) ** 2)),
        "val/mse_over_target_var": float(hist["val/mse"][-1] / y_val.var(axis=0).mean()),
        "val/target_var": float(y_val.var(axis=0).mean()),
        "val/max_abs_err": float(np.abs(pred_val - y_val).max()),
    }

    ckpt = Path(config.checkpoint_dir or workdir / "grasp_net").resolve()
    info = {
        "remake": gn.REMAKE,
        "argv": sys.argv[1:],
        "config": config_dict(config),
        "robot": dataclasses.asdict(robot),
        "versions": {p: metadata.version(p) for p in ("jax", "flax", "optax", "mujoco")},
        "metrics": metrics,
    }
    gn.save_grasp_net(ckpt, net, info)
    loaded = gn.load_grasp_net(ckpt)  # evaluate what was saved

    t0 = time.perf_counter()
    out_net = gd.run_scenarios(sc_val, gn.controller(loaded), robot, episode, progress=tick)
    t_eval = time.perf_counter() - t0
    bar.close()
    for name, out in (("teacher", out_val), ("net", out_net)):
        k = int(out.success.sum())
        _, lo, hi = wilson(k, n_val)
        metrics |= {
            f"eval/{name}_successes": k,
            f"eval/{name}_success": k / n_val,
            f"eval/{name}_success_lo": lo,
            f"eval/{name}_success_hi": hi,
            f"eval/{name}_slip_median": float(np.median(out.slip)),
            f"eval/{name}_slip_max": float(np.max(out.slip)),
            f"eval/{name}_roll_median": float(np.median(out.roll)),
            f"eval/{name}_travel_under_max_slip": float(np.mean(out.travel < episode.max_slip)),
        } | {f"eval/{name}_fail_{c}": v for c, v in gd.failure_causes(out).items()}
    metrics |= {
        "eval/both_succeed": int((out_val.success & out_net.success).sum()),
        "eval/only_teacher_succeeds": int((out_val.success & ~out_net.success).sum()),
        "eval/only_net_succeeds": int((~out_val.success & out_net.success).sum()),
        "time/collect_s": t_collect,
        "time/train_s": t_train,
        "time/eval_s": t_eval,
        "time/total_s": time.perf_counter() - t_start,
    }
    info["metrics"] = metrics
    gn.save_grasp_net(ckpt, net, info)  # the same weights, now with the evaluation in meta.json
    write_json_atomic(workdir / "metrics.json", metrics)
    per_scenario = {f"scenario_{k}": np.asarray(v) for k, v in sc_val._asdict().items()}
    for name, out in (("teacher", out_val), ("net", out_net)):
        per_scenario |= {f"{name}_{k}": getattr(out, k) for k in gd.SUMMARY_FIELDS}
    with atomic_path(workdir / "held_out.npz") as tmp:
        np.savez(tmp, **per_scenario)

    print(
        f"validation MSE {metrics['val/mse']:.3e} N^2 m^2"
        f" (clipped {metrics['val/mse_clipped']:.3e}; target variance"
        f" {metrics['val/target_var']:.3e})"
    )
    print(
        f"held-out grasp success, teacher:   {fmt_count(metrics['eval/teacher_successes'], n_val)}"
    )
    print(f"held-out grasp success, regressor: {fmt_count(metrics['eval/net_successes'], n_val)}")
    print(
        f"same scenarios: both succeed {metrics['eval/both_succeed']}, only the teacher"
        f" {metrics['eval/only_teacher_succeeds']}, only the regressor"
        f" {metrics['eval/only_net_succeeds']}"
    )
    print(
        f"median slip teacher {metrics['eval/teacher_slip_median'] * 1e3:.2f} mm,"
        f" regressor {metrics['eval/net_slip_median'] * 1e3:.2f} mm; checkpoint {ckpt}"
    )
    return metrics
