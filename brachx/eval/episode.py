"""One episode of an evaluation cell, rebuilt from the job's config and run again in MJX and
in MuJoCo C with the same success test.

Episode ``i`` of an eval or Table 1 cell is a pure function of the job's config, the cell
(controller, perturbation scale, angles only) and ``i``, built as
:class:`brachx.eval.runner.Runner` builds it.  :class:`CellEpisodes` draws the cell's
robots and start angles for all its ``config.episodes`` episodes
(:func:`brachx.robot.perturb.sample_robots` is not prefix-consistent) and makes the cell's
swing controller (``pd``: the plans of the whole cell, solved as the evaluation solves
them, since a plan that did not converge is retried from its neighbours' solutions;
``pd_nominal``; ``gail``, ``gail@DIR``); :meth:`CellEpisodes.episode` builds robot ``i``'s
full model with its old bar seated in hand B (:func:`brachx.envs.brachiation.robot_batch`);
:func:`cell_episodes` builds each cell once per process.

* :func:`run_mjx`: the episode alone (a batch of one) through
  :meth:`BrachiationEnv.rollout <brachx.envs.brachiation.BrachiationEnv.rollout>` with
  every step recorded;
* :func:`run_c`: the same robot, start state, controller and success test in MuJoCo C
  (float64 physics): every step is :meth:`BrachiationEnv.command`, ``mujoco.mj_step`` and
  :meth:`BrachiationEnv.advance` on the C state, so the outcome is decided by the very
  rules (slip, roll, ``check_time``, ``fall_distance``, timeout, fault) the evaluation uses.

Both return the episode's :class:`Outcome` (as :func:`brachx.eval.rollouts.per_episode`
gives it for one episode, with the cell's "no plan" rule) and its :class:`Recording`."""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from brachx.control import brachiation as br
from brachx.control import pd, plans
from brachx.envs import brachiation as E
from brachx.envs.episodes import EpisodeSetup
from brachx.eval import courses, rollouts
from brachx.eval.runner import CONTROLLERS
from brachx.learn import gail, grasp_net
from brachx.robot import mjcf
from brachx.robot.batch import batched_mjx_model, take
from brachx.robot.config import RobotConfig
from brachx.robot.perturb import sample_robots
from brachx.utils.configs import config_dict

# MuJoCo's own solver budget (Newton iterations, line-search iterations; 100 and 50), read
# from MuJoCo: a converged C reference beside the model's MJX budget (4 and 8)
C_DEFAULT_SOLVER = (mujoco.MjOption().iterations, mujoco.MjOption().ls_iterations)


class Recording(NamedTuple):
    """Every step of a replayed episode (row k is the state after step k); the fields of
    :class:`brachx.app.replay.Trajectory`."""

    qpos: np.ndarray  # (T, nq) [m | rad]
    phase: np.ndarray  # (T,) int: SWING, HOLD, RELEASE
    swing: np.ndarray  # (T,) int: index of the current swing
    holding: np.ndarray  # (T,) int: 0 hand A holds, 1 hand B holds
    dt: float  # time between rows [s]


class Outcome(NamedTuple):
    """One episode's outcome over its swings (see :func:`brachx.eval.rollouts.per_episode`)."""

    success: list[bool]  # (swings,)
    cause: list[str]  # (swings,) "ok" or the failure cause
    fault: bool

    def as_dict(self) -> dict[str, Any]:
        return {"success": self.success, "cause": self.cause, "fault": self.fault}


@dataclasses.dataclass
class Episode:
    """Everything that decides episode ``index`` of a cell."""

    controller: str
    scale: float
    angles_only: bool
    index: int
    cfg: RobotConfig  # the episode's robot
    q0: np.ndarray  # (2,) start (q1, q2), hand A holding [rad]
    m: mujoco.MjModel  # its full model, old bar seated
    mx: Any  # the batch of one (mjx.Model)
    axes: Any  # its vmap in_axes
    env: E.BrachiationEnv
    gains: br.Gains
    policy: Callable  # policy(params, obs (5,), ctrl) -> elbow torque [N m]
    params: Any  # the episode's policy parameters, leading axis 1
    plan_swings: int  # leading swings with a converged plan; the cell fails those after
    swings: int
    n_steps: int
    ref: pd.Reference  # what the joint plot shows while hand A holds (a course: every swing's)
    ref_b: pd.Reference | None  # ... and while hand B holds (a course: None)

    @property
    def seconds(self) -> float:
        return self.n_steps * self.env.dt

    @property
    def plan_converged(self) -> bool:
        """Whether every swing had a converged plan."""
        return self.plan_swings >= self.swings


def gail_checkpoint(config: Any, controller: str) -> str:
    """The checkpoint of a GAIL controller name (``gail``: the config's)."""
    return controller[5:] if controller.startswith("gail@") else str(config.gail_checkpoint)


def check_controller(controller: str, names: tuple[str, ...] = CONTROLLERS) -> str:
    if controller not in names and not controller.startswith("gail@"):
        raise ValueError(f"controller {controller!r}: not one of {list(names)} or gail@DIR")
    return controller


class CellEpisodes:
    """The episodes of one cell (``controller``, ``scale``, ``angles_only``) of the
    eval-style ``config``: its robots, starts and controller, built once; one compiled MJX
    replay serves all its episodes (and, through the persistent compilation cache, every
    later process replaying this run's cells of the same controller)."""

    def __init__(self, config: Any, controller: str, scale: float, angles_only: bool) -> None:
        self.courses = None
        if config.get("job") == "course":  # one course per episode, as the course job runs
            bars = courses.read_course(str(config.course), int(config.handholds))
            self.courses = courses.courses_of(config, bars)
            config = courses.eval_view(config)
        names = CONTROLLERS if self.courses is None else courses.CONTROLLERS
        self.config, self.controller = config, check_controller(controller, names)
        self.scale, self.angles_only = float(scale), bool(angles_only)
        self.n = int(config.episodes)
        grasp_fn = grasp_net.grasp_controller(
            str(config.grasp), RobotConfig.finger_torque_limit, config.grasp_checkpoint or None
        )
        self.setup = setup = EpisodeSetup.from_config(config, grasp_fn)
        self.cfgs, self.q0, _ = sample_robots(
            self.n, self.scale, int(config.seed), setup.base, angles_only=self.angles_only
        )
        # The environment reads the bars of each episode from its model: built from the
        # nominal robot (on the first course), its program does not depend on the episode.
        self.env = (
            setup.env(mjcf.build_full_model(setup.base))
            if self.courses is None
            else setup.course_env(mjcf.build_full_model(setup.base, self.courses[0]))
        )
        self.gains = setup.gains
        self.swings = int(config.swings)
        self.n_steps = E.steps_for(self.swings, self.gains, self.env.spec, self.env.dt)
        # the episodes' own gains: a course plan's horizon is its swing's earliest end
        self.episode_gains: Callable[[int], br.Gains] = lambda i: self.gains
        nominal = pd.load_reference()
        self.plan_swings = np.full(self.n, self.swings)
        if self.courses is not None:
            self.n_steps = courses.step_budget(config, self.gains, self.env)
            fold = courses.fold_settings(config, self.cfgs, self.q0, self.courses)
            of = lambda i: {k: v[i] for k, v in fold.items()}  # noqa: E731 (episode i's)
            self.episode_gains = lambda i: plans.course_gains(
                self.gains, self.gains.swing_time, **of(i)
            )
        if self.courses is not None and controller in ("pd", "lqr"):
            horizons, dep = courses.plan_settings(config)
            refs, conv, _ = plans.course_references(
                self.cfgs, self.q0, self.courses, self.swings, horizons,
                hand_b=config.plan_model, departure=dep,
            )  # fmt: skip
            self.params = refs
            self.plan_swings = courses.planned_swings(conv)
            self.policy = plans.course_pd_policy(self.gains)
            ends = plans.course_swing_times(refs)
            self.episode_gains = lambda i: plans.course_gains(self.gains, ends[i], **of(i))
            if controller == "lqr":
                self.params = plans.course_trackers(
                    self.cfgs, self.q0, self.courses, refs, hand_b=config.plan_model,
                    departure=dep,
                )  # fmt: skip
                self.policy = plans.course_lqr_policy(self.gains)
            self.plot_refs = lambda i: (jax.tree.map(lambda a: a[i], refs), None)
        elif controller == "pd":
            refs, conv, _ = plans.plan_references(self.cfgs, self.q0, hand_b=config.plan_model)
            self.params = refs
            self.plan_swings = np.where(conv.all(axis=1), self.swings, 0)
            self.policy = plans.pd_policy(self.gains)
            self.plot_refs = lambda i: tuple(
                jax.tree.map(lambda a, h=h: a[i, h], refs) for h in (0, 1)
            )
        elif controller == "pd_nominal":
            self.params = plans.nominal_references(nominal, self.n)
            self.policy = plans.pd_policy(self.gains)
            self.plot_refs = lambda i: (nominal, nominal)
        else:
            ckpt = gail_checkpoint(config, controller)
            self.policy = gail.gail_policy(
                ckpt, self.gains.kd, float(config.gail_handover), self.gains
            )
            self.params = jnp.asarray(gail.contexts(self.cfgs, self.courses))
            self.plot_refs = lambda i: (nominal, nominal)  # the plot shows the nominal plan
        self._roll: Callable | None = None

    def episode(self, index: int) -> Episode:
        """Episode ``index``; ``ValueError`` outside the cell."""
        if not 0 <= index < self.n:
            raise ValueError(
                f"episode {index} is out of range: the cell has episodes 0..{self.n - 1}"
            )
        i = int(index)
        # Robot i beside robot 0, as in the cell's batch: the static fields of a batch (bounding
        # boxes, keyframes; unused by the physics) are its first robot's, so every episode of
        # the cell has the same batch layout and runs the same compiled replay.
        bars = (lambda k: None) if self.courses is None else (lambda k: self.courses[k])
        models = [mjcf.build_full_model(self.cfgs[k], bars(k)) for k in (0, i)]
        for mk, k in zip(models, (0, i), strict=True):
            E.seat_old_bar(mk, self.cfgs[k], self.q0[k])
        always = (
            self.setup.always if self.courses is None else self.setup.course_fields(self.courses)
        )
        mx, axes = batched_mjx_model(models, always)
        mx, m = take(mx, axes, np.array([1])), models[1]
        ref, ref_b = self.plot_refs(i)
        return Episode(
            controller=self.controller,
            scale=self.scale,
            angles_only=self.angles_only,
            index=i,
            cfg=self.cfgs[i],
            q0=self.q0[i],
            m=m,
            mx=mx,
            axes=axes,
            env=self.env,
            gains=self.episode_gains(i),
            policy=self.policy,
            params=jax.tree.map(lambda a: jnp.asarray(a)[i : i + 1], self.params),
            plan_swings=int(self.plan_swings[i]),
            swings=self.swings,
            n_steps=self.n_steps,
            ref=ref,
            ref_b=ref_b,
        )

    def rollout(self, axes: Any) -> Callable:
        """``jit(vmap(rollout))`` of the cell's episodes with every step recorded."""
        if self._roll is None:
            env, policy, n_steps = self.env, self.policy, self.n_steps

            def episode(m_, q_, pp, g):
                pol = lambda obs, cs: policy(pp, obs, cs)  # noqa: E731
                return env.rollout(pol, E.EnvParams(m_, q_), g, n_steps, record_every=1)

            self._roll = jax.jit(jax.vmap(episode, in_axes=(axes, 0, 0, None)))
        return self._roll


_CELLS: dict[tuple, CellEpisodes] = {}


def cell_episodes(config: Any, controller: str, scale: float, angles_only: bool) -> CellEpisodes:
    """The :class:`CellEpisodes` of a cell, built once per process for its config (a cell's
    episodes are a pure function of the config and the cell): a replay and a C comparison of
    the same run in one process draw the robots and solve the PD plans once, and share the
    compiled MJX replay."""
    doc = json.dumps(config_dict(config), sort_keys=True)
    key = (doc, controller, float(scale), bool(angles_only))
    if key not in _CELLS:
        _CELLS.clear()  # one cell at a time: a cell holds every episode's robot and plans
        _CELLS[key] = CellEpisodes(copy.deepcopy(config), controller, scale, angles_only)
    return _CELLS[key]


def outcome(ep: Episode, stats: E.SwingStats, fault: Any) -> Outcome:
    """The episode's outcome from its final statistics, with the cell's rule that an
    episode whose plan did not converge fails ("no plan")."""
    res = rollouts.Result({f: np.array(getattr(stats, f))[None] for f in E.SwingStats._fields})
    res["fault"] = np.asarray(fault)[None]
    res["success"][:, ep.plan_swings :] = False
    per = rollouts.per_episode(res, ep.swings)
    return Outcome(per["success"][0], per["cause"][0], per["fault"][0])


def run_mjx(cell: CellEpisodes, ep: Episode) -> tuple[Outcome, Recording, dict[str, float]]:
    """The episode in MJX, alone in its batch; (outcome, every step, timings [s])."""
    roll = cell.rollout(ep.axes)
    t0 = time.perf_counter()
    s, tr = jax.block_until_ready(
        roll(ep.mx, jnp.asarray(ep.q0[None], jnp.float32), ep.params, ep.gains)
    )
    wall = time.perf_counter() - t0
    swing = np.asarray(tr.swing[0], int)
    # swings alternate hands: hand A holds in the even ones
    qpos, phase = np.asarray(tr.qpos[0], np.float64), np.asarray(tr.phase[0], int)
    rec = Recording(qpos, phase, swing, swing % 2, ep.env.dt)
    stats = jax.tree.map(lambda a: a[0], s.stats)
    return outcome(ep, stats, s.fault[0]), rec, {"mjx_s": wall}


def _sensed(d: mujoco.MjData) -> E.Sensed:
    f = jnp.float32
    return E.Sensed(jnp.asarray(d.qpos, f), jnp.asarray(d.qvel, f), jnp.asarray(d.site_xpos, f))


def run_c(
    ep: Episode, until_done: bool = False, solver: tuple[int, int] | None = None
) -> tuple[Outcome, Recording, dict[str, float]]:
    """The episode in MuJoCo C: the same controller and success test, every step of it
    jitted around ``mujoco.mj_step`` (float64 physics, float32 control as in
    :func:`brachx.control.brachiation.c_episode`); stops early at a fault, and with
    ``until_done`` once the episode has ended (its metrics are frozen from then on).

    ``solver`` (Newton iterations, line-search iterations) replaces the model's own (the
    MJX budget, :class:`~brachx.robot.config.RobotConfig`) in C only, e.g. MuJoCo's defaults
    :data:`C_DEFAULT_SOLVER` for a converged reference; C stops at ``opt.tolerance`` early."""
    env, m = ep.env, ep.m
    if solver is not None:
        m = copy.copy(m)
        m.opt.iterations, m.opt.ls_iterations = (int(v) for v in solver)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(
        E.start_qpos(env.lay, env.qpos_template, jnp.asarray(ep.q0, jnp.float32))
    )
    mujoco.mj_forward(m, d)
    pp = jax.tree.map(lambda a: a[0], ep.params)

    @jax.jit
    def command(state, pp, gains):
        return env.command(gains, state, ep.policy(pp, env.observe(state), state.ctrl))

    advance = jax.jit(env.advance)
    state = env.start(_sensed(d), br.sites_and_bars(m)[1])  # the episode's own bars
    qs, marks = [], []
    t0 = time.perf_counter()
    for _ in range(ep.n_steps):
        ctrl, cs = command(state, pp, ep.gains)
        d.ctrl[:] = np.asarray(ctrl, np.float64)
        mujoco.mj_step(m, d)
        state = advance(state, ctrl, cs, _sensed(d))
        qs.append(d.qpos.copy())
        marks.append((cs.phase, cs.swing, cs.holding))
        if bool(state.fault) or (until_done and bool(state.done)):
            break
    wall = time.perf_counter() - t0
    state = E.finalize(state)
    ph, sw, ho = (np.asarray(jnp.stack(c), int) for c in zip(*marks, strict=True))
    rec = Recording(np.array(qs), ph, sw, ho, float(m.opt.timestep))
    return outcome(ep, state.stats, state.fault), rec, {"c_s": wall}
