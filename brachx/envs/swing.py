"""The swing environment GAIL trains in: a pool of perturbed MJX swing models and one rollout.

Shapes (one environment; ``jax.vmap`` for batches)::

    obs   (5,)  [t, q1, q2, dq1, dq2]  t since the swing began [s], rad, rad/s
          (5+4,) with the robot context appended: [..., l1, l2 [m], m1, m2 [kg]]
    tau   (1,)  elbow torque [N m], clipped to +-torque_limit before it is applied
    x0    (4,)  initial [q1, q2, dq1, dq2]

The environment is the fast 2-DOF swing model (:mod:`brachx.robot.swing_model`) with
its timestep raised from 2 ms to ``sim_dt`` (implicitfast integrator; see
docs/gail.md for the accuracy check) and the torque held for ``substeps``
simulation steps (control period ``substeps * sim_dt``).

Course swings (the conditioned policy's training): a pool built with a
:class:`brachx.robot.course.CourseSpec` gives each robot its own swing of a course
(:func:`brachx.robot.course.draw_swings`): its start posture and its target bar's offset
``bar`` (dx, dz) from the holding bar, which a policy with bar inputs reads after the robot
context (:data:`INPUT_NAMES`, :func:`pool_inputs`); without one every robot swings along
the row (target one ``spacing`` ahead at the same height).

Perturbed robots: building and compiling an MjModel costs about 40 ms, so a
:class:`RobotPool` of P robots (link masses x U(1 - r_m, 1 + r_m), link
lengths + U(-r_l, r_l)) is built once per training run and stacked with
:func:`brachx.robot.batch.batched_mjx_model`.  Every epoch draws which pool robots
the N environments use and fresh initial angles (+ U(-r_a, r_a) on the start
posture of that robot); both are traced inputs of the compiled rollout, so
nothing recompiles.  Robot 0 of every pool is the nominal robot.

Swing success in the training model (:func:`swing_metrics`): the grasp point
of hand B (site ``grasp_b``, x-z plane) comes within ``success_radius`` of the
target bar axis with a speed below ``success_speed`` at some control step of
the window ``t >= T - success_early`` (the rollout runs to ``horizon``; :func:`catches`).

:func:`rollout` scans :func:`control_step` (one control period) from :func:`initial_data`;
:class:`brachx.envs.brax_env.SwingBraxEnv` steps the same functions one at a time.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from brachx.robot import course, mjcf, servo, sim, swing_model
from brachx.robot.batch import batched_mjx_model, take
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.perturb import (
    PAPER_RANGES,
    Perturbation,
    Ranges,
    perturbed_robot,
    sample_perturbations,
)
from brachx.robot.sim import make_data

OBS_DIM = 5  # [t, q1, q2, dq1, dq2]
# Robot context (beyond the paper's input): what PD's per-robot plan knows and a policy over
# [t, q, dq] cannot.  The target bar sits at a fixed spacing, so with link lengths +-3 cm the
# goal posture differs from robot to robot by more than the catch tolerates (docs/gail.md).
# Holding frame: link 1 is the holding hand's link (see :func:`holding_context`).
CONTEXT_NAMES = ("l1", "l2", "m1", "m2")  # link lengths [m], link masses [kg] (RobotConfig)
CONTEXT_DIM = len(CONTEXT_NAMES)
# The target bar's offset from the holding bar [m], the inputs of a policy conditioned on the
# next bar (after the robot context).
BAR_NAMES = ("bar_dx", "bar_dz")
INPUT_NAMES = CONTEXT_NAMES + BAR_NAMES  # every input a policy may append, in this order


def robot_context(cfg: RobotConfig) -> np.ndarray:
    """(4,) [link_length1, link_length2 [m], link_mass1, link_mass2 [kg]] of ``cfg``."""
    return np.array(
        [cfg.link_length1, cfg.link_length2, cfg.link_mass1, cfg.link_mass2], np.float32
    )


def holding_context(context: jax.Array, holding: jax.Array) -> jax.Array:
    """``context`` (..., 4) in the holding frame: links swapped while hand B (1) holds."""
    swapped = context[..., jnp.array([1, 0, 3, 2])]
    return jnp.where(jnp.asarray(holding) == 1, swapped, context)


@dataclasses.dataclass(frozen=True)
class EnvSettings:
    """Static settings of the training environment (mirrors part of ``configs/gail.py``)."""

    sim_dt: float = 0.004  # MJX timestep of the training model [s]
    substeps: int = 2  # simulation steps per control step [-]
    horizon: float = 1.0  # rollout length: the swing T plus a window to arrive [s]
    swing_time: float = 0.8  # T of the expert swing [s]
    torque_limit: float = 12.0  # safety clip of the elbow torque [N m]
    success_radius: float = 0.10  # hand-to-bar distance for a catch (grasp trigger) [m]
    success_speed: float = 0.5  # hand speed below which a catch counts [m/s]
    success_early: float = 0.2  # the catch window opens at T - success_early [s]

    @property
    def control_dt(self) -> float:
        """Control period [s]."""
        return self.sim_dt * self.substeps

    @property
    def num_steps(self) -> int:
        """Control steps per rollout [-]."""
        return int(round(self.horizon / self.control_dt))


class RobotPool(NamedTuple):
    """P perturbed robots stacked for one vmap (built by :func:`build_pool`)."""

    mx: mjx.Model  # batched fields carry a leading P axis
    in_axes: mjx.Model  # vmap axes of ``mx`` (0 for batched fields, None for shared)
    q_start: jax.Array  # (P, 2) start posture of each robot [rad]
    magnitude: jax.Array  # (P,) max |normalised perturbation| of mass and length, in [0, 1]
    mass_scale: np.ndarray  # (P, 2) [-]
    length_offset: np.ndarray  # (P, 2) [m]
    context: jax.Array  # (P, 4) robot context, :func:`robot_context` of each robot
    bar: jax.Array  # (P, 2) offset (dx, dz) of each robot's target bar from its holding bar [m]
    hand_site: int  # site id of grasp_b
    target_xz: jax.Array  # (P, 2) each robot's target bar axis (x, z) [m]
    build_s: float  # wall time of the build [s]


def build_pool(
    size: int,
    seed: int,
    sim_dt: float,
    ranges: Ranges = PAPER_RANGES,
    base: RobotConfig | None = None,
    swings: course.CourseSpec | None = None,
) -> RobotPool:
    """Build ``size`` perturbed swing models (robot 0 nominal), timestep ``sim_dt``; link masses
    and lengths perturbed over ``ranges`` (its angle range is drawn per epoch, not here).
    With ``swings``, each robot swings its own swing of a course drawn from that distribution
    (:func:`brachx.robot.course.draw_swings`, ``seed`` again); else along the row."""
    pert = sample_perturbations(jax.random.key(seed), size, ranges)
    pert = Perturbation(
        mass_scale=np.concatenate([np.ones((1, 2)), pert.mass_scale[1:]]),
        length_offset=np.concatenate([np.zeros((1, 2)), pert.length_offset[1:]]),
        angle_offset=np.zeros((size, 2)),
    )
    if swings is None:
        return pool_of(pert, sim_dt, ranges, base)
    base = base or default_robot()
    cfgs = [perturbed_robot(base, pert, i) for i in range(size)]
    lengths = np.array([[c.link_length1, c.link_length2] for c in cfgs])
    first = np.array([mjcf.start_posture(c) for c in cfgs], np.float64)
    drawn = course.draw_swings(swings, lengths, first, seed, cfg=base)
    return pool_of(pert, sim_dt, ranges, base, drawn.start, drawn.bar)


def pool_of(
    pert: Perturbation,
    sim_dt: float,
    ranges: Ranges = PAPER_RANGES,
    base: RobotConfig | None = None,
    q_start: np.ndarray | None = None,
    bar: np.ndarray | None = None,
) -> RobotPool:
    """The swing models of the perturbations ``pert``; ``ranges`` normalise the perturbation
    magnitudes (the curriculum's scale).  Robot i starts at ``q_start[i]`` (P, 2) [rad]
    (None: its start posture + its angle offset) and swings to the bar ``bar[i]`` (P, 2) [m]
    from its holding bar (None: the row's next bar, ``spacing`` ahead at the same height)."""
    t0 = time.perf_counter()
    base = base or default_robot()
    size = pert.mass_scale.shape[0]
    models, starts, context = [], [], []
    for i in range(size):
        cfg = perturbed_robot(base, pert, i)
        context.append(robot_context(cfg))
        # The swinging hand on its servoed wrist, as in the full model.
        m = swing_model.build_swing_model(cfg, hand_b="servo")
        m.opt.timestep = sim_dt
        models.append(m)
        starts.append(np.asarray(mjcf.start_posture(cfg)) + pert.angle_offset[i])
    q_start = np.asarray(starts) if q_start is None else np.asarray(q_start, np.float64)
    bar = np.tile([base.spacing, 0.0], (size, 1)) if bar is None else np.asarray(bar, np.float64)
    mx, in_axes = batched_mjx_model(models)
    norm = np.concatenate(
        [
            np.abs(pert.mass_scale - 1.0) / max(ranges.mass, 1e-12),
            np.abs(pert.length_offset) / max(ranges.length, 1e-12),
        ],
        axis=1,
    )
    return RobotPool(
        mx=mx,
        in_axes=in_axes,
        q_start=jnp.asarray(q_start, jnp.float32),
        magnitude=jnp.asarray(norm.max(axis=1), jnp.float32),
        mass_scale=pert.mass_scale,
        length_offset=pert.length_offset,
        context=jnp.asarray(np.stack(context), jnp.float32),
        bar=jnp.asarray(bar, jnp.float32),
        hand_site=int(models[0].site("grasp_b").id),
        target_xz=jnp.asarray(bar + [0.0, base.bar_height], jnp.float32),
        build_s=time.perf_counter() - t0,
    )


def pool_inputs(pool: RobotPool, idx: jax.Array, n: int) -> jax.Array:
    """(len(idx), n) the first ``n`` of :data:`INPUT_NAMES` for robots ``idx`` of ``pool``:
    nothing (0), the robot context (4), or the context and the target bar's offset (6)."""
    return jnp.concatenate([pool.context[idx], pool.bar[idx]], axis=-1)[:, :n]


def select(pool: RobotPool, idx: jax.Array) -> mjx.Model:
    """The batched model of robots ``idx`` (N,) of the pool (traced gather; same in_axes)."""
    return take(pool.mx, pool.in_axes, idx)


def sample_starts(
    key: jax.Array, pool: RobotPool, n: int, scale: jax.Array, angle_range: float
) -> tuple[jax.Array, jax.Array]:
    """(robot indices (n,), x0 (n, 4)) for one epoch.

    ``scale`` in (0, 1] (traced) shrinks the perturbations (curriculum): only
    robots with ``magnitude <= scale`` are drawn (robot 0 always qualifies) and
    the initial angles are perturbed by ``scale * angle_range`` [rad].
    """
    k_idx, k_ang = jax.random.split(key)
    ok = (pool.magnitude <= scale + 1e-6) | (jnp.arange(pool.magnitude.shape[0]) == 0)
    idx = jax.random.categorical(k_idx, jnp.where(ok, 0.0, -jnp.inf), shape=(n,))
    return idx, start_states(k_ang, pool.q_start[idx], scale, angle_range)


def start_states(
    key: jax.Array, q_start: jax.Array, scale: jax.Array, angle_range: float
) -> jax.Array:
    """x0 (..., 4) at rest from the start postures ``q_start`` (..., 2) [rad], each angle
    + ``scale * angle_range`` x U(-1, 1) [rad] (one draw of ``key`` for all of them)."""
    u = jax.random.uniform(key, q_start.shape, minval=-1.0, maxval=1.0)
    q0 = q_start + scale * angle_range * u
    return jnp.concatenate([q0, jnp.zeros_like(q0)], axis=-1)


def initial_data(mx: mjx.Model, x0: jax.Array, kinematics_only: bool = False) -> mjx.Data:
    """The swing model's data at x0 (4,) [q1, q2, dq1, dq2], hand B upright, time 0.

    ``kinematics_only``: poses only (:func:`brachx.robot.sim.make_data`), for a state whose
    next use is ``mjx.step``; the rollout after it is the same to the bit.
    """
    return make_data(mx, *servo.full_state(mx.nq, x0[:2], x0[2:]), kinematics_only=kinematics_only)


def observation(d: mjx.Data, t: jax.Array, context: jax.Array) -> jax.Array:
    """obs (5 + C,) [t, q1, q2, dq1, dq2, *context] of ``d`` at ``t`` since the swing began [s]."""
    x = jnp.concatenate([jnp.asarray(t)[None], d.qpos[:2], d.qvel[:2]]).astype(jnp.float32)
    return jnp.concatenate([x, context])


def control_step(
    mx: mjx.Model, d: mjx.Data, action: jax.Array, s: EnvSettings
) -> tuple[mjx.Data, jax.Array, jax.Array]:
    """One control period: the elbow torque ``action`` (1,) [N m], clipped to the torque
    limit, held for ``s.substeps`` simulation steps.  Returns (data after it, the applied
    torque (1,), its work |tau dq2| dt [J])."""
    tau = jnp.clip(action, -s.torque_limit, s.torque_limit)

    def sub(d, _):
        # The elbow torque is held over the control step; the wrist servo (servo
        # model) runs at the simulation rate, as in the full model.
        d = d.replace(ctrl=servo.controls(d.qpos, d.qvel, tau, d.time).astype(d.ctrl.dtype))
        d = sim.step(mx, d)
        return d, jnp.abs(d.qvel[1])

    d, dq2 = jax.lax.scan(sub, d, None, length=s.substeps)
    return d, tau, jnp.abs(tau[0]) * jnp.sum(dq2) * s.sim_dt


def grasp_xz(d: mjx.Data, hand_site: int) -> jax.Array:
    """(2,) x-z of the grasp point ``hand_site`` (grasp_b) in ``d`` [m]."""
    return d.site_xpos[hand_site][jnp.array([0, 2])]


def rollout(
    mx: mjx.Model,
    x0: jax.Array,
    act: Any,
    noise: jax.Array,
    s: EnvSettings,
    hand_site: int,
    context: jax.Array | None = None,
) -> dict[str, jax.Array]:
    """One swing of one robot under ``act(obs (D,), noise (1,)) -> a (1,)`` (pure; vmap it).

    ``noise`` (num_steps, 1) is handed to ``act`` step by step (exploration).
    ``context`` (C,) (e.g. :func:`robot_context`) is appended to every obs: D = 5 + C.
    Returns, per control step k = 0..num_steps-1 (obs at the start of the step):
    ``obs`` (S, D), ``action`` (S, 1) unclipped, ``torque`` (S, 1) applied,
    ``hand`` (S, 2) grasp-point x-z after the step [m], ``work`` (S,) |tau dq2| dt [J],
    ``hand0`` (2,) grasp-point x-z at the start, ``finite`` () no NaN anywhere.
    """
    d0 = initial_data(mx, x0, kinematics_only=True)  # the scan's mjx.step does the rest
    dt = s.control_dt
    ctx = jnp.zeros((0,), jnp.float32) if context is None else jnp.asarray(context, jnp.float32)

    def body(d: mjx.Data, xs):
        k, eps = xs
        obs = observation(d, k * dt, ctx)
        a = act(obs, eps)
        d, tau, work = control_step(mx, d, a, s)
        return d, {
            "obs": obs,
            "action": a,
            "torque": tau,
            "hand": grasp_xz(d, hand_site),
            "work": work,
        }

    steps = jnp.arange(s.num_steps, dtype=jnp.float32)
    d_end, rec = jax.lax.scan(body, d0, (steps, noise))
    finite = jnp.all(jnp.isfinite(d_end.qpos)) & jnp.all(jnp.isfinite(rec["obs"]))
    return rec | {"finite": finite, "hand0": grasp_xz(d0, hand_site)}


def hand_kinematics(
    hand: jax.Array, hand0: jax.Array, target_xz: jax.Array, dt: float
) -> tuple[jax.Array, jax.Array]:
    """Distance to the bar (S,) [m] and speed (S,) [m/s] of hand positions (S, 2)."""
    dist = jnp.linalg.norm(hand - target_xz, axis=-1)
    prev = jnp.concatenate([hand0[None], hand[:-1]], axis=0)
    speed = jnp.linalg.norm(hand - prev, axis=-1) / dt
    return dist, speed


def catch_window(t_after: jax.Array, s: EnvSettings) -> jax.Array:
    """Whether a control step ending ``t_after`` into the swing [s] is in the catch window."""
    return t_after >= s.swing_time - s.success_early


def catches(dist: jax.Array, speed: jax.Array, t_after: jax.Array, s: EnvSettings) -> jax.Array:
    """The success rule of one control step: in the catch window, the grasp point within
    ``success_radius`` of the bar axis [m] and slower than ``success_speed`` [m/s]."""
    return catch_window(t_after, s) & (dist < s.success_radius) & (speed < s.success_speed)


def swing_metrics(
    rec: dict[str, jax.Array], target_xz: jax.Array, s: EnvSettings
) -> dict[str, jax.Array]:
    """Success, closest approach [m], catch time [s] and energy [J] of one :func:`rollout`."""
    dist, speed = hand_kinematics(rec["hand"], rec["hand0"], target_xz, s.control_dt)
    t_after = (jnp.arange(dist.shape[0]) + 1) * s.control_dt
    window = catch_window(t_after, s)
    caught = catches(dist, speed, t_after, s)
    first = jnp.argmax(caught)
    return {
        "success": jnp.any(caught) & rec["finite"],
        "min_dist": jnp.min(jnp.where(window, dist, jnp.inf)),
        "catch_time": jnp.where(jnp.any(caught), t_after[first], jnp.nan),
        "energy": jnp.sum(rec["work"]),
        "energy_to_catch": jnp.where(
            jnp.any(caught),
            jnp.sum(jnp.where(jnp.arange(dist.shape[0]) <= first, rec["work"], 0.0)),
            jnp.sum(rec["work"]),
        ),
    }
