"""The GAIL policy as the full model's swing controller.

In the full model the policy reads the brachiation controller's observation
(:func:`brachx.control.brachiation.observe`: [t since the swing began, q1, q2, dq1, dq2]
in the holding frame) and, for a policy with robot inputs, the episode's robot
(:func:`brachx.envs.swing.robot_context`) turned to the holding frame; a policy conditioned
on the next bar then reads the current swing's target bar offset (dx, dz) from the holding
bar.  The per-episode input that carries both is :func:`contexts`.  It drives the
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

from brachx.control.brachiation import PD_KD, CtrlState, Gains, per_swing, regrasping
from brachx.envs.swing import CONTEXT_DIM, holding_context, robot_context
from brachx.learn.gail.checkpoint import load_policy
from brachx.learn.gail.networks import GailPolicy
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.course import gaps, reach_elbow
from brachx.robot.servo import pd_law

DEFAULT_HANDOVER = 1.0  # [s]: the policy's training horizon
DEFAULT_KD = PD_KD  # elbow damping after the handover [N m s/rad]: the PD's Kd


def check_handover(handover: float) -> float:
    """``handover`` [s] if it is a time > 0, else a one-line ValueError."""
    if not (math.isfinite(handover) and handover > 0):
        raise ValueError(f"gail_handover = {handover!r} must be a time > 0 [s]")
    return handover


def policy_input(
    net: GailPolicy,
    obs: jax.Array,
    holding: jax.Array,
    context: jax.Array,
    swing: jax.Array | int = 0,
) -> jax.Array:
    """What ``net`` reads in the full model: ``obs`` (5,), then for a policy with robot
    inputs the robot part of ``context`` (4 + 2 S,) (:func:`contexts`) in the holding frame,
    then for a policy with bar inputs the target bar offset of swing ``swing`` (the last
    of the S for the swings after)."""
    if not net.context:
        return obs
    ctx = jnp.asarray(context)
    parts = [obs, holding_context(ctx[:CONTEXT_DIM], holding)]
    if net.reads_bars:
        parts.append(swing_bar(ctx, swing))
    return jnp.concatenate(parts)


def swing_bar(context: jax.Array, swing: jax.Array | int) -> jax.Array:
    """(2,) the target bar offset (dx, dz) [m] of swing ``swing`` in an episode's ``context``
    (4 + 2 S,) (:func:`contexts`; the last of the S for the swings after)."""
    return per_swing(context[CONTEXT_DIM:].reshape(-1, 2), swing)


def elbow_torque(
    net: GailPolicy,
    context: jax.Array,
    obs: jax.Array,
    holding: jax.Array,
    kd: float | jax.Array = DEFAULT_KD,
    handover: float = DEFAULT_HANDOVER,
    swing: jax.Array | int = 0,
) -> jax.Array:
    """Elbow torque () [N m] of ``net`` in the full model (``net`` may be traced, e.g. while
    it is fine-tuned) in swing ``swing``: the policy up to ``handover`` [s] into the swing,
    then ``-kd dq2``."""
    tau = jnp.reshape(net(policy_input(net, obs, holding, context, swing)), ())
    return jnp.where(obs[0] <= handover, tau, -kd * obs[4])


def regrasp_hold(
    g: Gains, context: jax.Array, obs: jax.Array, ctrl: CtrlState, tau: jax.Array
) -> jax.Array:
    """``tau``, or while a re-grasp is under way (:func:`brachx.control.brachiation.regrasping`)
    the elbow held stiff (``g.kp``, ``g.kd``) on the posture that puts the swinging hand on
    the swing's bar (:func:`brachx.robot.course.reach_elbow` of the robot in the holding
    frame and the bar of ``context``): what PD's hold does on its plan's final pose."""
    l1, l2 = holding_context(context[:CONTEXT_DIM], ctrl.holding)[:2]
    dx, dz = swing_bar(context, ctrl.swing)
    hold = pd_law(g.kp, g.kd, reach_elbow(l1, l2, dx, dz), obs[2], 0.0, obs[4], g.elbow_limit)
    return jnp.where(regrasping(g, ctrl), hold, tau)


def net_policy(
    kd: float | jax.Array = DEFAULT_KD,
    handover: float = DEFAULT_HANDOVER,
    gains: Gains | None = None,
) -> Callable[[tuple[GailPolicy, jax.Array], jax.Array, CtrlState | None], jax.Array]:
    """The full-model swing controller of any policy network as ``policy((net, context
    (4 + 2 S,)), obs (5,), ctrl) -> torque`` [N m]: the network is a parameter, not a constant,
    so policies of one architecture (one pytree structure) share one compiled rollout.  With
    the controller's ``gains``, a policy conditioned on the next bar re-grasps as PD does
    (:func:`regrasp_hold`; nothing changes while no re-grasp runs)."""
    check_handover(handover)

    def policy(params, obs: jax.Array, ctrl: CtrlState | None = None) -> jax.Array:
        net, context = params
        h = jnp.int32(0) if ctrl is None else ctrl.holding
        k = jnp.int32(0) if ctrl is None else ctrl.swing
        tau = elbow_torque(net, context, obs, h, kd, handover, k)
        if gains is None or ctrl is None or not net.reads_bars:
            return tau
        return regrasp_hold(gains, jnp.asarray(context), obs, ctrl, tau)

    return policy


def gail_policy(
    checkpoint: str,
    kd: float | jax.Array = DEFAULT_KD,
    handover: float = DEFAULT_HANDOVER,
    gains: Gains | None = None,
) -> Callable[[jax.Array, jax.Array, jax.Array | None], jax.Array]:
    """The policy of ``checkpoint`` as ``policy(context (4 + 2 S,), obs (5,), ctrl) -> torque``
    (``ctrl`` the :class:`brachx.control.brachiation.CtrlState`; ``None`` means hand A holds).

    ``context`` is the episode's row of :func:`contexts` (a policy with the paper's 5-D input
    ignores it).
    """
    return bound_policy(load_policy(checkpoint), kd, handover, gains)


def bound_policy(
    net: GailPolicy,
    kd: float | jax.Array = DEFAULT_KD,
    handover: float = DEFAULT_HANDOVER,
    gains: Gains | None = None,
) -> Callable[[jax.Array, jax.Array, jax.Array | None], jax.Array]:
    """A loaded network as ``policy(context (4 + 2 S,), obs (5,), ctrl) -> torque`` (see
    :func:`gail_policy`): :func:`net_policy` with ``net`` bound."""
    pol = net_policy(kd, handover, gains)
    return lambda context, obs, ctrl=None: pol((net, context), obs, ctrl)


def contexts(cfgs: list[RobotConfig], courses: np.ndarray | None = None) -> np.ndarray:
    """(n, 4 + 2 S) per-episode inputs of :func:`gail_policy`: the robot context of each
    episode's robot, then the offset (dx, dz) [m] of each swing's target bar from its holding
    bar: S = 1, (spacing, 0) for every swing along the row, or the H swings of ``courses``
    (n, H + 2, 2) (swing k hangs from bar k + 1, :mod:`brachx.robot.course`)."""
    robots = np.stack([robot_context(c) for c in cfgs])
    if courses is None:
        bars = np.array([[c.spacing, 0.0] for c in cfgs])
    else:
        bars = np.stack([gaps(b)[1:].reshape(-1) for b in courses])
    return np.concatenate([robots, bars], axis=1).astype(np.float32)


def gail_swing(checkpoint: str, kd: float | jax.Array = DEFAULT_KD, cfg: RobotConfig | None = None):
    """The policy of ``checkpoint`` for one robot ``cfg`` (default: the nominal robot) as
    ``swing_fn(obs (5,), ctrl) -> elbow torque`` [N m]."""
    pol = gail_policy(checkpoint, kd)
    context = jnp.asarray(contexts([cfg or default_robot()])[0])
    return lambda obs, ctrl=None: pol(context, obs, ctrl)
