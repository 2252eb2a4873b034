"""The ``table1`` job: the paper's Table 1 regenerated on the full model, ours beside the paper's.

For every controller (``config.controllers``) it evaluates, with the grasp
controller in the loop and ``config.episodes`` episodes per cell:

* in distribution: robot and start angles perturbed over the expert ranges
  (scale 1): grasp success per swing, energy (three definitions), cycle time;
* recovery: start angles only, at each of ``config.recovery_scales`` times
  the training range (the robot nominal);
* compute time per trajectory: PD, the batched collocation solve per
  trajectory (re-planned PD) or one solve (nominal-plan PD, shared by all
  episodes); GAIL, the policy's inference over a whole swing.

Writes ``table1.md`` and ``metrics.json`` to the workdir and prints the table.  Finished
cells are kept in ``<workdir>/cells/`` as the eval job keeps them, so a killed run restarted
with the same command runs only the cells it lacks.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import enable_x64

from brachx import trajopt
from brachx.eval.paper import PAPER_TABLE1
from brachx.eval.runner import Runner, swing_inference_seconds
from brachx.jobs import eval as eval_job
from brachx.learn.gail import contexts
from brachx.utils.checks import Numbers
from brachx.utils.files import write_text_atomic
from brachx.utils.progress import Progress
from brachx.utils.resume import UnitStore
from brachx.utils.stats import fmt_mean, fmt_rate

_LABEL = {"pd": "PD (re-planned)", "pd_nominal": "PD (nominal plan)", "gail": "GAIL"}


def label(ctrl: str) -> str:
    """Column name; ``gail@DIR`` is named by DIR (by its run folder for ``RUN/policy``)."""
    if ctrl in _LABEL:
        return _LABEL[ctrl]
    path = Path(ctrl[5:])
    return f"GAIL ({path.parent.name if path.name == 'policy' else path.name})"


def mode(ctrl: str) -> str:
    return {"pd": "offline, per episode", "pd_nominal": "offline, one plan"}.get(ctrl, "online")


def paper_of(ctrl: str) -> str:
    return "pd" if ctrl.startswith("pd") else "gail"


# The eval job's fields plus the recovery cells: start angles only, so up to 9 x the
# 10 deg range (90 deg, the experts' bound).
FIELDS: dict[str, Any] = {**eval_job.FIELDS, "recovery_scales": Numbers(lo=0, hi=9)}
FREE = eval_job.FREE


def validate(config) -> dict[str, Any]:
    """Checked settings (the eval job's checks plus the recovery scales)."""
    settings = eval_job.validate_with(config, FIELDS, FREE)
    settings["recovery"] = FIELDS["recovery_scales"].values(config, "recovery_scales")
    return settings


def _nominal_solve_seconds() -> float:
    """One solve of the nominal problem after compilation [s] (the nominal-plan PD's cost)."""
    with enable_x64():
        prob = trajopt.swing_problem()  # the shipped plan's: the nominal robot, servo model
        solver = trajopt.single_solver(trajopt.SolverOptions(max_iterations=400))
        jax.block_until_ready(solver(prob))
        t0 = time.perf_counter()
        for _ in range(3):
            jax.block_until_ready(solver(prob))
        return (time.perf_counter() - t0) / 3


def cell_plan(ctrl: str, recovery: list[float], scales: list[float] = (1.0,)):
    """The cells of one controller's column: ``[(name, scale, angles_only)]``."""
    out = []
    for s in sorted(set([1.0, *scales])):
        out.append(("in_distribution" if s == 1.0 else f"robot_and_angles_{s:g}x", s, False))
    out += [(f"recovery_{s:g}x", s, True) for s in recovery]
    return out


def compute_seconds(runner: Runner, ctrl: str, cells: dict[str, Any]) -> float:
    if ctrl == "pd":
        return float(cells["in_distribution"]["compute_s_per_trajectory"])
    if ctrl == "pd_nominal":
        return _nominal_solve_seconds()
    steps = int(round(float(runner.gains.swing_time) / 0.002))
    pol = runner.gail(ctrl)  # policy(context, obs, ctrl)
    ctx = jnp.asarray(contexts([runner.base])[0])
    return swing_inference_seconds(lambda obs, cs: pol(ctx, obs, cs), steps)


def _fmt_s(x: float) -> str:
    return f"{x * 1e3:.3g} ms" if x < 1 else f"{x:.3g} s"


def render(
    results: dict[str, Any], recovery: list[float], episodes: int, scales: list[float] = (1.0,)
) -> str:
    """The markdown table: metric rows, one column per controller, and the paper's column
    once per controller family (PD, GAIL), right after that family's columns."""
    families: dict[str, list[str]] = {}
    for c in results:
        families.setdefault(paper_of(c), []).append(c)
    columns = [(f, c) for f, cs in families.items() for c in [*cs, None]]  # None: the paper's
    head = ["metric (per swing)"] + [
        f"{label(c)} (ours)" if c else f"{_LABEL[fam].split(' ')[0]} (paper)" for fam, c in columns
    ]
    rows = [head, ["---"] * len(head)]

    def add(name, ours, paper):
        rows.append([name] + [ours(c) if c else paper(PAPER_TABLE1[fam]) for fam, c in columns])

    ind = lambda c: results[c]["cells"]["in_distribution"]  # noqa: E731
    add("control mode", lambda c: mode(c), lambda p: p["control_mode"])
    add(
        "compute time per trajectory",
        lambda c: _fmt_s(results[c]["compute_s"]),
        lambda p: _fmt_s(p["compute_s"]),
    )
    add(
        "grasp success, in distribution [95% CI]",
        lambda c: fmt_rate(ind(c)["swing_success"]),
        lambda p: f"{100 * p['success']:.0f}%",
    )
    for s in scales:
        if s == 1.0:
            continue
        add(
            f"grasp success at {s:g}x the ranges (robot and angles)",
            lambda c, s=s: fmt_rate(
                results[c]["cells"][f"robot_and_angles_{s:g}x"]["swing_success"]
            ),
            lambda p: "-",
        )
    for s in recovery:
        add(
            f"recovery: success at {s:g}x start-angle range",
            lambda c, s=s: fmt_rate(results[c]["cells"][f"recovery_{s:g}x"]["swing_success"]),
            lambda p: p["recovery"],
        )
    add(
        "energy, all actuators, int |tau dq| [J]",
        lambda c: fmt_mean(ind(c)["energy_J"], 1),
        lambda p: f"{p['energy_J']:g} J (undefined)",
    )
    add(
        "energy, elbow, int |tau dq| [J]",
        lambda c: fmt_mean(ind(c)["energy_elbow_J"], 1),
        lambda p: "-",
    )
    add("elbow int u^2 dt [N^2 m^2 s]", lambda c: fmt_mean(ind(c)["u2_N2m2s"], 1), lambda p: "-")
    add(
        "time per swing cycle [s]",
        lambda c: fmt_mean(ind(c)["cycle_time_s"], 3),
        lambda p: f"{p['cycle_s']:g} s",
    )
    add("peak elbow torque [N m]", lambda c: fmt_mean(ind(c)["peak_torque_Nm"], 2), lambda p: "-")
    add("faults (NaN / diverged)", lambda c: str(ind(c)["faults"]), lambda p: "-")
    lines = ["| " + " | ".join(r) + " |" for r in rows]
    note = (
        f"\n{episodes} episodes per cell, one swing each (swing, 1 s hold, release, 1 s check);"
        " intervals are 95% (Wilson for rates, normal for means over successful swings)."
        " Energy and cycle time over successful swings in distribution.\n"
    )
    return "\n".join(lines) + "\n" + note


def evaluate(
    runner: Runner,
    settings: dict[str, Any],
    episodes: int,
    store: UnitStore | None = None,
    desc: str = "table1",
) -> dict[str, Any]:
    """Every controller's cells and compute time (``store``: finished cells, read and
    written; None keeps nothing); prints a line per controller."""
    plan = {
        c: cell_plan(c, settings["recovery"], settings["scales"]) for c in settings["controllers"]
    }
    todo = [(c, *cell) for c, cells in plan.items() for cell in cells]
    have = sum(eval_job.stored_cell(store, c, x, a) is not None for c, _, x, a in todo)
    if have:
        print(f"{desc}: {have} of {len(todo)} cells done before, in {store.folder}", flush=True)
    results: dict[str, Any] = {}
    with Progress(len(todo) * episodes, "episode", desc, initial=have * episodes) as bar:
        for ctrl, cells in plan.items():
            done = {name: eval_job.run_cell(runner, store, ctrl, x, a, bar) for name, x, a in cells}
            results[ctrl] = {"cells": done, "compute_s": compute_seconds(runner, ctrl, done)}
            s = done["in_distribution"]
            bar.write(
                f"{desc}: {label(ctrl)}: in distribution {fmt_rate(s['swing_success'])}, "
                f"energy {fmt_mean(s['energy_J'], 1)} J, "
                f"recovery "
                + ", ".join(
                    f"{k}: {fmt_rate(v['swing_success'])}"
                    for k, v in done.items()
                    if k != "in_distribution"
                )
            )
    return results


def run(config, workdir: str | Path, runner: Runner | None = None) -> dict[str, Any]:
    """The job: prints a line per controller and the table; ``runner`` as in
    :func:`brachx.jobs.eval.run`."""
    settings = validate(config)
    workdir = Path(workdir)
    if runner is None:
        runner = Runner(config)
    else:
        runner.check_serves(config)
    store = eval_job.cell_store(config, workdir)
    results = evaluate(runner, settings, int(config.episodes), store)
    table = render(results, settings["recovery"], int(config.episodes), settings["scales"])
    print(table)
    workdir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(workdir / "table1.md", table)
    doc = {
        "meta": {"config": config.to_dict(), "paper_table1": PAPER_TABLE1},
        "results": results,
    }
    write_text_atomic(workdir / "metrics.json", json.dumps(doc, indent=2, default=float))
    return doc
