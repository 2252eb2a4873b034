"""Deterministic swings of a GAIL policy in its training model (the swing model), on robots
drawn from a pool: the training job's held-out evaluation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from brachx.envs import swing as swing_env
from brachx.envs.swing import INPUT_NAMES, RobotPool
from brachx.learn.gail.networks import GailPolicy
from brachx.learn.gail.settings import Settings


def evaluate(
    policy: GailPolicy,
    pool: RobotPool,
    s: Settings,
    n: int,
    rng: jax.Array,
    angle_range_deg: float | None = None,
) -> dict[str, float]:
    """Deterministic (mean-torque) swings of ``n`` robots drawn from ``pool`` in the training model.

    Returns success rate, mean and median closest approach [m], the fraction
    that comes within 3 cm of the bar axis (the precision a catch in the full
    model needs), mean energy [J] over the horizon, mean energy up to the
    catch [J], and mean catch time [s].
    """
    env = s.env
    ang = np.radians(s.angle_range_deg if angle_range_deg is None else angle_range_deg)

    in_axes, site = pool.in_axes, pool.hand_site

    n_ctx = len(policy.context)
    if policy.context != INPUT_NAMES[:n_ctx]:
        raise ValueError(f"policy inputs {policy.context!r}: this pool provides {INPUT_NAMES}")

    @jax.jit
    def run(policy, arrays, rng):
        # the pool's arrays are arguments (not constants), so another pool of the
        # same size reuses the compiled program (persistent cache)
        p = pool._replace(**arrays)
        idx, x0 = swing_env.sample_starts(rng, p, n, jnp.ones(()), ang)
        mx = swing_env.select(p, idx)
        noise = jnp.zeros((n, env.num_steps, 1))
        one = lambda m, x, e, c: swing_env.rollout(  # noqa: E731
            m, x, lambda o, _: policy(o), e, env, site, c
        )
        ctx = swing_env.pool_inputs(p, idx, n_ctx)
        rec = jax.vmap(one, in_axes=(in_axes, 0, 0, 0))(mx, x0, noise, ctx)
        return jax.vmap(lambda r, bar: swing_env.swing_metrics(r, bar, env))(rec, p.target_xz[idx])

    arrays = ("mx", "q_start", "magnitude", "context", "bar", "target_xz")
    traced = {k: getattr(pool, k) for k in arrays}
    m = run(policy, traced, rng)
    m = jax.tree.map(np.asarray, m)
    ok = m["success"]
    return {
        "success": float(ok.mean()),
        "min_dist": float(np.mean(np.minimum(m["min_dist"], 10.0))),
        "min_dist_median": float(np.median(m["min_dist"])),
        "within_3cm": float(np.mean(m["min_dist"] < 0.03)),
        "energy": float(np.nanmean(m["energy"])),
        "energy_to_catch": float(np.nanmean(m["energy_to_catch"])),
        "catch_time": float(np.nanmean(m["catch_time"])) if ok.any() else float("nan"),
        "n": n,
    }
