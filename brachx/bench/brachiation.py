"""Batched full-model brachiation throughput: ``python -m brachx.bench brachiation``.

MJX: ``jit(vmap(env.rollout))`` of PD episodes (nominal robot, start angles
perturbed over the expert range, the grasp regressor in the loop, metrics
inside the step) at each batch size.  Reference in the same process: the same
episode in MuJoCo C (``brachiation.c_episode``, controller jitted, Python step
loop) and the bare MuJoCo C physics of the full model (``mujoco.rollout``,
constant controls).  Prints episodes/s, env-steps/s and the ratios.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco import rollout as mj_rollout

from brachx.control import brachiation as br
from brachx.control import grasp, pd
from brachx.envs import brachiation as E
from brachx.learn import grasp_net
from brachx.robot import mjcf
from brachx.robot.config import default_robot
from brachx.robot.perturb import sample_robots


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="brachx.bench brachiation", description=__doc__)
    ap.add_argument("--batches", default="64,256", help="comma-separated MJX batch sizes")
    ap.add_argument("--swings", type=int, default=1, help="swings per episode")
    ap.add_argument("--grasp", choices=("regressor", "teacher"), default="regressor")
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    if args.swings < 1 or any(b < 1 for b in batches):
        ap.error(f"--swings and --batches must be >= 1, got {args.swings}, {args.batches}")
    cfg = default_robot().replace(bar_count=args.swings + 4)
    m = mjcf.build_full_model(cfg)
    if args.grasp == "regressor":
        grasp_fn = grasp_net.load_grasp_net("checkpoints/grasp_net")
    else:
        grasp_fn = lambda q, dq: grasp.close_torques(q, dq, cfg.finger_torque_limit)  # noqa: E731
    spec = E.EnvSpec(max_swings=args.swings + 1)
    env = E.BrachiationEnv(m, spec, grasp_fn, cfg=cfg)
    g = br.default_gains()
    policy = br.pd_swing(pd.load_reference(), g)
    n_steps = E.steps_for(args.swings, g, spec, m.opt.timestep)
    mx = mjx.put_model(m)

    # References: C episode (jitted controller, Python loop) and bare C physics.
    t0 = time.perf_counter()
    br.c_episode(m, policy, g, grasp_fn, grasp.closed_start_qpos(cfg), 50, cfg.first_bar + 1)
    t0 = time.perf_counter()
    br.c_episode(m, policy, g, grasp_fn, grasp.closed_start_qpos(cfg), n_steps, cfg.first_bar + 1)
    c_ep = n_steps / (time.perf_counter() - t0)
    d = mujoco.MjData(m)
    d.qpos[:] = grasp.closed_start_qpos(cfg)
    state = np.empty((1, mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
    mujoco.mj_getState(m, d, state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    ctrl = np.zeros((1, n_steps, m.nu))
    t0 = time.perf_counter()
    mj_rollout.rollout(m, d, state, ctrl)
    c_raw = n_steps / (time.perf_counter() - t0)

    print(f"full model, {args.swings}-swing PD episodes of {n_steps} steps, {args.grasp} grasp")
    print(f"jax {jax.__version__}, mujoco {mujoco.__version__}, device {jax.devices()[0]}")
    print(f"MuJoCo C episode (controller jitted, Python loop): {c_ep:,.0f} steps/s")
    print(f"MuJoCo C bare physics (mujoco.rollout):            {c_raw:,.0f} steps/s")
    print(
        "| batch | compile [s] | run [s] | episodes/s | env-steps/s | vs C episode | vs C bare |"
        " success |"
    )
    print("|---|---|---|---|---|---|---|---|")
    _, q0, _ = sample_robots(max(batches), 1.0, 0, cfg, angles_only=True)
    for b in batches:
        f = jax.jit(jax.vmap(lambda q: env.rollout(policy, E.EnvParams(mx, q), g, n_steps)[0]))
        qb = jnp.asarray(q0[:b], jnp.float32)
        t0 = time.perf_counter()
        comp = f.lower(qb).compile()
        t_c = time.perf_counter() - t0
        t0 = time.perf_counter()
        s = jax.block_until_ready(comp(qb))
        t_r = time.perf_counter() - t0
        steps = b * n_steps / t_r
        succ = float(np.asarray(s.stats.success)[:, 0].mean())
        print(
            f"| {b} | {t_c:.1f} | {t_r:.1f} | {b / t_r:.2f} | {steps:,.0f} | {steps / c_ep:.2f}x |"
            f" {steps / c_raw:.3f}x | {100 * succ:.0f}% |",
            flush=True,
        )
    return 0
