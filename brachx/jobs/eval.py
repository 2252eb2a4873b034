"""The ``eval`` job (``configs/eval.py``): controllers x perturbation grid on the full model.

For every (controller, scale) cell, ``config.episodes`` robots and starts are drawn (the
paper's ranges times the scale; with ``angles_only`` only the start angles), every episode
runs ``config.swings`` swings in one jit-compiled, vmapped MJX rollout (one compile per
controller: every scale shares the same batch layout; :class:`brachx.eval.runner.Runner`),
and :func:`brachx.eval.rollouts.summarize` gives rates with 95% intervals.  Outputs in the
workdir: ``metrics.json`` (schema in ``docs/evaluation.md``), ``table.md`` and
``success.png``.

Every finished cell is kept in ``<workdir>/cells/`` (:class:`brachx.utils.resume.UnitStore`,
with each episode's outcome for replay), so a killed run restarted with the same command
runs only the cells it lacks and writes the same ``metrics.json`` as an uninterrupted run
(timings aside).  The Table 1 job keeps its cells there too.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from brachx.envs.swing import BAR_NAMES
from brachx.eval.episode import gail_checkpoint
from brachx.eval.paper import PAPER_TABLE1
from brachx.eval.runner import CONTROLLERS, JOB_FIELDS, Runner
from brachx.learn.gail.checkpoint import read_policy_meta
from brachx.learn.grasp_net import GRASP_KINDS
from brachx.learn.grasp_net import check_checkpoint as check_grasp_checkpoint
from brachx.robot.config import RobotConfig
from brachx.robot.swing_model import HAND_B_MODES
from brachx.utils.checks import (
    MAX_SEED,
    PD_FIELDS,
    Choice,
    ConflictError,
    Flag,
    Int,
    Names,
    Numbers,
    Real,
    check_fields,
)
from brachx.utils.configs import config_dict, names
from brachx.utils.errors import CheckpointError, InputError
from brachx.utils.files import atomic_path, write_text_atomic
from brachx.utils.progress import Progress
from brachx.utils.resume import UnitStore, roundtrip, unit_name
from brachx.utils.stats import fmt_mean, fmt_rate

# The domain of every field of configs/eval.py (gail_finetune and table1 take these and
# change a few).  Upper bounds: a perturbation scale of at most 4 keeps every robot physical
# (brachx.robot.perturb: masses x (1 - 0.2 s) > 0); an episode is simulated in full at
# 2 ms steps, so swings, times and the bar row are bounded to what ends; a chunk is one
# vmapped batch of the full model in memory.
FIELDS: dict[str, Any] = {
    "controllers": Names(CONTROLLERS, ("gail@",)),
    "scales": Numbers(lo=0, hi=4),  # x the paper's ranges
    "angles_only": Flag(),
    "episodes": Int(1, 1_000_000),  # per cell
    "swings": Int(1, 50),
    "seed": Int(0, MAX_SEED),
    "chunk": Int(1, 8192),
    "bar_count": Int(1, 200),  # raised to swings + 3 if fewer
    "contact_timeconst": Real(lo=2 * RobotConfig.timestep, hi=0.1),  # [s]
    "grasp": Choice(GRASP_KINDS),
    "gail_handover": Real(lo=0, lo_open=True, hi=10),  # [s]
    **PD_FIELDS,
    "feedforward": Real(lo=0, hi=2),  # x the plan's torque
    "hold_kp": Real(lo=0, hi=10_000),  # [N m / rad]
    "hold_time": Real(lo=0, lo_open=True, hi=10),  # [s]
    "secure_offset": Real(lo=0, hi=0.08),  # [m]; 0 off; at most the drop distance
    "secure_time": Real(lo=0, hi=2),  # [s]
    "secure_wait": Real(lo=0, hi=5),  # [s]
    "regrasp_open": Real(lo=0, hi=1),  # [s]; 0 off
    "regrasp_tries": Int(0, 5),
    "roll_kp": Real(lo=0, hi=1_000),  # [N m / rad]; with roll_kd 0: passive holding wrist
    "roll_kd": Real(lo=0, hi=100),  # [N m s / rad]
    "roll_deadband": Real(lo=0, hi=math.pi),  # [rad]
    "plan_model": Choice(HAND_B_MODES),
    "release_tilt_deg": Real(lo=-90.0, hi=90.0),
    "trigger_radius": Real(lo=0, lo_open=True, hi=1),  # [m]
    "trigger_window": Real(lo=0, lo_open=True, hi=10),  # [s]
    "check_time": Real(lo=0, lo_open=True, hi=10),  # [s]
    "fall_distance": Real(lo=0, lo_open=True, hi=1),  # [m]
    "max_slip": Real(lo=0, lo_open=True, hi=1),  # [m]
    "max_slip_roll": Real(lo=0, lo_open=True, hi=math.pi),  # [rad]
}
# Free: the job's name and the input checkpoints, which validate() reads cheaply
# (meta.json) when a controller or the grasp uses them.
FREE = ("job", "grasp_checkpoint", "gail_checkpoint")


def validate(config) -> dict[str, Any]:
    """Checked settings of the job (one-line errors naming the field and value)."""
    return validate_with(config, FIELDS, FREE)


def validate_with(config, fields: dict[str, Any], free: tuple[str, ...]) -> dict[str, Any]:
    """The checks of an eval-style job whose fields are ``fields`` and ``free``: every
    domain, then the checkpoints the controllers and the grasp use (their ``meta.json``,
    nothing compiled).  Returns the controllers and scales."""
    check_fields(config, fields, free)
    ctrls = names(config, "controllers")
    check_regrasp(config, ctrls)
    check_checkpoints(config, ctrls)
    return {"controllers": ctrls, "scales": fields["scales"].values(config, "scales")}


def check_regrasp(config, ctrls: list[str]) -> None:
    """A re-grasp (``regrasp_open`` > 0) needs the secure handover, which judges the grip,
    and controllers that know each swing's final pose: it holds the elbow there.  Planned
    controllers have it from their plan and a GAIL policy conditioned on the next bar from
    the bar; a row GAIL policy has neither (its hold is damping alone).  A ConflictError
    naming the fields."""
    if not float(config.regrasp_open) > 0:
        return
    if not float(config.secure_offset) > 0:
        raise ConflictError(
            f"config.regrasp_open={config.regrasp_open!r}, config.secure_offset="
            f"{config.secure_offset!r}: a re-grasp needs the secure handover (secure_offset > 0)"
        )
    learned = [c for c in ctrls if c.startswith("gail") and not _reads_bars(config, c)]
    if learned:
        raise ConflictError(
            f"config.regrasp_open={config.regrasp_open!r}, config.controllers="
            f"{config.controllers!r}: a re-grasp holds the elbow on a plan's final pose;"
            f" {learned[0]} has no plan"
        )


def _reads_bars(config, controller: str) -> bool:
    """Whether the GAIL controller's checkpoint is conditioned on the next bar (it then knows
    each swing's final pose); False for one this brachx cannot read (refused later)."""
    try:
        meta = read_policy_meta(gail_checkpoint(config, controller))
    except (CheckpointError, OSError):
        return False
    return list(meta["obs_names"][-2:]) == list(BAR_NAMES)


def check_checkpoints(config, ctrls: list[str]) -> None:
    """The checkpoints the controllers ``ctrls`` and the grasp use: their ``meta.json``
    headers, read without compiling anything (an InputError naming the field)."""
    for c in ctrls:
        if c.startswith("gail@"):
            _check_policy(config, "controllers", c[5:])
    if "gail" in ctrls:
        _check_policy(config, "gail_checkpoint", config.gail_checkpoint)
    if config.grasp == "regressor":
        try:
            check_grasp_checkpoint(config.grasp_checkpoint, RobotConfig.finger_torque_limit)
        except CheckpointError as err:
            raise InputError(
                f"config.grasp_checkpoint={config.grasp_checkpoint!r}: {err}"
            ) from None


def _check_policy(config, key: str, path: str) -> None:
    try:
        read_policy_meta(path)
    except CheckpointError as err:
        raise InputError(f"config.{key}={config[key]!r}: {err}") from None


CELLS = "cells"  # <workdir>/cells: the finished cells of a run
PER_RUN = ("per_episode", "key")  # what a stored cell has beyond its summary


def cell_store(config, workdir: str | Path) -> UnitStore:
    """The finished cells of ``config``'s runs in ``workdir`` (any controllers and scales)."""
    return UnitStore(Path(workdir) / CELLS, config_dict(config), free=JOB_FIELDS)


def cell_key(ctrl: str, scale: float, angles_only: bool) -> dict[str, Any]:
    return {"controller": ctrl, "scale": float(scale), "angles_only": bool(angles_only)}


def cell_file(ctrl: str, scale: float, angles_only: bool) -> str:
    """The name of a cell's file in the store (without ``.json``)."""
    return unit_name(ctrl, "angles" if angles_only else "robots", f"{scale:g}x")


def stored_cell(store: UnitStore | None, ctrl: str, scale: float, angles_only: bool) -> dict | None:
    """The finished cell in ``store`` (None: not there, or no store)."""
    if store is None:
        return None
    doc = store.get(cell_file(ctrl, scale, angles_only))
    return doc if doc is not None and doc.get("key") == cell_key(ctrl, scale, angles_only) else None


def run_cell(
    runner: Runner,
    store: UnitStore | None,
    ctrl: str,
    scale: float,
    angles_only: bool,
    bar: Progress,
) -> dict[str, Any]:
    """The cell's summary: read from the store, or run and stored (the progress bar counts
    its episodes; with no store it is run and kept nowhere); without ``per_episode`` and
    ``key``."""
    doc = stored_cell(store, ctrl, scale, angles_only)
    if doc is None:
        note = f"{ctrl} {scale:g}x" + (" angles only" if angles_only else "")
        s = runner.cell(ctrl, scale, angles_only, progress=lambda k: bar.update(note, k))
        doc = {"key": cell_key(ctrl, scale, angles_only), **s}
        doc = store.put(cell_file(ctrl, scale, angles_only), doc) if store else roundtrip(doc)
    return {k: v for k, v in doc.items() if k not in PER_RUN}


def _row(ctrl: str, scale: float, s: dict[str, Any]) -> str:
    return (
        f"| {ctrl} | {scale:g} | {fmt_rate(s['swing_success'])} | "
        f"{fmt_rate(s['episode_success'])} | {fmt_mean(s['energy_J'], 1)} | "
        f"{fmt_mean(s['energy_elbow_J'], 1)} | {fmt_mean(s['u2_N2m2s'], 1)} | "
        f"{fmt_mean(s['cycle_time_s'], 3)} | {s['faults']} | "
        + ", ".join(f"{k} {v}" for k, v in s["causes"].items() if v)
        + " |"
    )


TABLE_HEAD = (
    "| controller | scale | swing success [95% CI] | episode success | energy all [J] | "
    "energy elbow [J] | int u^2 [N^2 m^2 s] | cycle [s] | faults | failures |\n"
    "|---|---|---|---|---|---|---|---|---|---|"
)


def plot_rates(
    lines: list[tuple[str, list[float], np.ndarray]], path: Path, xlabel: str, title: str = ""
) -> None:
    """A plot of rates with their 95 % intervals: one line per (label, x, Wilson triples
    (k, 3)), in per cent, written atomically to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for name, x, p in lines:
        p = np.asarray(p, float)
        ax.errorbar(
            x,
            100 * p[:, 0],
            yerr=[100 * (p[:, 0] - p[:, 1]), 100 * (p[:, 2] - p[:, 0])],
            marker="o",
            capsize=3,
            label=name,
        )
    ax.set_xlabel(xlabel)
    ax.set_ylabel("swing success [%]")
    ax.set_ylim(-2, 102)
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def _plot(results: dict, path: Path, title: str) -> None:
    lines = []
    for ctrl, cells in results.items():
        xs = sorted(cells, key=float)
        lines.append((ctrl, [float(x) for x in xs], [cells[x]["swing_success"] for x in xs]))
    plot_rates(lines, path, "perturbation size (x expert ranges)", title)


def run_grid(
    runner: Runner,
    store: UnitStore,
    cells: list[tuple[str, float]],
    angles_only: bool,
    episodes: int,
    desc: str,
    header: str,
    row: Callable[[str, float, dict[str, Any]], str],
    head: str,
) -> dict[str, dict[str, Any]]:
    """Every (controller, scale) cell of ``cells`` (:func:`run_cell`), with progress in
    episodes: prints ``header`` (and how many cells were done before), the table's ``head``,
    then each cell's ``row`` and its timings as it finishes.  Returns
    ``results[controller][f"{scale:g}"]``."""
    have = sum(stored_cell(store, c, x, angles_only) is not None for c, x in cells)
    print(header + (f"; {have} of {len(cells)} cells done before, in {store.folder}" * bool(have)))
    print(head)
    results: dict[str, dict[str, Any]] = {}
    with Progress(len(cells) * episodes, "episode", desc, initial=have * episodes) as bar:
        for ctrl, scale in cells:
            s = run_cell(runner, store, ctrl, scale, angles_only, bar)
            results.setdefault(ctrl, {})[f"{scale:g}"] = s
            bar.write(row(ctrl, scale, s))
            t = s["timings"]
            bar.write(
                f"  ({t['episodes_per_s']:.2f} episodes/s, {t['steps_per_s']:.0f} env-steps/s, "
                f"first chunk incl. compile {t['first_chunk_s']:.0f} s"
                + (f", plans {s['plan_total_s']:.0f} s" if "plan_total_s" in s else "")
                + ")"
            )
    return results


def write_results(
    workdir: Path, doc: dict[str, Any], row: Callable[[str, float, dict[str, Any]], str], head: str
) -> None:
    """``metrics.json`` (``doc``) and ``table.md`` (``head`` and a ``row`` per cell of
    ``doc["results"]``) in ``workdir``, atomically."""
    workdir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(workdir / "metrics.json", json.dumps(doc, indent=2, default=float))
    rows = [head] + [
        row(ctrl, float(sc), s) for ctrl, cells in doc["results"].items() for sc, s in cells.items()
    ]
    write_text_atomic(workdir / "table.md", "\n".join(rows) + "\n")


def run(config, workdir: str | Path, runner: Runner | None = None) -> dict[str, Any]:
    """The job; prints one table row per cell as it finishes.

    ``runner``: a :class:`Runner` already built from a config that agrees with this one on
    every field but the job's own choices (:meth:`Runner.check_serves`), whose compiled
    rollouts are then reused (one process running several jobs compiles each controller
    once); by default one is built from ``config``.
    """
    settings = validate(config)
    workdir = Path(workdir)
    if runner is None:
        runner = Runner(config)
    else:
        runner.check_serves(config)
    kind = "start angles only" if config.angles_only else "robot and start angles"
    angles = bool(config.angles_only)
    store = cell_store(config, workdir)
    cells = [(c, x) for c in settings["controllers"] for x in settings["scales"]]
    header = (
        f"eval: {config.episodes} episodes x {config.swings} swings per cell; "
        f"perturbed: {kind}; grasp: {config.grasp}"
    )
    results = run_grid(
        runner, store, cells, angles, int(config.episodes), "eval", header, _row, TABLE_HEAD
    )
    meta = {"config": config.to_dict(), "kind": kind, "paper_table1": PAPER_TABLE1}
    doc = {"meta": meta, "results": results}
    write_results(workdir, doc, _row, TABLE_HEAD)
    _plot(results, workdir / "success.png", f"{config.swings}-swing episodes, {kind}")
    print(f"eval: wrote {workdir / 'metrics.json'}, table.md, success.png")
    return doc
