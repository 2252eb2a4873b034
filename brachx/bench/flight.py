"""Ricochetal moves on the full model in MJX: ``python -m brachx.bench flight``.

``python -m brachx.bench flight [--episodes 64] [--gaps 0.75] [--scale 1] [--seed 11]``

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
from brachx.robot import batch, perturb, servo
from brachx.robot.config import default_robot
from brachx.trajopt import ricochet
from brachx.utils.paths import CHECKPOINTS_DIR
from brachx.utils.progress import Progress
from brachx.utils.stats import mean_ci, wilson

MARGIN = 0.3  # rollout time past the move, its hold, the release and the hold check [s]


def _check(args: argparse.Namespace) -> str:
    """One line naming the first bad argument, or "" (before anything is drawn or compiled)."""
    if args.episodes < 1:
        return f"--episodes={args.episodes} must be >= 1"
    if args.chunk < 1 or args.episodes % min(args.chunk, args.episodes):
        return f"--chunk={args.chunk} must be >= 1 and divide --episodes={args.episodes}"
    if not (args.scale >= 0 and np.isfinite(args.scale)):
        return f"--scale={args.scale} must be finite and >= 0"
    if args.lock_iterations < 0:
        return f"--lock-iterations={args.lock_iterations} must be >= 0"
    if not (0 < args.trigger_radius < 1):
        return f"--trigger-radius={args.trigger_radius} must be in (0, 1) m"
    if not (0 <= args.lead < 0.5):
        return f"--lead={args.lead} must be in [0, 0.5) s"
    try:
        gaps = [float(g) for g in args.gaps.split(",")]
    except ValueError:
        return f"--gaps={args.gaps!r} must be comma-separated numbers [m]"
    for g in gaps:
        if not (np.isfinite(g) and g > 0):
            return f"--gaps: {g} must be finite and > 0 m"
    return ""


def _bars(cfg, gap: float) -> np.ndarray:
    """(4, 2) bars: the old one, the holding one at x = 0, the target, one past it [m]."""
    s, h = cfg.spacing, cfg.bar_height
    return np.array([[-s, h], [0.0, h], [gap, h], [gap + s, h]])


def plan_jax(cfgs, x0: np.ndarray, gap: float, args, base) -> tuple:
    """(problems, solutions) of every robot's move by the JAX solver, in chunks of one
    compiled call, each warm-started from the nominal robot ``base``'s move."""
    _, nominal = ricochet.plan_flights([base], gap, iterations=0)  # a start only
    k = min(args.chunk, len(cfgs))
    start = jax.tree.map(lambda a: jnp.repeat(a, k, 0), nominal)  # every chunk's start
    parts = []
    with Progress(len(cfgs), "moves", f"planning gap {gap} m (JAX)") as prog:
        for i in range(0, len(cfgs), k):
            parts.append(
                ricochet.plan_flights(
                    cfgs[i : i + k], gap, x0s=x0[i : i + k], start=start,
                    iterations=args.lock_iterations,
                )
            )  # fmt: skip
            done = int(np.asarray(parts[-1][1].converged).sum())
            prog.update(f"{done}/{k} converged", n=k)
    cat = lambda *a: jnp.concatenate(a)  # noqa: E731
    return jax.tree.map(cat, *[p for p, _ in parts]), jax.tree.map(cat, *[s for _, s in parts])


def plan_ipopt(cfgs, x0: np.ndarray, gap: float, args, base) -> tuple:
    """(problems, solutions) of every robot's move by CasADi + IPOPT, one at a time, each
    warm-started from the nominal robot ``base``'s move (the same NLP and lock iterations)."""
    from brachx.trajopt import ricochet_ipopt

    nominal = ricochet_ipopt.plan_flight(base, gap, iterations=0)
    probs, sols = [], []
    with Progress(len(cfgs), "moves", f"planning gap {gap} m (IPOPT)") as prog:
        for c, x in zip(cfgs, x0, strict=True):
            r = ricochet_ipopt.plan_flight(
                c, gap, x0=x, start=nominal, iterations=args.lock_iterations
            )
            probs.append(ricochet.make_problem(c, gap=gap, x0=x, locks=r["locks"]))
            sols.append(ricochet_ipopt.as_solution(r))
            prog.update("converged" if r["success"] else "not converged")
    stacked = jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *sols)
    return ricochet.stack(probs), stacked


def run_gap(gap: float, args, grasp_fn) -> dict:
    """Plan and run every episode of one gap; the measured numbers."""
    base = default_robot().replace(bar_count=4)
    angles_only = args.scale == 0
    cfgs, q0, _ = perturb.sample_robots(
        args.episodes, 1.0 if angles_only else args.scale, args.seed, base, angles_only=angles_only
    )
    x0 = np.concatenate([q0, np.zeros_like(q0)], 1)
    with enable_x64():  # the moves in float64, as every plan; the rollout in float32
        t0 = time.perf_counter()
        probs, sols = (plan_jax if args.planner == "jax" else plan_ipopt)(cfgs, x0, gap, args, base)
        refs = jax.block_until_ready(jax.vmap(moves.move_reference)(probs, sols))
        t_plan = time.perf_counter() - t0
        sols = jax.tree.map(np.asarray, sols)
    planned = np.asarray(sols.converged)

    courses = np.stack([_bars(c, gap) for c in cfgs])
    mx, axes, m0 = E.robot_batch(cfgs, batch.perturbed_fields(), q0, courses, flight=True)
    env = E.BrachiationEnv(m0, E.EnvSpec(max_swings=2), grasp_fn, cfg=base)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    g0 = br.default_gains()
    n = args.episodes
    g = jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape)), g0)
    g = moves.move_gains(g, jax.tree.map(f32, sols), args.lead, args.trigger_radius)
    seconds = float(np.max(sols.t1 + sols.t2)) + float(g0.hold_time) + env.spec.check_time
    n_steps = int(round((seconds + MARGIN) / env.dt))

    def one(mx_i, q, ref, gi):
        move = br.pd_swing(ref, gi)

        def policy(obs, ctrl):  # the move, then the elbow damped while the grip holds
            damp = servo.pd_law(0.0, gi.kd, 0.0, 0.0, 0.0, obs[4], gi.elbow_limit)
            return jnp.where(ctrl.swing == 0, move(obs, ctrl), damp)

        s, _ = env.rollout(policy, E.EnvParams(mx_i, q), gi, n_steps)
        return s.stats

    roll = jax.jit(jax.vmap(one, in_axes=(axes, 0, 0, 0)))
    args_ = (mx, f32(q0), refs, g)
    t0 = time.perf_counter()
    compiled = roll.lower(*args_).compile()
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    stats = jax.block_until_ready(compiled(*args_))
    t_run = time.perf_counter() - t0
    ok = np.asarray(stats.success)[:, 0] & planned
    cause = np.asarray(stats.cause)[:, 0]
    causes = {name: int(np.sum((cause == i) & planned & ~ok)) for i, name in enumerate(E.CAUSES)}
    causes = {k: v for k, v in causes.items() if v}
    if (~planned).any():
        causes["unplanned"] = int(np.sum(~planned))
    speed = np.linalg.norm(np.asarray(sols.catch_velocity), axis=-1)
    return {
        "planned": int(planned.sum()),
        "ok": int(ok.sum()),
        "causes": causes,  # faults among them (the environment's cause "fault")
        "slip_mm": 1000 * np.asarray(stats.slip)[:, 0][ok],
        "offset_mm": 1000 * np.asarray(stats.offset)[:, 0][ok],
        "catch_speed": speed[planned],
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
    ap.add_argument("--chunk", type=int, default=32, help="moves per compiled solve")
    ap.add_argument("--lock-iterations", type=int, default=1)
    ap.add_argument("--lead", type=float, default=moves.LET_GO_LEAD, help="[s]")
    ap.add_argument("--trigger-radius", type=float, default=moves.TRIGGER_RADIUS, help="[m]")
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
    print("| gap [m] | planned | caught and held | failures | slip | offset | catch speed (plan)"
          " | plan s/robot | compile s | rollout s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for gap in [float(v) for v in args.gaps.split(",")]:
        r = run_gap(gap, args, grasp_fn)
        n = args.episodes
        p, lo, hi = wilson(r["ok"], n)
        fails = ", ".join(f"{k} {v}" for k, v in r["causes"].items()) or "-"
        print(
            f"| {gap:.2f} | {r['planned']}/{n} | {r['ok']}/{n} = {100 * p:.1f} % "
            f"[{100 * lo:.1f}, {100 * hi:.1f}] | {fails} | {_fmt(r['slip_mm'], 'mm')} | "
            f"{_fmt(r['offset_mm'], 'mm')} | {_fmt(r['catch_speed'], 'm/s')} | "
            f"{r['t_plan'] / n:.2f} | {r['t_compile']:.0f} | {r['t_run']:.0f} |",
            flush=True,
        )
    return 0
