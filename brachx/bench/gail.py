"""GAIL training speed: ``python -m brachx.bench gail [--envs N] [--epochs K] [--set F=V]``.

Prints the time of one training epoch (rollout + discriminator + REINFORCE,
after compilation), the projected time of a full run (pool build + behaviour
cloning + compile + ``config.epochs`` epochs), and as the reference the bare
MJX rollout alone (the same ``num_envs`` swings, same steps, a constant
torque instead of the policy) in the same process, with the ratio.
``--check-dt`` also reports how far a PD tracking the nominal expert at the
training timestep drifts from the same controller at the model's 2 ms.
"""

from __future__ import annotations

import argparse
import ast
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from brachx.datasets import experts
from brachx.robot.perturb import Ranges
from brachx.utils.configs import load_config
from brachx.utils.paths import CONFIGS_DIR


def _config(overrides: list[str]):
    c = load_config(CONFIGS_DIR / "gail.py")
    for item in overrides:
        k, v = item.split("=", 1)
        try:
            c[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            c[k] = v
    return c


def bare_rollout_s(pool, s, n: int, reps: int = 3) -> tuple[float, float]:
    """(best run time [s], compile [s]) of n constant-torque swings in MJX."""
    from brachx.envs import swing as swing_env

    env = s.env

    @jax.jit
    def run(key):
        idx, x0 = swing_env.sample_starts(key, pool, n, jnp.ones(()), np.radians(10.0))
        mx = swing_env.select(pool, idx)
        noise = jnp.zeros((n, env.num_steps, 1))
        one = lambda m, x, e: swing_env.rollout(  # noqa: E731
            m, x, lambda o, _: jnp.ones((1,)), e, env, pool.hand_site
        )
        rec = jax.vmap(one, in_axes=(pool.in_axes, 0, 0))(mx, x0, noise)
        return rec["hand"].sum()

    t0 = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(0)))
    comp = time.perf_counter() - t0
    best = np.inf
    for r in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(run(jax.random.key(r + 1)))
        best = min(best, time.perf_counter() - t0)
    return best, comp


def check_dt(s) -> dict[str, float]:
    """PD (Kp 60, Kd 3) tracking the nominal expert's states at 2 ms and at ``s.sim_dt``."""
    import dataclasses

    from brachx.datasets import experts
    from brachx.envs import swing as swing_env

    data = experts.load_experts(experts.SHIPPED_EXPERTS)
    ref = jnp.asarray(data.states[0], jnp.float32)  # (401, 5) at 2 ms, robot 0 of the file
    out = {}
    for dt, sub in ((0.002, 4), (s.sim_dt, max(1, int(round(0.008 / s.sim_dt))))):
        st = dataclasses.replace(s, sim_dt=dt, substeps=sub)
        env = st.env
        pool = swing_env.build_pool(1, 0, dt, Ranges(0.0, 0.0))
        mx = swing_env.select(pool, jnp.zeros((1,), jnp.int32))

        def act(o, _):
            i = jnp.clip(jnp.round(o[0] / 0.002).astype(jnp.int32), 0, ref.shape[0] - 1)
            return (60.0 * (ref[i, 2] - o[2]) + 3.0 * (ref[i, 4] - o[4]))[None]

        x0 = ref[0, 1:][None]
        one = lambda m, x, e, env=env, site=pool.hand_site, act=act: swing_env.rollout(  # noqa: E731
            m, x, act, e, env, site
        )
        rec = jax.jit(jax.vmap(one, in_axes=(pool.in_axes, 0, 0)))(
            mx, x0, jnp.zeros((1, env.num_steps, 1))
        )
        k = int(round(st.swing_time / env.control_dt)) - 1
        bar = pool.target_xz[0]
        met = swing_env.swing_metrics(jax.tree.map(lambda a: a[0], rec), bar, env)
        out[f"hand_err_at_T_{dt * 1e3:.0f}ms"] = float(
            np.linalg.norm(np.asarray(rec["hand"][0, k]) - np.asarray(bar))
        )
        out[f"success_{dt * 1e3:.0f}ms"] = float(met["success"])
        out[f"energy_{dt * 1e3:.0f}ms"] = float(met["energy"])
        out[f"hand_xz_{dt * 1e3:.0f}ms"] = np.asarray(rec["hand"][0])
    a, b = out.pop("hand_xz_2ms"), out.pop(f"hand_xz_{s.sim_dt * 1e3:.0f}ms")
    out["max_hand_path_diff_m"] = float(np.max(np.linalg.norm(a - b, axis=1)))
    return out


def main(argv: list[str]) -> int:
    from brachx.learn import gail

    ap = argparse.ArgumentParser(prog="python -m brachx.bench gail")
    ap.add_argument("--envs", type=int, default=None, help="num_envs (default: the config's)")
    ap.add_argument("--epochs", type=int, default=3, help="timed epochs after compilation")
    ap.add_argument("--set", action="append", default=[], help="config override FIELD=VALUE")
    ap.add_argument("--check-dt", action="store_true", help="also compare the timestep to 2 ms")
    args = ap.parse_args(argv)
    c = _config(args.set)
    if args.envs:
        c.num_envs = args.envs
    s = gail.Settings.from_config(c)
    print(
        f"jax {jax.__version__}, {jax.devices()[0].platform}; num_envs {s.num_envs}, pool"
        f" {s.pool_size}, sim_dt {s.sim_dt * 1e3:.1f} ms x {s.substeps}, horizon {s.horizon} s"
        f" ({s.env.num_steps} control steps)"
    )
    if args.check_dt:
        for k, v in check_dt(s).items():
            print(f"check-dt: {k} = {v:.4g}")

    t0 = time.perf_counter()
    pool = gail.build_pool(s)
    t_pool = time.perf_counter() - t0
    data = experts.load_experts(gail.experts_path(c))
    expert = gail.expert_pairs(data, s.robot_inputs)
    t0 = time.perf_counter()
    dagger = gail.make_dagger(s, data) if s.uses_dagger else None
    t_dagger = time.perf_counter() - t0
    tr = gail.make_trainer(s, pool, expert, dagger)
    rng = jax.random.key(0)
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(tr.init)(rng))
    t_init = time.perf_counter() - t0
    epoch = jax.jit(tr.epoch)
    t0 = time.perf_counter()
    state, m = jax.block_until_ready(epoch(state, rng))
    t_comp = time.perf_counter() - t0
    times = []
    for _ in range(args.epochs):
        t0 = time.perf_counter()
        state, m = jax.block_until_ready(epoch(state, rng))
        times.append(time.perf_counter() - t0)
    t_epoch = float(np.median(times))
    bare, bare_comp = bare_rollout_s(pool, s, s.num_envs)
    steps = s.num_envs * s.env.num_steps * s.substeps
    total = t_pool + t_dagger + t_init + t_comp + s.epochs * t_epoch
    print(f"pool build ({s.pool_size} robots):        {t_pool:8.2f} s")
    print(f"init + behaviour cloning ({s.bc_steps} steps): {t_init:6.2f} s (incl. compile)")
    if s.dagger_rounds > 0:
        print(f"  of which DAgger warm start: {s.dagger_rounds} rounds x {s.dagger_envs} swings")
    if s.uses_dagger:
        print(f"expert pool build ({dagger.pool.q_start.shape[0]} robots): {t_dagger:8.2f} s")
    print(f"first epoch (compile + run):        {t_comp:8.2f} s")
    print(f"time per epoch (median of {args.epochs}):      {t_epoch:8.3f} s")
    print(
        f"bare MJX rollout ({s.num_envs} swings):      {bare:8.3f} s"
        f" ({steps / bare:,.0f} env-steps/s; compile {bare_comp:.1f} s)"
    )
    print(f"epoch / bare rollout:               {t_epoch / bare:8.2f}")
    print(f"projected {s.epochs}-epoch run:            {total:8.1f} s ({total / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
