"""The PPO generator of GAIL (``Settings.generator = "ppo"``): its train state and pure pieces.

Built on brax's training pieces: generalised advantage estimation is
:func:`brax.training.agents.ppo.losses.compute_gae`, the optional observation normalisation
keeps :mod:`brax.training.acme.running_statistics` (Welford) statistics.  The epoch that uses
them is :func:`brachx.learn.gail.train.make_trainer`'s; docs/gail.md describes the generator.

Every swing has the same fixed horizon, so the last control step is terminal (no bootstrap,
no truncation), as in REINFORCE's discounted returns; the time since the swing began is an
input of the value network, so it can represent the finite horizon.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.training import types as brax_types
from brax.training.acme import running_statistics
from brax.training.agents.ppo.losses import compute_gae


class PpoState(NamedTuple):
    """The train state of a PPO run: :class:`~brachx.learn.gail.train.TrainState`'s fields,
    then the value network and the observation statistics (a pytree of arrays)."""

    pi: Any  # {"mlp": flax params, "log_std": (1,)}
    pi_opt: Any
    disc: Any
    disc_opt: Any
    epoch: jax.Array  # () int32, epochs done
    value: Any  # flax params of the value MLP
    value_opt: Any
    obs_stats: dict[str, jax.Array]  # running statistics (stats_init); fixed without them


class PpoBatch(NamedTuple):
    """One epoch's samples, flat (n, ...): what the clipped surrogate needs."""

    obs: jax.Array  # (n, D)
    act: jax.Array  # (n, 1) sampled (unclipped) torque [N m]
    pobs: jax.Array  # (n, D) the previous step's (the AR(1) noise's conditional Gaussian)
    pact: jax.Array  # (n, 1)
    first: jax.Array  # (n,) bool, the first control step of a swing
    w: jax.Array  # (n,) float 0/1: finite sample of a finite swing
    adv: jax.Array  # (n,) GAE advantages, normalised over the batch
    target: jax.Array  # (n,) value targets (GAE's vs)
    logp_old: jax.Array  # (n,) log-probability under the rollout's policy


def gae(r: jax.Array, v: jax.Array, gamma: float, lam: float) -> tuple[jax.Array, jax.Array]:
    """(value targets = lambda-returns vs, advantages r_t + gamma vs_(t+1) - V_t), both (N, S),
    of rewards ``r`` and values ``v`` (N, S) of N
    fixed-horizon swings: brax's ``compute_gae`` with the last step terminal."""
    n = r.shape[0]
    zeros = jnp.zeros_like(r.T)
    vs, adv = compute_gae(
        truncation=zeros,
        termination=zeros,
        rewards=r.T,
        values=v.T,
        bootstrap_value=jnp.zeros((n,), r.dtype),
        lambda_=lam,
        discount=gamma,
    )
    return vs.T, adv.T


def normalise(x: jax.Array, w: jax.Array) -> jax.Array:
    """``x`` (n,) minus its ``w``-weighted mean over its ``w``-weighted std (+1e-6); 0 where
    w = 0."""
    ws = jnp.maximum(jnp.sum(w), 1.0)
    mean = jnp.sum(w * x) / ws
    std = jnp.sqrt(jnp.sum(w * (x - mean) ** 2) / ws)
    return jnp.where(w > 0, (x - mean) / (std + 1e-6), 0.0)


def surrogate(
    logp: jax.Array, logp_old: jax.Array, adv: jax.Array, w: jax.Array, clip: float
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PPO's clipped surrogate loss -E[min(r A, clip(r, 1 - eps, 1 + eps) A)], r the probability
    ratio exp(logp - logp_old), weighted by ``w``; with the ratio statistics."""
    ws = jnp.maximum(jnp.sum(w), 1.0)
    ratio = jnp.exp(logp - logp_old)
    s1 = ratio * adv
    s2 = jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * adv
    loss = -jnp.sum(w * jnp.minimum(s1, s2)) / ws
    aux = {
        "clip_frac": jnp.sum(w * (jnp.abs(ratio - 1.0) > clip)) / ws,
        "approx_kl": jnp.sum(w * ((ratio - 1.0) - (logp - logp_old))) / ws,
        "ratio_max_dev": jnp.max(jnp.where(w > 0, jnp.abs(ratio - 1.0), 0.0)),
    }
    return loss, aux


# --- observation statistics: brax's RunningStatisticsState as a plain dict (checkpointed) ----


def stats_init(mean: jax.Array, std: jax.Array, count: int) -> dict[str, jax.Array]:
    """Statistics that start at ``mean``, ``std`` (D,) with the weight of ``count`` samples."""
    mean = jnp.asarray(mean, jnp.float32)
    std = jnp.asarray(std, jnp.float32)
    return {
        "count_hi": jnp.uint32(count >> 32),
        "count_lo": jnp.uint32(count & 0xFFFFFFFF),
        "mean": mean,
        "summed_variance": std**2 * jnp.float32(count),
        "std": std,
    }


def _to_brax(st: dict[str, jax.Array]) -> running_statistics.RunningStatisticsState:
    return running_statistics.RunningStatisticsState(
        count=brax_types.UInt64(hi=st["count_hi"], lo=st["count_lo"]),
        mean=st["mean"],
        summed_variance=st["summed_variance"],
        std=st["std"],
    )


def stats_update(st: dict[str, jax.Array], obs: jax.Array, w: jax.Array) -> dict[str, jax.Array]:
    """``st`` updated with the samples ``obs`` (n, D) of weights ``w`` (n,) (Welford, brax)."""
    new = running_statistics.update(_to_brax(st), obs, weights=w)
    return {
        "count_hi": new.count.hi,
        "count_lo": new.count.lo,
        "mean": new.mean,
        "summed_variance": new.summed_variance,
        "std": new.std,
    }


def stats_norm(st: dict[str, jax.Array], floor: np.ndarray) -> tuple[jax.Array, jax.Array]:
    """(mean, std) of the statistics, the std floored at ``floor`` (D,) as the experts' are."""
    return st["mean"], jnp.maximum(st["std"], jnp.asarray(floor, jnp.float32))
