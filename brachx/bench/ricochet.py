"""Benchmark of the multi-phase ricochetal NLP in JAX against CasADi + IPOPT, same problems.

``python -m brachx.bench ricochet [--problems 256] [--ipopt 16] [--seed 7] [--n1 40 --n2 20]``

Draws ``--problems`` perturbed flight problems (robots at 1x the expert ranges: link masses
x U(0.8, 1.2), lengths + U(-3, 3) cm, start angles + U(-10, 10) deg from the start
posture, at rest; the target bar at a gap of U(0.70, 0.80) m and a height of
U(-0.05, 0.05) m) and solves them in chunks of ``--chunk`` (one compiled program) with
:func:`brachx.trajopt.ricochet.solve_ricochet` from each T1 guess, then the first
``--ipopt`` of them with :func:`brachx.trajopt.ricochet_ipopt.solve_ricochet` (the same
NLP, the same guesses, one problem at a time).  Prints the device, compile time, the batch's
time per problem, converged counts with 95 % Wilson intervals, IPOPT's median time per
problem and, problem by problem where both converge, the relative objective difference.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import numpy as np

from brachx.robot import perturb
from brachx.robot.config import default_robot
from brachx.trajopt import ricochet
from brachx.utils.progress import Progress
from brachx.utils.stats import wilson

SAME_OBJECTIVE = 1e-6  # relative |J_IPOPT - J_JAX| / |J_IPOPT| counted as the same optimum


def draw(k: int, seed: int) -> tuple[list, np.ndarray, np.ndarray]:
    """(robots, start states (k, 4), targets (k, 2) [m]) of ``k`` perturbed problems."""
    cfgs, q0, _ = perturb.sample_robots(k, 1.0, seed, default_robot())
    rng = np.random.default_rng(seed)
    targets = np.stack([rng.uniform(0.70, 0.80, k), rng.uniform(-0.05, 0.05, k)], 1)
    x0 = np.concatenate([q0, np.zeros((k, 2))], 1)
    return cfgs, x0, targets


def _check(args: argparse.Namespace) -> str:
    """One line naming the first bad argument, or "" (before anything is drawn or compiled)."""
    for name in ("problems", "chunk"):
        if getattr(args, name) < 1:
            return f"--{name}={getattr(args, name)} must be >= 1"
    for name in ("n1", "n2"):
        if getattr(args, name) < 3:
            return f"--{name}={getattr(args, name)} must be >= 3 nodes"
    if args.ipopt < 0:
        return f"--ipopt={args.ipopt} must be >= 0"
    chunk = min(args.chunk, args.problems)
    if args.problems % chunk:
        return f"--problems={args.problems} must be a multiple of --chunk={chunk}"
    return ""


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m brachx.bench ricochet")
    ap.add_argument("--problems", type=int, default=256)
    ap.add_argument("--ipopt", type=int, default=16, metavar="K", help="0: no reference")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--n1", type=int, default=40)
    ap.add_argument("--n2", type=int, default=20)
    ap.add_argument("--chunk", type=int, default=64, help="problems per compiled call")
    args = ap.parse_args(argv)
    bad = _check(args)
    if bad:
        print(bad, file=sys.stderr)
        return 2
    jax.config.update("jax_enable_x64", True)
    cfgs, x0, targets = draw(args.problems, args.seed)
    probs = ricochet.stack(
        [
            ricochet.make_problem(c, gap=float(t[0]), height=float(t[1]), x0=x)
            for c, x, t in zip(cfgs, x0, targets, strict=True)
        ]
    )
    k = args.problems
    print(
        f"ricochet benchmark: {k} problems (seed {args.seed}), N1 = {args.n1}, "
        f"N2 = {args.n2}, T1 guesses {ricochet.T1_GUESSES} s, float64, {jax.devices()[0]}"
    )
    chunk = min(args.chunk, k)
    part = lambda a, i: a[i * chunk : (i + 1) * chunk]  # noqa: E731
    t0 = time.perf_counter()
    compiled = jax.jit(lambda pr: ricochet.solve_ricochet(pr, args.n1, args.n2))
    compiled = compiled.lower(jax.tree.map(lambda a: part(a, 0), probs)).compile()
    print(f"JAX compile                    {time.perf_counter() - t0:8.1f} s", flush=True)
    sols, run = [], 0.0
    with Progress(k // chunk, "chunk", "ricochet JAX") as bar:
        for i in range(k // chunk):
            t0 = time.perf_counter()
            batch = jax.tree.map(lambda a, i=i: part(a, i), probs)
            sols.append(jax.block_until_ready(compiled(batch)))
            run += time.perf_counter() - t0
            bar.update(f"{int(sols[-1].converged.sum())}/{chunk} converged")
    sol = jax.tree.map(lambda *a: np.concatenate(a), *sols)
    ok = np.asarray(sol.converged)
    _, lo, hi = wilson(int(ok.sum()), k)
    print(
        f"JAX {k} problems in chunks of {chunk}: {run:.1f} s after the compile, "
        f"{1e3 * run / k:.1f} ms per problem "
        f"({len(ricochet.T1_GUESSES)} guesses each); converged {int(ok.sum())}/{k} = "
        f"{100 * ok.mean():.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]; Newton steps per "
        f"problem median {int(np.median(sol.iterations))}, max {int(sol.iterations.max())}"
    )
    if args.ipopt <= 0:
        return 0
    from brachx.trajopt import ricochet_ipopt  # noqa: PLC0415 - needs casadi

    m = min(args.ipopt, k)
    secs, ok_i, rel = [], [], []
    for i in range(m):
        r = ricochet_ipopt.solve_ricochet(
            cfgs[i],
            gap=float(targets[i, 0]),
            height=float(targets[i, 1]),
            x0=x0[i],
            n1=args.n1,
            n2=args.n2,
            simulate_check=False,
        )
        secs.append(r["seconds"])
        ok_i.append(r["success"])
        if r["success"] and ok[i]:
            rel.append((float(sol.objective[i]) - r["objective"]) / abs(r["objective"]))
    rel = np.asarray(rel)  # (J_JAX - J_IPOPT) / |J_IPOPT| where both converged
    med = float(np.median(secs))
    print(
        f"IPOPT on the first {m}: median {1e3 * med:.0f} ms per problem (all guesses), "
        f"converged {sum(ok_i)}/{m} (JAX {int(ok[:m].sum())}/{m})"
    )
    if rel.size:
        same = np.abs(rel) <= SAME_OBJECTIVE
        print(
            f"both converged on {rel.size}: the same optimum (|rel. diff| <= "
            f"{SAME_OBJECTIVE:g}) on {int(same.sum())}, JAX lower on "
            f"{int((rel < -SAME_OBJECTIVE).sum())}, IPOPT lower on "
            f"{int((rel > SAME_OBJECTIVE).sum())}; median |rel. diff| "
            f"{np.median(np.abs(rel)):.1e}"
        )
    print(f"IPOPT median / JAX per problem in the batch: {med / (run / k):.2f}x")
    return 0
