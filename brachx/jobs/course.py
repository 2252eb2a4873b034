"""The ``course`` job (``configs/course.py``): controllers x perturbation grid on bar courses.

Every (controller, scale) cell runs ``config.episodes`` episodes, each on its own course of
``config.handholds`` bars drawn from the config's gap and height-step ranges with
``course_seed`` (or all on the explicit course of ``config.course``, a JSON file
``{"bars": [[x, z], ...]}`` [m]), with robots and starts drawn as in the ``eval`` job
(the same ``seed``: the same robots for every controller).  One jit-compiled, vmapped MJX
rollout per controller (:class:`brachx.eval.courses.CourseRunner`).

Outputs in the workdir: ``metrics.json`` (per cell: the ``eval`` summary plus
:func:`brachx.eval.courses.course_summary`), ``table.md``, ``success_by_gap.png`` and
``success_by_step.png``.  Finished cells are kept in ``<workdir>/cells/`` as the ``eval``
job keeps them, so a killed run restarted with the same command runs only what it lacks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from brachx.eval.courses import BINS, CONTROLLERS, CourseRunner, read_course, spec_of
from brachx.jobs import eval as eval_job
from brachx.robot import course
from brachx.robot.config import ConfigError
from brachx.trajopt import approach_side
from brachx.utils.checks import (
    ConflictError,
    Int,
    Names,
    Numbers,
    Real,
    check_fields,
    check_order,
)
from brachx.utils.configs import names
from brachx.utils.stats import fmt_mean, fmt_rate

# The eval job's domains, with the course's fields in place of swings and bar_count.
FIELDS: dict[str, Any] = {
    **{k: v for k, v in eval_job.FIELDS.items() if k not in ("swings", "bar_count")},
    "controllers": Names(CONTROLLERS, ("gail@",)),
    "episodes": Int(1, 4096),  # courses per cell; all drawn and checked before anything runs
    "handholds": Int(1, 50),  # bars to catch per course (one swing each)
    "course_seed": Int(0, eval_job.MAX_SEED),
    "gap_min": Real(lo=0, lo_open=True, hi=1),  # [m]
    "gap_max": Real(lo=0, lo_open=True, hi=1),  # [m]
    "step_min": Real(lo=-0.5, hi=0.5),  # [m]
    "step_max": Real(lo=-0.5, hi=0.5),  # [m]
    "plan_horizons": Numbers(lo=0.1, hi=5),  # [s], tried in turn
    "departure_time": Real(lo=0, hi=1),  # [s]; 0 off
    "departure_margin": Real(lo=0, hi=0.2),  # [m]
    "departure_slope": Real(lo=0, hi=10),  # [-]
    "fold_tilt_deg": Real(lo=-90.0, hi=90.0),  # release tilt of the folding swings [deg]
    "fold_release_s": Real(lo=0.0, hi=1.0),  # the old hand opens this long first [s]
}
FREE = (*eval_job.FREE, "course")


def validate(config) -> dict[str, Any]:
    """Checked settings (one-line errors naming the field and value): the domains, the
    course ranges, the explicit course and the checkpoints (nothing compiled)."""
    check_fields(config, FIELDS, FREE)
    check_ranges(config, spec_of(config))
    bars = read_course(str(config.course), int(config.handholds))
    if bars is None:
        try:  # the floor: a long run of downward steps
            course.draw_courses(spec_of(config), int(config.episodes), int(config.course_seed))
        except ConfigError as err:
            raise ConflictError(
                f"config.handholds={config.handholds!r}, config.step_min={config.step_min!r},"
                f" config.step_max={config.step_max!r}: {err}"
            ) from None
    horizons = FIELDS["plan_horizons"].values(config, "plan_horizons")
    check_windows(config, horizons)
    ctrls = names(config, "controllers")
    eval_job.check_regrasp(config, ctrls)
    eval_job.check_checkpoints(config, ctrls)
    return {
        "controllers": ctrls,
        "scales": FIELDS["scales"].values(config, "scales"),
        "bars": bars,
    }


RANGE_FIELDS = ("gap_min", "gap_max", "step_min", "step_max")  # checked by check_ranges


def check_ranges(config, spec: course.CourseSpec) -> None:
    """The gap and height-step fields of ``config`` (``spec`` drawn from them) ordered, and
    every bar they can draw within the nominal robot's reach and fold: a ConflictError
    naming the fields otherwise (the course job's and the course experts')."""
    check_order(config, "gap_min", "gap_max")
    check_order(config, "step_min", "step_max")
    problem = course.spec_problem(spec)
    if problem:
        fields, why = problem
        named = ", ".join(f"config.{f}={config[f]!r}" for f in fields)
        raise ConflictError(f"{named}: {why}")


def check_windows(config, horizons: list[float]) -> None:
    """Every plan horizon holds the departure window and the approach window (the plan
    model's) one after the other: a ConflictError naming the fields otherwise."""
    t_a = approach_side(str(config.plan_model))[0]
    for h in horizons:
        if not float(config.departure_time) < h - t_a:
            raise ConflictError(
                f"config.plan_horizons={config.plan_horizons!r},"
                f" config.departure_time={config.departure_time!r}: a {h:g} s plan has"
                f" {h - t_a:g} s before its {t_a:g} s approach window, and the departure"
                " window must end before it"
            )


def _row(ctrl: str, scale: float, s: dict[str, Any]) -> str:
    return (
        f"| {ctrl} | {scale:g} | {fmt_rate(s['course_completion'])} | "
        f"{fmt_mean(s['handholds_before_failure'], 1)} | {fmt_rate(s['swing_success'])} | "
        f"{fmt_mean(s['bars_per_s'], 3)} | {fmt_mean(s['speed_m_per_s'], 3)} | "
        f"{fmt_mean(s['energy_per_swing_J'], 1)} | {fmt_mean(s['cost_of_transport'], 2)} | "
        + ", ".join(f"{k} {v}" for k, v in s["first_failure_causes"].items() if v)
        + " |"
    )


TABLE_HEAD = (
    "| controller | scale | courses completed [95% CI] | handholds before failure | "
    "swing success | bars/s | m/s | energy/swing [J] | cost of transport | "
    "first failures |\n|---|---|---|---|---|---|---|---|---|---|"
)


def _plot_bins(results: dict, key: str, path: Path, xlabel: str) -> None:
    """Success per bin of ``key`` (``success_by_gap`` or ``success_by_step``), a line per cell."""
    lines = [
        (
            f"{ctrl} {scale}x",
            [100 * (b["lo"] + b["hi"]) / 2 for b in s[key]],
            [b["rate"] for b in s[key]],
        )
        for ctrl, cells in results.items()
        for scale, s in cells.items()
    ]
    eval_job.plot_rates(lines, path, xlabel)


def run(config, workdir: str | Path) -> dict[str, Any]:
    """The job; prints one table row per cell as it finishes."""
    settings = validate(config)
    workdir = Path(workdir)
    runner = CourseRunner(config, settings["bars"])
    store = eval_job.cell_store(config, workdir)
    cells = [(c, x) for c in settings["controllers"] for x in settings["scales"]]
    what = "one explicit course" if settings["bars"] is not None else (
        f"courses drawn with gaps [{config.gap_min}, {config.gap_max}] m and steps"
        f" [{config.step_min}, {config.step_max}] m"
    )  # fmt: skip
    header = f"course: {config.episodes} episodes x {config.handholds} handholds per cell on {what}"
    results = eval_job.run_grid(
        runner, store, cells, bool(config.angles_only), int(config.episodes), "course", header,
        _row, TABLE_HEAD,
    )  # fmt: skip
    doc = {"meta": {"config": config.to_dict(), "bins": BINS}, "results": results}
    eval_job.write_results(workdir, doc, _row, TABLE_HEAD)
    _plot_bins(results, "success_by_gap", workdir / "success_by_gap.png", "gap [cm]")
    _plot_bins(results, "success_by_step", workdir / "success_by_step.png", "height step [cm]")
    print(f"course: wrote {workdir / 'metrics.json'}, table.md and the success_by_*.png plots")
    return doc
