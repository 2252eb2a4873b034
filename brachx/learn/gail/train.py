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
With ``generator="ppo"`` the REINFORCE steps are replaced by PPO on the same rewards: a value
network, GAE advantages from brax's ``compute_gae``, ``ppo_epochs`` passes of minibatch Adam
steps on the clipped surrogate + value loss - entropy bonus (+ the same BC / DAgger losses),
optionally running-statistics input normalisation; the state is then
:class:`brachx.learn.gail.ppo.PpoState` (docs/gail.md, "The PPO generator").
:func:`make_trainer` returns the pure ``init(rng)`` and ``epoch(state, rng)``; the job
(:mod:`brachx.jobs.gail`) scans ``epoch`` in jitted chunks between checkpoints, and
``jax.vmap`` over the rng trains several seeds.  All randomness of epoch e comes from
``fold_in(rng, e)``, so a run resumed from a checkpoint repeats the uninterrupted run
exactly.  Checkpoints and the exported policy: :mod:`brachx.learn.gail.checkpoint`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from brachx.envs import swing as swing_env
from brachx.envs.swing import OBS_DIM, RobotPool
from brachx.learn.gail.dagger import Dagger, expert_torque
from brachx.learn.gail.inputs import ExpertPairs
from brachx.learn.gail.networks import MLP, STD_FLOOR, GailPolicy
from brachx.learn.gail.settings import Settings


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
    ppo: dict[str, Callable] | None = None  # PPO generator: its pieces (tests); else None
    disc_logit: Callable | None = None  # (disc params, obs (..., D), tau (..., 1)) -> logit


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

    ppo = s.generator == "ppo"
    if ppo:
        from brachx.learn.gail import ppo as ppo_lib

        v_net = MLP(tuple(s.value_hidden), 1)
        v_opt = optax.adam(s.value_lr)

    def pi_mean(pi, obs, nrm=None):
        """Mean torque; ``nrm`` = (mean, std) of the policy's input normalisation (PPO with
        running statistics), None = the experts'."""
        m, sd = (mean_o, std_o) if nrm is None else nrm
        return t_scale * pi_net.apply({"params": pi["mlp"]}, (obs - m) / sd)

    def norm_of(state):
        """The policy's input normalisation in ``state``: None = the experts' statistics."""
        if ppo and s.ppo_normalize_obs:
            return ppo_lib.stats_norm(state.obs_stats, STD_FLOOR[:dim])
        return None

    def log_std(pi):
        return jnp.maximum(pi["log_std"], np.log(s.min_std))

    def d_input(obs, tau):  # the discriminator's normalised (state, torque) pair
        return jnp.concatenate([(obs - mean_o) / std_o, tau / t_scale], axis=-1)

    def d_logit(dp, obs, tau):
        return d_net.apply({"params": dp}, d_input(obs, tau))[..., 0]

    def grad_penalty(dp, obs, tau):
        """R1: 0.5 x the mean squared norm of the logit's gradient on expert inputs."""
        one = lambda x: d_net.apply({"params": dp}, x)[0]  # noqa: E731
        g = jax.vmap(jax.grad(one))(d_input(obs, tau))
        return 0.5 * jnp.mean(jnp.sum(g**2, axis=-1))

    def policy(state: TrainState) -> GailPolicy:
        nrm = norm_of(state)
        return GailPolicy(
            state.pi["mlp"],
            mean_o if nrm is None else nrm[0],
            std_o if nrm is None else nrm[1],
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

    def policy_swings(pi, p: RobotPool, idx, x0, noise, nrm=None):
        """Swings of robots ``idx`` (n,) of pool ``p`` from ``x0`` (n, 4) under the policy's
        mean plus ``noise`` (n, n_steps, 1) x its std, the robot inputs appended."""
        sd = jnp.exp(log_std(pi))
        act = lambda obs, eps: pi_mean(pi, obs, nrm) + sd * eps  # noqa: E731
        one = lambda m, x, e, c: swing_env.rollout(m, x, act, e, env, p.hand_site, c)  # noqa: E731
        ctx = swing_env.pool_inputs(p, idx, dim - OBS_DIM)  # (n, 0), (n, 4) or (n, 6)
        mx = swing_env.select(p, idx)
        rec = jax.vmap(one, in_axes=(p.in_axes, 0, 0, 0))(mx, x0, noise, ctx)
        return rec | {"target": p.target_xz[idx]}  # (n, 2) each swing's bar [m]

    def expert_rollouts(pi, key, n, nrm=None):
        """n stochastic swings of the policy on expert robots from the experts' starts, and the
        experts' torques in the visited states: (obs (n*S, D), labels (n*S, 1), ok (n*S,))."""
        dg = dagger
        k_idx, k_noise = jax.random.split(key)
        j = jax.random.randint(k_idx, (n,), 0, dg.pool.q_start.shape[0])
        x0 = jnp.concatenate([dg.pool.q_start[j], jnp.zeros((n, 2))], axis=1)
        rec = policy_swings(pi, dg.pool, j, x0, exploration(k_noise, n), nrm)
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
        if ppo:  # the value net's key leaves the draws above (REINFORCE's) unchanged
            vp = v_net.init(jax.random.fold_in(rng, 11), z)["params"]
            return ppo_lib.PpoState(
                pi,
                pi_opt.init(pi),
                dp,
                d_opt.init(dp),
                jnp.zeros((), jnp.int32),
                vp,
                v_opt.init(vp),
                ppo_lib.stats_init(mean_o, std_o, n_exp),
            )
        return TrainState(pi, pi_opt.init(pi), dp, d_opt.init(dp), jnp.zeros((), jnp.int32))

    def log_prob(pi, obs, act, pobs, pact, first, nrm=None, ls=None):
        """log pi(a_t | s_t) (n,) of samples (n, .), up to a constant; with AR(1) noise the
        conditional Gaussian pi(a_t | s_t, s_(t-1), a_(t-1)) given the previous step.
        ``ls``: ``log_std(pi)`` when the caller uses it too (the same graph as before)."""
        ls = log_std(pi) if ls is None else ls
        resid = act - pi_mean(pi, obs, nrm)
        sd = jnp.exp(ls)
        if rho > 0:  # conditional Gaussian of the AR(1) noise given the previous step
            first = first[:, None]
            n_prev = pact - pi_mean(pi, pobs, nrm)
            resid = jnp.where(first, resid, resid - rho * n_prev)
            sd = jnp.where(first, sd, c_rho * sd)
        return jnp.sum(-0.5 * (resid / sd) ** 2 - jnp.log(sd), axis=-1)

    def extra_idx(k_b, n_dg):
        """Minibatch indices of the expert pairs and of the DAgger samples of one step."""
        ib = jax.random.randint(k_b, (s.bc_batch,), 0, n_exp)
        idg = (
            jax.random.randint(jax.random.fold_in(k_b, 1), (s.bc_batch,), 0, n_dg)
            if (s.dagger_coef > 0)
            else None
        )
        return ib, idg

    def extra_losses(loss, pi, ib, idg, dg, nrm=None):
        """``loss`` plus the behaviour-cloning and DAgger regressions (each when its weight > 0)."""
        if s.bc_coef > 0:  # keep the policy near the experts' torques
            mu_e = pi_mean(pi, expert.obs[ib], nrm)
            loss = loss + s.bc_coef * jnp.mean(((mu_e - expert.torque[ib]) / t_scale) ** 2)
        if s.dagger_coef > 0:  # ... and near their torques in the policy's own states
            dg_obs, dg_lab, dg_ok = dg
            w = dg_ok[idg].astype(jnp.float32)
            e2 = ((pi_mean(pi, dg_obs[idg], nrm)[:, 0] - dg_lab[idg, 0]) / t_scale) ** 2
            loss = loss + s.dagger_coef * jnp.sum(w * e2) / jnp.maximum(jnp.sum(w), 1.0)
        return loss

    def curriculum(epoch: jax.Array) -> jax.Array:
        if s.curriculum_epochs <= 0:
            return jnp.ones((), jnp.float32)
        frac = jnp.minimum(1.0, epoch.astype(jnp.float32) / s.curriculum_epochs)
        return s.curriculum_start + (1.0 - s.curriculum_start) * frac

    def rollouts(pi, key, scale, n, stochastic=True, nrm=None):
        k_start, k_noise = jax.random.split(key)
        k_start = jax.random.split(k_start)[0]  # keeps the start draws of the shipped runs
        idx, x0 = swing_env.sample_starts(k_start, pool, n, scale, angle_range)
        noise = exploration(k_noise, n) if stochastic else jnp.zeros((n, n_steps, 1))
        rec = policy_swings(pi, pool, idx, x0, noise, nrm)
        met = jax.vmap(lambda r: swing_env.swing_metrics(r, r["target"], env))(rec)
        return rec, met

    def value_of(vp, obs, nrm=None):
        """V(s) (...,) of the value network, on the policy's input normalisation."""
        m, sd = (mean_o, std_o) if nrm is None else nrm
        return v_net.apply({"params": vp}, (obs - m) / sd)[..., 0]

    def ppo_samples(state, rec, r, nrm=None):
        """The PPO batch of the swings ``rec`` (N, S, .) with rewards ``r`` (N, S): GAE
        advantages (normalised) and value targets from the state's value network, and the
        rollout policy's log-probabilities.  Samples of a swing that went non-finite count 0."""
        obs, act = rec["obs"], rec["action"]
        n = obs.shape[0]
        prev = lambda x: jnp.concatenate([x[:, :1], x[:, :-1]], axis=1)  # noqa: E731
        f_obs, f_act = obs.reshape(-1, dim), act.reshape(-1, 1)
        f_pobs, f_pact = prev(obs).reshape(-1, dim), prev(act).reshape(-1, 1)
        f_first = jnp.tile(jnp.arange(n_steps) == 0, n)
        ok = jnp.all(jnp.isfinite(f_obs), axis=1) & jnp.isfinite(f_act[:, 0])
        ok &= jnp.all(jnp.isfinite(f_pobs), axis=1) & jnp.isfinite(f_pact[:, 0])
        ok &= jnp.repeat(jnp.reshape(rec["finite"], (n,)), n_steps)
        f_obs, f_act, f_pobs, f_pact = (
            jnp.where(ok[:, None], x, 0.0) for x in (f_obs, f_act, f_pobs, f_pact)
        )
        w = ok.astype(jnp.float32)
        v = jnp.where(ok, value_of(state.value, f_obs, nrm), 0.0).reshape(n, n_steps)
        target, adv = ppo_lib.gae(
            jnp.where(ok.reshape(n, n_steps), r, 0.0), v, s.gamma, s.ppo_lambda
        )
        logp = log_prob(state.pi, f_obs, f_act, f_pobs, f_pact, f_first, nrm)
        return ppo_lib.PpoBatch(
            obs=f_obs,
            act=f_act,
            pobs=f_pobs,
            pact=f_pact,
            first=f_first,
            w=w,
            adv=ppo_lib.normalise(adv.reshape(-1), w),
            target=jnp.where(ok, target.reshape(-1), 0.0),
            logp_old=jnp.where(ok, logp, 0.0),
        )

    def ppo_loss(pi, vp, b, ib=None, idg=None, dg=None, nrm=None):
        """PPO loss of the (mini)batch ``b``: clipped surrogate + value loss - entropy bonus,
        plus the extra policy losses (BC, DAgger) on the indices ``ib``, ``idg``."""
        logp = log_prob(pi, b.obs, b.act, b.pobs, b.pact, b.first, nrm)
        surr, aux = ppo_lib.surrogate(logp, b.logp_old, b.adv, b.w, s.ppo_clip)
        v = value_of(vp, b.obs, nrm)
        v_loss = 0.5 * jnp.sum(b.w * (v - b.target) ** 2) / jnp.maximum(jnp.sum(b.w), 1.0)
        loss = surr + s.ppo_value_coef * v_loss - s.entropy_coef * jnp.sum(log_std(pi))
        if ib is not None:
            loss = extra_losses(loss, pi, ib, idg, dg, nrm)
        return loss, aux | {"surrogate": surr, "value_loss": v_loss, "loss": loss}

    def ppo_update(state, b, key, dg=None, nrm=None):
        """``ppo_epochs`` passes of minibatch Adam steps over the batch ``b`` (a fresh
        permutation each; a remainder of n mod ppo_minibatch samples sits out the pass):
        ``((pi, pi_opt, value, value_opt), aux (ppo_epochs, minibatches))``."""
        n_all = b.obs.shape[0]
        mb = min(s.ppo_minibatch, n_all)
        n_mb = n_all // mb
        n_dg = 0 if dg is None else dg[0].shape[0]

        def sgd_step(carry, xs):
            pi, pst, vp, vst = carry
            j, k = xs
            ib, idg = extra_idx(k, n_dg)
            sub = jax.tree.map(lambda x: x[j], b)
            grad = jax.value_and_grad(
                lambda pv: ppo_loss(pv[0], pv[1], sub, ib, idg, dg, nrm), has_aux=True
            )
            (_, aux), (g_pi, g_v) = grad((pi, vp))
            up, pst = pi_opt.update(g_pi, pst, pi)
            pi = optax.apply_updates(pi, up)
            up, vst = v_opt.update(g_v, vst, vp)
            vp = optax.apply_updates(vp, up)
            return (pi, pst, vp, vst), aux

        def one_pass(carry, k):
            k_perm, k_x = jax.random.split(k)
            perm = jax.random.permutation(k_perm, n_all)[: n_mb * mb].reshape(n_mb, mb)
            return jax.lax.scan(sgd_step, carry, (perm, jax.random.split(k_x, n_mb)))

        carry = (state.pi, state.pi_opt, state.value, state.value_opt)
        return jax.lax.scan(one_pass, carry, jax.random.split(key, s.ppo_epochs))

    def epoch(state: TrainState, rng: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
        key = jax.random.fold_in(rng, state.epoch)
        k_roll, k_disc, k_pg = jax.random.split(key, 3)
        scale = curriculum(state.epoch)
        nrm = norm_of(state)
        rec, met = rollouts(state.pi, k_roll, scale, s.num_envs, nrm=nrm)
        dg, n_dg = None, 0
        if s.dagger_coef > 0:  # on-policy states of expert robots, labelled by their experts
            dg = expert_rollouts(state.pi, jax.random.fold_in(k_roll, 7), s.dagger_loop_envs, nrm)
            n_dg = dg[0].shape[0]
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
                pen = jnp.zeros(())
                if s.disc_grad_penalty > 0:
                    pen = grad_penalty(dp, expert.obs[ie], expert.torque[ie])
                return _bce_logits(le, lp) + s.disc_grad_penalty * pen, (le, lp, pen)

            (v, (le, lp, pen)), g = jax.value_and_grad(loss, has_aux=True)(dp)
            up, st = d_opt.update(g, st, dp)
            accs = (jnp.mean(le > 0), jnp.mean(lp < 0), jnp.mean(jax.nn.softplus(-lp)), pen)
            return (optax.apply_updates(dp, up), st), (v, *accs)

        (dp, dst), (d_loss, acc_e, acc_p, g_adv, d_pen) = jax.lax.scan(
            d_step, (state.disc, state.disc_opt), jax.random.split(k_disc, s.disc_steps)
        )

        # rewards (N, S)
        logit = d_logit(dp, obs[:, :n_gail], tau[:, :n_gail])
        r_gail = jax.nn.softplus(logit) if s.reward_type == "softplus" else logit
        r_gail = jnp.pad(r_gail, ((0, 0), (0, n_steps - n_gail)))
        dist, speed = jax.vmap(
            lambda h, h0, bar: swing_env.hand_kinematics(h, h0, bar, env.control_dt)
        )(rec["hand"], rec["hand0"], rec["target"])
        t_after = (jnp.arange(n_steps) + 1) * env.control_dt
        window = t_after >= s.swing_time - s.success_early
        r_arrive = window * jnp.exp(
            -((dist / s.arrival_radius) ** 2) - (speed / s.arrival_speed) ** 2
        )
        r = s.gail_weight * r_gail + s.arrival_weight * r_arrive - s.energy_weight * rec["work"]
        r = jnp.where(jnp.isfinite(r), r, 0.0)
        fin = met["success"]
        metrics = {
            "disc/loss": d_loss.mean(),
            "disc/acc_expert": acc_e.mean(),
            "disc/acc_policy": acc_p.mean(),
            **({"disc/grad_penalty": d_pen.mean()} if s.disc_grad_penalty > 0 else {}),
            "gen/loss": g_adv.mean(),
            "gen/pg_loss": jnp.zeros(()),
            "reward/disc": jnp.mean(r_gail[:, :n_gail]),
            "reward/arrival": jnp.mean(r_arrive),
            "reward/total": jnp.mean(r),
            "swing/success": jnp.mean(fin),
            "swing/min_dist": jnp.mean(jnp.minimum(met["min_dist"], 10.0)),
            "swing/energy": jnp.mean(jnp.where(rec["finite"], met["energy"], 0.0)),
            "swing/finite": jnp.mean(rec["finite"]),
            "policy/std": jnp.zeros(()),
            "curriculum/scale": scale,
        }
        if ppo:
            batch = ppo_samples(state, rec, r, nrm)
            (pi, pst, vp, vst), aux = ppo_update(state, batch, k_pg, dg, nrm)
            st = state.obs_stats  # fixed (unused) without running statistics
            if s.ppo_normalize_obs:  # after the PPO steps: their ratios start at exactly 1
                st = ppo_lib.stats_update(st, batch.obs, batch.w)
            metrics |= {
                "gen/pg_loss": aux["loss"].mean(),
                "policy/std": jnp.exp(log_std(pi))[0],
                "ppo/surrogate": aux["surrogate"].mean(),
                "ppo/value_loss": aux["value_loss"].mean(),
                "ppo/clip_frac": aux["clip_frac"].mean(),
                "ppo/approx_kl": aux["approx_kl"].mean(),
            }
            new = ppo_lib.PpoState(pi, pst, dp, dst, state.epoch + 1, vp, vst, st)
            return new, metrics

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
            ib, idg = extra_idx(k_b, n_dg)

            def loss(pi):
                ls = log_std(pi)
                logp = log_prob(pi, f_obs[i], f_act[i], f_pobs[i], f_pact[i], f_first[i], ls=ls)
                ent = jnp.sum(ls)
                pg = -jnp.mean(logp * f_adv[i]) - s.entropy_coef * ent
                return extra_losses(pg, pi, ib, idg, dg)

            v, gr = jax.value_and_grad(loss)(pi)
            up, st = pi_opt.update(gr, st, pi)
            return (optax.apply_updates(pi, up), st), v

        (pi, pst), pg_loss = jax.lax.scan(
            pg_step, (state.pi, state.pi_opt), jax.random.split(k_pg, s.pg_steps)
        )
        metrics |= {"gen/pg_loss": pg_loss.mean(), "policy/std": jnp.exp(log_std(pi))[0]}
        return TrainState(pi, pst, dp, dst, state.epoch + 1), metrics

    parts = None
    if ppo:  # the PPO pieces on their own (tests)
        parts = {
            "rollouts": rollouts,
            "samples": ppo_samples,
            "loss": ppo_loss,
            "update": ppo_update,
            "norm": norm_of,
        }
    return Trainer(init, epoch, policy, s, expert, parts, d_logit)
