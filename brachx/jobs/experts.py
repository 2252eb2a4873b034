"""The ``experts`` job (``configs/experts.py``): the perturbed expert dataset of paper Sec. 4.

Solves the nominal swing (``<workdir>/nominal.npz``), builds the dataset
(:func:`brachx.datasets.experts.build_dataset`, ``<workdir>/experts.npz``) and prints a
summary per stage.  Solved chunks of ``solve_chunk`` problems are kept in
``<workdir>/chunks/``, so a killed run restarted with the same command solves only the
chunks it lacks and writes the same ``experts.npz``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from brachx import trajopt
from brachx.datasets.experts import TARGETS, ExpertSettings, build_dataset, save_experts
from brachx.jobs import course as course_job
from brachx.robot.config import default_robot
from brachx.robot.swing_model import HAND_B_MODES
from brachx.utils.checks import (
    MAX_SEED,
    MAX_TORQUE,
    PD_FIELDS,
    PERTURBATION_FIELDS,
    Choice,
    Flag,
    Int,
    Real,
    check_fields,
)
from brachx.utils.configs import config_dict, settings_from
from brachx.utils.resume import UnitStore

# The domain of every field.  Upper bounds: the perturbation ranges keep every robot
# physical (masses x (1 - r) > 0, links shortened by at most 15 cm, start angles within 90
# deg); the rest bound the size of one run (NLPs, nodes, iterations) to something that ends.
FIELDS = {
    "num_experts": Int(1, 100_000),
    "seed": Int(0, MAX_SEED),
    **PERTURBATION_FIELDS,
    "horizon": Real(lo=0, lo_open=True, hi=5.0),  # swing time T [s]
    "num_nodes": Int(3, 1000),
    "torque_limit": Real(lo=0, hi=MAX_TORQUE),  # 0 = the robot's own limit
    **PD_FIELDS,
    "max_iterations": Int(1, 100_000),
    "warm_start": Flag(),
    "retry": Flag(),
    "solve_chunk": Int(1, 100_000),  # problems per batched solve (a resumable unit)
    "hand_b": Choice(HAND_B_MODES),
    "targets": Choice(TARGETS),
    # course targets: the ranges are the course job's
    **{k: course_job.FIELDS[k] for k in course_job.RANGE_FIELDS},
    "first_fraction": Real(lo=0, hi=1),
}
FREE = ("job",)


def validate(c: Any) -> None:
    """Every field against its domain (:data:`FIELDS`), and course targets' ranges as the
    course job's (:func:`brachx.jobs.course.check_ranges`)."""
    check_fields(c, FIELDS, FREE)
    if c.targets == "course":
        course_job.check_ranges(c, settings_from(ExpertSettings, c).course_spec)


def run(config: Any, workdir: str | Path) -> dict[str, Any]:
    """The job; returns its metrics (``experts/...``)."""
    settings = settings_from(ExpertSettings, config)
    workdir = Path(workdir)
    trajopt.enable_float64()
    t0 = time.perf_counter()
    base = default_robot()
    nominal = trajopt.swing_problem(
        base, None, settings.horizon, settings.torque_limit or None, hand_b=settings.hand_b
    )
    options = trajopt.SolverOptions(
        num_nodes=settings.num_nodes, max_iterations=settings.max_iterations
    )
    sol = trajopt.solve_checked(nominal, options)
    print(f"nominal: {trajopt.report(sol)}")
    if bool(sol.converged):
        print(f"nominal: wrote {trajopt.save_solution(workdir / 'nominal.npz', nominal, sol)}")
    print(f"stage nominal solve (compile + run): {time.perf_counter() - t0:.1f} s")
    store = UnitStore(workdir / "chunks", config_dict(config))
    data = build_dataset(settings, base, store)
    for stage, seconds in data["timings"].items():
        print(f"stage {stage}: {seconds:.1f} s")
    conv = data["converged"]
    print(f"experts: {int(conv.sum())} / {conv.size} converged")
    stage = np.asarray(data["solve_stage"])
    print(
        "experts: converged on "
        + ", ".join(
            f"{name}: {int((stage == i).sum())}" for i, name in enumerate(trajopt.RETRY_STAGES)
        )
    )
    if (~conv).any():
        worst = float(np.max(data["max_defect"][~conv]))
        print(
            f"experts: {int((~conv).sum())} did not converge (max|defect| up to {worst:.2e});"
            " stored as NaN and skipped by load_experts"
        )
    if conv.any():
        he = data["hand_error"][conv]
        print(
            f"experts: PD tracking hand error at T: median {np.median(he) * 100:.2f} cm,"
            f" max {np.max(he) * 100:.2f} cm; within 10 cm: {int((he < 0.10).sum())}"
        )
    path = save_experts(workdir / "experts.npz", data, config_dict(config))
    print(f"experts: wrote {path}")
    he = np.asarray(data["hand_error"])[conv]
    return {
        "experts/total": int(conv.size),
        "experts/converged": int(conv.sum()),
        "experts/converged_frac": float(conv.mean()),
        "experts/hand_error_median_m": float(np.median(he)) if he.size else float("nan"),
        "experts/hand_error_max_m": float(np.max(he)) if he.size else float("nan"),
    }
