"""GAIL swing policy (paper Sec. 3.2 item 2 and Sec. 4.1): networks, training, checkpoints.

Policy (generator), paper: MLP 2 x 128 ReLU, Gaussian torques::

    z     = (obs - obs_mean) / obs_std              obs (5,) = [t, q1, q2, dq1, dq2]
                                                    or (9,) = [..., l1, l2, m1, m2]
    mu    = torque_scale * MLP_pi(z)                (1,) [N m]
    a     ~ N(mu, exp(log_std)^2)                   log_std (1,) learned, state independent
    tau   = clip(a, -12, 12)                        applied elbow torque [N m]

Discriminator: MLP 2 x 128 ReLU over (state, action) -> logit l, D = sigmoid(l)
the probability that the pair is the expert's, trained with binary cross
entropy (expert pairs 1, policy pairs 0).  (state, action) rather than
(state, next state): the experts' torques are stored, the action is what the
policy controls, and on a 2-DOF arm with an 8 ms control period the next
state differs from the current one by a few hundredths of a radian, so an
(s, s') discriminator would see mostly integration noise.  Policy reward
``r = -log(1 - D) = softplus(l)`` (``reward_type="softplus"``; ``"logit"`` gives
``log D - log(1 - D)``): non-negative, with a gradient that does not vanish
while the policy is still easy to tell apart; its survival bonus is harmless
because every rollout has the same fixed horizon.  Expert pairs exist only for
t < T, so the GAIL reward is given for control steps with t < T only.

Extra reward terms (beyond the paper, each off when its weight is 0):
``arrival_weight * exp(-(d / arrival_radius)^2 - (v / arrival_speed)^2)`` for
the hand-to-bar distance d and hand speed v from t >= T - success_early
on (arrive near the bar, slow); ``-energy_weight * |tau dq2| dt``.
Also switchable: a behaviour-cloning warm start (``bc_steps`` Adam steps
regressing mu on the expert (state, torque) pairs) and the same regression as
an extra policy loss (``bc_coef``); temporally correlated AR(1) exploration
noise (``noise_corr_time``; REINFORCE then uses the conditional Gaussian
pi(a_t | s_t, s_(t-1), a_(t-1)), so the estimator stays unbiased); a curriculum
on the perturbation size (``curriculum_epochs``; 0 = full size from the start).
Robot inputs (``robot_inputs``): the policy and the discriminator also see
the robot's link lengths [m] and masses [kg] (:data:`brachx.gail_env.CONTEXT_NAMES`,
holding frame), the numbers from which PD's per-robot plan is solved; the
paper's 5-D input cannot tell a robot with +3 cm arms from one with -3 cm, whose
goal postures differ by more than the catch tolerates.
DAgger relabelling (``dagger_rounds``, ``dagger_coef``): the experts are PD
trackers of per-robot plans, so their torque is known in every state
(:class:`brachx.gail_env.ExpertLaw`).  The warm start rolls the policy out on
the experts' own robots from their starts, labels the visited states with the
expert's torque, aggregates the rounds and refits the mean torque on the
aggregate and the expert pairs; during GAIL the same relabelled regression on
``dagger_loop_envs`` fresh swings per epoch is an extra policy loss.
The plain paper version is ``bc_steps = bc_coef = arrival_weight =
noise_corr_time = dagger_rounds = dagger_coef = 0`` and ``robot_inputs =
False``; the measured effect of each is in docs/gail.md.

Training, per epoch (one ``lax.scan`` step): draw N robots from the pool and
initial angles, roll out N stochastic swings in MJX (:mod:`brachx.gail_env`),
``disc_steps`` Adam steps of the discriminator on minibatches of expert and
policy pairs, rewards from the updated discriminator, discounted returns,
REINFORCE with a baseline (the mean return of the N swings at the same time
step; advantages normalised), ``pg_steps`` Adam steps on minibatches of
``pg_batch`` (state, action) samples of the epoch, plus an entropy bonus.
``make_train(config) -> train(rng)`` is the whole run as one pure function
(``jax.jit(jax.vmap(train))`` trains several seeds).  All randomness of epoch e
comes from ``fold_in(rng, e)``, so a run resumed from a checkpoint repeats the
uninterrupted run exactly.

Checkpoints (``<workdir>/checkpoints``, Orbax ``CheckpointManager``, every
``checkpoint_every`` epochs): items ``state`` (the full training state),
``policy`` (the arrays of :class:`GailPolicy`) and ``meta`` (JSON: network sizes,
normalisation, torque scale/limit, the config).  The exported policy
(``checkpoint_dir``; default ``<workdir>/policy``) is ``meta.json`` + ``state/``
like the grasp net.  :func:`load_policy` reads either.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from brachx import cli, experts, gail_env
from brachx.gail_env import CONTEXT_DIM, CONTEXT_NAMES, OBS_DIM, EnvSettings, RobotPool

FORMAT = "brachx.gail_policy"
VERSION = 1
META = "meta.json"
STATE = "state"
OBS_NAMES = ("t", "q1", "q2", "dq1", "dq2")
# Floors of the normalisation statistics: t, q [s | rad], dq [rad/s], then the robot
# context l1, l2 [m], m1, m2 [kg].
STD_FLOOR = np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.005, 0.005, 0.02, 0.02])
TORQUE_SCALE_FLOOR = 0.5
REMAKE = (
    "python -m brachx.gail --workdir out/gail --config.checkpoint_dir=checkpoints/gail_pre_finetune"
)


class CheckpointError(RuntimeError):
    """A GAIL checkpoint is missing, incomplete or incompatible (one-line message)."""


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

    def mean(self, obs: jax.Array) -> jax.Array:
        """Unclipped mean torque (..., 1) [N m]."""
        f32 = jnp.float32
        z = (obs.astype(f32) - self.obs_mean.astype(f32)) / self.obs_std.astype(f32)
        return self.torque_scale * MLP(self.hidden).apply({"params": self.params}, z)

    def __call__(self, obs: jax.Array) -> jax.Array:
        """Deterministic elbow torque (..., 1) [N m], clipped to +-torque_limit."""
        return jnp.clip(self.mean(obs), -self.torque_limit, self.torque_limit)


# --- settings ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Settings:
    """Static settings of a GAIL run (one field per field of ``configs/gail.py``)."""

    seed: int = 0
    epochs: int = 400
    num_envs: int = 1024
    pool_size: int = 256
    pool_seed: int = 1
    mass_range: float = 0.2
    length_range: float = 0.03
    angle_range_deg: float = 10.0
    # Start velocities (q1, q2) drawn uniformly in [low, high] [rad/s]: the kick a swing gets
    # in the full model when the old hand lets go of its bar (0 = the paper's rest start).
    start_speed_low: tuple[float, float] = (0.0, 0.0)
    start_speed_high: tuple[float, float] = (0.0, 0.0)
    # The released palm can strike the bar it left, as in the full model (one MJX contact pair).
    old_bar_contact: bool = False
    contact_time: float = 0.12  # the contact is simulated for this long into a swing [s]
    sim_dt: float = 0.004
    substeps: int = 2
    horizon: float = 1.0
    swing_time: float = 0.8
    torque_limit: float = 12.0
    success_radius: float = 0.10
    success_speed: float = 0.5
    success_early: float = 0.2
    hidden: tuple[int, ...] = (128, 128)
    disc_hidden: tuple[int, ...] = (128, 128)
    init_std: float = 0.1
    noise_corr_time: float = 0.1
    min_std: float = 0.02
    policy_lr: float = 3e-5
    disc_lr: float = 3e-4
    disc_steps: int = 4
    disc_batch: int = 4096
    pg_steps: int = 4
    pg_batch: int = 16384
    gamma: float = 0.98
    entropy_coef: float = 1e-3
    reward_type: str = "softplus"
    gail_weight: float = 1.0
    arrival_weight: float = 10.0
    arrival_radius: float = 0.05
    arrival_speed: float = 0.5
    energy_weight: float = 0.0
    bc_steps: int = 2000
    bc_batch: int = 1024
    bc_lr: float = 1e-3
    bc_coef: float = 1.0
    curriculum_epochs: int = 0
    curriculum_start: float = 0.3
    robot_inputs: bool = True
    dagger_rounds: int = 0
    dagger_envs: int = 1024
    dagger_steps: int = 500
    dagger_coef: float = 0.0
    dagger_loop_envs: int = 256

    @property
    def uses_dagger(self) -> bool:
        """Whether the run needs the experts' robots and feedback law (DAgger)."""
        return self.dagger_rounds > 0 or self.dagger_coef > 0

    @property
    def context(self) -> tuple[str, ...]:
        """Names of the robot inputs appended to [t, q, dq] (empty: the paper's input)."""
        return CONTEXT_NAMES if self.robot_inputs else ()

    @property
    def obs_dim(self) -> int:
        """Policy and discriminator state size [-]."""
        return OBS_DIM + len(self.context)

    @property
    def env(self) -> EnvSettings:
        return EnvSettings(
            sim_dt=self.sim_dt,
            substeps=self.substeps,
            horizon=self.horizon,
            swing_time=self.swing_time,
            torque_limit=self.torque_limit,
            success_radius=self.success_radius,
            success_speed=self.success_speed,
            success_early=self.success_early,
            contact_time=self.contact_time,
        )

    @classmethod
    def from_config(cls, config: Any) -> Settings:
        """Settings from a ``configs/gail.py`` ConfigDict (fields of the same names)."""
        d = config.to_dict() if hasattr(config, "to_dict") else dict(config)
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name in d:
                v = d[f.name]
                if f.name.endswith("hidden"):
                    v = tuple(int(h) for h in v)
                elif f.name.startswith("start_speed"):
                    v = tuple(float(h) for h in v)
                kw[f.name] = v
        s = cls(**kw)
        s.validate()
        return s

    def validate(self) -> None:
        if self.num_envs < 1 or self.pool_size < 1 or self.epochs < 0:
            raise ValueError("num_envs and pool_size must be >= 1 and epochs >= 0")
        if self.reward_type not in ("softplus", "logit"):
            raise ValueError(f"reward_type {self.reward_type!r}: choose 'softplus' or 'logit'")
        if self.horizon < self.swing_time or self.env.num_steps < 2:
            raise ValueError("horizon must be >= swing_time and hold >= 2 control steps")
        if self.dagger_rounds < 0 or self.dagger_steps < 0 or self.dagger_coef < 0:
            raise ValueError(
                f"dagger_rounds = {self.dagger_rounds}, dagger_steps = {self.dagger_steps} and"
                f" dagger_coef = {self.dagger_coef} must be >= 0"
            )
        if self.uses_dagger and (self.dagger_envs < 1 or self.dagger_loop_envs < 1):
            raise ValueError(
                f"dagger_envs = {self.dagger_envs} and dagger_loop_envs ="
                f" {self.dagger_loop_envs} must be >= 1"
            )
        lo, hi = self.start_speed_low, self.start_speed_high
        if len(lo) != 2 or len(hi) != 2 or any(a > b for a, b in zip(lo, hi, strict=True)):
            raise ValueError(
                f"start_speed_low = {lo!r} and start_speed_high = {hi!r} must be (q1, q2)"
                " pairs with low <= high [rad/s]"
            )


class ExpertPairs(NamedTuple):
    """Expert (state, torque) pairs and the normalisation derived from them."""

    obs: jax.Array  # (E, D)
    torque: jax.Array  # (E, 1) [N m]
    obs_mean: jax.Array  # (D,)
    obs_std: jax.Array  # (D,)
    torque_scale: float  # [N m]


def expert_pairs(data: experts.ExpertData, robot_inputs: bool = False) -> ExpertPairs:
    """Every (state, torque) pair of every converged expert trajectory (2 ms rows).

    ``robot_inputs``: each state gets its robot's context [l1, l2, m1, m2]
    (``link_length``, ``link_mass`` of the dataset) appended, D = 9; else D = 5.
    """
    states = np.asarray(data.states[:, :-1], np.float64)  # (K, S, 5)
    if robot_inputs:
        a = data.arrays
        ctx = np.concatenate([a["link_length"], a["link_mass"]], axis=1).astype(np.float64)
        ctx = np.broadcast_to(ctx[:, None, :], (*states.shape[:2], CONTEXT_DIM))
        states = np.concatenate([states, ctx], axis=2)
    dim = states.shape[2]
    obs = states.reshape(-1, dim)
    tau = np.asarray(data.torques, np.float64).reshape(-1, 1)
    keep = np.all(np.isfinite(obs), axis=1) & np.isfinite(tau[:, 0])
    obs, tau = obs[keep], tau[keep]
    if len(obs) == 0:
        raise ValueError("the expert dataset holds no finite (state, torque) pair")
    return ExpertPairs(
        obs=jnp.asarray(obs, jnp.float32),
        torque=jnp.asarray(tau, jnp.float32),
        obs_mean=jnp.asarray(obs.mean(0), jnp.float32),
        obs_std=jnp.asarray(np.maximum(obs.std(0), STD_FLOOR[:dim]), jnp.float32),
        torque_scale=float(max(tau.std(), TORQUE_SCALE_FLOOR)),
    )


class Dagger(NamedTuple):
    """What DAgger relabelling needs: the experts' robots and their feedback law."""

    pool: RobotPool  # robot k = expert k, starting where it started
    law: gail_env.ExpertLaw


def make_dagger(s: Settings, data: experts.ExpertData) -> Dagger:
    """The :class:`Dagger` of a loaded (converged-only) expert dataset."""
    return Dagger(gail_env.expert_pool(data, s.sim_dt), gail_env.expert_law(data, s.torque_limit))


class TrainState(NamedTuple):
    """Everything a resumed run needs (a pytree of arrays)."""

    pi: Any  # {"mlp": flax params, "log_std": (1,)}
    pi_opt: Any  # optax state
    disc: Any  # flax params of the discriminator
    disc_opt: Any
    epoch: jax.Array  # () int32, epochs done


class Trainer(NamedTuple):
    """The pieces of one run: ``init(rng) -> state``, ``epoch(state, rng) -> (state, metrics)``."""

    init: Callable[[jax.Array], TrainState]
    epoch: Callable[[TrainState, jax.Array], tuple[TrainState, dict[str, jax.Array]]]
    policy: Callable[[TrainState], GailPolicy]
    settings: Settings
    expert: ExpertPairs


def _bce_logits(l_expert: jax.Array, l_policy: jax.Array) -> jax.Array:
    return jnp.mean(jax.nn.softplus(-l_expert)) + jnp.mean(jax.nn.softplus(l_policy))


def discounted_returns(r: jax.Array, gamma: float) -> jax.Array:
    """G_t = sum_k gamma^(k-t) r_k along the last axis (reverse scan); r (..., S)."""

    def step(g, rt):
        g = rt + gamma * g
        return g, g

    _, g = jax.lax.scan(
        step, jnp.zeros(r.shape[:-1], r.dtype), jnp.moveaxis(r, -1, 0), reverse=True
    )
    return jnp.moveaxis(g, 0, -1)


def make_trainer(
    s: Settings, pool: RobotPool, expert: ExpertPairs, dagger: Dagger | None = None
) -> Trainer:
    """Build the pure init/epoch functions of a run over ``pool`` and ``expert``.

    ``dagger`` (:func:`make_dagger`) is needed when ``s.uses_dagger``.
    """
    if s.uses_dagger and dagger is None:
        raise ValueError("dagger_rounds / dagger_coef > 0 need make_trainer(..., dagger=...)")
    env = s.env
    n_steps = env.num_steps
    n_gail = int(np.ceil(s.swing_time / env.control_dt - 1e-9))  # steps with t < T
    n_gail = min(n_gail, n_steps)
    pi_net = MLP(tuple(s.hidden), 1, zero_last=s.bc_steps == 0)
    d_net = MLP(tuple(s.disc_hidden), 1)
    pi_opt = optax.adam(s.policy_lr)
    d_opt = optax.adam(s.disc_lr)
    mean_o, std_o, t_scale = expert.obs_mean, expert.obs_std, expert.torque_scale
    dim = s.obs_dim
    if expert.obs.shape[1] != dim:
        raise ValueError(
            f"expert states have {expert.obs.shape[1]} inputs, robot_inputs = {s.robot_inputs}"
            f" needs {dim}: build them with expert_pairs(data, robot_inputs={s.robot_inputs})"
        )
    angle_range = np.radians(s.angle_range_deg)
    n_exp = expert.obs.shape[0]
    # exploration noise n_t = rho n_(t-1) + sqrt(1 - rho^2) sigma xi_t (AR(1), marginal std sigma)
    rho = float(np.exp(-env.control_dt / s.noise_corr_time)) if s.noise_corr_time > 0 else 0.0
    c_rho = float(np.sqrt(1.0 - rho**2))

    def pi_mean(pi, obs):
        return t_scale * pi_net.apply({"params": pi["mlp"]}, (obs - mean_o) / std_o)

    def log_std(pi):
        return jnp.maximum(pi["log_std"], np.log(s.min_std))

    def d_logit(dp, obs, tau):
        x = jnp.concatenate([(obs - mean_o) / std_o, tau / t_scale], axis=-1)
        return d_net.apply({"params": dp}, x)[..., 0]

    def policy(state: TrainState) -> GailPolicy:
        return GailPolicy(
            state.pi["mlp"],
            mean_o,
            std_o,
            log_std(state.pi),
            tuple(s.hidden),
            t_scale,
            float(s.torque_limit),
            s.context,
        )

    def exploration(key, n):
        """AR(1) exploration noise (n, n_steps, 1), marginal N(0, 1)."""
        xi = jax.random.normal(key, (n_steps, n, 1))

        def ar1(z, x):
            z = rho * z + c_rho * x
            return z, z

        _, z = jax.lax.scan(ar1, xi[0], xi[1:])
        z = jnp.concatenate([xi[:1], z], axis=0)  # z_0 ~ N(0, 1): stationary from the start
        return jnp.moveaxis(z, 0, 1)

    def policy_swings(pi, p: RobotPool, idx, x0, noise):
        """Swings of robots ``idx`` (n,) of pool ``p`` from ``x0`` (n, 4) under the policy's
        mean plus ``noise`` (n, n_steps, 1) x its std, the robot inputs appended."""
        sd = jnp.exp(log_std(pi))
        act = lambda obs, eps: pi_mean(pi, obs) + sd * eps  # noqa: E731
        one = lambda m, x, e, c: gail_env.rollout(m, x, act, e, env, p.hand_site, c)  # noqa: E731
        ctx = p.context[idx][:, : dim - OBS_DIM]  # (n, 4) or (n, 0)
        mx = gail_env.select(p, idx)
        return jax.vmap(one, in_axes=(p.in_axes, 0, 0, 0))(mx, x0, noise, ctx)

    def expert_rollouts(pi, key, n):
        """n stochastic swings of the policy on expert robots from the experts' starts, and the
        experts' torques in the visited states: (obs (n*S, D), labels (n*S, 1), ok (n*S,))."""
        dg = dagger
        k_idx, k_noise = jax.random.split(key)
        j = jax.random.randint(k_idx, (n,), 0, dg.pool.q_start.shape[0])
        x0 = jnp.concatenate([dg.pool.q_start[j], jnp.zeros((n, 2))], axis=1)
        rec = policy_swings(pi, dg.pool, j, x0, exploration(k_noise, n))
        lab = jax.vmap(jax.vmap(lambda k, o: gail_env.expert_torque(dg.law, k, o), (None, 0)))(
            j, rec["obs"]
        )
        obs = rec["obs"].reshape(-1, dim)
        lab = lab.reshape(-1, 1)
        ok = jnp.all(jnp.isfinite(obs), axis=1) & jnp.isfinite(lab[:, 0])
        return jnp.where(ok[:, None], obs, 0.0), jnp.where(ok[:, None], lab, 0.0), ok

    def dagger_warm_start(pi, key):
        """``dagger_rounds`` rounds: roll out, label with the experts' law, aggregate, and fit
        the mean torque on the aggregate plus the expert pairs (``dagger_steps`` Adam steps)."""
        n_round = s.dagger_envs * n_steps
        size = s.dagger_rounds * n_round
        opt = optax.adam(s.bc_lr)
        half = max(1, s.bc_batch // 2)

        def fit_loss(mlp, o, y, w, ie):
            mu = pi_mean({"mlp": mlp}, o)
            mu_e = pi_mean({"mlp": mlp}, expert.obs[ie])
            d = jnp.sum(w * (mu[:, 0] - y[:, 0]) ** 2) / jnp.maximum(jnp.sum(w), 1.0)
            return d + jnp.mean((mu_e - expert.torque[ie]) ** 2)

        def one_round(carry, xs):
            mlp, st, b_obs, b_lab, b_ok = carry
            r, k = xs
            k_roll, k_fit = jax.random.split(k)
            o, y, ok = expert_rollouts(pi | {"mlp": mlp}, k_roll, s.dagger_envs)
            start = r * n_round
            b_obs = jax.lax.dynamic_update_slice(b_obs, o, (start, 0))
            b_lab = jax.lax.dynamic_update_slice(b_lab, y, (start, 0))
            b_ok = jax.lax.dynamic_update_slice(b_ok, ok.astype(jnp.float32), (start,))
            filled = start + n_round

            def step(c, kk):
                mlp, st = c
                k1, k2 = jax.random.split(kk)
                i = jax.random.randint(k1, (half,), 0, filled)
                ie = jax.random.randint(k2, (half,), 0, n_exp)
                v, g = jax.value_and_grad(fit_loss)(mlp, b_obs[i], b_lab[i], b_ok[i], ie)
                up, st = opt.update(g, st, mlp)
                return (optax.apply_updates(mlp, up), st), v

            (mlp, st), v = jax.lax.scan(step, (mlp, st), jax.random.split(k_fit, s.dagger_steps))
            return (mlp, st, b_obs, b_lab, b_ok), v[-1]

        carry = (
            pi["mlp"],
            opt.init(pi["mlp"]),
            jnp.zeros((size, dim), jnp.float32),
            jnp.zeros((size, 1), jnp.float32),
            jnp.zeros((size,), jnp.float32),
        )
        xs = (jnp.arange(s.dagger_rounds), jax.random.split(key, s.dagger_rounds))
        (mlp, *_), _ = jax.lax.scan(one_round, carry, xs)
        return pi | {"mlp": mlp}

    def init(rng: jax.Array) -> TrainState:
        k_pi, k_d, k_bc = jax.random.split(rng, 3)
        z = jnp.zeros((1, dim))
        pi = {
            "mlp": pi_net.init(k_pi, z)["params"],
            "log_std": jnp.full((1,), np.log(s.init_std), jnp.float32),
        }
        if s.bc_steps > 0:
            bc_opt = optax.adam(s.bc_lr)

            def bc_loss(mlp, idx):
                mu = pi_mean({"mlp": mlp}, expert.obs[idx])
                return jnp.mean((mu - expert.torque[idx]) ** 2)

            def bc_step(carry, key):
                mlp, st = carry
                idx = jax.random.randint(key, (s.bc_batch,), 0, n_exp)
                v, g = jax.value_and_grad(bc_loss)(mlp, idx)
                up, st = bc_opt.update(g, st, mlp)
                return (optax.apply_updates(mlp, up), st), v

            (mlp, _), _ = jax.lax.scan(
                bc_step, (pi["mlp"], bc_opt.init(pi["mlp"])), jax.random.split(k_bc, s.bc_steps)
            )
            pi = pi | {"mlp": mlp}
        if s.dagger_rounds > 0:
            pi = dagger_warm_start(pi, jax.random.fold_in(k_bc, 1))
        dp = d_net.init(k_d, jnp.zeros((1, dim + 1)))["params"]
        return TrainState(pi, pi_opt.init(pi), dp, d_opt.init(dp), jnp.zeros((), jnp.int32))

    def curriculum(epoch: jax.Array) -> jax.Array:
        if s.curriculum_epochs <= 0:
            return jnp.ones((), jnp.float32)
        frac = jnp.minimum(1.0, epoch.astype(jnp.float32) / s.curriculum_epochs)
        return s.curriculum_start + (1.0 - s.curriculum_start) * frac

    def rollouts(pi, key, scale, n, stochastic=True):
        k_start, k_noise = jax.random.split(key)
        k_start, k_speed = jax.random.split(k_start)
        idx, x0 = gail_env.sample_starts(k_start, pool, n, scale, angle_range)
        speed = jax.random.uniform(
            k_speed,
            (n, 2),
            minval=jnp.asarray(s.start_speed_low),
            maxval=jnp.asarray(s.start_speed_high),
        )
        x0 = x0.at[:, 2:].add(scale * speed)
        noise = exploration(k_noise, n) if stochastic else jnp.zeros((n, n_steps, 1))
        rec = policy_swings(pi, pool, idx, x0, noise)
        met = jax.vmap(lambda r: gail_env.swing_metrics(r, pool.target_xz, env))(rec)
        return rec, met

    def epoch(state: TrainState, rng: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
        key = jax.random.fold_in(rng, state.epoch)
        k_roll, k_disc, k_pg = jax.random.split(key, 3)
        scale = curriculum(state.epoch)
        rec, met = rollouts(state.pi, k_roll, scale, s.num_envs)
        if s.dagger_coef > 0:  # on-policy states of expert robots, labelled by their experts
            dg_obs, dg_lab, dg_ok = expert_rollouts(
                state.pi, jax.random.fold_in(k_roll, 7), s.dagger_loop_envs
            )
            n_dg = dg_obs.shape[0]
        obs, act, tau = rec["obs"], rec["action"], rec["torque"]  # (N, S, .)
        p_obs = obs[:, :n_gail].reshape(-1, dim)
        p_tau = tau[:, :n_gail].reshape(-1, 1)
        n_pol = p_obs.shape[0]

        # discriminator
        def d_step(carry, k):
            dp, st = carry
            ke, kp = jax.random.split(k)
            ie = jax.random.randint(ke, (s.disc_batch,), 0, n_exp)
            ip = jax.random.randint(kp, (s.disc_batch,), 0, n_pol)

            def loss(dp):
                le = d_logit(dp, expert.obs[ie], expert.torque[ie])
                lp = d_logit(dp, p_obs[ip], p_tau[ip])
                return _bce_logits(le, lp), (le, lp)

            (v, (le, lp)), g = jax.value_and_grad(loss, has_aux=True)(dp)
            up, st = d_opt.update(g, st, dp)
            accs = (jnp.mean(le > 0), jnp.mean(lp < 0), jnp.mean(jax.nn.softplus(-lp)))
            return (optax.apply_updates(dp, up), st), (v, *accs)

        (dp, dst), (d_loss, acc_e, acc_p, g_adv) = jax.lax.scan(
            d_step, (state.disc, state.disc_opt), jax.random.split(k_disc, s.disc_steps)
        )

        # rewards (N, S)
        logit = d_logit(dp, obs[:, :n_gail], tau[:, :n_gail])
        r_gail = jax.nn.softplus(logit) if s.reward_type == "softplus" else logit
        r_gail = jnp.pad(r_gail, ((0, 0), (0, n_steps - n_gail)))
        dist, speed = jax.vmap(
            lambda h, h0: gail_env.hand_kinematics(h, h0, pool.target_xz, env.control_dt)
        )(rec["hand"], rec["hand0"])
        t_after = (jnp.arange(n_steps) + 1) * env.control_dt
        window = t_after >= s.swing_time - s.success_early
        r_arrive = window * jnp.exp(
            -((dist / s.arrival_radius) ** 2) - (speed / s.arrival_speed) ** 2
        )
        r = s.gail_weight * r_gail + s.arrival_weight * r_arrive - s.energy_weight * rec["work"]
        r = jnp.where(jnp.isfinite(r), r, 0.0)

        # REINFORCE with a per-time-step baseline
        g = discounted_returns(r, s.gamma)
        adv = g - g.mean(axis=0, keepdims=True)
        adv = adv / (adv.std() + 1e-6)
        # the previous step's (obs, action): the AR(1) noise makes pi(a_t | s_t, s_(t-1), a_(t-1))
        prev = lambda x: jnp.concatenate([x[:, :1], x[:, :-1]], axis=1)  # noqa: E731
        f_obs, f_act, f_adv = obs.reshape(-1, dim), act.reshape(-1, 1), adv.reshape(-1)
        f_pobs, f_pact = prev(obs).reshape(-1, dim), prev(act).reshape(-1, 1)
        f_first = jnp.tile(jnp.arange(n_steps) == 0, obs.shape[0])
        ok = jnp.all(jnp.isfinite(f_obs), axis=1) & jnp.isfinite(f_act[:, 0])
        ok &= jnp.all(jnp.isfinite(f_pobs), axis=1) & jnp.isfinite(f_pact[:, 0])
        f_obs = jnp.where(ok[:, None], f_obs, 0.0)
        f_act = jnp.where(ok[:, None], f_act, 0.0)
        f_pobs = jnp.where(ok[:, None], f_pobs, 0.0)
        f_pact = jnp.where(ok[:, None], f_pact, 0.0)
        f_adv = jnp.where(ok, f_adv, 0.0)
        n_all = f_obs.shape[0]
        pg_batch = min(s.pg_batch, n_all)

        def pg_step(carry, k):
            pi, st = carry
            k_i, k_b = jax.random.split(k)
            i = jax.random.randint(k_i, (pg_batch,), 0, n_all)
            ib = jax.random.randint(k_b, (s.bc_batch,), 0, n_exp)
            idg = (
                jax.random.randint(jax.random.fold_in(k_b, 1), (s.bc_batch,), 0, n_dg)
                if (s.dagger_coef > 0)
                else None
            )

            def loss(pi):
                ls = log_std(pi)
                resid = f_act[i] - pi_mean(pi, f_obs[i])
                sd = jnp.exp(ls)
                if rho > 0:  # conditional Gaussian of the AR(1) noise given the previous step
                    first = f_first[i][:, None]
                    n_prev = f_pact[i] - pi_mean(pi, f_pobs[i])
                    resid = jnp.where(first, resid, resid - rho * n_prev)
                    sd = jnp.where(first, sd, c_rho * sd)
                logp = jnp.sum(-0.5 * (resid / sd) ** 2 - jnp.log(sd), axis=-1)
                ent = jnp.sum(ls)
                pg = -jnp.mean(logp * f_adv[i]) - s.entropy_coef * ent
                if s.bc_coef > 0:  # keep the policy near the experts' torques
                    mu_e = pi_mean(pi, expert.obs[ib])
                    pg = pg + s.bc_coef * jnp.mean(((mu_e - expert.torque[ib]) / t_scale) ** 2)
                if s.dagger_coef > 0:  # ... and near their torques in the policy's own states
                    w = dg_ok[idg].astype(jnp.float32)
                    e2 = ((pi_mean(pi, dg_obs[idg])[:, 0] - dg_lab[idg, 0]) / t_scale) ** 2
                    pg = pg + s.dagger_coef * jnp.sum(w * e2) / jnp.maximum(jnp.sum(w), 1.0)
                return pg

            v, gr = jax.value_and_grad(loss)(pi)
            up, st = pi_opt.update(gr, st, pi)
            return (optax.apply_updates(pi, up), st), v

        (pi, pst), pg_loss = jax.lax.scan(
            pg_step, (state.pi, state.pi_opt), jax.random.split(k_pg, s.pg_steps)
        )
        fin = met["success"]
        metrics = {
            "disc/loss": d_loss.mean(),
            "disc/acc_expert": acc_e.mean(),
            "disc/acc_policy": acc_p.mean(),
            "gen/loss": g_adv.mean(),
            "gen/pg_loss": pg_loss.mean(),
            "reward/disc": jnp.mean(r_gail[:, :n_gail]),
            "reward/arrival": jnp.mean(r_arrive),
            "reward/total": jnp.mean(r),
            "swing/success": jnp.mean(fin),
            "swing/min_dist": jnp.mean(jnp.minimum(met["min_dist"], 10.0)),
            "swing/energy": jnp.mean(jnp.where(rec["finite"], met["energy"], 0.0)),
            "swing/finite": jnp.mean(rec["finite"]),
            "policy/std": jnp.exp(log_std(pi))[0],
            "curriculum/scale": scale,
        }
        return TrainState(pi, pst, dp, dst, state.epoch + 1), metrics

    return Trainer(init, epoch, policy, s, expert)


def make_train(
    config: Any, pool: RobotPool | None = None, expert: ExpertPairs | None = None
) -> Callable[[jax.Array], tuple[TrainState, dict[str, jax.Array]]]:
    """``train(rng) -> (final state, metrics (epochs,) each)``: the whole run, pure.

    ``config`` is ``configs/gail.py`` (or a :class:`Settings`).  The pool is built
    and the experts are read here (Python, once); ``jax.jit(jax.vmap(train))``
    trains several seeds on the same pool.
    """
    s = config if isinstance(config, Settings) else Settings.from_config(config)
    pool = pool or build_pool(s)
    data = experts.load_experts(_experts_path(config))
    expert = expert or expert_pairs(data, s.robot_inputs)
    dagger = make_dagger(s, data) if s.uses_dagger else None
    tr = make_trainer(s, pool, expert, dagger)

    def train(rng: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
        state = tr.init(rng)
        return jax.lax.scan(lambda st, _: tr.epoch(st, rng), state, None, length=s.epochs)

    return train


# The paper's perturbation ranges (Sec. 4): link masses +-20 %, lengths +-3 cm, angles +-10 deg.
PAPER_RANGES = (0.2, 0.03, 10.0)


def build_pool(s: Settings, range_scale: float | None = None, seed: int | None = None) -> RobotPool:
    """The run's pool of perturbed robots; with ``range_scale``, the paper's ranges x that."""
    mass, length = s.mass_range, s.length_range
    if range_scale is not None:
        mass, length = PAPER_RANGES[0] * range_scale, PAPER_RANGES[1] * range_scale
    return gail_env.build_pool(
        s.pool_size,
        s.pool_seed if seed is None else seed,
        s.sim_dt,
        mass,
        length,
        old_bar_contact=s.old_bar_contact,
    )


def _experts_path(config: Any) -> Path:
    p = getattr(config, "experts_path", "") if not isinstance(config, Settings) else ""
    return Path(p) if p else gail_env.default_experts_path()


def evaluate(
    policy: GailPolicy,
    pool: RobotPool,
    s: Settings,
    n: int,
    rng: jax.Array,
    angle_range_deg: float | None = None,
) -> dict[str, float]:
    """Deterministic (mean-torque) swings of ``n`` robots drawn from ``pool`` in the training model.

    Returns success rate, mean and median closest approach [m], the fraction
    that comes within 3 cm of the bar axis (the precision a catch in the full
    model needs), mean energy [J] over the horizon, mean energy up to the
    catch [J], and mean catch time [s].
    """
    env = s.env
    ang = np.radians(s.angle_range_deg if angle_range_deg is None else angle_range_deg)

    in_axes, site = pool.in_axes, pool.hand_site

    if policy.context not in ((), CONTEXT_NAMES):
        raise ValueError(f"policy inputs {policy.context!r}: this pool provides {CONTEXT_NAMES}")
    n_ctx = len(policy.context)

    @jax.jit
    def run(policy, mx_all, q_start, magnitude, target_xz, context, rng):
        # the pool's arrays are arguments (not constants), so another pool of the
        # same size reuses the compiled program (persistent cache)
        p = pool._replace(mx=mx_all, q_start=q_start, magnitude=magnitude, target_xz=target_xz)
        idx, x0 = gail_env.sample_starts(rng, p, n, jnp.ones(()), ang)
        mx = gail_env.select(p, idx)
        noise = jnp.zeros((n, env.num_steps, 1))
        one = lambda m, x, e, c: gail_env.rollout(  # noqa: E731
            m, x, lambda o, _: policy(o), e, env, site, c
        )
        ctx = context[idx][:, :n_ctx]
        rec = jax.vmap(one, in_axes=(in_axes, 0, 0, 0))(mx, x0, noise, ctx)
        return jax.vmap(lambda r: gail_env.swing_metrics(r, target_xz, env))(rec)

    m = run(policy, pool.mx, pool.q_start, pool.magnitude, pool.target_xz, pool.context, rng)
    m = jax.tree.map(np.asarray, m)
    ok = m["success"]
    return {
        "success": float(ok.mean()),
        "min_dist": float(np.mean(np.minimum(m["min_dist"], 10.0))),
        "min_dist_median": float(np.median(m["min_dist"])),
        "within_3cm": float(np.mean(m["min_dist"] < 0.03)),
        "energy": float(np.nanmean(m["energy"])),
        "energy_to_catch": float(np.nanmean(m["energy_to_catch"])),
        "catch_time": float(np.nanmean(m["catch_time"])) if ok.any() else float("nan"),
        "n": n,
    }


# --- checkpoints ------------------------------------------------------------------------


def _policy_arrays(p: GailPolicy) -> dict[str, Any]:
    return {"params": p.params, "obs_mean": p.obs_mean, "obs_std": p.obs_std, "log_std": p.log_std}


def policy_meta(p: GailPolicy, info: dict | None = None) -> dict:
    """JSON description that rebuilds ``p``'s network (sizes, normalisation, limits)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "hidden": list(p.hidden),
        "in_dim": p.in_dim,
        "out_dim": 1,
        "inputs": "[t since the swing began (s), q1, q2 (rad), dq1, dq2 (rad/s)], holding hand"
        + (
            ", then link lengths l1, l2 (m) and masses m1, m2 (kg), holding hand first"
            if p.context
            else ""
        ),
        "outputs": "elbow torque (N m): torque_scale * MLP((obs - obs_mean) / obs_std), clipped",
        "obs_names": list(OBS_NAMES) + list(p.context),
        "obs_mean": [float(v) for v in np.asarray(p.obs_mean)],
        "obs_std": [float(v) for v in np.asarray(p.obs_std)],
        "torque_scale": p.torque_scale,
        "torque_limit": p.torque_limit,
        "info": info or {},
    }


def save_policy(path: str | os.PathLike, p: GailPolicy, info: dict | None = None) -> Path:
    """Export ``p`` as ``path/{meta.json, state/}`` (meta.json last, atomically)."""
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    (path / META).unlink(missing_ok=True)
    with ocp.StandardCheckpointer() as ck:
        ck.save(path / STATE, _policy_arrays(p), force=True)
        ck.wait_until_finished()
    cli.write_json_atomic(path / META, policy_meta(p, info))
    return path


def _check_meta(meta: Any, where: Path) -> dict:
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{where} is not a GAIL policy checkpoint (format is not {FORMAT!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(
            f"incompatible GAIL checkpoint at {where}: version {meta.get('version')!r},"
            f" this brachx reads version {VERSION}"
        )
    names = meta.get("obs_names", list(OBS_NAMES))
    if not isinstance(names, list) or tuple(names[:OBS_DIM]) != OBS_NAMES:
        raise CheckpointError(f"incompatible GAIL checkpoint at {where}: inputs {names!r}")
    if tuple(names[OBS_DIM:]) not in ((), CONTEXT_NAMES):
        raise CheckpointError(
            f"incompatible GAIL checkpoint at {where}: robot inputs {names[OBS_DIM:]!r},"
            f" this brachx knows {list(CONTEXT_NAMES)}"
        )
    if meta.get("in_dim") != len(names) or meta.get("out_dim") != 1:
        raise CheckpointError(f"incompatible GAIL checkpoint at {where}: wrong input/output size")
    hidden = meta.get("hidden")
    if not (
        isinstance(hidden, list) and hidden and all(isinstance(h, int) and h > 0 for h in hidden)
    ):
        raise CheckpointError(f"incompatible GAIL checkpoint at {where}: bad hidden={hidden!r}")
    return meta


def _abstract_policy(hidden: tuple[int, ...], in_dim: int = OBS_DIM) -> dict[str, Any]:
    params = jax.eval_shape(
        lambda: MLP(hidden).init(jax.random.key(0), jnp.zeros((1, in_dim)))["params"]
    )
    v = jax.ShapeDtypeStruct((in_dim,), jnp.float32)
    return {
        "params": params,
        "obs_mean": v,
        "obs_std": v,
        "log_std": jax.ShapeDtypeStruct((1,), jnp.float32),
    }


def _from_arrays(arr: dict, meta: dict) -> GailPolicy:
    return GailPolicy(
        arr["params"],
        arr["obs_mean"],
        arr["obs_std"],
        arr["log_std"],
        tuple(meta["hidden"]),
        float(meta["torque_scale"]),
        float(meta["torque_limit"]),
        tuple(meta.get("obs_names", OBS_NAMES)[OBS_DIM:]),
    )


def load_policy(path: str | os.PathLike) -> GailPolicy:
    """The policy at ``path``: ``policy(obs (..., D)) -> tau (..., 1)`` [N m], jittable.

    D = ``policy.in_dim``: 5, or 9 for a policy with robot inputs (``policy.context``).

    ``path`` is an exported policy (``meta.json`` + ``state/``) or a training
    checkpoint directory (``<workdir>/checkpoints``; its latest step is used).
    Raises :class:`CheckpointError` with a one-line message otherwise.
    """
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    if not path.is_dir():
        raise CheckpointError(f"no GAIL checkpoint at {path}: directory does not exist")
    if (path / META).is_file():
        try:
            meta = json.loads((path / META).read_text())
        except (OSError, ValueError) as err:
            raise CheckpointError(f"unreadable GAIL checkpoint at {path}: {META}: {err}") from None
        meta = _check_meta(meta, path)
        if not (path / STATE).is_dir():
            raise CheckpointError(f"incomplete GAIL checkpoint at {path}: {STATE}/ missing")
        try:
            with ocp.StandardCheckpointer() as ck:
                abstract = _abstract_policy(tuple(meta["hidden"]), meta["in_dim"])
                arr = ck.restore(path / STATE, abstract)
        except Exception as err:  # Orbax raises many types; all mean "does not fit"
            first = (str(err).strip().splitlines() or [""])[0]
            raise CheckpointError(
                f"incompatible GAIL checkpoint at {path}: {STATE}/ does not match"
                f" hidden={meta['hidden']} ({type(err).__name__}: {first[:200]})"
            ) from None
        return _from_arrays(arr, meta)
    mgr = _manager(path, create=False)
    step = mgr.latest_step()
    if step is None:
        raise CheckpointError(f"no GAIL checkpoint at {path}: no {META} and no training steps")
    meta = _check_meta(
        mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"], path
    )
    arr = mgr.restore(
        step,
        args=ocp.args.Composite(
            policy=ocp.args.StandardRestore(_abstract_policy(tuple(meta["hidden"]), meta["in_dim"]))
        ),
    )["policy"]
    return _from_arrays(arr, meta)


def _manager(directory: Path, max_to_keep: int = 3, create: bool = True):
    import orbax.checkpoint as ocp

    opts = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
    return ocp.CheckpointManager(directory, options=opts, item_names=("state", "policy", "meta"))


# --- the job ----------------------------------------------------------------------------

# Config fields that may change between a run and its resumption (they do not affect results).
RESUMABLE_FIELDS = ("halt_after_epochs", "checkpoint_dir", "log_every", "progress", "eval_envs")


def _config_dict(config: Any) -> dict:
    d = config.to_dict() if hasattr(config, "to_dict") else dict(vars(config))
    return json.loads(json.dumps(d, default=list))


def _plot_curves(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    ax[0].plot(ep, [r["disc/loss"] for r in rows], label="discriminator loss")
    ax[0].plot(ep, [r["gen/loss"] for r in rows], label="generator loss  -log D(policy)")
    ax[0].set_xlabel("epoch")
    ax[0].legend()
    ax[0].set_title("GAIL losses (cf. paper Fig. 5)")
    ax[1].plot(ep, [r["disc/acc_expert"] for r in rows], label="D accuracy, expert")
    ax[1].plot(ep, [r["disc/acc_policy"] for r in rows], label="D accuracy, policy")
    ax[1].plot(ep, [r["reward/disc"] for r in rows], label="mean disc. reward")
    ax[1].set_xlabel("epoch")
    ax[1].legend()
    ax[2].plot(ep, [r["swing/success"] for r in rows], label="swing success (stochastic)")
    ax[2].plot(ep, [r["policy/std"] for r in rows], label="policy std [N m]")
    ax[2].set_xlabel("epoch")
    ax[2].set_ylim(0, 1.05)
    ax[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


class _Run(NamedTuple):
    pool: RobotPool
    expert: ExpertPairs
    trainer: Trainer
    chunk: Callable  # jitted: ``every`` epochs
    chunk_tail: Callable  # jitted: ``every`` epochs of which the first n_left count
    init: Callable  # jitted trainer.init


@functools.lru_cache(maxsize=2)
def _compiled_run(s: Settings, experts_file: str, every: int) -> _Run:
    """Pool, experts, trainer and the jitted chunks of a run; cached so that a run resumed in
    the same process (or the same settings trained again) builds and compiles nothing twice."""
    data = experts.load_experts(experts_file)
    expert = expert_pairs(data, s.robot_inputs)
    pool = build_pool(s)
    dagger = make_dagger(s, data) if s.uses_dagger else None
    tr = make_trainer(s, pool, expert, dagger)

    @jax.jit
    def chunk(state, rng):
        return jax.lax.scan(lambda st, _: tr.epoch(st, rng), state, None, length=every)

    @jax.jit
    def chunk_tail(state, rng, n_left):  # a final partial chunk (epochs % every != 0)
        def body(st, i):
            new, m = tr.epoch(st, rng)
            keep = i < n_left
            st = jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, st)
            return st, m

        return jax.lax.scan(body, state, jnp.arange(every))

    return _Run(pool, expert, tr, chunk, chunk_tail, jax.jit(tr.init))


def train_from_config(config: Any, workdir: str | os.PathLike) -> dict[str, Any]:
    """The ``gail`` job: train (resuming from ``<workdir>/checkpoints``), log, export, evaluate.

    Writes ``<workdir>/metrics.csv`` (one row per epoch), TensorBoard events
    in ``<workdir>/tb``, ``<workdir>/curves.png``, checkpoints every
    ``checkpoint_every`` epochs, the exported policy (``checkpoint_dir``, default
    ``<workdir>/policy``) and ``<workdir>/summary.json``; returns the summary.
    ``halt_after_epochs > 0`` stops after that many epochs as if killed (tests).
    """
    import orbax.checkpoint as ocp
    from tensorboardX import SummaryWriter
    from tqdm import tqdm

    t_start = time.perf_counter()
    workdir = Path(workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    s = Settings.from_config(config)
    cfg_dict = _config_dict(config)
    every = max(1, int(getattr(config, "checkpoint_every", 20)))

    t0 = time.perf_counter()
    run = _compiled_run(s, str(_experts_path(config)), every)
    pool, expert, tr = run.pool, run.expert, run.trainer
    t_pool = time.perf_counter() - t0
    print(
        f"gail: {expert.obs.shape[0]} expert pairs, pool of {s.pool_size} robots built in"
        f" {pool.build_s:.1f} s; {s.num_envs} swings/epoch, {s.env.num_steps} control steps"
        f" of {s.env.control_dt * 1e3:.0f} ms",
        flush=True,
    )
    rng = jax.random.key(s.seed)

    mgr = _manager(workdir / "checkpoints")
    ckpt_cfg = {k: v for k, v in cfg_dict.items() if k not in RESUMABLE_FIELDS}
    abstract = jax.eval_shape(tr.init, rng)
    step = mgr.latest_step()
    if step is not None:
        meta = mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        old = {k: v for k, v in meta["info"]["config"].items() if k not in RESUMABLE_FIELDS}
        if old != ckpt_cfg:
            diff = sorted(k for k in set(old) | set(ckpt_cfg) if old.get(k) != ckpt_cfg.get(k))
            raise CheckpointError(
                f"{workdir / 'checkpoints'} holds a run with a different config ({diff});"
                " use another workdir"
            )
        state = mgr.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract))
        )["state"]
        print(f"gail: resumed from epoch {int(state.epoch)}", flush=True)
    else:
        t0 = time.perf_counter()
        state = jax.block_until_ready(run.init(rng))
        dag = f", DAgger {s.dagger_rounds} rounds x {s.dagger_envs} swings" * (s.dagger_rounds > 0)
        took = time.perf_counter() - t0
        print(f"gail: init (behaviour cloning {s.bc_steps} steps{dag}) {took:.1f} s")
    start = int(state.epoch)

    csv_path = workdir / "metrics.csv"
    rows: list[dict] = []
    if csv_path.is_file() and start > 0:
        with csv_path.open() as f:
            rows = [
                {k: int(float(v)) if k == "epoch" else float(v) for k, v in r.items()}
                for r in csv.DictReader(f)
                if int(float(r["epoch"])) < start
            ]
    keys: list[str] | None = None

    chunk, chunk_tail = run.chunk, run.chunk_tail

    halt = int(getattr(config, "halt_after_epochs", 0) or 0)
    writer = SummaryWriter(str(workdir / "tb"))
    bar = tqdm(
        total=s.epochs,
        initial=start,
        desc="gail",
        unit="epoch",
        disable=not getattr(config, "progress", True),
    )
    t_train = time.perf_counter()
    epoch_times = []
    halted = False
    e = start
    while e < s.epochs:
        n = min(every, s.epochs - e)
        t0 = time.perf_counter()
        if n == every:
            state, m = chunk(state, rng)
        else:
            state, m = chunk_tail(state, rng, n)
        m = {k: np.asarray(v)[:n] for k, v in m.items()}
        epoch_times.append((time.perf_counter() - t0, n))
        for i in range(n):
            row = {"epoch": e + i} | {k: float(v[i]) for k, v in m.items()}
            rows.append(row)
            for k, v in row.items():
                if k != "epoch":
                    writer.add_scalar(k, v, e + i)
        e += n
        keys = list(rows[-1].keys())
        policy = tr.policy(state)
        info = {"config": cfg_dict, "epoch": e, "remake": REMAKE}
        mgr.save(
            e,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state),
                policy=ocp.args.StandardSave(_policy_arrays(policy)),
                meta=ocp.args.JsonSave(policy_meta(policy, info)),
            ),
        )
        mgr.wait_until_finished()
        _write_csv(csv_path, rows, keys)
        last = rows[-1]
        bar.set_postfix(
            D=f"{last['disc/loss']:.3f}",
            acc_e=f"{last['disc/acc_expert']:.2f}",
            acc_p=f"{last['disc/acc_policy']:.2f}",
            succ=f"{last['swing/success']:.2f}",
        )
        bar.update(n)
        if halt and e >= halt and e < s.epochs:
            halted = True
            break
    bar.close()
    writer.close()
    t_train = time.perf_counter() - t_train
    if rows:
        _plot_curves(rows, workdir / "curves.png")
    summary: dict[str, Any] = {
        "epochs_done": int(state.epoch),
        "halted": halted,
        "time/pool_s": t_pool,
        "time/train_s": t_train,
    }
    if len(epoch_times) > 1:  # the first chunk includes compilation
        tt = sum(t for t, _ in epoch_times[1:])
        nn_ = sum(n for _, n in epoch_times[1:])
        summary["time/epoch_s"] = tt / nn_
        summary["time/first_chunk_s"] = epoch_times[0][0]
    if rows:
        summary |= {f"final/{k}": v for k, v in rows[-1].items() if k != "epoch"}
    if halted:
        mgr.close()
        return summary

    policy = tr.policy(state)
    out = Path(getattr(config, "checkpoint_dir", "") or workdir / "policy")
    n_eval = int(getattr(config, "eval_envs", 0) or 0)
    if n_eval > 0:
        t0 = time.perf_counter()
        # held-out robots (other pool seeds) at the paper's ranges and at 1.5x them
        for name, scale, k in (("eval_in", 1.0, 1), ("eval_1.5x", 1.5, 2)):
            held = build_pool(s, range_scale=scale, seed=s.pool_seed + 1000 * k)
            ev = evaluate(
                policy, held, s, n_eval, jax.random.key(s.seed + 1000 * k), scale * PAPER_RANGES[2]
            )
            summary |= {f"{name}/{kk}": v for kk, v in ev.items()}
        summary["time/eval_s"] = time.perf_counter() - t0
    summary["time/total_s"] = time.perf_counter() - t_start
    info = {
        "remake": REMAKE,
        "argv": sys.argv[1:],
        "config": cfg_dict,
        "versions": {p: metadata.version(p) for p in ("jax", "flax", "optax", "mujoco")},
        "summary": summary,
    }
    save_policy(out, policy, info)
    mgr.close()
    cli.write_json_atomic(workdir / "summary.json", summary)
    for k, v in summary.items():
        print(f"gail: {k} = {v:.4g}" if isinstance(v, float) else f"gail: {k} = {v}")
    print(f"gail: policy written to {out}")
    return summary


def _write_csv(path: Path, rows: list[dict], keys: list[str]) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    os.replace(tmp, path)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m brachx.gail --workdir DIR [--config FILE] [--config.FIELD=value]``."""
    from absl import app, flags
    from ml_collections import config_flags

    from brachx import model

    default = str(model.REPO_ROOT / "configs" / "gail.py")
    config_flags.DEFINE_config_file("config", default, "gail job config file", lock_config=True)
    flags.DEFINE_string("workdir", None, "output directory (config, logs, checkpoints)")
    flags.mark_flag_as_required("workdir")

    def run(_argv: list[str]) -> int:
        from absl import logging

        logging.set_verbosity(logging.WARNING)  # Orbax logs every save at INFO
        config, workdir = flags.FLAGS.config, Path(flags.FLAGS.workdir)
        if config.job != "gail":
            print(f"brachx.gail: config.job is {config.job!r}, expected 'gail'", file=sys.stderr)
            return 2
        workdir.mkdir(parents=True, exist_ok=True)
        cli.write_json_atomic(workdir / "config.json", _config_dict(config))
        try:
            train_from_config(config, workdir)
        except (ValueError, CheckpointError) as err:
            print(f"brachx.gail: {err}", file=sys.stderr)
            return 1
        return 0

    try:
        app.run(run, argv=list(argv) if argv is not None else None)
    except SystemExit as e:
        return int(e.code or 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
