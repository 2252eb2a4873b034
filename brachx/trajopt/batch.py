"""Batches of swing NLPs: one compiled ``jit(vmap(solve))`` per batch shape and structural
options, and the retries that solve the problems a first attempt left unconverged.

Every batched solve goes through one program per (structural options, batch shape):
the warm start is a per-problem argument and ``SolverOptions.max_iterations`` and
``penalty_init`` are traced scalars, so the first attempt (from the straight line or a shared
warm start) and the three retry stages (more iterations, another start, a stiffer penalty)
run the same compiled program; a retry of few failures is padded to the first attempt's
batch size when that is no larger than the padded retry would be, and more failures than
that batch holds run in chunks of it.  Compiling one batched
solver takes 15-70 s on the 2-core CPU, so a job whose retries reach the last stage compiles
one program instead of four.  What a retry stage leaves unconverged is polished on its
active set (:mod:`brachx.trajopt.polish`) before the next stage.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from brachx.trajopt.polish import batch_polisher
from brachx.trajopt.problem import Problem
from brachx.trajopt.solver import (
    Solution,
    SolverOptions,
    initial_guess,
    program_structure,
    solve,
    traced_limits,
    with_limits,
)
from brachx.utils.devices import spread


def stack_problems(problems: list[Problem]) -> Problem:
    """Batch (leading axis B) of single problems."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *problems)


def batch_program(options: SolverOptions) -> Callable[..., Solution]:
    """The compiled program behind every batched solve with the structure of ``options``
    (:func:`brachx.trajopt.solver.program_structure`): ``jit(vmap(solve))`` over (problems,
    X (B, N, 4), U (B, N, 1), max_iterations, penalty_init), the last two traced and shared
    by the batch.  Its ``_cache_size()`` counts the batch shapes compiled."""
    return _program(program_structure(options))


@functools.lru_cache(maxsize=16)
def _program(structure: SolverOptions) -> Callable[..., Solution]:
    def one(problem, x, u, max_iterations, penalty_init):
        return solve(problem, with_limits(structure, max_iterations, penalty_init), (x, u))

    return jax.jit(jax.vmap(one, in_axes=(0, 0, 0, None, None)))


@functools.lru_cache(maxsize=16)
def _line_guesses(num_nodes: int, velocity: bool) -> Callable[[Problem], tuple]:
    return jax.jit(jax.vmap(lambda p: initial_guess(p, num_nodes, velocity)))


def _run(options: SolverOptions, problems: Problem, x: jax.Array, u: jax.Array) -> Solution:
    dtype = problems.x0.dtype
    batch = spread((problems, jnp.asarray(x, dtype), jnp.asarray(u, dtype)), x.shape[0])
    return batch_program(options)(*batch, *traced_limits(options, dtype))


def batch_solver(options: SolverOptions) -> Callable[[Problem], Solution]:
    """Batched :func:`solve` from the straight line (:func:`initial_guess`) of each problem."""

    def run(problems: Problem) -> Solution:
        x, u = _line_guesses(options.num_nodes, options.velocity_guess)(problems)
        return _run(options, problems, x, u)

    return run


def batch_solver_warm(
    options: SolverOptions,
) -> Callable[[Problem, jax.Array, jax.Array], Solution]:
    """Batched :func:`solve` from one warm start (X (N, 4), U (N, 1)) shared by the batch."""

    def run(problems: Problem, x: jax.Array, u: jax.Array) -> Solution:
        b = problems.x0.shape[0]
        xs, us = jnp.broadcast_to(x, (b, *x.shape)), jnp.broadcast_to(u, (b, *u.shape))
        return _run(options, problems, xs, us)

    return run


def batch_solver_guesses(
    options: SolverOptions,
) -> Callable[[Problem, jax.Array, jax.Array], Solution]:
    """Batched :func:`solve` from one warm start per problem (X (B, N, 4), U (B, N, 1))."""
    return functools.partial(_run, options)


RETRY_STAGES = (
    "first attempt",
    "straight-line start",
    "nearest converged neighbour",
    "straight line, stiff penalty",
)
STIFF_PENALTY = 1e4  # rho_0 of the last retry stage [-]
POLISH_CHUNK = 8  # problems per polishing program [-]


def _bucket(n: int, first: int) -> int:
    """Padded batch size for a retry of ``n`` problems: a power of two (few distinct shapes,
    few compiles), or ``first``, the first attempt's batch size, when that is no larger and
    holds them (the retry then runs the first attempt's compiled program)."""
    size = max(8, 1 << (n - 1).bit_length())
    return first if n <= first <= size else size


def _take_padded(tree, idx: np.ndarray, size: int):
    pad = np.concatenate([idx, np.full(size - idx.size, idx[0])])
    return jax.tree.map(lambda a: a[pad], tree)


def polish_failures(problems: Problem, sol: Solution, options: SolverOptions, count: int):
    """``sol`` of the batch ``problems`` with its unconverged results among the first
    ``count`` polished (:func:`brachx.trajopt.polish.polish_solution`), in chunks of
    :data:`POLISH_CHUNK` (one compiled program for any number of failures)."""
    failed = np.flatnonzero(~np.asarray(sol.converged)[:count])
    polisher = batch_polisher(program_structure(options))
    for start in range(0, failed.size, POLISH_CHUNK):
        idx = failed[start : start + POLISH_CHUNK]
        out = polisher(
            _take_padded(problems, idx, POLISH_CHUNK), _take_padded(sol, idx, POLISH_CHUNK)
        )
        sol = jax.tree.map(lambda a, r, k=idx.size, i=idx: a.at[i].set(r[:k]), sol, out)
    return sol


def _problem_features(problems: Problem) -> np.ndarray:
    """(B, F) standardised features (boundary states and robot parameters) of a batch."""
    leaves = [problems.x0, problems.xf, *jax.tree.leaves(problems.params)]
    b = problems.x0.shape[0]
    f = np.concatenate([np.asarray(a, np.float64).reshape(b, -1) for a in leaves], axis=1)
    scale = f.std(axis=0)
    return (f - f.mean(axis=0)) / np.where(scale > 0, scale, 1.0)


def solve_batch_with_retries(
    problems: Problem,
    options: SolverOptions,
    warm: tuple[jax.Array, jax.Array] | None = None,
    retry_iterations: int = 1000,
) -> tuple[Solution, np.ndarray]:
    """Solve a batch (leading axis B); retry the problems that did not converge.

    1. every problem from ``warm`` (X (N, 4), U (N, 1), shared), or from the straight line;
    2. the failures again from the straight line, with ``retry_iterations``;
    3. the remaining failures from the solution of the nearest converged problem
       (standardised distance over boundary states and robot parameters);
    4. the rest from the straight line with a stiff first penalty (``STIFF_PENALTY``).
       With the approach wedge, the failures of stages 1-3 are slow multiplier updates
       at rho_0 = 1000: all 22 of a 256-episode PD batch converged at rho_0 = 1e4 in
       31-321 iterations, while 3000 iterations at 1000 solved 3.

    Each retry's unconverged results are then polished (:func:`polish_failures`): Newton on
    the KKT system of their active set finishes the plans whose constraints stall near 1e-7
    (all six unplanned swings of the course goal's nominal cell).

    Retries run only the few failures, so they get a larger iteration budget: the
    problems that fail are mostly slow, not impossible (of the K = 70 experts, two
    robots with both links 2-3 cm short converge from the line in 400-1000 iterations).

    A retry replaces a result only where it converged, so a problem that never converges
    keeps the report (violation, iterations) of its first attempt.  Returns the merged
    solution and ``stage`` (B,): the index in :data:`RETRY_STAGES` of the attempt that
    converged, -1 for problems that did not converge at all.
    """
    if warm is None:
        sol = batch_solver(options)(problems)
    else:
        sol = batch_solver_warm(options)(problems, *warm)
    return retry_failures(
        problems, sol, options, retry_line=warm is not None, retry_iterations=retry_iterations
    )


def _solve_chunks(
    run: Callable[..., Solution],
    problems: Problem,
    idx: np.ndarray,
    size: int,
    tick: Callable[[int], None] | None,
    guesses: tuple = (),
) -> Solution:
    """``run`` (a batched solver) on the problems ``idx`` in chunks of ``size``, the last
    padded, with ``guesses`` (arrays aligned with ``idx``) as its further arguments; the
    results (len(idx), ...).  ``tick`` counts each chunk's problems as it finishes."""
    parts = []
    for start in range(0, idx.size, size):
        pos = np.arange(start, min(start + size, idx.size))
        args = [_take_padded(a, pos, size) for a in guesses]
        out = jax.block_until_ready(run(_take_padded(problems, idx[pos], size), *args))
        parts.append(jax.tree.map(lambda a, k=pos.size: a[:k], out))
        if tick is not None:
            tick(int(pos.size))
    return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)


def retry_failures(
    problems: Problem,
    sol: Solution,
    options: SolverOptions,
    retry_line: bool = True,
    retry_iterations: int = 1000,
    first_size: int | None = None,
    progress: Callable[[str, int], Callable[[int], None]] | None = None,
) -> tuple[Solution, np.ndarray]:
    """Stages 2-4 of :func:`solve_batch_with_retries` for an already solved batch.

    ``first_size`` is the batch size the first attempt was solved in (default: the whole
    batch).  Every stage runs in chunks of one size, so that they share one program: the
    first attempt's when more problems failed than it holds (its program is compiled
    already, and a chunk whose problems all converge early stops early, where one batch of
    all of them runs to its slowest), else the padded size of the failures
    (:func:`_bucket`).  ``progress(label, total)`` opens each stage's count of problems
    (:class:`brachx.utils.progress.Stages`).
    """
    conv = np.asarray(sol.converged)
    stage = np.where(conv, 0, -1)
    retry = dataclasses.replace(
        options, max_iterations=max(retry_iterations, options.max_iterations)
    )

    def attempt(sol, stage, run, idx, which, guesses=()):
        tick = progress(f"retry, {RETRY_STAGES[which]}", idx.size) if progress else None
        out = _solve_chunks(run, problems, idx, size, tick, guesses)
        out = polish_failures(jax.tree.map(lambda a: a[idx], problems), out, options, idx.size)
        ok = np.asarray(out.converged)
        if not ok.any():
            return sol, stage
        good = idx[ok]
        sol = jax.tree.map(lambda a, r: a.at[good].set(r[ok]), sol, out)
        stage = stage.copy()
        stage[good] = which
        return sol, stage

    failed = np.flatnonzero(stage < 0)
    if not failed.size:
        return sol, stage
    first = int(problems.x0.shape[0]) if first_size is None else first_size
    size = min(_bucket(failed.size, first), first)
    if retry_line or retry != options:
        sol, stage = attempt(sol, stage, batch_solver(retry), failed, 1)
    failed = np.flatnonzero(stage < 0)
    solved = np.flatnonzero(stage >= 0)
    if failed.size and solved.size:
        feats = _problem_features(problems)
        dist = np.linalg.norm(feats[failed, None, :] - feats[None, solved, :], axis=-1)
        donor = solved[np.argmin(dist, axis=1)]
        guesses = (sol.x[donor], sol.u[donor])
        sol, stage = attempt(sol, stage, batch_solver_guesses(retry), failed, 2, guesses)
    failed = np.flatnonzero(stage < 0)
    if failed.size:
        stiff = dataclasses.replace(retry, penalty_init=max(STIFF_PENALTY, options.penalty_init))
        sol, stage = attempt(sol, stage, batch_solver(stiff), failed, 3)
    return sol, stage
