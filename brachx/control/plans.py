"""Per-episode swing plans for PD: one collocation solve per robot, start and hand parity.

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

import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import enable_x64

from brachx import trajopt
from brachx.control import brachiation as br
from brachx.control import pd
from brachx.robot import swing_model
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.perturb import swapped


def nominal_references(ref: pd.Reference, n: int) -> pd.Reference:
    """The one nominal plan for both parities of n episodes: leading axes (n, 2)."""
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n, 2) + a.shape), ref)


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
        batch = trajopt.stack_problems(problems)
        t_build = time.perf_counter() - t0
        options = trajopt.SolverOptions(num_nodes=num_nodes, max_iterations=max_iterations)
        # Warm start: the nominal robot's solution (not a perturbed one's: a hard
        # first robot would hand its unconverged guess to the whole batch).
        base = nominal_cfg or default_robot()
        nominal = trajopt.swing_problem(base, None, horizon, u_max or None, hand_b=hand_b)
        guess = trajopt.single_solver(options)(nominal)
        if not bool(guess.converged):
            raise trajopt.TrajoptInputError(
                f"the nominal plan did not converge: {trajopt.report(guess)}"
            )
        # Fixed-size chunks: one compile serves any number of episodes, and the
        # time per trajectory is measured on the chunks after the first.
        solver = trajopt.batch_solver_warm(options)
        m = 2 * n
        size = min(chunk, m)
        parts, t_first, t_rest = [], 0.0, 0.0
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
        sol = jax.tree.map(lambda *a: jnp.asarray(np.concatenate(a)), *parts)
        n_chunks = -(-m // size)
        timed = (n_chunks - 1) * size if n_chunks > 1 else size
        t_solve = (t_rest if m > size else t_first) / timed
        # Plans that did not converge: again from the straight line, then from the nearest
        # converged plan (trajopt.retry_failures); their time is spread over all plans.
        t1 = time.perf_counter()
        sol, stage = trajopt.retry_failures(batch, sol, options) if retry else (sol, None)
        t_retry = time.perf_counter() - t1
        t_solve += t_retry / m
        conv = np.asarray(sol.converged).reshape(n, 2)
        flat = pd.from_solution(batch, sol)
    ref = jax.tree.map(lambda a: a.reshape((n, 2) + a.shape[1:]), flat)
    timings = {
        "build_s": t_build,
        "first_chunk_s": t_first,  # includes the compile
        "per_trajectory_ms": 1e3 * t_solve,  # chunks after the first (or the first alone)
        "chunk": float(size),
        "retry_s": t_retry,  # retries of the plans that did not converge (compiles included)
        "retried_ok": float(np.sum(stage > 0)) if stage is not None else 0.0,
    }
    return ref, conv, timings


def pd_policy(gains: br.Gains):
    """``policy(ref (2, ...), obs (5,), holding) -> elbow torque``: PD on the holder's plan."""

    def policy(refs: pd.Reference, obs: jax.Array, holding: jax.Array) -> jax.Array:
        r = jax.tree.map(lambda a: a[holding], refs)
        return br.pd_swing(r, gains)(obs)

    return policy
