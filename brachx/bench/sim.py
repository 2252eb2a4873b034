"""Simulation throughput: MuJoCo C (one thread) against MJX at several batch sizes.

``python -m brachx.bench sim [--models full,swing] [--batches 1,64,256,1024]``

Both simulators run the same workload from the same state: the full model
starts hanging from hand A closed on its bar (keyframe ``start`` after the
scripted closing), with the closing torques held constant, so contacts are
active throughout; the swing model starts at its ``start`` keyframe with a
constant elbow torque.  MuJoCo C runs through ``mujoco.rollout`` (the loop is
in C, one thread); MJX runs ``jit(vmap(scan(mjx.step)))``.  The reference
(C) is measured in the same process, and the ratio MJX/C is printed.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx, rollout

from brachx.control import grasp
from brachx.robot import mjcf, swing_model
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.sim import make_data


def workload(name: str, cfg: RobotConfig) -> tuple[mujoco.MjModel, np.ndarray, np.ndarray]:
    """(model, qpos0, constant ctrl) of benchmark ``name``."""
    if name == "full":
        m = mjcf.build_full_model(cfg)
        qpos = grasp.closed_start_qpos(cfg)
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        ctrl = np.asarray(grasp.hold_policy(m)(m, d))
        return m, qpos, ctrl
    if name == "swing":
        m = swing_model.build_swing_model(cfg, hand_b="rigid")  # the paper's 2-DOF model
        return m, m.key("start").qpos.copy(), np.array([1.0])
    raise ValueError(f"unknown model {name!r}; choose 'full' or 'swing'")


def c_steps_per_second(m: mujoco.MjModel, qpos: np.ndarray, ctrl: np.ndarray, steps: int) -> float:
    """Single-thread MuJoCo C throughput [steps/s] (best of 3)."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    controls = np.tile(ctrl, (steps, 1))
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        rollout.rollout(m, d, state, controls)
        best = min(best, time.perf_counter() - t0)
    return steps / best


def mjx_program(
    m: mujoco.MjModel, qpos: np.ndarray, ctrl: np.ndarray, batch: int, steps: int
) -> tuple[Callable, tuple[jax.Array]]:
    """(jitted ``vmap(scan(mjx.step))`` over ``batch`` environments for ``steps`` steps, its
    argument): each environment starts at ``qpos`` with tiny offsets (so that the batch is not
    one state repeated) and holds ``ctrl``; the program returns whether it stayed finite."""
    mx = mjx.put_model(m)
    d0 = make_data(mx, np.asarray(qpos, np.float32))
    noise = 1e-3 * jax.random.normal(jax.random.PRNGKey(0), (batch, m.nq))
    qpos_b = d0.qpos[None] + noise.at[:, : min(3, m.nq)].set(0.0)
    ctrl_j = jnp.asarray(ctrl, jnp.float32)

    def one(q):
        d = d0.replace(qpos=q, ctrl=ctrl_j)

        def body(d, _):
            return mjx.step(mx, d), None

        d, _ = jax.lax.scan(body, d, None, length=steps)
        return jnp.all(jnp.isfinite(d.qpos))

    return jax.jit(jax.vmap(one)), (qpos_b,)


def mjx_steps_per_second(
    m: mujoco.MjModel, qpos: np.ndarray, ctrl: np.ndarray, batch: int, steps: int
) -> tuple[float, float, bool]:
    """MJX throughput [env-steps/s], compile time [s], and whether all states stayed finite."""
    run, args = mjx_program(m, qpos, ctrl, batch, steps)
    t0 = time.perf_counter()
    compiled = run.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))  # warm-up
    t0 = time.perf_counter()
    ok = compiled(*args)
    jax.block_until_ready(ok)
    return batch * steps / (time.perf_counter() - t0), compile_s, bool(np.all(ok))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m brachx.bench sim", description=__doc__)
    ap.add_argument("--models", default="full,swing", help="comma list of full, swing")
    ap.add_argument("--batches", default="1,64,256,1024", help="comma list of MJX batch sizes")
    ap.add_argument(
        "--env-steps",
        type=int,
        default=40_000,
        help="env-steps per MJX measurement (split over the batch)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a RobotConfig field, e.g. --set max_geom_pairs=8 (repeatable)",
    )
    args = ap.parse_args(argv)
    cfg = default_robot()
    for item in args.set:
        field, _, value = item.partition("=")
        kind = type(getattr(cfg, field, None))
        if field not in RobotConfig.__dataclass_fields__:
            ap.error(f"--set: unknown RobotConfig field {field!r}")
        try:
            cfg = cfg.replace(**{field: kind(value)})
        except ValueError as e:
            ap.error(f"--set {item}: {e}")
    if args.set:
        print("robot overrides:", ", ".join(args.set))
    batches = [int(b) for b in args.batches.split(",")]
    print(f"jax {jax.__version__}, mujoco {mujoco.__version__}, device {jax.devices()[0]}")
    print("| model | nq | simulator | batch | steps | compile [s] | steps/s | MJX/C |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.models.split(","):
        m, qpos, ctrl = workload(name, cfg)
        c_rate = c_steps_per_second(m, qpos, ctrl, 4000)
        print(f"| {name} | {m.nq} | MuJoCo C | 1 | 4000 | - | {c_rate:,.0f} | 1 |", flush=True)
        for b in batches:
            steps = max(20, min(500, args.env_steps // b))
            rate, comp, ok = mjx_steps_per_second(m, qpos, ctrl, b, steps)
            flag = "" if ok else " (NaN!)"
            print(
                f"| {name} | {m.nq} | MJX | {b} | {steps} | {comp:.1f} | {rate:,.0f}{flag} |"
                f" {rate / c_rate:.3f} |",
                flush=True,
            )
    return 0
