"""Batched evaluation of swing controllers on perturbed full-model robots (MJX).

:func:`run` rolls one jit-compiled, vmapped episode per robot (a cell of
:class:`brachx.envs.episodes.EpisodeSetup`) in chunks and
returns the per-swing :class:`brachx.envs.brachiation.SwingStats` as NumPy arrays, and
:func:`summarize` turns them into rates with 95% Wilson intervals and means
with 95% normal intervals.  :func:`prepare` compiles a cell's program in a background
thread from placeholder parameters of the right shapes (:mod:`brachx.utils.ahead`), so that
a job can solve its PD plans while XLA compiles the rollout; :func:`run` then uses that
executable.  Faults (NaN, divergence) are their own failure
cause; they never enter the energy or time statistics, which are taken over
successful swings only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from brachx.control import brachiation as br
from brachx.envs import brachiation as E
from brachx.robot.batch import take
from brachx.utils import ahead
from brachx.utils.stats import mean_ci, wilson


class Result(dict):
    """Per-episode arrays (n, max_swings) of every SwingStats field plus 'fault' (n,)."""


_ROLLOUTS: dict[Any, Callable] = {}


def settled(n_swings: int) -> Callable[[E.State], jax.Array]:
    """``until`` of :meth:`~brachx.envs.brachiation.BrachiationEnv.rollout` for an episode
    measured over its first ``n_swings`` swings: () bool, it has ended (a hand lost its bar,
    a fault) or decided all of them (a decided swing's statistics are final: its energy and
    cycle were summed before its hold check ended, during the next swing)."""

    def until(state: E.State) -> jax.Array:
        return state.done | state.stats.decided[:n_swings].all()

    return until


def _compiled_rollout(
    env, policy, policy_axes, axes, n_steps: int, n_swings: int, gains_axes: Any = None
) -> Callable:
    """One ``jit(vmap(rollout))`` per (env, policy, batch layout, length), reused across cells.

    Robots, start angles, policy parameters and gains are traced arguments, so every cell
    of a grid (any perturbation size, any gains) runs the same compiled program.  The gains
    are shared by the batch (``gains_axes`` None) or, where a prefix tree of
    :class:`~brachx.control.brachiation.Gains` says 0, episode by episode.  A batch stops
    once each of its episodes has ended or decided its first ``n_swings`` swings
    (:func:`settled`; ``n_steps`` is the budget of the slowest).
    """
    leaves, treedef = jax.tree.flatten(axes, is_leaf=lambda a: a is None)
    g_leaves, g_def = jax.tree.flatten(gains_axes, is_leaf=lambda a: a is None)
    key = (id(env), id(policy), policy_axes, tuple(leaves), treedef, int(n_steps))
    key += (int(n_swings), tuple(g_leaves), g_def)
    if key not in _ROLLOUTS:
        until = settled(n_swings)

        def episode(m_, q_, pp, g):
            pol = lambda obs, cs: policy(pp, obs, cs)  # noqa: E731
            return env.rollout(pol, E.EnvParams(m_, q_), g, n_steps, until=until)[0]

        _ROLLOUTS[key] = jax.jit(jax.vmap(episode, in_axes=(axes, 0, policy_axes, gains_axes)))
        # keep env and policy alive while their ids key the cache
        _ROLLOUTS[(key, "refs")] = (env, policy)
    return _ROLLOUTS[key]


def _chunk_args(
    mx, axes, q0, policy_params, policy_axes, gains, idx: np.ndarray, gains_axes: Any = None
) -> tuple:
    """The rollout's arguments for the episodes ``idx`` of a cell."""
    return (
        take(mx, axes, idx),
        jnp.asarray(q0[idx], jnp.float32),
        _take_params(policy_params, policy_axes, idx),
        _take_params(gains, gains_axes, idx),
    )


def _program(
    env: E.BrachiationEnv,
    policy,
    policy_axes,
    axes,
    gains: br.Gains,
    n: int,
    n_swings: int,
    chunk: int,
    gains_axes: Any = None,
    n_steps: int | None = None,
) -> tuple[Callable, int, int]:
    """(compiled rollout, steps, chunk) of a cell of ``n`` episodes of ``n_swings`` swings
    (``n_steps`` None: :func:`brachx.envs.brachiation.steps_for` the gains)."""
    n_steps = E.steps_for(n_swings, gains, env.spec, env.dt) if n_steps is None else n_steps
    roll = _compiled_rollout(env, policy, policy_axes, axes, n_steps, n_swings, gains_axes)
    return roll, n_steps, max(1, min(chunk, n))


def prepare(
    env: E.BrachiationEnv,
    policy: Callable[[Any, jax.Array, jax.Array], jax.Array],
    policy_params: Any,
    policy_axes: Any,
    gains: br.Gains,
    mx,
    axes,
    q0: np.ndarray,  # (n, 2) [rad]
    n_swings: int,
    chunk: int = 64,
    gains_axes: Any = None,
    n_steps: int | None = None,
) -> Future:
    """Start compiling, in a background thread, the program :func:`run` will use for these
    arguments (the same as :func:`run`'s); ``policy_params`` and ``gains`` may be
    placeholders of the real ones' types (e.g. nominal plans for the PD plans still to be
    solved; give ``n_steps`` where the real gains' step budget is not known yet).  Returns
    the Future of the executable; :func:`run` waits for it."""
    n = int(q0.shape[0])
    roll, _, chunk = _program(
        env, policy, policy_axes, axes, gains, n, n_swings, chunk, gains_axes, n_steps
    )
    idx = np.arange(chunk) % n
    args = _chunk_args(mx, axes, q0, policy_params, policy_axes, gains, idx, gains_axes)
    return ahead.executable(roll, args, background=True)


def switched_policy(policies: tuple[Callable, ...]) -> Callable:
    """One policy over several: ``policy((i, (p_0, ..., p_k)), obs, ctrl)`` runs
    ``policies[i](p_i, obs, ctrl)``.

    ``i`` is a traced int32 scalar that is not batched (its policy axis is ``None``), so
    under ``vmap`` the ``lax.switch`` stays a conditional and only the chosen policy runs;
    the other policies' parameters are placeholders of the right shapes.  Controllers that
    go through one switched policy share one compiled rollout (a full-model program costs
    about 35 s to trace and lower and 60 s to compile on this 2-core CPU).
    """

    def policy(params, obs, ctrl):
        i, each = params
        branches = [lambda o, c, f=f, p=p: f(p, o, c) for f, p in zip(policies, each, strict=True)]
        return jax.lax.switch(i, branches, obs, ctrl)

    return policy


def _take_params(policy_params: Any, policy_axes: Any, idx: np.ndarray) -> Any:
    """The policy parameters of episodes ``idx``: leaves on an axis-0 subtree are indexed,
    those on a ``None`` subtree (shared by every episode) are passed whole."""
    if policy_axes is None:
        return policy_params
    return jax.tree.map(
        lambda ax, sub: sub if ax is None else jax.tree.map(lambda a: a[idx], sub),
        policy_axes,
        policy_params,
        is_leaf=lambda x: x is None,
    )


def run(
    env: E.BrachiationEnv,
    policy: Callable[[Any, jax.Array, jax.Array], jax.Array],
    policy_params: Any,
    policy_axes: Any,
    gains: br.Gains,
    mx,
    axes,
    q0: np.ndarray,
    n_swings: int,
    chunk: int = 64,
    progress: Callable[[int], None] | None = None,
    gains_axes: Any = None,
    n_steps: int | None = None,
) -> tuple[Result, dict[str, float]]:
    """Evaluate ``policy(pp, obs, ctrl)`` on every robot of the batch; (arrays, timings).

    ``policy_params`` is either shared (``policy_axes = None``) or carries a
    leading episode axis (``policy_axes = 0``), e.g. per-episode PD plans; ``policy_axes``
    may also be a prefix tree of both (as for :func:`switched_policy`).  ``progress``
    is called with the number of episodes of each chunk as it finishes.  ``gains_axes``:
    the gains shared (None) or, where a prefix tree of the Gains says 0, episode by episode
    (a course's plan horizons as ``swing_time``, say).  ``n_steps``: the physics steps of
    every episode (None: :func:`brachx.envs.brachiation.steps_for` the gains).
    """
    n = int(q0.shape[0])
    roll, n_steps, chunk = _program(
        env, policy, policy_axes, axes, gains, n, n_swings, chunk, gains_axes, n_steps
    )
    out: list[E.State] = []
    t_compile = t_run = 0.0
    for start in range(0, n, chunk):
        idx = np.arange(start, start + chunk) % n  # pad the last chunk by wrapping
        t0 = time.perf_counter()
        args = _chunk_args(mx, axes, q0, policy_params, policy_axes, gains, idx, gains_axes)
        s = jax.block_until_ready(ahead.call(roll, *args))
        dt = time.perf_counter() - t0
        if start == 0:
            t_compile = dt
        else:
            t_run += dt
        keep = min(chunk, n - start)
        out.append(jax.tree.map(lambda a, k=keep: np.asarray(a)[:k], (s.stats, s.fault)))
        if progress:
            progress(keep)  # episodes finished in this chunk
    stats = [o[0] for o in out]
    res = Result({f: np.concatenate([getattr(s, f) for s in stats]) for f in E.SwingStats._fields})
    res["fault"] = np.concatenate([o[1] for o in out])
    chunks_run = max(1, math.ceil(n / chunk) - 1)
    timed_eps = (chunks_run * chunk) if n > chunk else chunk
    per_chunk = t_run / chunks_run if n > chunk else t_compile
    timings = {
        "first_chunk_s": t_compile,  # includes the compile
        "run_s": t_run,
        "episodes_per_s": (timed_eps / t_run) if t_run > 0 else chunk / t_compile,
        "steps_per_s": (timed_eps * n_steps / t_run) if t_run > 0 else chunk * n_steps / t_compile,
        "n_steps": float(n_steps),
        "chunk": float(chunk),
        "s_per_chunk": per_chunk,
    }
    return res, timings


def per_episode(res: Result, n_swings: int) -> dict[str, list]:
    """Each episode's outcome over its first ``n_swings`` swings: ``success`` (n, swings)
    bools, ``cause`` (n, swings) names ("ok", a failure cause of
    :data:`brachx.envs.brachiation.CAUSES`, "not reached" after an earlier failure, "no plan"
    for a PD episode whose plan did not converge), ``fault`` (n,) bools."""
    sl = slice(0, n_swings)
    ok = res["success"][:, sl].astype(bool)
    never = ~res["started"][:, sl].astype(bool)
    names = np.asarray(E.CAUSES)[res["cause"][:, sl]]
    names = np.where(~ok & (names == "ok"), "no plan", names)
    names = np.where(ok, "ok", np.where(never, "not reached", names))
    return {
        "success": ok.tolist(),
        "cause": names.tolist(),
        "fault": res["fault"].astype(bool).tolist(),
    }


def summarize(res: Result, n_swings: int) -> dict[str, Any]:
    """Rates (with intervals) and means over the first ``n_swings`` swings of every episode."""
    sl = slice(0, n_swings)
    succ = res["success"][:, sl]
    n_ep = succ.shape[0]
    k_sw, n_sw = int(succ.sum()), int(succ.size)
    ok = succ.astype(bool)
    causes = res["cause"][:, sl]
    # Every swing that did not succeed has a cause; a swing never started failed
    # because an earlier one ended the episode.
    never = ~res["started"][:, sl]
    cause_counts = {c: int(((causes == i) & ~ok & ~never).sum()) for i, c in enumerate(E.CAUSES)}
    cause_counts.pop("ok")
    cause_counts["not reached"] = int(never.sum())
    pick = lambda f: res[f][:, sl][ok]  # noqa: E731
    out = {
        "episodes": n_ep,
        "swings_per_episode": n_swings,
        "swing_success": wilson(k_sw, n_sw),
        "episode_success": wilson(int(ok.all(axis=1).sum()), n_ep),
        "first_swing_success": wilson(int(ok[:, 0].sum()), n_ep),
        "faults": int(res["fault"].sum()),
        "causes": cause_counts,
        "energy_J": mean_ci(pick("energy")),
        "energy_elbow_J": mean_ci(pick("energy_elbow")),
        "u2_N2m2s": mean_ci(pick("u2")),
        "peak_torque_Nm": mean_ci(pick("peak_torque")),
        "swing_time_s": mean_ci(pick("swing_time")),
        "cycle_time_s": mean_ci(pick("cycle_time")),
        "trigger_time_s": mean_ci(pick("t_trigger")),
        "slip_mm": mean_ci(1e3 * pick("slip")),
        "slip_roll_deg": mean_ci(np.degrees(pick("slip_roll"))),
    }
    # the swings whose new grip was re-grasped, and how they ended
    again = (res["regrasps"][:, sl] > 0) & ~never
    out["regrasped"] = {"swings": int(again.sum()), "success": int((again & ok).sum())}
    return out
