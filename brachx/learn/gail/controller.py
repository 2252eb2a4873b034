"""The GAIL policy as the full model's swing controller.

In the full model the policy reads the brachiation controller's observation
(:func:`brachx.control.brachiation.observe`: [t since the swing began, q1, q2, dq1, dq2]
in the holding frame) and, for a policy with robot inputs, the episode's robot
(:func:`brachx.envs.swing.robot_context`) turned to the holding frame.  It drives the
elbow for the first ``handover`` seconds of a swing (it was trained on swings of 1.0 s);
after that, through the hold, the release and the hang from the new bar, the elbow is
only damped, ``-kd * dq2``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from brachx.control.brachiation import PD_KD, CtrlState
from brachx.envs.swing import holding_context, robot_context
from brachx.learn.gail.checkpoint import load_policy
from brachx.learn.gail.networks import GailPolicy
from brachx.robot.config import RobotConfig, default_robot

DEFAULT_HANDOVER = 1.0  # [s]: the policy's training horizon
DEFAULT_KD = PD_KD  # elbow damping after the handover [N m s/rad]: the PD's Kd


def check_handover(handover: float) -> float:
    """``handover`` [s] if it is a time > 0, else a one-line ValueError."""
    if not (math.isfinite(handover) and handover > 0):
        raise ValueError(f"gail_handover = {handover!r} must be a time > 0 [s]")
    return handover


def policy_input(
    net: GailPolicy, obs: jax.Array, holding: jax.Array, context: jax.Array
) -> jax.Array:
    """What ``net`` reads in the full model: ``obs`` (5,), then for a policy with robot
    inputs the robot's ``context`` (4,) in the holding frame."""
    if not net.context:
        return obs
    return jnp.concatenate([obs, holding_context(jnp.asarray(context), holding)])


def elbow_torque(
    net: GailPolicy,
    context: jax.Array,
    obs: jax.Array,
    holding: jax.Array,
    kd: float | jax.Array = DEFAULT_KD,
    handover: float = DEFAULT_HANDOVER,
) -> jax.Array:
    """Elbow torque () [N m] of ``net`` in the full model (``net`` may be traced, e.g. while
    it is fine-tuned): the policy up to ``handover`` [s] into the swing, then ``-kd dq2``."""
    tau = jnp.reshape(net(policy_input(net, obs, holding, context)), ())
    return jnp.where(obs[0] <= handover, tau, -kd * obs[4])


def net_policy(
    kd: float | jax.Array = DEFAULT_KD, handover: float = DEFAULT_HANDOVER
) -> Callable[[tuple[GailPolicy, jax.Array], jax.Array, CtrlState | None], jax.Array]:
    """The full-model swing controller of any policy network as ``policy((net, context
    (4,)), obs (5,), ctrl) -> torque`` [N m]: the network is a parameter, not a constant,
    so policies of one architecture (one pytree structure) share one compiled rollout."""
    check_handover(handover)

    def policy(params, obs: jax.Array, ctrl: CtrlState | None = None) -> jax.Array:
        net, context = params
        h = jnp.int32(0) if ctrl is None else ctrl.holding
        return elbow_torque(net, context, obs, h, kd, handover)

    return policy


def gail_policy(
    checkpoint: str, kd: float | jax.Array = DEFAULT_KD, handover: float = DEFAULT_HANDOVER
) -> Callable[[jax.Array, jax.Array, jax.Array | None], jax.Array]:
    """The policy of ``checkpoint`` as ``policy(context (4,), obs (5,), ctrl) -> torque``
    (``ctrl`` the :class:`brachx.control.brachiation.CtrlState`; ``None`` means hand A holds).

    ``context`` is the episode's :func:`brachx.envs.swing.robot_context` (a policy with the
    paper's 5-D input ignores it); see :func:`contexts`.
    """
    return bound_policy(load_policy(checkpoint), kd, handover)


def bound_policy(
    net: GailPolicy, kd: float | jax.Array = DEFAULT_KD, handover: float = DEFAULT_HANDOVER
) -> Callable[[jax.Array, jax.Array, jax.Array | None], jax.Array]:
    """A loaded network as ``policy(context (4,), obs (5,), ctrl) -> torque`` (see
    :func:`gail_policy`): :func:`net_policy` with ``net`` bound."""
    pol = net_policy(kd, handover)
    return lambda context, obs, ctrl=None: pol((net, context), obs, ctrl)


def contexts(cfgs: list[RobotConfig]) -> np.ndarray:
    """(n, 4) robot contexts of the episodes' robots, the per-episode input of
    :func:`gail_policy`."""
    return np.stack([robot_context(c) for c in cfgs])


def gail_swing(checkpoint: str, kd: float | jax.Array = DEFAULT_KD, cfg: RobotConfig | None = None):
    """The policy of ``checkpoint`` for one robot ``cfg`` (default: the nominal robot) as
    ``swing_fn(obs (5,), ctrl) -> elbow torque`` [N m]."""
    pol = gail_policy(checkpoint, kd)
    context = jnp.asarray(robot_context(cfg or default_robot()))
    return lambda obs, ctrl=None: pol(context, obs, ctrl)
