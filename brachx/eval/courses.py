"""Evaluation on bar courses: one episode per course, every swing planned for its own gap.

Controllers (by name):

* ``pd``        paper Eq. (7) tracking, for every swing of every episode, a plan solved
                for that swing's gap and the episode's robot
                (:func:`brachx.control.plans.course_references`, all in one batched solve);
* ``lqr``       the same plans tracked by time-varying LQR (:mod:`brachx.control.lqr`,
                gains from :func:`brachx.control.plans.course_trackers`);
* ``gail``      the shipped learned swing policy (``gail_checkpoint``; it reads no bar
                position: it was trained on the equal row, and is here as the baseline a
                conditioned policy has to beat);
* ``gail@DIR``  the learned policy of checkpoint ``DIR``; a policy conditioned on the next
                bar (``bar_inputs``, docs/courses.md) reads each swing's target bar
                offset from its holding bar (:func:`brachx.learn.gail.contexts`).

:class:`CourseRunner` is a :class:`brachx.eval.runner.Runner` whose cells draw their
courses from the job's :class:`brachx.robot.course.CourseSpec` (or take the one explicit
course) and report, beyond the per-swing summary, what a course needs
(:func:`course_summary`): completion, handholds before the first failure, success by gap
and height-step bins, speed and cost of transport.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from brachx import trajopt
from brachx.control import brachiation as br
from brachx.control import plans
from brachx.envs import brachiation as E
from brachx.eval import rollouts
from brachx.eval.runner import Runner
from brachx.learn import gail
from brachx.robot import course
from brachx.robot.config import ConfigError
from brachx.utils.errors import InputError
from brachx.utils.progress import Stages
from brachx.utils.stats import mean_ci, wilson

CONTROLLERS = ("pd", "lqr", "gail")
BINS = 4  # bins of the gap and of the height-step ranges in the per-bin success
GRAVITY = 9.81  # [m/s^2]


def eval_view(config) -> Any:
    """The eval-style config a :class:`Runner` reads: ``swings`` = ``handholds``."""
    view = config.copy_and_resolve_references()
    with view.unlocked():
        view.swings = int(config.handholds)
        view.bar_count = int(config.handholds) + 2
    return view


def spec_of(config) -> course.CourseSpec:
    """The course distribution of a course config."""
    return course.CourseSpec(
        handholds=int(config.handholds),
        gap_min=float(config.gap_min),
        gap_max=float(config.gap_max),
        step_min=float(config.step_min),
        step_max=float(config.step_max),
    )


def courses_of(config, bars: np.ndarray | None = None) -> np.ndarray:
    """(episodes, handholds + 2, 2) the courses of a cell: ``bars`` (the explicit course)
    for every episode, or drawn from the config's distribution with ``course_seed``."""
    n = int(config.episodes)
    if bars is not None:
        return np.broadcast_to(bars, (n,) + bars.shape).copy()
    return course.draw_courses(spec_of(config), n, int(config.course_seed))


def read_course(path: str, handholds: int) -> np.ndarray | None:
    """The explicit course of ``config.course`` (None for ""), checked for the nominal
    robot; an InputError naming the file, or the bar and its values."""
    if not path:
        return None
    try:
        doc = json.loads(Path(path).read_text())
        bars = np.asarray(doc["bars"], dtype=float)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"config.course={path!r}: not a JSON course {{'bars': [[x, z], ...]}}"
                         f" ({type(err).__name__}: {err})") from None  # fmt: skip
    try:
        bars = course.check_course(bars, name=f"config.course={path!r}")
    except ConfigError as err:
        raise InputError(str(err)) from None
    if len(bars) != handholds + 2:
        raise InputError(
            f"config.course={path!r} has {len(bars)} bars; config.handholds={handholds}"
            f" needs {handholds + 2} (the old bar, the start bar and one per handhold)"
        )
    return bars


def _bins(values: np.ndarray, lo: float, hi: float, ok: np.ndarray, reached: np.ndarray):
    """Success rate of the reached swings in ``BINS`` equal bins of [lo, hi] (values of the
    swings' gaps or steps): a list of {lo, hi, rate (wilson)}."""
    edges = np.linspace(lo, hi, BINS + 1) if hi > lo else np.array([lo, lo + 1e-9])
    idx = np.clip(np.digitize(values, edges[1:-1]), 0, len(edges) - 2)
    out = []
    for b in range(len(edges) - 1):
        sel = reached & (idx == b)
        out.append(
            {
                "lo": float(edges[b]),
                "hi": float(edges[b + 1]),
                "rate": wilson(int((ok & sel).sum()), int(sel.sum())),
            }
        )
    return out


def course_summary(
    res: rollouts.Result, courses: np.ndarray, n_swings: int, mass_kg: np.ndarray, spec
) -> dict[str, Any]:
    """What a course cell adds to :func:`brachx.eval.rollouts.summarize`.

    ``courses`` (n, B, 2) [m]; ``mass_kg`` (n,) the robots' total masses.  Speed is over
    completed courses: handholds (bars) or horizontal distance per second from the first
    swing's start to the start of the swing after the last catch (so it includes every
    hold); cost of transport = energy / (m g distance), energy the integral of
    sum |tau dq| over all actuators (fingers and wrists included) over the course.
    """
    sl = slice(0, n_swings)
    ok = res["success"][:, sl].astype(bool)
    reached = res["started"][:, sl].astype(bool)
    done = ok.all(axis=1)
    n = ok.shape[0]
    first_fail = np.where(done, n_swings, np.argmin(ok, axis=1))
    offs = np.stack([course.gaps(c)[1 : n_swings + 1] for c in courses])  # (n, swings, 2)
    dx, dz = offs[..., 0], offs[..., 1]
    cycle = res["cycle_time"][:, sl].sum(axis=1)
    dist = dx.sum(axis=1)
    energy = res["energy"][:, sl].sum(axis=1)
    causes = np.asarray(rollouts.per_episode(res, n_swings)["cause"], dtype=object)
    first_cause: dict[str, int] = {}
    for i in np.flatnonzero(~done):
        c = str(causes[i, first_fail[i]])
        first_cause[c] = first_cause.get(c, 0) + 1
    return {
        "courses": n,
        "handholds": n_swings,
        "course_completion": wilson(int(done.sum()), n),
        "handholds_before_failure": mean_ci(first_fail.astype(float)),
        "handholds_before_failure_hist": np.bincount(first_fail, minlength=n_swings + 1).tolist(),
        "first_failure_causes": first_cause,
        "success_by_gap": _bins(dx, spec.gap_min, spec.gap_max, ok, reached),
        "success_by_step": _bins(dz, spec.step_min, spec.step_max, ok, reached),
        "bars_per_s": mean_ci(n_swings / cycle[done]),
        "speed_m_per_s": mean_ci(dist[done] / cycle[done]),
        "energy_per_swing_J": mean_ci(res["energy"][:, sl][ok]),
        "cost_of_transport": mean_ci(energy[done] / (mass_kg[done] * GRAVITY * dist[done])),
    }


def plan_settings(config) -> tuple[tuple[float, ...], tuple[float, float, float]]:
    """The PD plans' horizons, tried in turn [s], and departure wedge (t_d [s], m_d [m],
    s_d [-]) of a course config.  A run's config written before these fields had one
    horizon of 0.8 s and no departure wedge, and is replayed so."""
    horizons = str(config.get("plan_horizons", f"{trajopt.DEFAULT_HORIZON:g}")).split(",")
    dep = (config.get(f"departure_{k}", 0.0) for k in ("time", "margin", "slope"))
    return tuple(float(v) for v in horizons), tuple(float(v) for v in dep)


def fold_release(config) -> float:
    """A course config's ``fold_release_s`` [s]; a run made before the field released at
    once (0)."""
    return float(config.get("fold_release_s", 0.0))


def fold_settings(config, cfgs, q0: np.ndarray, courses: np.ndarray) -> dict[str, np.ndarray]:
    """Each swing's release settings along ``courses`` (n, H + 2, 2) from a course config
    (``release_tilt_deg``, ``fold_tilt_deg`` and ``fold_release_s``), the keyword arguments
    of :func:`brachx.control.plans.course_gains`
    (:func:`brachx.control.plans.course_fold_settings`)."""
    base = float(config.release_tilt_deg)  # a run made before fold_tilt_deg tilts them alike
    fold = float(config.get("fold_tilt_deg", base))
    return plans.course_fold_settings(
        cfgs, q0, courses, np.radians(base), np.radians(fold), fold_release(config)
    )


def step_budget(config, gains: br.Gains, env) -> int:
    """Physics steps of a course cell's episodes: every swing budgeted at the longest plan
    horizon (one compiled rollout, whichever horizons the plans get)."""
    longest = max(plan_settings(config)[0])
    g = plans.course_gains(gains, longest, release_times=fold_release(config))
    return E.steps_for(int(config.handholds), g, env.spec, env.dt)


def planned_swings(conv: np.ndarray) -> np.ndarray:
    """(n,) the leading swings of each episode with a converged plan, from the plans'
    converged flags (n, swings): a course fails at its first swing without a plan."""
    return np.where(conv.all(axis=1), conv.shape[1], np.argmin(conv, axis=1))


class CourseRunner(Runner):
    """The environment of a course config and one compiled rollout per controller."""

    def __init__(self, config, bars: np.ndarray | None = None) -> None:
        super().__init__(eval_view(config))
        self.course_config = config
        self.bars = bars
        # built once: the compiled rollout is keyed by the policy function
        self._course_pd = plans.course_pd_policy(self.gains)
        self._course_lqr = plans.course_lqr_policy(self.gains)

    def check_serves(self, config) -> None:
        super().check_serves(eval_view(config))

    def cell(
        self, controller: str, scale: float, angles_only: bool | None = None, progress=None
    ) -> dict[str, Any]:
        """Evaluate one (controller, scale) cell on the config's courses (see
        :meth:`brachx.eval.runner.Runner.cell` for the keys; the course keys are
        :func:`course_summary`'s, ``plans_*`` those of the PD plans)."""
        c = self.course_config
        angles_only = bool(c.angles_only) if angles_only is None else angles_only
        courses = courses_of(c, self.bars)
        cell = self.setup.course_cell(courses, scale, int(c.seed), angles_only)
        h, n = int(c.handholds), len(cell.cfgs)
        horizons, dep = plan_settings(c)
        budget = step_budget(c, self.gains, cell.env)
        info: dict[str, Any] = {}

        def rollout_args(policy, pp, g) -> tuple:  # of rollouts.run and rollouts.prepare
            return (cell.env, policy, pp, 0, g, cell.mx, cell.axes, cell.q0, h, int(c.chunk))

        # PD and LQR: each swing's earliest end is its plan's horizon, episode by episode
        planned = {"gains_axes": plans.PER_EPISODE_GAINS, "n_steps": budget}
        fold = fold_settings(c, cell.cfgs, cell.q0, courses)
        if controller == "pd":  # the rollout compiles while the plans solve
            stand_in = plans.nominal_references(self.nominal_ref, n, h)
            g_in = plans.course_gains(self.gains, np.full((n, h), max(horizons)), **fold)
            rollouts.prepare(*rollout_args(self._course_pd, stand_in, g_in), **planned)
        if controller in ("pd", "lqr"):
            with Stages("plan", f"{controller} {scale:g}x plans") as bars:
                refs, conv, tim = plans.course_references(
                    cell.cfgs, cell.q0, courses, h, horizons, hand_b=c.plan_model,
                    progress=bars.stage, departure=dep,
                )  # fmt: skip
            info["plans_converged"] = int(conv.sum())
            info["plans"] = int(conv.size)
            info["plans_relaxed"] = int(tim["relaxed"])
            info["plans_longer"] = int(tim["longer"])
            info["plan_s_per_trajectory"] = tim["per_trajectory_ms"] / 1e3
            info["plan_total_s"] = tim["total_s"]
            info["plan_retry_s"] = tim["retry_s"]
            info["plan_polish_s"] = tim["polish_s"]
            policy, pp = self._course_pd, refs
            swing_times = plans.course_swing_times(refs)
            gains, kw = plans.course_gains(self.gains, swing_times, **fold), planned
            if controller == "lqr":
                t1 = time.perf_counter()
                pp = plans.course_trackers(
                    cell.cfgs, cell.q0, courses, refs, hand_b=c.plan_model, departure=dep
                )
                policy = self._course_lqr
                info["lqr_gains_s"] = time.perf_counter() - t1
        else:
            policy, pp = self.gail(controller), gail.contexts(cell.cfgs, courses)
            conv = np.ones((n, h), bool)
            swing_times = np.full((n, h), float(self.gains.swing_time))
            gains, kw = plans.course_gains(self.gains, swing_times, **fold), planned
        res, timings = rollouts.run(*rollout_args(policy, pp, gains), progress, **kw)
        # A swing without a converged plan is a failure of that swing ("no plan"); the
        # episode counts as failed there even if the robot got further.
        no_plan = ~conv
        cut = np.arange(res["success"].shape[1])[None, :] >= planned_swings(conv)[:, None]
        res["success"][cut] = False
        summary = rollouts.summarize(res, h)
        summary["no_plan"] = int(no_plan.any(axis=1).sum())
        body_mass = np.asarray(cell.mx.body_mass)  # (n, nbody) where the robots differ
        mass = body_mass.sum(axis=-1) * np.ones(len(cell.cfgs))
        summary.update(course_summary(res, courses, h, mass, spec_of(c)))
        summary["per_episode"] = rollouts.per_episode(res, h)
        summary.update(info)
        summary["timings"] = timings
        return summary
