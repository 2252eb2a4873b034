"""Benchmark of the batched augmented-Lagrangian collocation solver.

``python -m brachx.bench trajopt [--N 41] [--batches 1 64 1024] [--no-reference]``

Prints compile time, one solve after compilation, the amortised time per
trajectory at each batch size (nominal robot, initial angles perturbed by
+-10 deg, seeded) and, in the same run, scipy SLSQP on the identical nominal NLP.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from brachx import trajopt


def _batch(problem: trajopt.Problem, size: int, seed: int = 0) -> trajopt.Problem:
    rng = np.random.default_rng(seed)
    offsets = np.radians(rng.uniform(-10.0, 10.0, (size, 2)))
    offsets[0] = 0.0
    batch = jax.tree.map(lambda a: jnp.stack([a] * size), problem)
    return batch._replace(x0=batch.x0.at[:, :2].add(jnp.asarray(offsets, batch.x0.dtype)))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m brachx.bench trajopt")
    ap.add_argument("--N", type=int, default=trajopt.DEFAULT_NUM_NODES)
    ap.add_argument("--T", type=float, default=trajopt.DEFAULT_HORIZON)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--no-reference", action="store_true")
    args = ap.parse_args(argv)
    trajopt.enable_float64()
    options = trajopt.SolverOptions(num_nodes=args.N)
    problem = trajopt.swing_problem(horizon=args.T, hand_b="rigid")  # the paper's model
    print(f"trajopt benchmark: N = {args.N}, T = {args.T} s, float64, {jax.devices()[0]}")

    single = jax.jit(lambda p: trajopt.solve(p, options))
    t0 = time.perf_counter()
    compiled = single.lower(problem).compile()
    print(f"compile (single problem)        {time.perf_counter() - t0:8.2f} s")
    jax.block_until_ready(compiled(problem))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(compiled(problem))
    one = time.perf_counter() - t0
    print(f"one solve after compile         {one:8.3f} s   ({trajopt.report(sol)})")

    batched = jax.jit(jax.vmap(lambda p: trajopt.solve(p, options)))
    cols = ("batch", "compile s", "run s", "ms/traj", "converged", "max it")
    print("{:>6} {:>10} {:>9} {:>9} {:>10} {:>7}".format(*cols))
    for b in args.batches:
        probs = _batch(problem, b)
        t0 = time.perf_counter()
        c = batched.lower(probs).compile()
        tc = time.perf_counter() - t0
        jax.block_until_ready(c(probs))  # warm-up
        t0 = time.perf_counter()
        s = jax.block_until_ready(c(probs))
        tr = time.perf_counter() - t0
        print(
            f"{b:6d} {tc:10.1f} {tr:9.3f} {1e3 * tr / b:9.2f} "
            f"{int(s.converged.sum()):5d}/{b:<4d} {int(s.iterations.max()):7d}"
        )

    if not args.no_reference:
        ref = trajopt.solve_reference(problem, args.N, method="SLSQP")
        print(
            f"reference scipy SLSQP           {ref['seconds']:8.3f} s   J = {ref['objective']:.6g},"
            f" max|defect| = {ref['max_defect']:.1e}, {ref['iterations']} it, {ref['message']}"
        )
        print(f"ratio SLSQP / one AL solve      {ref['seconds'] / one:8.1f}")
    return 0
