"""A batch of swing NLPs spread over two CPU devices gives the one-device solutions."""

from __future__ import annotations

import os
import subprocess
import sys

from brachx.utils.devices import HOST_DEVICES_FLAG

SCRIPT = """
import jax, jax.numpy as jnp, numpy as np
from brachx import trajopt
from brachx.bench.trajopt import _batch
from brachx.trajopt.solver import traced_limits
trajopt.enable_float64()
assert len(jax.local_devices()) == 2, jax.local_devices()
options = trajopt.SolverOptions(num_nodes=11)
probs = _batch(trajopt.swing_problem(hand_b="rigid"), 4)
spread = trajopt.batch_solver(options)(probs)  # through brachx.utils.devices.spread
x, u = jax.vmap(lambda p: trajopt.initial_guess(p, 11))(probs)
dev0 = jax.devices()[0]
one = trajopt.batch_program(options)(
    *jax.device_put((probs, x, u), dev0), *traced_limits(options, jnp.float64)
)
print("devices", len(spread.x.sharding.device_set), len(one.x.sharding.device_set))
print("converged", int(spread.converged.sum()), int(one.converged.sum()))
print("max_diff", float(np.max(np.abs(np.asarray(spread.x) - np.asarray(one.x)))))
"""


def test_a_batch_spread_over_two_devices_solves_as_on_one():
    env = dict(os.environ, XLA_FLAGS=f"{HOST_DEVICES_FLAG}=2")
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=600
    )
    assert out.returncode == 0, out.stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines() if " " in line)
    assert lines["devices"] == "2 1"  # the batch ran on both devices, the reference on one
    assert lines["converged"] == "4 4"
    assert float(lines["max_diff"]) <= 1e-12
