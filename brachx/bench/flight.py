"""Ricochetal moves on the full model in MJX: ``python -m brachx.bench flight``.

``python -m brachx.bench flight [--episodes 64] [--gaps 0.75] [--scale 1] [--seed 11]
[--flights 1] [--hold 1] [--wait 1]``

Per gap: ``--episodes`` robots, the nominal robot with its start angles drawn over the
expert ranges (``--scale 0``) or robots perturbed at ``--scale`` x the expert ranges (link
masses, lengths, start angles; :func:`brachx.robot.perturb.sample_robots`), each from rest
below bar 1 with the target bar ``gap`` ahead at the same height (bar 0 seated in hand B,
bar 3 one spacing past the target).  Every robot's move is planned for it
(:func:`brachx.trajopt.ricochet.plan_flights`, warm-started from the nominal robot's move,
``--lock-iterations`` re-solves with its own release locks) and run in one
``jit(vmap)`` MJX rollout of the brachiation environment: the swing tracked by Eq. (7),
the holding hand opened ``LET_GO_LEAD`` before the release, the flight with both hands
open, the grasp controller (``--grasp``, the shipped regressor by default) triggered near
the target bar, a friction grip (no weld), the hold, the old hand's release and 1 s more
holding with the elbow damped.  Success is the environment's for the move's swing (caught,
seated, held, slip under 3 cm).  Prints per gap: plans converged, success with its 95 %
Wilson interval, failures by cause (a move whose plan did not converge counts as failed,
cause "unplanned"), slip and offset of the held grip, the planned catch speed, and the
times of planning and of the rollout.

With ``--flights N`` an episode crosses N equal gaps, one move each (:func:`run_gap`): after
a catch, the ``--hold`` and the release, the robot waits on the bar it caught (the elbow held
where it is, at most ``--wait``) for the back swing's turning point, and the next move is
planned from that state.  Success is then every move caught and held; the table adds the moves
caught and held before the first failure, and a line per move the episodes still going.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import enable_x64

from brachx.control import brachiation as br
from brachx.control import grasp
from brachx.control import ricochet as moves
from brachx.envs import brachiation as E
from brachx.learn import grasp_net
from brachx.robot import batch, course, perturb, servo
from brachx.robot.config import default_robot
from brachx.trajopt import ricochet
from brachx.utils.paths import CHECKPOINTS_DIR
from brachx.utils.progress import Progress
from brachx.utils.stats import mean_ci, wilson

MARGIN = 0.3  # rollout time past the move, its hold, the release and the hold check [s]
WAIT = 1.0  # longest wait between moves for the back swing's turn (it came at 0.65-0.75 s) [s]
TURN_ANGLE = 0.3  # a later move starts at a back swing's turn behind this [rad]


def _check(args: argparse.Namespace) -> str:
    """One line naming the first bad argument, or "" (before anything is drawn or compiled)."""
    if args.episodes < 1:
        return f"--episodes={args.episodes} must be >= 1"
    if args.chunk < 1 or args.episodes % min(args.chunk, args.episodes):
        return f"--chunk={args.chunk} must be >= 1 and divide --episodes={args.episodes}"
    if not (args.scale >= 0 and np.isfinite(args.scale)):
        return f"--scale={args.scale} must be finite and >= 0"
    if not 1 <= args.flights <= 10:
        return f"--flights={args.flights} must be in [1, 10]"
    if not (np.isfinite(args.hold) and 0 < args.hold <= 5):
        return f"--hold={args.hold} must be in (0, 5] s"
    if not (np.isfinite(args.wait) and 0 < args.wait <= 5):
        return f"--wait={args.wait} must be in (0, 5] s"
    if args.lock_iterations < 0:
        return f"--lock-iterations={args.lock_iterations} must be >= 0"
    if not (0 < args.trigger_radius < 1):
        return f"--trigger-radius={args.trigger_radius} must be in (0, 1) m"
    if not (0 <= args.lead < 0.5):
        return f"--lead={args.lead} must be in [0, 0.5) s"
    if args.later_lead is not None and not (0 <= args.later_lead < 0.5):
        return f"--later-lead={args.later_lead} must be in [0, 0.5) s"
    if args.release_box:
        if release_widths(args.release_box) is None:
            return (
                f"--release-box={args.release_box!r} must be four finite half-widths >= 0"
                " (q1, q2 [rad], dq1, dq2 [rad/s]), or eight (four below, four above)"
            )
        if args.planner != "ipopt":
            return f"--release-box needs --planner ipopt, not {args.planner!r}"
    try:
        gaps = [float(g) for g in args.gaps.split(",")]
    except ValueError:
        return f"--gaps={args.gaps!r} must be comma-separated numbers [m]"
    for g in gaps:
        if not (np.isfinite(g) and g > 0):
            return f"--gaps: {g} must be finite and > 0 m"
    return ""


def release_widths(text: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``--release-box``'s half-widths (below (4,), above (4,)) [rad, rad/s] of the first
    release: four values for both sides, or eight (four below, four above); None where the
    text is not four or eight finite numbers >= 0."""
    try:
        w = np.array([float(v) for v in text.split(",")])
    except ValueError:
        return None
    if len(w) not in (4, 8) or not np.all(np.isfinite(w) & (w >= 0)):
        return None
    return (w, w) if len(w) == 4 else (w[:4], w[4:])


def plan_jax(cfgs, x0: np.ndarray, gap: float, args, base, tilts: np.ndarray, boxes) -> tuple:
    """(problems, solutions) of every robot's move by the JAX solver, in chunks of one
    compiled call, each warm-started from the nominal robot ``base``'s move; ``boxes`` is
    None (the JAX NLP has no release box; :func:`_check` refuses ``--release-box`` here)."""
    _, nominal = ricochet.plan_flights([base], gap, iterations=0)  # a start only
    k = min(args.chunk, len(cfgs))
    start = jax.tree.map(lambda a: jnp.repeat(a, k, 0), nominal)  # every chunk's start
    parts = []
    with Progress(len(cfgs), "moves", f"planning gap {gap} m (JAX)") as prog:
        for i in range(0, len(cfgs), k):
            parts.append(
                ricochet.plan_flights(
                    cfgs[i : i + k], gap, x0s=x0[i : i + k], start=start,
                    iterations=args.lock_iterations, tilts=tilts[i : i + k],
                )
            )  # fmt: skip
            done = int(np.asarray(parts[-1][1].converged).sum())
            prog.update(f"{done}/{k} converged", n=k)
    cat = lambda *a: jnp.concatenate(a)  # noqa: E731
    return jax.tree.map(cat, *[p for p, _ in parts]), jax.tree.map(cat, *[s for _, s in parts])


def plan_ipopt(cfgs, x0: np.ndarray, gap: float, args, base, tilts: np.ndarray, boxes) -> tuple:
    """(problems, solutions) of every robot's move by CasADi + IPOPT, one at a time, each
    warm-started from the nominal robot ``base``'s move (the same NLP and lock iterations),
    the release state of robot i within ``boxes[i]`` ((2, 4): lo, hi) unless ``boxes`` is
    None."""
    from brachx.trajopt import ricochet_ipopt

    nominal = ricochet_ipopt.plan_flight(base, gap, iterations=0)
    probs, sols = [], []
    with Progress(len(cfgs), "moves", f"planning gap {gap} m (IPOPT)") as prog:
        for i, (c, x, t) in enumerate(zip(cfgs, x0, tilts, strict=True)):
            r = ricochet_ipopt.plan_flight(
                c, gap, x0=x, start=nominal, iterations=args.lock_iterations, tilt=float(t),
                release_box=None if boxes is None else tuple(boxes[i]),
            )  # fmt: skip
            probs.append(ricochet.make_problem(c, gap=gap, x0=x, locks=r["locks"]))
            sols.append(ricochet_ipopt.as_solution(r))
            prog.update("converged" if r["success"] else "not converged")
    stacked = jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *sols)
    return ricochet.stack(probs), stacked


def _plan(cfgs, x0: np.ndarray, gap: float, args, base, tilts: np.ndarray, boxes=None) -> tuple:
    """(problems, solutions, references) of every robot's move from the states ``x0``, the
    holding hands at the world tilts ``tilts`` on their bars, the release states within
    ``boxes`` (n, 2, 4) where given."""
    planner = plan_jax if args.planner == "jax" else plan_ipopt
    with enable_x64():  # the moves in float64, as every plan; the rollout in float32
        probs, sols = planner(cfgs, x0, gap, args, base, tilts, boxes)
        refs = jax.block_until_ready(jax.vmap(moves.move_reference)(probs, sols))
    return probs, jax.tree.map(np.asarray, sols), refs


def run_gap(gap: float, args, grasp_fn) -> dict:
    """Plan and run every episode of one gap (``args.flights`` moves in a row); the measured
    numbers.  The episode runs in segments of one move each (:meth:`BrachiationEnv.run_until`,
    one compiled program for all of them): the first move is planned from rest; a later one
    from the back swing's turn on the bar the last move caught (after its hold, the release
    and a wait of at most ``--wait`` with the elbow held), with the holding hand's measured
    roll on its bar; each move runs until the next swing begins, the last until its hold is
    decided."""
    nf = args.flights
    base = default_robot().replace(bar_count=nf + 3)
    angles_only = args.scale == 0
    cfgs, q0, _ = perturb.sample_robots(
        args.episodes, 1.0 if angles_only else args.scale, args.seed, base, angles_only=angles_only
    )
    courses = np.stack([course.flight_row(c, gap, nf) for c in cfgs])
    mx, axes, m0 = E.robot_batch(cfgs, batch.perturbed_fields(), q0, courses, flight=True)
    # a later move's swing holds on for up to --wait before the move's own time
    timeout = E.EnvSpec.swing_timeout + (args.wait if nf > 1 else 0.0)
    spec = E.EnvSpec(max_swings=nf + 1, swing_timeout=timeout)
    env = E.BrachiationEnv(m0, spec, grasp_fn, cfg=base)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    g0 = br.default_gains()._replace(hold_time=jnp.float32(args.hold))
    n = args.episodes
    g_all = jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape)), g0)
    tail = float(g0.hold_time + g0.release_time) + env.spec.check_time + MARGIN  # [s]

    def one(mx_i, q, ref, gi, s, k, wait, t_off, q_hold, max_steps):
        move = br.pd_swing(ref, gi)

        def policy(obs, ctrl):
            # waiting: the elbow held where it was; then the move, its clock started at
            # t_off into the swing; after the last move the elbow damped while the grip holds
            damp = servo.pd_law(0.0, gi.kd, 0.0, 0.0, 0.0, obs[4], gi.elbow_limit)
            hold = servo.pd_law(gi.hold_kp, gi.kd, q_hold, obs[2], 0.0, obs[4], gi.elbow_limit)
            tau = move(obs.at[0].add(-t_off), ctrl)
            return jnp.where(ctrl.swing == nf, damp, jnp.where(wait, hold, tau))

        def stop(st):
            obs = env.observe(st)  # waiting: the back swing's turn (dq1 from < 0 to >= 0)
            turning = (st.ctrl.phase == br.SWING) & (obs[1] < -TURN_ANGLE) & (obs[3] >= 0)
            # the move: the next swing began; after the last move, its hold was decided
            moved = jnp.where(k == nf - 1, st.stats.decided[k], st.ctrl.swing > k)
            return st.done | jnp.where(wait, turning, moved)

        return env.run_until(policy, E.EnvParams(mx_i, q), gi, s, stop, max_steps)

    segment = jax.jit(jax.vmap(one, in_axes=(axes, 0, 0, 0, 0, None, None, 0, 0, None)))
    params = E.EnvParams(mx, f32(q0))
    state = jax.jit(jax.vmap(lambda p: env.reset(jax.random.key(0), p, g0), in_axes=(
        E.EnvParams(axes, 0),)))(params)  # fmt: skip
    x0 = np.concatenate([q0, np.zeros_like(q0)], 1)
    t_off = np.zeros(n, np.float32)
    tilts = np.zeros(n)  # the holding hand's roll on its bar: none where it closed at the start

    def holder_tilt(st):  # [rad], world tilt of the holding hand
        return br.holding_frame(env.lay, st.data.qpos, st.data.qvel, st.ctrl.holding)[2][
            st.ctrl.holding
        ]

    planned = np.zeros((n, nf), bool)  # move k of episode i converged
    t_plan = t_compile = t_run = 0.0
    speeds = []
    refs = g = obs = first_release = None
    widths = release_widths(args.release_box) if args.release_box else None

    def run(k, wait, seconds, q_hold):
        nonlocal segment, t_compile, t_run
        max_steps = int(np.ceil(seconds / env.dt / 50)) * 50
        a = (mx, f32(q0), refs, g, state, jnp.int32(k), jnp.bool_(wait), f32(t_off),
             f32(q_hold), jnp.int32(max_steps))  # fmt: skip
        if k == 0:  # the first call compiles the one program of every segment
            t0 = time.perf_counter()
            segment = segment.lower(*a).compile()
            t_compile = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = jax.block_until_ready(segment(*a))
        t_run += time.perf_counter() - t0
        obs = np.asarray(jax.vmap(env.observe)(out), np.float64)
        return out, np.where(np.isfinite(obs), obs, 0.0)  # a faulted episode has failed

    for k in range(nf):
        live = ~np.asarray(state.done)  # the episodes still going at this move's start
        if k > 0:  # wait on the new bar for the back swing's turn, then plan from there
            state, obs = run(k, True, args.wait, obs[:, 2])  # the elbow held where it is
            x0, t_off = obs[:, 1:], obs[:, 0].astype(np.float32)
            tilts = np.nan_to_num(np.asarray(jax.vmap(holder_tilt)(state), np.float64))
        t0 = time.perf_counter()
        boxes = None  # a later move releases near the first move's planned release
        if k > 0 and widths is not None:
            boxes = np.stack([first_release - widths[0], first_release + widths[1]], 1)
        _, sols, refs = _plan(cfgs, x0, gap, args, base, tilts, boxes)
        t_plan += time.perf_counter() - t0
        if k == 0:
            first_release = np.asarray(sols.x1[:, -1], np.float64)  # (n, 4)
        planned[:, k] = sols.converged
        speeds.append(np.linalg.norm(sols.catch_velocity, axis=-1)[sols.converged])
        sol_f = jax.tree.map(f32, sols)._replace(t1=f32(sols.t1 + t_off), t2=f32(sols.t2))
        lead = args.lead if k == 0 or args.later_lead is None else args.later_lead
        g = moves.move_gains(g_all, sol_f, lead, args.trigger_radius, k, nf + 1)
        state, obs = run(k, False, float(np.max(t_off + sols.t1 + sols.t2)) + tail, np.zeros(n))
        done = jax.tree.map(np.asarray, state.stats)
        print(f"  move {k + 1}/{nf}, the {int(live.sum())} episodes still going: "
              f"{int(sols.converged[live].sum())} planned, T1 {_fmt(sols.t1[live], 's')}, "
              f"from q1 {_fmt(x0[live, 0], 'rad')} after a wait of {_fmt(t_off[live], 's')};"
              f" caught {int(done.caught[live, k].sum())}", flush=True)  # fmt: skip
    stats = jax.tree.map(np.asarray, E.finalize(state).stats)
    ok_k = stats.success[:, :nf] & planned  # (n, nf)
    ok = ok_k.all(1)
    first_bad = np.argmin(np.concatenate([ok_k, np.zeros((n, 1), bool)], 1), 1)  # (n,)
    j = np.minimum(first_bad, nf - 1)
    rows = np.arange(n)
    cause = np.where(planned[rows, j], stats.cause[rows, j], -1)
    names = {**dict(enumerate(E.CAUSES)), -1: "unplanned"}
    causes = {names[c]: int(np.sum((cause == c) & ~ok)) for c in names}
    causes = {k: v for k, v in causes.items() if v}
    return {
        "planned": int(planned.all(1).sum()),
        "ok": int(ok.sum()),
        "moves_ok": first_bad,  # moves caught and held before the first failure, per episode
        "causes": causes,  # faults among them (the environment's cause "fault")
        "slip_mm": 1000 * stats.slip[:, :nf][ok_k],
        "offset_mm": 1000 * stats.offset[:, :nf][ok_k],
        "catch_speed": np.concatenate(speeds),
        "t_plan": t_plan,
        "t_compile": t_compile,
        "t_run": t_run,
    }


def _fmt(x: np.ndarray, unit: str) -> str:
    m, lo, hi = mean_ci(x)
    return f"{m:.1f} [{lo:.1f}, {hi:.1f}] {unit}" if np.isfinite(m) else "-"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m brachx.bench flight")
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--gaps", default="0.75", help="comma-separated gaps [m]")
    ap.add_argument("--scale", type=float, default=1.0, help="0: the nominal robot")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--flights", type=int, default=1, help="moves in a row, each over --gaps")
    ap.add_argument("--hold", type=float, default=float(br.HOLD_TIME),
                    help="hold after each catch before the next move [s]")  # fmt: skip
    ap.add_argument("--wait", type=float, default=WAIT,
                    help="longest wait for the back swing's turn before a move [s]")  # fmt: skip
    ap.add_argument("--chunk", type=int, default=32, help="moves per compiled solve")
    ap.add_argument("--lock-iterations", type=int, default=1)
    ap.add_argument("--lead", type=float, default=moves.LET_GO_LEAD, help="[s]")
    ap.add_argument("--trigger-radius", type=float, default=moves.TRIGGER_RADIUS, help="[m]")
    ap.add_argument("--later-lead", type=float, default=None,
                    help="every later move's let-go lead [s]; default --lead")  # fmt: skip
    ap.add_argument("--release-box", default="",
                    help="q1,q2,dq1,dq2 half-widths [rad, rad/s], or four below and four"
                    " above: a later move releases within"
                    " them of the first move's planned release (IPOPT)")  # fmt: skip
    ap.add_argument("--grasp", choices=("regressor", "teacher"), default="regressor")
    ap.add_argument("--planner", choices=("jax", "ipopt"), default="jax",
                    help="ipopt: CasADi + IPOPT, the extra bench")  # fmt: skip
    args = ap.parse_args(argv)
    bad = _check(args)
    if bad:
        print(bad, file=sys.stderr)
        return 2
    cfg = default_robot()
    if args.grasp == "regressor":
        grasp_fn = grasp_net.load_grasp_net(CHECKPOINTS_DIR / "grasp_net")
    else:
        grasp_fn = lambda q, dq: grasp.close_torques(q, dq, cfg.finger_torque_limit)  # noqa: E731
    who = "nominal robot, start angles" if args.scale == 0 else f"robots at {args.scale}x"
    print(f"{args.episodes} episodes per gap, {who} over the expert ranges, seed {args.seed},"
          f" {args.planner} plans, {args.grasp} grasp, lead {args.lead} s, trigger"
          f" {args.trigger_radius} m,"
          f" {jax.devices()[0]}", flush=True)  # fmt: skip
    print(f"{args.flights} move(s) in a row per episode; success: every one caught and held")
    print(
        "| gap [m] | planned | caught and held | moves before the first failure | failures"
        " | slip | offset | catch speed (plan) | plan s/robot | compile s | rollout s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for gap in [float(v) for v in args.gaps.split(",")]:
        r = run_gap(gap, args, grasp_fn)
        n = args.episodes
        p, lo, hi = wilson(r["ok"], n)
        fails = ", ".join(f"{k} {v}" for k, v in r["causes"].items()) or "-"
        print(
            f"| {gap:.2f} | {r['planned']}/{n} | {r['ok']}/{n} = {100 * p:.1f} % "
            f"[{100 * lo:.1f}, {100 * hi:.1f}] | {_fmt(r['moves_ok'], '')} | {fails} | "
            f"{_fmt(r['slip_mm'], 'mm')} | "
            f"{_fmt(r['offset_mm'], 'mm')} | {_fmt(r['catch_speed'], 'm/s')} | "
            f"{r['t_plan'] / n:.2f} | {r['t_compile']:.0f} | {r['t_run']:.0f} |",
            flush=True,
        )
        if args.flights > 1:
            hist = np.bincount(r["moves_ok"], minlength=args.flights + 1)
            print("  episodes by moves caught and held before the first failure: "
                  + ", ".join(f"{i}: {c}" for i, c in enumerate(hist)), flush=True)  # fmt: skip
    return 0
