"""Batched evaluation of swing controllers on perturbed full-model robots (MJX).

:func:`sample_robots` draws perturbed robots and start angles (the expert
ranges times a ``scale``), :func:`robot_batch` stacks their ``mjx.Model`` s,
:func:`run` rolls one jit-compiled, vmapped episode per robot in chunks and
returns the per-swing :class:`brachx.env.SwingStats` as NumPy arrays, and
:func:`summarize` turns them into rates with 95% Wilson intervals and means
with 95% normal intervals.  Faults (NaN, divergence) are their own failure
cause; they never enter the energy or time statistics, which are taken over
successful swings only.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from brachx import brachiation as br
from brachx import env as E
from brachx import experts, model
from brachx.config import RobotConfig, default_robot

# The paper's Table 1 (per swing).
PAPER_TABLE1 = {
    "pd": {
        "control_mode": "offline",
        "recovery": "poor",
        "compute_s": 30.0,
        "success": 1.00,
        "energy_J": 19.5,
        "cycle_s": 1.286,
    },
    "gail": {
        "control_mode": "online",
        "recovery": "better",
        "compute_s": 0.00008,
        "success": 0.58,
        "energy_J": 100.0,
        "cycle_s": 2.0,
    },
}


@dataclasses.dataclass(frozen=True)
class Ranges:
    """Half-widths of the uniform perturbations at scale 1 (the expert ranges)."""

    mass: float = 0.2  # link masses x U(1 - r, 1 + r) [-]
    length: float = 0.03  # link lengths + U(-r, r) [m]
    angle_deg: float = 10.0  # start (q1, q2) + U(-r, r) [deg]
    perturb_robot: bool = True  # False: only the start angles are perturbed


def sample_robots(
    n: int, scale: float, seed: int, base: RobotConfig | None = None, ranges: Ranges | None = None
) -> tuple[list[RobotConfig], np.ndarray, experts.Perturbation]:
    """n perturbed robots, their start angles (n, 2) [rad] and the draws."""
    if n < 1:
        raise ValueError(f"number of episodes n = {n} must be >= 1")
    if not (scale >= 0 and math.isfinite(scale)):
        raise ValueError(f"perturbation scale = {scale!r} must be finite and >= 0")
    base = base or default_robot()
    ranges = ranges or Ranges()
    s = experts.ExpertSettings(
        mass_range=ranges.mass * scale * ranges.perturb_robot,
        length_range=ranges.length * scale * ranges.perturb_robot,
        angle_range_deg=ranges.angle_deg * scale,
    )
    pert = experts.sample_perturbations(jax.random.key(seed), n, s)
    cfgs = [experts.perturbed_robot(base, pert, i) for i in range(n)]  # validated by replace
    q0 = np.stack([E.start_angles(c, pert.angle_offset[i]) for i, c in enumerate(cfgs)])
    return cfgs, q0, pert


def perturbed_fields(base: RobotConfig | None = None) -> tuple[str, ...]:
    """Names of the mjx.Model fields that the robot perturbations change (a probe batch)."""
    cfgs, _, _ = sample_robots(4, 1.0, 12345, base)
    mx, axes = experts.batched_mjx_model([model.build_full_model(c) for c in cfgs])
    is0 = lambda v: isinstance(v, int) and v == 0  # noqa: E731
    names = [
        f.name
        for f in dataclasses.fields(axes)
        if is0(getattr(axes, f.name)) and isinstance(getattr(mx, f.name), jax.Array)
    ]
    names += [
        f"stat.{f.name}" for f in dataclasses.fields(axes.stat) if is0(getattr(axes.stat, f.name))
    ]
    return tuple(names)


def robot_batch(
    cfgs: list[RobotConfig], always: tuple[str, ...] = (), q0: np.ndarray | None = None
) -> tuple[Any, Any, mujoco.MjModel]:
    """(batched mjx.Model, its vmap in_axes, the first robot's MjModel).

    Pass ``always = perturbed_fields()`` to give every perturbation size the
    same in_axes, so that one compiled rollout serves them all.  With the start
    angles ``q0`` (n, 2) each robot's old bar is seated in its hand B
    (:func:`brachx.env.seat_old_bar`).
    """
    models = [model.build_full_model(c) for c in cfgs]
    if q0 is not None:
        for m, c, q in zip(models, cfgs, q0, strict=True):
            E.seat_old_bar(m, c, q)
    mx, axes = experts.batched_mjx_model(models, always)
    return mx, axes, models[0]


def _take(mx, axes, idx: np.ndarray):
    return jax.tree.map(lambda a, ax: a if ax is None else a[idx], mx, axes)


class Result(dict):
    """Per-episode arrays (n, max_swings) of every SwingStats field plus 'fault' (n,)."""


_ROLLOUTS: dict[Any, Callable] = {}


def _compiled_rollout(env, policy, policy_axes, axes, n_steps: int) -> Callable:
    """One ``jit(vmap(rollout))`` per (env, policy, batch layout, length), reused across cells.

    Robots, start angles, policy parameters and gains are traced arguments, so every cell
    of a grid (any perturbation size, any gains) runs the same compiled program.
    """
    leaves, treedef = jax.tree.flatten(axes, is_leaf=lambda a: a is None)
    key = (id(env), id(policy), policy_axes, tuple(leaves), treedef, int(n_steps))
    if key not in _ROLLOUTS:

        def episode(m_, q_, pp, g):
            pol = lambda obs, h: policy(pp, obs, h)  # noqa: E731
            return env.rollout(pol, E.EnvParams(m_, q_), g, n_steps)[0]

        _ROLLOUTS[key] = jax.jit(jax.vmap(episode, in_axes=(axes, 0, policy_axes, None)))
        # keep env and policy alive while their ids key the cache
        _ROLLOUTS[(key, "refs")] = (env, policy)
    return _ROLLOUTS[key]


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
    progress: Callable[[str], None] | None = None,
) -> tuple[Result, dict[str, float]]:
    """Evaluate ``policy(pp, obs, holding)`` on every robot of the batch; (arrays, timings).

    ``policy_params`` is either shared (``policy_axes = None``) or carries a
    leading episode axis (``policy_axes = 0``), e.g. per-episode PD plans.
    """
    n = int(q0.shape[0])
    n_steps = E.steps_for(n_swings, gains, env.spec, env.dt)
    chunk = max(1, min(chunk, n))

    roll = _compiled_rollout(env, policy, policy_axes, axes, n_steps)
    take_pp = (
        (lambda idx: policy_params)
        if policy_axes is None
        else (lambda idx: jax.tree.map(lambda a: a[idx], policy_params))
    )
    out: list[E.State] = []
    t_compile = t_run = 0.0
    for start in range(0, n, chunk):
        idx = np.arange(start, start + chunk) % n  # pad the last chunk by wrapping
        t0 = time.perf_counter()
        s = jax.block_until_ready(
            roll(_take(mx, axes, idx), jnp.asarray(q0[idx], jnp.float32), take_pp(idx), gains)
        )
        dt = time.perf_counter() - t0
        if start == 0:
            t_compile = dt
        else:
            t_run += dt
        keep = min(chunk, n - start)
        out.append(jax.tree.map(lambda a, k=keep: np.asarray(a)[:k], (s.stats, s.fault)))
        if progress:
            progress(f"{min(start + chunk, n)}/{n} episodes")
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


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float, float]:
    """Rate and its 95% Wilson score interval."""
    if n == 0:
        return float("nan"), float("nan"), float("nan")
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return p, max(0.0, c - h), min(1.0, c + h)


def mean_ci(x: np.ndarray, z: float = 1.96) -> tuple[float, float, float]:
    """Mean and its 95% normal interval (NaN for an empty sample)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(x.mean())
    h = z * float(x.std(ddof=1)) / math.sqrt(x.size) if x.size > 1 else 0.0
    return m, m - h, m + h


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
    return out


def fmt_rate(r: tuple[float, float, float]) -> str:
    p, lo, hi = r
    return f"{100 * p:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


def fmt_mean(r: tuple[float, float, float], digits: int = 2) -> str:
    m, lo, hi = r
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
