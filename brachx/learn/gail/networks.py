"""The GAIL networks: the MLP of policy and discriminator, and the trained policy as a pytree.

Policy (generator), paper: MLP 2 x 128 ReLU, Gaussian torques::

    z     = (obs - obs_mean) / obs_std              obs (5,) = [t, q1, q2, dq1, dq2]
                                                    or (9,) = [..., l1, l2, m1, m2]
    mu    = torque_scale * MLP_pi(z)                (1,) [N m]
    a     ~ N(mu, exp(log_std)^2)                   log_std (1,) learned, state independent
    tau   = clip(a, -12, 12)                        applied elbow torque [N m]

The discriminator is the same MLP over (state, action) with a logit output.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from brachx.envs.swing import CONTEXT_DIM, OBS_DIM

OBS_NAMES = ("t", "q1", "q2", "dq1", "dq2")
# Floors of the normalisation statistics: t, q [s | rad], dq [rad/s], then the robot
# context l1, l2 [m], m1, m2 [kg], then the target bar's offset dx, dz [m].
STD_FLOOR = np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.005, 0.005, 0.02, 0.02, 0.01, 0.01])
TORQUE_SCALE_FLOOR = 0.5


class MLP(nn.Module):
    """ReLU hidden layers of ``hidden`` units, linear output of ``out_dim``."""

    hidden: Sequence[int] = (128, 128)
    out_dim: int = 1
    zero_last: bool = False  # start the output at 0 (policy: zero torque before training)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        init = nn.initializers.zeros if self.zero_last else nn.initializers.lecun_normal()
        return nn.Dense(self.out_dim, kernel_init=init)(x)


@struct.dataclass(eq=False)  # identity hash, so ``jax.jit(policy)`` works
class GailPolicy:
    """The trained policy; ``policy(obs (..., D)) -> tau (..., 1)`` [N m], mean, clipped.

    obs = [t since the swing began [s], q1, q2 [rad], dq1, dq2 [rad/s]] in the
    holding-hand frame, followed by the robot context ``context`` (names, e.g.
    ``("l1", "l2", "m1", "m2")``, holding frame; empty for the paper's input):
    D = :attr:`in_dim`.  A pytree (sizes static): pass it through ``jit`` /
    ``vmap`` or jit it itself.  Computes in float32 whatever the x64 flag says.
    """

    params: Any  # flax params of MLP(hidden, 1)
    obs_mean: jax.Array  # (D,)
    obs_std: jax.Array  # (D,)
    log_std: jax.Array  # (1,) exploration noise used in training [log N m]
    hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(128, 128))
    torque_scale: float = struct.field(pytree_node=False, default=1.0)  # [N m]
    torque_limit: float = struct.field(pytree_node=False, default=12.0)  # [N m]
    context: tuple[str, ...] = struct.field(pytree_node=False, default=())  # extra inputs

    @property
    def in_dim(self) -> int:
        """Input size D = 5 + len(context)."""
        return OBS_DIM + len(self.context)

    @property
    def reads_bars(self) -> bool:
        """Whether the policy is conditioned on the next bar (its inputs end with the target
        bar's offset, after the robot context)."""
        return len(self.context) > CONTEXT_DIM

    def mean(self, obs: jax.Array) -> jax.Array:
        """Unclipped mean torque (..., 1) [N m]."""
        f32 = jnp.float32
        z = (obs.astype(f32) - self.obs_mean.astype(f32)) / self.obs_std.astype(f32)
        return self.torque_scale * MLP(self.hidden).apply({"params": self.params}, z)

    def __call__(self, obs: jax.Array) -> jax.Array:
        """Deterministic elbow torque (..., 1) [N m], clipped to +-torque_limit."""
        return jnp.clip(self.mean(obs), -self.torque_limit, self.torque_limit)


def unit_scale(net: GailPolicy) -> GailPolicy:
    """The same policy with its ``torque_scale`` folded into the output layer's weights and
    bias (``torque_scale`` 1): equal torques up to rounding, and one pytree structure for
    every scale.  ``torque_scale`` is a static field, so a compiled program that takes the
    network as an argument bakes it in as a constant; passing ``unit_scale(net)`` lets the
    policies of one architecture (widths, inputs, limit) share that program."""
    last = f"Dense_{len(net.hidden)}"
    s = jnp.float32(net.torque_scale)
    out = jax.tree.map(lambda a: a * s, net.params[last])
    return net.replace(params={**net.params, last: out}, torque_scale=1.0)
