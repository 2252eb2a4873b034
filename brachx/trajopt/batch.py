"""Batches of swing NLPs: one compiled ``jit(vmap(solve))`` per options and batch shape, and
the retries that solve the problems a first attempt left unconverged.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from brachx.trajopt.problem import Problem
from brachx.trajopt.solver import Solution, SolverOptions, solve


def stack_problems(problems: list[Problem]) -> Problem:
    """Batch (leading axis B) of single problems."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *problems)


@functools.lru_cache(maxsize=16)
def batch_solver(options: SolverOptions) -> Callable[[Problem], Solution]:
    """``jit(vmap(solve))`` for ``options`` (cached: one compile per options and batch shape)."""
    return jax.jit(jax.vmap(functools.partial(solve, options=options)))


def batch_solver_warm(
    options: SolverOptions,
) -> Callable[[Problem, jax.Array, jax.Array], Solution]:
    """``jit(vmap(solve))`` with one warm start (X (N, 4), U (N, 1)) shared by the batch."""
    return jax.jit(jax.vmap(lambda p, x, u: solve(p, options, (x, u)), in_axes=(0, None, None)))


@functools.lru_cache(maxsize=16)
def batch_solver_guesses(
    options: SolverOptions,
) -> Callable[[Problem, jax.Array, jax.Array], Solution]:
    """``jit(vmap(solve))`` with one warm start per problem (X (B, N, 4), U (B, N, 1))."""
    return jax.jit(jax.vmap(lambda p, x, u: solve(p, options, (x, u))))


RETRY_STAGES = (
    "first attempt",
    "straight-line start",
    "nearest converged neighbour",
    "straight line, stiff penalty",
)
STIFF_PENALTY = 1e4  # rho_0 of the last retry stage [-]


def _bucket(n: int) -> int:
    """Padded batch size for a retry of ``n`` problems (few distinct shapes, few compiles)."""
    return max(8, 1 << (n - 1).bit_length())


def _take_padded(tree, idx: np.ndarray, size: int):
    pad = np.concatenate([idx, np.full(size - idx.size, idx[0])])
    return jax.tree.map(lambda a: a[pad], tree)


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


def retry_failures(
    problems: Problem,
    sol: Solution,
    options: SolverOptions,
    retry_line: bool = True,
    retry_iterations: int = 1000,
) -> tuple[Solution, np.ndarray]:
    """Stages 2-4 of :func:`solve_batch_with_retries` for an already solved batch."""
    conv = np.asarray(sol.converged)
    stage = np.where(conv, 0, -1)
    retry = dataclasses.replace(
        options, max_iterations=max(retry_iterations, options.max_iterations)
    )

    def merge(sol, retry, idx, stage, which):
        ok = np.asarray(retry.converged)[: idx.size]
        if not ok.any():
            return sol, stage
        good = idx[ok]
        sol = jax.tree.map(lambda a, r: a.at[good].set(r[: idx.size][ok]), sol, retry)
        stage = stage.copy()
        stage[good] = which
        return sol, stage

    failed = np.flatnonzero(stage < 0)
    if failed.size and (retry_line or retry != options):
        sub = _take_padded(problems, failed, _bucket(failed.size))
        sol, stage = merge(sol, batch_solver(retry)(sub), failed, stage, 1)
    failed = np.flatnonzero(stage < 0)
    solved = np.flatnonzero(stage >= 0)
    if failed.size and solved.size:
        feats = _problem_features(problems)
        dist = np.linalg.norm(feats[failed, None, :] - feats[None, solved, :], axis=-1)
        donor = solved[np.argmin(dist, axis=1)]
        size = _bucket(failed.size)
        sub = _take_padded(problems, failed, size)
        donor = np.concatenate([donor, np.full(size - donor.size, donor[0])])
        again = batch_solver_guesses(retry)(sub, sol.x[donor], sol.u[donor])
        sol, stage = merge(sol, again, failed, stage, 2)
    failed = np.flatnonzero(stage < 0)
    if failed.size:
        stiff = dataclasses.replace(retry, penalty_init=max(STIFF_PENALTY, options.penalty_init))
        sub = _take_padded(problems, failed, _bucket(failed.size))
        sol, stage = merge(sol, batch_solver(stiff)(sub), failed, stage, 3)
    return sol, stage
