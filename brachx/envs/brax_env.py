"""The two environments behind brax's ``Env`` interface, so brax's wrappers and training
pieces (``VmapWrapper``, ``EpisodeWrapper``, ``AutoResetWrapper``,
``DomainRandomizationVmapWrapper``, ``brax.envs.wrappers.training.wrap``) run them unchanged.

Both classes are adapters over the pure functions of :mod:`brachx.envs.swing` and
:mod:`brachx.envs.brachiation`: the physics, the success tests and the metrics are those
functions', none is written here a second time.

:class:`SwingBraxEnv`: one control period of the swing model per ``step``
(:func:`brachx.envs.swing.control_step`).  ``pipeline_state`` is the ``mjx.Data``; the
step index is ``round(data.time / control_dt)``, so brax's ``AutoResetWrapper`` (which
resets ``pipeline_state`` and ``obs`` but not ``info``) restarts it too.  ``sys`` is one
robot of a :class:`~brachx.envs.swing.RobotPool`; its start posture and robot context
(data an ``mjx.Model`` cannot carry: MJX keyframes are static) are read from the pool row
whose perturbed fields equal ``sys``'s (:func:`pool_index`), so :func:`randomization_fn`
hands brax's domain randomization any robots of the pool.

:class:`BrachiationBraxEnv`: one physics step of the full model per ``step``
(:meth:`brachx.envs.brachiation.BrachiationEnv.step`) under a fixed start ``q0`` and
:class:`~brachx.control.brachiation.Gains`; ``pipeline_state`` is the brachx
:class:`~brachx.envs.brachiation.State` (the phase machine and the per-swing metrics
included), so an auto-reset restarts all of it.  Its metrics are per-step increments of
the :class:`~brachx.envs.brachiation.SwingStats`, which brax's ``EpisodeWrapper`` sums back
to the episode's values (:func:`stats_from_metrics`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from brachx.control import brachiation as br
from brachx.envs import brachiation as E
from brachx.envs import swing
from brachx.robot.perturb import PAPER_RANGES

Randomization = Callable[..., tuple[mjx.Model, mjx.Model]]


# -- domain randomization -----------------------------------------------------------------


def randomization_fn(
    pool: swing.RobotPool, idx: jax.Array | None = None, scale: float = 1.0
) -> Randomization:
    """A brax ``randomization_fn(sys, rng=None) -> (batched_sys, in_axes)`` over robots of
    ``pool`` (perturbed at the pool's ranges by :func:`brachx.envs.swing.build_pool`).

    The robots are ``idx`` (n,) if given; else, with brax's ``rng`` (n keys, as brax's
    training agents pass it), n robots drawn by :func:`brachx.envs.swing.sample_starts`
    (those within ``scale`` of the ranges); else every robot of the pool.
    """

    def fn(sys: mjx.Model, rng: jax.Array | None = None) -> tuple[mjx.Model, mjx.Model]:
        del sys
        if idx is not None:
            i = jnp.asarray(idx)
        elif rng is not None:
            i, _ = swing.sample_starts(rng[0], pool, rng.shape[0], jnp.float32(scale), 0.0)
        else:
            i = jnp.arange(pool.q_start.shape[0])
        return swing.select(pool, i), pool.in_axes

    return fn


def pool_index(pool: swing.RobotPool, mx: mjx.Model) -> jax.Array:
    """() int32: the robot of ``pool`` whose perturbed (batched) fields are closest to
    ``mx``'s, exactly the one ``mx`` was taken from for any robot of the pool (traced)."""
    err = jax.tree.map(
        lambda a, ax, b: None
        if ax is None
        else jnp.sum(
            jnp.square(jnp.asarray(a, jnp.float32) - jnp.asarray(b, jnp.float32)[None]),
            axis=tuple(range(1, jnp.ndim(a))),
        ),
        pool.mx,
        pool.in_axes,
        mx,
    )
    total = sum(jax.tree.leaves(err), jnp.zeros(pool.q_start.shape[0]))
    return jnp.argmin(total).astype(jnp.int32)


# -- the swing model ----------------------------------------------------------------------


class SwingBraxEnv(Env):
    """The swing model GAIL trains in as a brax ``Env`` (one step = one control period).

    obs (5,) or, with ``robot_inputs``, (9,): :func:`brachx.envs.swing.observation`, as
    :func:`brachx.envs.swing.rollout` gives it.  action (1,): elbow torque [N m], clipped to
    ``settings.torque_limit``.

    Reset: robot ``sys``'s start posture with each angle + ``scale * angle_range`` x
    U(-1, 1) [rad], at rest (:func:`brachx.envs.swing.start_states`).

    Reward (a task reward; GAIL puts the discriminator's in its place):
    ``-distance_weight * |grasp point - bar axis|`` [m] after the step, plus
    ``success_bonus`` at the step that catches; 0 on a non-finite state.

    Done: the catch (:func:`brachx.envs.swing.catches`: in the window, within
    ``success_radius`` and slower than ``success_speed``; the rule of
    :func:`brachx.envs.swing.swing_metrics`), the horizon (``settings.num_steps``) or a
    non-finite state.

    Metrics (per step; brax's ``EpisodeWrapper`` sums them over the episode):
    ``success`` (1 at the catch: the episode's swing success), ``energy`` (|tau dq2| dt of
    the step [J]).  Info: ``robot``, the pool index of ``sys``.
    """

    def __init__(
        self,
        pool: swing.RobotPool,
        settings: swing.EnvSettings | None = None,
        angle_range: float = float(np.radians(PAPER_RANGES.angle_deg)),
        scale: float = 1.0,
        robot_inputs: bool = True,
        distance_weight: float = 1.0,
        success_bonus: float = 10.0,
    ) -> None:
        self.pool = pool
        self.settings = settings or swing.EnvSettings()
        self.angle_range = float(angle_range)
        self.scale = float(scale)
        self.robot_inputs = bool(robot_inputs)
        self.distance_weight = float(distance_weight)
        self.success_bonus = float(success_bonus)
        self.sys = swing.select(pool, 0)  # the nominal robot; domain randomization swaps it

    @property
    def observation_size(self) -> int:
        return swing.OBS_DIM + (swing.CONTEXT_DIM if self.robot_inputs else 0)

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self.settings.control_dt

    def _context(self, robot: jax.Array) -> jax.Array:
        ctx = self.pool.context[robot]
        return ctx if self.robot_inputs else ctx[:0]

    def _step_index(self, d: mjx.Data) -> jax.Array:
        """Control steps taken, from the simulation time (float32, as the rollout's k)."""
        return jnp.round(d.time / self.settings.control_dt).astype(jnp.float32)

    def reset(self, rng: jax.Array) -> State:
        robot = pool_index(self.pool, self.sys)
        x0 = swing.start_states(rng, self.pool.q_start[robot], self.scale, self.angle_range)
        d = swing.initial_data(self.sys, x0)
        obs = swing.observation(d, jnp.zeros((), jnp.float32), self._context(robot))
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=d,
            obs=obs,
            reward=zero,
            done=zero,
            metrics={"success": zero, "energy": zero},
            info={"robot": robot},
        )

    def step(self, state: State, action: jax.Array) -> State:
        s, site = self.settings, self.pool.hand_site
        d = state.pipeline_state
        k = self._step_index(d)
        d_new, _, work = swing.control_step(self.sys, d, action, s)
        t_after = (k + 1) * s.control_dt
        obs = swing.observation(d_new, t_after, self._context(state.info["robot"]))
        dist, speed = swing.hand_kinematics(
            swing.grasp_xz(d_new, site)[None], swing.grasp_xz(d, site),
            self.pool.target_xz[state.info["robot"]], s.control_dt,
        )  # fmt: skip
        finite = jnp.all(jnp.isfinite(d_new.qpos)) & jnp.all(jnp.isfinite(obs))
        success = swing.catches(dist[0], speed[0], t_after, s) & finite
        reward = -self.distance_weight * dist[0] + self.success_bonus * success
        done = success | ~finite | (k + 1 >= s.num_steps)
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return state.replace(
            pipeline_state=d_new,
            obs=obs,
            reward=f32(jnp.where(finite, reward, 0.0)),
            done=f32(done),
            metrics={"success": f32(success), "energy": f32(jnp.where(finite, work, 0.0))},
        )


# -- the full model -----------------------------------------------------------------------

COUNTED = ("started", "triggered", "caught", "decided", "success")  # bool SwingStats fields
FAILURES = tuple(c for c in E.CAUSES if c not in ("ok", "unfinished"))


def swing_counts(st: E.SwingStats) -> dict[str, jax.Array]:
    """Counts over the swings of ``st``: ``swings_<field>`` for the bool fields, ``swings_
    pending`` (started, not decided) and ``failed_<cause>`` of the decided failures."""
    out = {f"swings_{f}": jnp.sum(getattr(st, f)) for f in COUNTED}
    out["swings_pending"] = jnp.sum(st.started & ~st.decided)
    failed = st.decided & ~st.success
    for c in FAILURES:
        out[f"failed_{c}"] = jnp.sum(failed & (st.cause == E.CAUSES.index(c)))
    return out


def stats_metrics(st: E.SwingStats, fault: jax.Array) -> dict[str, jax.Array]:
    """The metric values of an episode's state (float32): ``swing<k>_<field>`` for every
    :class:`~brachx.envs.brachiation.SwingStats` field and slot k, :func:`swing_counts` and
    ``fault``."""
    out = {
        f"swing{k}_{f}": getattr(st, f)[k]
        for f in E.SwingStats._fields
        for k in range(st.started.shape[-1])
    }
    out |= swing_counts(st)
    out["fault"] = fault
    return {name: jnp.asarray(v, jnp.float32) for name, v in out.items()}


def stats_from_metrics(metrics: dict[str, jax.Array], max_swings: int) -> E.SwingStats:
    """The :class:`~brachx.envs.brachiation.SwingStats` (arrays (..., max_swings)) of
    episode sums of :class:`BrachiationBraxEnv`'s metrics (brax's ``EpisodeWrapper``'s
    ``info['episode_metrics']``)."""
    fields = {}
    for f in E.SwingStats._fields:
        v = jnp.stack([jnp.asarray(metrics[f"swing{k}_{f}"]) for k in range(max_swings)], -1)
        if f in COUNTED:
            v = v > 0.5
        elif f == "cause":
            v = jnp.round(v).astype(jnp.int32)
        fields[f] = v
    return E.SwingStats(**fields)


class BrachiationBraxEnv(Env):
    """The full-model environment as a brax ``Env`` (one step = one physics step).

    The robot is ``sys`` (``params.mx`` unless domain randomization swaps it), the start
    ``params.q0`` and the controller gains ``gains`` are fixed.  obs (5,):
    :meth:`~brachx.envs.brachiation.BrachiationEnv.observe` (holding frame), + the robot
    context ``context`` (4,) in the holding frame (:func:`brachx.envs.swing.holding_context`)
    if given.  action (1,): the elbow torque in the holding frame [N m], added to
    ``base_policy(obs (5,), ctrl)`` if given (e.g. :func:`brachx.control.brachiation.pd_swing`:
    zero action is then PD brachiation).

    Reward: ``swing_reward`` per swing that succeeds (decided successful in this step),
    ``-fail_penalty`` when the episode fails (a hand lost its bar, a missed catch, a fault).
    Done: the episode failed, or its first ``n_swings`` swings are decided.

    Metrics: per-step increments of :func:`stats_metrics` (the first step's from zero),
    whose sums over the episode (brax's ``EpisodeWrapper``) are the episode's values:
    ``swing<k>_<field>`` of every :class:`~brachx.envs.brachiation.SwingStats` field
    (:func:`stats_from_metrics` turns them back into one), the counts ``swings_success``,
    ``swings_decided``, ``failed_<cause>`` ... and ``fault``.  ``pipeline_state``: the brachx
    :class:`~brachx.envs.brachiation.State`.
    """

    def __init__(
        self,
        env: E.BrachiationEnv,
        params: E.EnvParams,
        gains: br.Gains,
        n_swings: int | None = None,
        base_policy: Callable | None = None,
        context: jax.Array | None = None,
        swing_reward: float = 1.0,
        fail_penalty: float = 1.0,
    ) -> None:
        slots = env.spec.max_swings
        n = max(1, slots - 1) if n_swings is None else int(n_swings)
        if not 1 <= n <= slots:
            raise ValueError(f"n_swings = {n} must be in [1, spec.max_swings = {slots}]")
        self.brachiation = env
        self.sys = params.mx
        self.q0 = jnp.asarray(params.q0, jnp.float32)
        self.gains = gains
        self.n_swings = n
        self.base_policy = base_policy
        self.context = None if context is None else jnp.asarray(context, jnp.float32)
        self.swing_reward = float(swing_reward)
        self.fail_penalty = float(fail_penalty)

    @property
    def observation_size(self) -> int:
        return swing.OBS_DIM + (0 if self.context is None else int(self.context.shape[-1]))

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        """Physics step [s]."""
        return self.brachiation.dt

    def _obs(self, s: E.State) -> jax.Array:
        obs = self.brachiation.observe(s)
        if self.context is None:
            return obs
        return jnp.concatenate([obs, swing.holding_context(self.context, s.ctrl.holding)])

    def reset(self, rng: jax.Array) -> State:
        s = self.brachiation.reset(rng, E.EnvParams(self.sys, self.q0), self.gains)
        zero = jnp.zeros((), jnp.float32)
        metrics = jax.tree.map(jnp.zeros_like, stats_metrics(s.stats, s.fault))
        return State(
            pipeline_state=s, obs=self._obs(s), reward=zero, done=zero, metrics=metrics, info={}
        )

    def step(self, state: State, action: jax.Array) -> State:
        s = state.pipeline_state
        tau = jnp.asarray(action, jnp.float32).reshape(-1)[0]
        if self.base_policy is not None:
            tau = tau + self.base_policy(self.brachiation.observe(s), s.ctrl)
        s_new = self.brachiation.step(E.EnvParams(self.sys, self.q0), self.gains, s, tau)
        now = stats_metrics(s_new.stats, s_new.fault)
        before = stats_metrics(s.stats, s.fault)
        first = s.steps == 0  # the increments of the first step count from zero
        metrics = {k: now[k] - jnp.where(first, 0.0, before[k]) for k in now}
        failed = s_new.done & ~s.done
        reward = self.swing_reward * (now["swings_success"] - before["swings_success"])
        reward = reward - self.fail_penalty * failed
        done = s_new.done | jnp.all(s_new.stats.decided[: self.n_swings])
        return state.replace(
            pipeline_state=s_new,
            obs=self._obs(s_new),
            reward=jnp.asarray(reward, jnp.float32),
            done=jnp.asarray(done, jnp.float32),
            metrics=metrics,
        )
