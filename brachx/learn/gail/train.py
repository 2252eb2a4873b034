"""GAIL training of the swing policy (paper Sec. 3.2 item 2 and Sec. 4.1): one pure epoch.

Policy (generator): the Gaussian MLP of :mod:`brachx.learn.gail.networks`.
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
the robot's link lengths [m] and masses [kg] (:data:`brachx.envs.swing.CONTEXT_NAMES`,
holding frame), the numbers from which PD's per-robot plan is solved; the
paper's 5-D input cannot tell a robot with +3 cm arms from one with -3 cm, whose
goal postures differ by more than the catch tolerates.
DAgger relabelling (``dagger_rounds``, ``dagger_coef``): the experts are PD
trackers of per-robot plans, so their torque is known in every state
(:class:`brachx.learn.gail.dagger.ExpertLaw`).  The warm start rolls the policy out on
the experts' own robots from their starts, labels the visited states with the
expert's torque, aggregates the rounds and refits the mean torque on the
aggregate and the expert pairs; during GAIL the same relabelled regression on
``dagger_loop_envs`` fresh swings per epoch is an extra policy loss.
The plain paper version is :data:`brachx.learn.gail.settings.PAPER_VERSION`; the
measured effect of each switch is in docs/gail.md.

Training, per epoch (one ``lax.scan`` step): draw N robots from the pool and
initial angles, roll out N stochastic swings in MJX (:mod:`brachx.envs.swing`),
``disc_steps`` Adam steps of the discriminator on minibatches of expert and
policy pairs, rewards from the updated discriminator, discounted returns,
REINFORCE with a baseline (the mean return of the N swings at the same time
step; advantages normalised), ``pg_steps`` Adam steps on minibatches of
``pg_batch`` (state, action) samples of the epoch, plus an entropy bonus.
:func:`make_trainer` returns the pure ``init(rng)`` and ``epoch(state, rng)``; the job
(:mod:`brachx.jobs.gail`) scans ``epoch`` in jitted chunks between checkpoints, and
``jax.vmap`` over the rng trains several seeds.  All randomness of epoch e comes from
``fold_in(rng, e)``, so a run resumed from a checkpoint repeats the uninterrupted run
exactly.  Checkpoints and the exported policy: :mod:`brachx.learn.gail.checkpoint`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from brachx.datasets import experts
from brachx.envs import swing as swing_env
from brachx.envs.swing import CONTEXT_DIM, OBS_DIM, RobotPool
from brachx.learn.gail.dagger import Dagger, expert_torque
from brachx.learn.gail.networks import MLP, STD_FLOOR, TORQUE_SCALE_FLOOR, GailPolicy
from brachx.learn.gail.settings import Settings
from brachx.robot.perturb import PAPER_RANGES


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
        one = lambda m, x, e, c: swing_env.rollout(m, x, act, e, env, p.hand_site, c)  # noqa: E731
        ctx = p.context[idx][:, : dim - OBS_DIM]  # (n, 4) or (n, 0)
        mx = swing_env.select(p, idx)
        return jax.vmap(one, in_axes=(p.in_axes, 0, 0, 0))(mx, x0, noise, ctx)

    def expert_rollouts(pi, key, n):
        """n stochastic swings of the policy on expert robots from the experts' starts, and the
        experts' torques in the visited states: (obs (n*S, D), labels (n*S, 1), ok (n*S,))."""
        dg = dagger
        k_idx, k_noise = jax.random.split(key)
        j = jax.random.randint(k_idx, (n,), 0, dg.pool.q_start.shape[0])
        x0 = jnp.concatenate([dg.pool.q_start[j], jnp.zeros((n, 2))], axis=1)
        rec = policy_swings(pi, dg.pool, j, x0, exploration(k_noise, n))
        lab = jax.vmap(jax.vmap(lambda k, o: expert_torque(dg.law, k, o), (None, 0)))(j, rec["obs"])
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
        k_start = jax.random.split(k_start)[0]  # keeps the start draws of the shipped runs
        idx, x0 = swing_env.sample_starts(k_start, pool, n, scale, angle_range)
        noise = exploration(k_noise, n) if stochastic else jnp.zeros((n, n_steps, 1))
        rec = policy_swings(pi, pool, idx, x0, noise)
        met = jax.vmap(lambda r: swing_env.swing_metrics(r, pool.target_xz, env))(rec)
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
            lambda h, h0: swing_env.hand_kinematics(h, h0, pool.target_xz, env.control_dt)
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


def build_pool(s: Settings, range_scale: float | None = None, seed: int | None = None) -> RobotPool:
    """The run's pool of perturbed robots; with ``range_scale``, the paper's ranges x that."""
    ranges = s.ranges if range_scale is None else PAPER_RANGES.scaled(range_scale)
    seed = s.pool_seed if seed is None else seed
    return swing_env.build_pool(s.pool_size, seed, s.sim_dt, ranges)


def experts_path(config: Any) -> Path:
    """The expert dataset of a gail config: ``experts_path``, or the shipped 1024 experts."""
    p = getattr(config, "experts_path", "")
    return Path(p) if p else experts.SHIPPED_EXPERTS
