"""Benchmark of the batched augmented-Lagrangian collocation solver, against IPOPT and SLSQP.

``python -m brachx.bench trajopt [--N 41] [--batches 1 64 1024] [--ipopt 64] [--no-reference]``

Prints compile time, one solve after compilation (median of 20), the amortised time per
trajectory (median of 3 runs) at each batch size (nominal robot, initial angles perturbed by
+-10 deg, seeded) on one device and, where JAX sees several
(``XLA_FLAGS=--xla_force_host_platform_device_count=2`` on a 2-core CPU), the same batch
spread over all of them (:func:`brachx.utils.devices.spread`), then, in the same run:

* CasADi + IPOPT (:func:`brachx.trajopt.ipopt.solve_ipopt`, an independent symbolic
  model of the same NLP) on the K perturbed problems of the batch of K (``--ipopt K``,
  default 64, 0 turns it off), one problem at a time: median and mean seconds per problem,
  the converged counts of both solvers, the relative objective difference wherever both
  converged, and the ratios IPOPT median / one AL solve and IPOPT median / AL time per
  trajectory at the largest batch.  Needs the ``bench`` extra (casadi).
* scipy SLSQP on the identical nominal NLP (``--no-reference`` turns it off).
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from brachx import trajopt
from brachx.utils.devices import HOST_DEVICES_FLAG, spread

ONE_SOLVE_REPEATS = 20  # timed single solves; the median is reported [-]
BATCH_REPEATS = 3  # timed runs of each batch row; the median is reported [-]
SAME_OBJECTIVE = 1e-6  # relative |J_IPOPT - J_AL| / |J_AL| counted as the same optimum [-]


def _batch(problem: trajopt.Problem, size: int, seed: int = 0) -> trajopt.Problem:
    rng = np.random.default_rng(seed)
    offsets = np.radians(rng.uniform(-10.0, 10.0, (size, 2)))
    offsets[0] = 0.0
    batch = jax.tree.map(lambda a: jnp.stack([a] * size), problem)
    return batch._replace(x0=batch.x0.at[:, :2].add(jnp.asarray(offsets, batch.x0.dtype)))


def _compare_ipopt(
    probs: trajopt.Problem,
    sol: trajopt.Solution,
    num_nodes: int,
    one: float,
    per_traj: float,
    largest: int,
) -> float:
    """Solve the K problems of ``probs`` (leading axis K) with IPOPT and print the comparison
    with the AL solutions ``sol`` of the same batch; ``one`` [s] is one AL solve and
    ``per_traj`` [s] the AL time per trajectory at batch ``largest``.  Returns IPOPT's
    median seconds per problem."""
    k = int(probs.x0.shape[0])
    runs = [
        trajopt.solve_ipopt(jax.tree.map(lambda a, i=i: a[i], probs), num_nodes) for i in range(k)
    ]
    secs = np.array([r["seconds"] for r in runs])
    iters = np.array([r["iterations"] for r in runs])
    ok_ipopt = np.array([r["success"] for r in runs])
    ok_al = np.asarray(sol.converged)
    both = np.flatnonzero(ok_ipopt & ok_al)
    j_ipopt = np.array([r["objective"] for r in runs])[both]
    j_al = np.asarray(sol.objective)[both]
    rel = np.abs(j_ipopt - j_al) / np.abs(j_al)
    same = rel <= SAME_OBJECTIVE
    dx = max((np.abs(runs[i]["x"] - np.asarray(sol.x[i])).max() for i in both[same]), default=0)
    med = float(np.median(secs))
    print(f"IPOPT (CasADi, MUMPS, exact Hessian), the {k} problems of batch {k}, one at a time:")
    print(f"  build (once, symbolic NLP)    {sum(r['build_seconds'] for r in runs):8.2f} s")
    print(
        f"  s per problem                 median {med:.4f}, mean {secs.mean():.4f},"
        f" max {secs.max():.4f}; iterations median {int(np.median(iters))}, max {iters.max()}"
    )
    print(
        f"  converged                     IPOPT {ok_ipopt.sum()}/{k}, AL {ok_al.sum()}/{k},"
        f" both {both.size}"
    )
    if both.size:
        print(
            f"  |J_IPOPT - J_AL| / J_AL       max {rel.max():.1e},"
            f" {same.sum()}/{both.size} within {SAME_OBJECTIVE:.0e} (among those: max"
            f" {rel[same].max(initial=0.0):.1e}, max |X_IPOPT - X_AL| {dx:.1e})"
        )
    if (~same).any():  # other local optima: which solver found the lower one
        lower = j_ipopt[~same] < j_al[~same]
        print(
            f"  other local optima            #{', #'.join(str(i) for i in both[~same])}:"
            f" IPOPT lower in {lower.sum()}, AL lower in {(~lower).sum()}"
            f" (J_IPOPT / J_AL {', '.join(f'{v:.3f}' for v in (j_ipopt / j_al)[~same])})"
        )
    print(f"ratio IPOPT median / one AL solve            {med / one:8.2f}")
    print(f"ratio IPOPT median / AL per traj, batch {largest:<5d}{med / per_traj:8.1f}")
    return med


def _timed(compiled, args, repeats: int) -> tuple[trajopt.Solution, float, float]:
    """(solutions, median and minimum seconds) of ``repeats`` timed calls of ``compiled(args)``
    after one warm-up call; one sample is noise of tens of percent on this CPU."""
    sol = jax.block_until_ready(compiled(args))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(args))
        times.append(time.perf_counter() - t0)
    return sol, float(np.median(times)), min(times)


def _timed_row(batched, probs: trajopt.Problem, b: int, note: str = ""):
    """Compile ``batched`` for ``probs`` (batch ``b``), run it once to warm up and
    :data:`BATCH_REPEATS` times timed, and print the table row; returns (solutions, median
    seconds of the timed runs)."""
    t0 = time.perf_counter()
    c = batched.lower(probs).compile()
    tc = time.perf_counter() - t0
    s, tr, _ = _timed(c, probs, BATCH_REPEATS)
    print(
        f"{b:6d} {tc:10.1f} {tr:9.3f} {1e3 * tr / b:9.2f} "
        f"{int(s.converged.sum()):5d}/{b:<4d} {int(s.iterations.max()):7d}{note}"
    )
    return s, tr


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m brachx.bench trajopt")
    ap.add_argument("--N", type=int, default=trajopt.DEFAULT_NUM_NODES)
    ap.add_argument("--T", type=float, default=trajopt.DEFAULT_HORIZON)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument(
        "--ipopt",
        type=int,
        default=64,
        metavar="K",
        help="solve the K problems of batch K with CasADi + IPOPT too (0: off)",
    )
    ap.add_argument("--no-reference", action="store_true", help="skip scipy SLSQP")
    args = ap.parse_args(argv)
    trajopt.enable_float64()
    options = trajopt.SolverOptions(num_nodes=args.N)
    problem = trajopt.swing_problem(horizon=args.T, hand_b="rigid")  # the paper's model
    ndev = len(jax.local_devices())
    print(
        f"trajopt benchmark: N = {args.N}, T = {args.T} s, float64, {ndev} x {jax.devices()[0]}"
        f" ({os.cpu_count()} cores)"
    )
    if ndev == 1 and (os.cpu_count() or 1) > 1:
        print(
            f"  one device: XLA_FLAGS={HOST_DEVICES_FLAG}={os.cpu_count()} adds rows with each"
            " batch spread over that many devices"
        )

    single = jax.jit(lambda p: trajopt.solve(p, options))
    t0 = time.perf_counter()
    compiled = single.lower(problem).compile()
    print(f"compile (single problem)        {time.perf_counter() - t0:8.2f} s")
    sol, one, fastest = _timed(compiled, problem, ONE_SOLVE_REPEATS)
    print(
        f"one solve after compile         {one:8.4f} s   (median of {ONE_SOLVE_REPEATS},"
        f" min {fastest:.4f} s; {trajopt.report(sol)})"
    )

    batched = jax.jit(jax.vmap(lambda p: trajopt.solve(p, options)))
    cols = ("batch", "compile s", "run s", "ms/traj", "converged", "max it")
    print("{:>6} {:>10} {:>9} {:>9} {:>10} {:>7}".format(*cols))
    solved = {}  # batch size -> (problems, AL solutions, s per trajectory)
    spread_per_traj = {}  # batch size -> s per trajectory, spread over the devices
    for b in args.batches:
        probs = _batch(problem, b)
        s, tr = _timed_row(batched, probs, b)
        solved[b] = (probs, s, tr / b)
        if ndev > 1 and b % ndev == 0:  # the same batch spread over the devices
            tr = _timed_row(batched, spread(probs, b), b, f"   spread over {ndev} devices")[1]
            spread_per_traj[b] = tr / b

    if args.ipopt > 0:
        k = args.ipopt
        if k in solved:
            probs, s = solved[k][:2]
        else:  # not among the timed batches: the same K seeded problems, solved untimed
            probs = _batch(problem, k)
            s = jax.block_until_ready(batched(probs))
        largest = max(solved) if solved else 1
        per_traj = solved[largest][2] if solved else one
        med = _compare_ipopt(probs, s, args.N, one, per_traj, largest)
        if largest in spread_per_traj:
            print(
                f"ratio IPOPT median / AL per traj, batch {largest:<5d}spread over {ndev} devices"
                f" {med / spread_per_traj[largest]:8.1f}"
            )

    if not args.no_reference:
        ref = trajopt.solve_reference(problem, args.N, method="SLSQP")
        print(
            f"reference scipy SLSQP           {ref['seconds']:8.3f} s   J = {ref['objective']:.6g},"
            f" max|defect| = {ref['max_defect']:.1e}, {ref['iterations']} it, {ref['message']}"
        )
        print(f"ratio SLSQP / one AL solve      {ref['seconds'] / one:8.1f}")
    return 0
