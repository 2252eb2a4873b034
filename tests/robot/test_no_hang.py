"""Guard against the XLA CPU scheduler deadlock in batched, scanned MJX rollouts.

jax 0.10.2 + mujoco-mjx 3.17.0 hung (0% CPU, futex wait) inside
``block_until_ready`` on ``jit(vmap(scan(mjx.step)))`` over 256 envs of a
hand model.  The rollout runs in a subprocess with a timeout, so a hang
fails this test instead of stalling CI.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import jax, jax.numpy as jnp
    from mujoco import mjx
    from brachx.control import grasp
    from brachx.robot import mjcf
    from brachx.robot import sim
    m = mjcf.build_full_model()
    mx = mjx.put_model(m)
    d0 = sim.make_data(mx, grasp.closed_start_qpos())
    policy = grasp.hold_policy(m)
    noise = 1e-3 * jax.random.normal(jax.random.PRNGKey(0), (256, m.nq))
    qpos = d0.qpos[None] + noise.at[:, :3].set(0.0)

    def one(q):
        d, _ = sim.mjx_rollout(mx, d0.replace(qpos=q), 100, policy, lambda _m, _d: None)
        return sim.is_finite(d)

    ok = jax.jit(jax.vmap(one))(qpos)
    jax.block_until_ready(ok)
    print("ROLLOUT_OK", int(ok.sum()), "of", ok.shape[0], "finite")
    """
)


def test_256_env_100_step_full_model_rollout_finishes():
    try:
        out = subprocess.run(
            [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=900
        )
    except subprocess.TimeoutExpired as e:
        raise AssertionError(
            "256-env MJX rollout did not finish in 900 s: the XLA CPU hang is back"
            " (try XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false)"
        ) from e
    assert out.returncode == 0, out.stderr[-3000:]
    assert "ROLLOUT_OK 256 of 256 finite" in out.stdout, out.stdout + out.stderr[-2000:]
