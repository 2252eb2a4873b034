"""Per-episode swing plans for PD: one collocation solve per robot, start and hand parity,
or per swing of a course.

The paper's PD controller tracks a trajectory optimised offline.  Tracking
one nominal plan on a perturbed robot is what :func:`nominal_references`
gives; :func:`plan_references` re-plans for every perturbed robot from its
own start state (the batched solver makes that a few ms per trajectory).
Swings alternate hands, so a robot needs two plans: parity 0 hangs from hand
A (links 1, 2 as built), parity 1 from hand B (the links swap roles).

Plans are solved in float64 (``jax.experimental.enable_x64`` inside this
module only) and returned as float32 :class:`brachx.control.pd.Reference`
pytrees with a leading (n, 2) axis, indexed by the holding hand.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import enable_x64

from brachx import trajopt
from brachx.control import brachiation as br
from brachx.control import lqr, pd
from brachx.robot import course, swing_model
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.perturb import swapped

# progress(label, total) -> tick(n): one count per stage (brachx.utils.progress.Stages.stage)
StageProgress = Callable[[str, int], Callable[[int], None]]

# Horizons of the course plans, tried in turn: a folding swing (below) gets the first at which
# its plan converges, the others the first (docs/courses.md, "Planning per gap") [s].
COURSE_HORIZONS = (trajopt.DEFAULT_HORIZON,)
# A course swing folds when it starts with its hands at least this far apart and ends with
# them closer (a short gap after a long one): it gets the departure wedge [m].
FOLD_DISTANCE = 0.355

# Batch sizes of the course solves: every stage of a request runs in chunks of the smallest that
# holds all its plans (the largest for more), so a few compiled solvers serve every request and
# a job's cells (9 plans or more) run in chunks of 64.
COURSE_CHUNKS = (8, 64)


def course_chunk(m: int) -> int:
    """The batch size of a course request of ``m`` plans (:data:`COURSE_CHUNKS`)."""
    return next((s for s in COURSE_CHUNKS if s >= m), COURSE_CHUNKS[-1])


def nominal_references(ref: pd.Reference, n: int, swings: int = 2) -> pd.Reference:
    """The one nominal plan for every swing of n episodes: leading axes (n, ``swings``)
    (2: both parities of a row, as :func:`plan_references`; a course's handholds, as
    :func:`course_references`)."""
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n, swings) + a.shape), ref)


def plan_references(
    cfgs: list[RobotConfig],
    q0: np.ndarray,
    horizon: float = trajopt.DEFAULT_HORIZON,
    num_nodes: int = trajopt.DEFAULT_NUM_NODES,
    u_max: float | None = None,
    max_iterations: int = 400,  # the approach wedge needs about 180 on the nominal robot
    chunk: int = 64,
    nominal_cfg: RobotConfig | None = None,
    hand_b: str = swing_model.DEFAULT_HAND_B,
    retry: bool = True,
) -> tuple[pd.Reference, np.ndarray, dict[str, float]]:
    """Plans (leading axes (n, 2)), converged flags (n, 2) and timings [s].

    ``hand_b`` is the swing model the plans are solved on (``"servo"``: the
    swinging hand on its servoed wrist, as the full model moves it; see
    :func:`brachx.robot.swing_model.derive_swing_spec`).

    Parity 0 starts at rest at ``q0[i]`` (the episode's perturbed start);
    parity 1 at rest in the start posture of the swapped robot.  Both end at
    rest in the IK posture that puts the swinging hand on the next bar.
    """
    n = len(cfgs)
    t0 = time.perf_counter()
    with enable_x64():
        problems = []
        for i, c in enumerate(cfgs):
            for parity, rc in enumerate((c, swapped(c))):
                # parity 1 starts from the swapped robot's own start posture
                start = q0[i] if parity == 0 else None
                problems.append(
                    trajopt.swing_problem(rc, start, horizon, u_max or None, hand_b=hand_b)
                )
        base = nominal_cfg or default_robot()
        nominal = trajopt.swing_problem(base, None, horizon, u_max or None, hand_b=hand_b)
        flat, conv, timings = solve_plans(
            problems, nominal, num_nodes, max_iterations, chunk, retry, time.perf_counter() - t0
        )
    ref = jax.tree.map(lambda a: a.reshape((n, 2) + a.shape[1:]), flat)
    return ref, conv.reshape(n, 2), timings


def solve_plans(
    problems: list[trajopt.Problem],
    nominal: trajopt.Problem,
    num_nodes: int,
    max_iterations: int,
    chunk: int,
    retry: bool,
    t_build: float = 0.0,
    pad: bool = False,
    progress: StageProgress | None = None,
    polish: bool = False,
    label: str = "",
) -> tuple[pd.Reference, np.ndarray, dict[str, float]]:
    """Solve ``problems`` (float64, inside ``enable_x64``) in fixed-size chunks from the
    ``nominal`` problem's solution; (references (m, ...), converged (m,), timings [s]).

    With ``polish`` the plans that did not converge are first polished on their active set
    (:func:`brachx.trajopt.polish_failures`).  With ``retry`` those that still did not
    converge are solved again from the straight line, then from the nearest converged plan
    (:func:`brachx.trajopt.retry_failures`).  With ``pad`` fewer
    problems than ``chunk`` are padded to a whole chunk (one compiled solver serves every
    call with the same chunk).  ``progress(label, total)`` opens the count of the plans
    solved (:class:`brachx.utils.progress.Stages`), then one of each retry stage's."""
    batch = trajopt.stack_problems(problems)
    options = trajopt.SolverOptions(num_nodes=num_nodes, max_iterations=max_iterations)
    # Warm start: the nominal robot's solution (not a perturbed one's: a hard
    # first robot would hand its unconverged guess to the whole batch).
    guess = trajopt.single_solver(options)(nominal)
    if not bool(guess.converged):
        raise trajopt.TrajoptInputError(
            f"the nominal plan did not converge: {trajopt.report(guess)}"
        )
    # Fixed-size chunks: one compile serves any number of episodes, and the
    # time per trajectory is measured on the chunks after the first.
    solver = trajopt.batch_solver_warm(options)
    m = len(problems)
    size = chunk if pad else min(chunk, m)
    parts, t_first, t_rest = [], 0.0, 0.0
    tick = progress(label, m) if progress else None
    for start in range(0, m, size):
        idx = np.arange(start, start + size) % m
        t1 = time.perf_counter()
        part = jax.block_until_ready(
            solver(jax.tree.map(lambda a, i=idx: a[i], batch), guess.x, guess.u)
        )
        dt = time.perf_counter() - t1
        t_first, t_rest = (dt, t_rest) if start == 0 else (t_first, t_rest + dt)
        keep = min(size, m - start)
        parts.append(jax.tree.map(lambda a, k=keep: np.asarray(a)[:k], part))
        if tick:
            tick(keep)
    sol = jax.tree.map(lambda *a: jnp.asarray(np.concatenate(a)), *parts)
    n_chunks = -(-m // size)
    timed = (n_chunks - 1) * size if n_chunks > 1 else size
    t_solve = (t_rest if m > size else t_first) / timed
    t1 = time.perf_counter()
    sol = trajopt.polish_failures(batch, sol, options, m) if polish else sol
    t_polish = time.perf_counter() - t1
    t1 = time.perf_counter()
    sol, stage = (
        trajopt.retry_failures(batch, sol, options, first_size=size, progress=progress)
        if retry
        else (sol, None)
    )
    t_retry = time.perf_counter() - t1
    t_solve += t_retry / m  # the retries' time is spread over all plans
    timings = {
        "build_s": t_build,
        "first_chunk_s": t_first,  # includes the compile
        "per_trajectory_ms": 1e3 * t_solve,  # chunks after the first (or the first alone)
        "chunk": float(size),
        "polish_s": t_polish,  # polishing the first attempt's failures (compile included)
        "retry_s": t_retry,  # retries of the plans that did not converge (compiles included)
        "retried_ok": float(np.sum(stage > 0)) if stage is not None else 0.0,
    }
    return pd.from_solution(batch, sol), np.asarray(sol.converged), timings


def course_problems(
    cfg: RobotConfig,
    q0: np.ndarray,
    bars: np.ndarray,
    n_swings: int,
    horizon: float | np.ndarray = trajopt.DEFAULT_HORIZON,
    u_max: float | None = None,
    hand_b: str = swing_model.DEFAULT_HAND_B,
    departure: tuple[float, float, float] | None = None,
) -> list[trajopt.Problem]:
    """The ``n_swings`` swing problems of robot ``cfg`` along the course ``bars`` (B, 2).

    Swing k hangs from bar k + 1 (hand A for even k, hand B for odd k: the robot seen from
    that hand, :func:`brachx.robot.perturb.swapped`) and ends at rest in the inverse
    kinematics posture of bar k + 2 (:func:`brachx.robot.course.reach_posture`).  Swing 0
    starts at rest at ``q0`` (the episode's start); swing k > 0 at rest where swing k - 1's
    catch left the robot: its end posture seen from the new holding hand
    (:func:`brachx.robot.course.swapped_frame`; with both hands on their bars the posture
    is fixed by the two bars).  ``horizon`` [s] is every swing's, or (n_swings,) swing by
    swing; ``departure`` the departure wedge (t_d, m_d, s_d) of the swings that fold
    (:func:`folds`; None: :func:`brachx.trajopt.departure_side` of ``hand_b``).
    """
    frames = (cfg, swapped(cfg))
    params = [swing_model.acrobot_params(swing_model.build_swing_model(c, hand_b)) for c in frames]
    horizons = np.broadcast_to(np.asarray(horizon, float), (n_swings,))
    dep = trajopt.departure_side(hand_b) if departure is None else departure
    out = []
    for k, (rc, start, target) in enumerate(course_postures(cfg, q0, bars, n_swings)):
        wedge = dep if folds(rc.link_length1, rc.link_length2, start, target) else None
        out.append(
            trajopt.swing_problem(
                rc, start, float(horizons[k]), u_max or None, hand_b=hand_b,
                params=params[k % 2], qf=target, departure=wedge,
            )
        )  # fmt: skip
    return out


def course_postures(
    cfg: RobotConfig, q0: np.ndarray, bars: np.ndarray, n_swings: int
) -> list[tuple[RobotConfig, tuple[float, float], tuple[float, float]]]:
    """(robot seen from the holding hand, start, target) of each of the ``n_swings`` swings of
    robot ``cfg`` along ``bars`` (B, 2): postures (q1, q2) [rad] in the holding hand's frame,
    ``cfg`` or :func:`brachx.robot.perturb.swapped` of it in turn (:func:`course_problems`)."""
    frames = (cfg, swapped(cfg))
    offsets = course.gaps(bars)
    out, start = [], tuple(float(v) for v in np.asarray(q0, float))
    for k in range(n_swings):
        rc = frames[k % 2]
        dx, dz = offsets[k + 1]
        target = course.reach_posture(rc.link_length1, rc.link_length2, float(dx), float(dz))
        out.append((rc, start, target))
        start = course.swapped_frame(target)
    return out


def course_folding(
    cfgs: list[RobotConfig], q0: np.ndarray, courses: np.ndarray, n_swings: int
) -> np.ndarray:
    """(n, n_swings) bool: which swings of each episode fold (:func:`folds`), episode i being
    robot ``cfgs[i]`` from ``q0[i]`` along ``courses[i]``."""
    out = np.zeros((len(cfgs), n_swings), bool)
    for i, cfg in enumerate(cfgs):
        for k, (rc, start, target) in enumerate(course_postures(cfg, q0[i], courses[i], n_swings)):
            out[i, k] = folds(rc.link_length1, rc.link_length2, start, target)
    return out


def relaxed(p: trajopt.Problem) -> trajopt.Problem:
    """``p`` (one problem or a stack) with the approach wedge but without its slope: the
    hand still may not pass the bar's vertical line.  What short gaps (< 0.38 m) need when
    the sloped wedge does not converge within the budget (docs/courses.md)."""
    return p._replace(approach_slope=p.approach_slope * 0)


def folds(l1: float, l2: float, start: tuple[float, float], target: tuple[float, float]) -> bool:
    """Whether a swing from posture ``start`` to ``target`` (q1, q2) [rad] of links ``l1``,
    ``l2`` [m] folds: its hands at least :data:`FOLD_DISTANCE` apart at the start and closer
    at the end."""
    apart = lambda q: math.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(q[1]))  # noqa: E731
    return apart(start) >= FOLD_DISTANCE > apart(target)


def _stage_label(horizon: float, loose: bool, retry: bool) -> str:
    """How a later stage of :func:`course_references` shows in its progress lines."""
    shape = "approach slope 0" if loose else "both wedges"
    return f"{'again for the retries, ' if retry else ''}{shape} at {horizon:g} s"


def course_references(
    cfgs: list[RobotConfig],
    q0: np.ndarray,
    courses: np.ndarray,
    n_swings: int,
    horizons: tuple[float, ...] = COURSE_HORIZONS,
    num_nodes: int = trajopt.DEFAULT_NUM_NODES,
    u_max: float | None = None,
    max_iterations: int = 250,
    chunk: int | None = None,
    hand_b: str = swing_model.DEFAULT_HAND_B,
    retry: bool = True,
    relax: bool = True,
    progress: StageProgress | None = None,
    departure: tuple[float, float, float] | None = None,
    long_iterations: int = 500,
) -> tuple[pd.Reference, np.ndarray, dict[str, float]]:
    """Plans of every swing of every episode's course in one batched solve: references with
    leading axes (n, n_swings), converged flags (n, n_swings) and timings [s].

    Episode i is robot ``cfgs[i]`` starting at ``q0[i]`` on ``courses[i]`` (B, 2); see
    :func:`course_problems` (``departure`` is the departure wedge of its folding swings).  A
    folding swing gets the first of ``horizons`` [s] at which its plan converges, with
    ``long_iterations`` at the longer ones; the others the first (each plan's own horizon
    is its reference's last node time, ``ref.t[..., -1]``).  Track them with
    :func:`course_pd_policy`, with :func:`course_swing_times` as the controller's earliest
    swing ends.  ``progress(label, total)`` opens the count of each stage's plans
    (:class:`brachx.utils.progress.Stages`).  Every stage runs in chunks of ``chunk`` plans
    (None: :func:`course_chunk` of all the request's plans).
    """
    n = len(cfgs)
    if not horizons:
        raise trajopt.TrajoptInputError("did not converge: no horizon to plan the swings with")
    t0 = time.perf_counter()
    with enable_x64():
        by_horizon = [
            [
                p
                for c, q, b in zip(cfgs, q0, courses, strict=True)
                for p in course_problems(c, q, b, n_swings, h, u_max, hand_b, departure)
            ]
            for h in horizons
        ]
        problems = by_horizon[0]
        nominal = trajopt.swing_problem(
            default_robot(), None, horizons[0], u_max or None, hand_b=hand_b
        )
        chunk = course_chunk(len(problems)) if chunk is None else chunk
        # 1. every plan at the first horizon with both wedges, from the nominal plan, no
        # retries.
        flat, conv, timings = solve_plans(
            problems, nominal, num_nodes, max_iterations, chunk, False,
            time.perf_counter() - t0, pad=True, progress=progress,
        )  # fmt: skip
        # 2. The folding failures at each longer horizon in turn (a swing that starts wide, after a
        # long gap, and ends folded before a short one cannot leave its old bar downwards
        # and fold in 0.8 s: docs/courses.md);
        # 3. The approach wedge's slope is what short gaps (< 0.38 m) cannot meet within the
        # iteration budget (docs/courses.md): what still fails gets the wedge without its
        # slope (the hand still may not pass the bar's vertical line), at each horizon, in
        # the same compiled solver, its failures polished on their active set;
        # 4. what still fails, at the first horizon, with the retries of :func:`solve_plans`.
        timings["relaxed"] = 0.0
        timings["longer"] = 0.0
        loose = relaxed
        keep = lambda p: p  # noqa: E731
        folding = np.array([float(p.departure_time) > 0 for p in problems])
        # With one horizon the slope-0 stage is the last before the retries, so its failures
        # go to them straight away instead of being solved again first.
        # (horizon index, shape, retries, the separate retry stage)
        merged = relax and retry and len(horizons) == 1
        stages = [(i, keep, False, False) for i in range(1, len(horizons))]
        stages += [(i, loose, merged, False) for i in range(len(horizons))] if relax else []
        stages += [(0, loose if relax else keep, True, True)] if retry and not merged else []
        for i, shape, stage_retry, again in stages:
            failed = np.flatnonzero(~conv & (folding | (i == 0)))
            if not failed.size:
                continue
            sub, sub_conv, sub_t = solve_plans(
                [shape(by_horizon[i][j]) for j in failed], shape(nominal), num_nodes,
                long_iterations if i > 0 else max_iterations, chunk, stage_retry, pad=True,
                progress=progress, polish=shape is loose and not again,
                label=_stage_label(horizons[i], shape is loose, again),
            )  # fmt: skip
            ok = failed[sub_conv]
            flat = jax.tree.map(
                lambda a, b, c=sub_conv, k=ok: jnp.asarray(a).at[k].set(jnp.asarray(b)[c]),
                flat, sub,
            )  # fmt: skip
            conv = conv.copy()
            conv[ok] = True
            timings["relaxed"] += float(ok.size) if shape is loose else 0.0
            timings["longer"] += float(ok.size) if i > 0 else 0.0
            timings["retry_s"] += sub_t["retry_s"]
            timings["polish_s"] += sub_t["polish_s"]
        timings["total_s"] = time.perf_counter() - t0
    ref = jax.tree.map(lambda a: a.reshape((n, n_swings) + a.shape[1:]), flat)
    return ref, conv.reshape(n, n_swings), timings


def course_swing_times(refs: pd.Reference) -> np.ndarray:
    """(n, n_swings) float32: each course plan's horizon [s], the controller's earliest end
    of that swing (``Gains.swing_time`` episode by episode, swing by swing)."""
    return np.asarray(refs.t[..., -1], np.float32)


def course_fold_settings(
    cfgs: list[RobotConfig],
    q0: np.ndarray,
    courses: np.ndarray,
    release_tilt: float,
    fold_tilt: float,
    fold_release: float,
) -> dict[str, np.ndarray]:
    """Each swing's release settings along ``courses`` (n, H + 2, 2), the keyword arguments
    of :func:`course_gains`: the released hand's tilt (n, H) [rad], ``fold_tilt`` for the
    swings that fold (a short gap after a long one: :func:`course_folding`), else
    ``release_tilt``; and the old hand's opening time before the swing (n, H) [s],
    ``fold_release`` for the swings that fold, else 0."""
    fold = course_folding(cfgs, q0, courses, courses.shape[1] - 2)
    return {
        "release_tilts": np.where(fold, fold_tilt, release_tilt).astype(np.float32),
        "release_times": np.where(fold, fold_release, 0.0).astype(np.float32),
    }


def course_gains(
    gains: br.Gains,
    swing_times: np.ndarray | float,
    release_tilts: np.ndarray | None = None,
    release_times: np.ndarray | None = None,
) -> br.Gains:
    """``gains`` with the swings' earliest ends ``swing_times`` [s]: (n, swings), each course
    plan's horizon (:func:`course_swing_times`), or one for all; and, where given, the
    released hand's tilt ``release_tilts`` [rad] and the old hand's opening time before
    the swing ``release_times`` [s] of each swing (n, swings) (:func:`course_fold_settings`)."""
    g = gains._replace(swing_time=jnp.asarray(swing_times, jnp.float32))
    if release_tilts is not None:
        g = g._replace(release_tilt=jnp.asarray(release_tilts, jnp.float32))
    if release_times is not None:
        g = g._replace(release_time=jnp.asarray(release_times, jnp.float32))
    return g


# Gains axes of a course rollout: swing ends, release tilts and release times episode by
# episode (course_gains).
PER_EPISODE_GAINS = br.Gains(*[None] * len(br.Gains._fields))._replace(
    swing_time=0, release_tilt=0, release_time=0
)


def course_trackers(
    cfgs: list[RobotConfig],
    q0: np.ndarray,
    courses: np.ndarray,
    refs: pd.Reference,
    u_max: float | None = None,
    hand_b: str = swing_model.DEFAULT_HAND_B,
    weights: lqr.LQRWeights | None = None,
    chunk: int = 256,
    departure: tuple[float, float, float] | None = None,
) -> lqr.Tracker:
    """Time-varying LQR trackers (:mod:`brachx.control.lqr`) of the course plans ``refs``
    (leading axes (n, n_swings), from :func:`course_references` with the same arguments),
    linearised on each swing's own problem (at its own horizon); leading axes
    (n, n_swings).  Plans that did not converge get gains too (their swings fail as "no
    plan")."""
    n, n_swings = refs.t.shape[:2]
    with enable_x64():
        horizons = course_swing_times(refs).astype(float)  # each plan's own
        problems = [
            p
            for c, q, b, h in zip(cfgs, q0, courses, horizons, strict=True)
            for p in course_problems(c, q, b, n_swings, h, u_max, hand_b, departure)
        ]
        batch = trajopt.stack_problems(problems)
        w = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), weights or lqr.default_weights())
        flat = jax.tree.map(
            lambda a: jnp.asarray(a, jnp.float64).reshape((-1,) + a.shape[2:]), refs
        )
        one = jax.jit(jax.vmap(lambda p, r: lqr.tracker(p, r, w).k))
        m = len(problems)
        ks = []
        for start in range(0, m, chunk):  # one compiled program: every chunk padded to size
            idx = np.arange(start, start + chunk) % m
            take = lambda a, i=idx: a[i]  # noqa: E731
            ks.append(np.asarray(one(jax.tree.map(take, batch), jax.tree.map(take, flat))))
        k = np.concatenate(ks)[:m].reshape(n, n_swings, -1, 4)
    return lqr.Tracker(refs, jnp.asarray(k, refs.x.dtype))


def course_lqr_policy(gains: br.Gains):
    """``policy(trackers (n_swings, ...), obs (5,), ctrl) -> elbow torque``: time-varying
    LQR on the plan of the current swing (:func:`brachx.control.lqr.elbow_command`)."""

    def policy(trs: lqr.Tracker, obs: jax.Array, ctrl: br.CtrlState) -> jax.Array:
        k = jnp.clip(ctrl.swing, 0, trs.k.shape[0] - 1)
        tr = jax.tree.map(lambda a: a[k], trs)
        tau = lqr.elbow_command(tr, gains, gains.elbow_limit, obs[0], obs[1:3], obs[3:5])[0]
        return br.hold_command(tr.ref.x[-1, pd.ELBOW], gains, obs, tau, ctrl)

    return policy


def course_pd_policy(gains: br.Gains):
    """``policy(refs (n_swings, ...), obs (5,), ctrl) -> elbow torque``: PD on the plan of
    the current swing (the last plan past the last swing)."""

    def policy(refs: pd.Reference, obs: jax.Array, ctrl: br.CtrlState) -> jax.Array:
        k = jnp.clip(ctrl.swing, 0, refs.t.shape[0] - 1)
        r = jax.tree.map(lambda a: a[k], refs)
        return br.pd_swing(r, gains)(obs, ctrl)

    return policy


def pd_policy(gains: br.Gains):
    """``policy(ref (2, ...), obs (5,), ctrl) -> elbow torque``: PD on the holder's plan."""

    def policy(refs: pd.Reference, obs: jax.Array, ctrl: br.CtrlState) -> jax.Array:
        r = jax.tree.map(lambda a: a[ctrl.holding], refs)
        return br.pd_swing(r, gains)(obs, ctrl)

    return policy
