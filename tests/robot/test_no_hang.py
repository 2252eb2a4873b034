"""Guard against the XLA CPU scheduler deadlock in batched, scanned MJX rollouts, through the
simulation benchmark, which runs exactly that program.

jax 0.10.2 + mujoco-mjx 3.17.0 hung (0% CPU, futex wait) inside
``block_until_ready`` on ``jit(vmap(scan(mjx.step)))`` over 256 envs of a
hand model.  ``python -m brachx.bench sim`` runs that program on the full model (256
environments, 100 steps, hanging from a closed hand, contacts active) and on the swing
model, each beside its MuJoCo C reference, in a subprocess with a timeout, so a hang fails
this test instead of stalling CI; the benchmark's output is checked too.
"""

from __future__ import annotations

import subprocess
import sys

BENCH = ["-m", "brachx.bench", "sim", "--models", "full,swing", "--batches", "256"]
BENCH += ["--env-steps", "25600"]  # 100 steps per environment


def test_256_env_100_step_full_model_rollout_finishes():
    try:
        out = subprocess.run([sys.executable, *BENCH], capture_output=True, text=True, timeout=900)
    except subprocess.TimeoutExpired as e:
        raise AssertionError(
            "256-env MJX rollout did not finish in 900 s: the XLA CPU hang is back"
            " (try XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false)"
        ) from e
    assert out.returncode == 0, out.stderr[-3000:]
    rows = {}  # (model, simulator) -> the cells of its table row
    for line in out.stdout.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 8 and cells[0] in ("full", "swing"):
            rows[(cells[0], cells[2])] = cells
    for model in ("full", "swing"):
        assert rows[(model, "MuJoCo C")][7] == "1", out.stdout
        mjx_row = rows[(model, "MJX")]
        assert mjx_row[3:5] == ["256", "100"], mjx_row  # batch, steps
        assert "NaN" not in mjx_row[6], mjx_row  # every state stayed finite
        assert float(mjx_row[6].replace(",", "")) > 0 and float(mjx_row[7]) > 0, mjx_row
