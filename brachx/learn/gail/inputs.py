"""What a GAIL run trains on: the expert (state, torque) pairs with their normalisation, the
pool of perturbed robots, and where the expert dataset lives.

:func:`expert_pairs` flattens every converged expert trajectory of
:mod:`brachx.datasets.experts` into 2 ms (state, torque) rows, optionally with the robot's
context appended (``robot_inputs``); :func:`build_pool` draws the run's robots;
:func:`experts_path` resolves a config's dataset.  The trainer
(:mod:`brachx.learn.gail.train`) and the job (:mod:`brachx.jobs.gail`) build on these.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from brachx.datasets import experts
from brachx.envs import swing as swing_env
from brachx.envs.swing import RobotPool
from brachx.learn.gail.networks import STD_FLOOR, TORQUE_SCALE_FLOOR
from brachx.learn.gail.settings import Settings
from brachx.robot.course import CourseSpec
from brachx.robot.perturb import PAPER_RANGES


class ExpertPairs(NamedTuple):
    """Expert (state, torque) pairs and the normalisation derived from them."""

    obs: jax.Array  # (E, D)
    torque: jax.Array  # (E, 1) [N m]
    obs_mean: jax.Array  # (D,)
    obs_std: jax.Array  # (D,)
    torque_scale: float  # [N m]


def expert_pairs(
    data: experts.ExpertData, robot_inputs: bool = False, bar_inputs: bool = False
) -> ExpertPairs:
    """Every (state, torque) pair of every converged expert trajectory (2 ms rows).

    ``robot_inputs``: each state gets its robot's context [l1, l2, m1, m2]
    (``link_length``, ``link_mass`` of the dataset) appended, D = 9; else D = 5.
    ``bar_inputs`` (with ``robot_inputs``): then its target bar's offset [dx, dz]
    (``bar_offset``), D = 11.
    """
    states = np.asarray(data.states[:, :-1], np.float64)  # (K, S, 5)
    a = data.arrays
    parts = [a["link_length"], a["link_mass"]] if robot_inputs else []
    parts += [a["bar_offset"]] if bar_inputs else []
    if parts:
        ctx = np.concatenate(parts, axis=1).astype(np.float64)
        ctx = np.broadcast_to(ctx[:, None, :], (*states.shape[:2], ctx.shape[1]))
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


def build_pool(
    s: Settings,
    range_scale: float | None = None,
    seed: int | None = None,
    swings: CourseSpec | None = None,
) -> RobotPool:
    """The run's pool of perturbed robots; with ``range_scale``, the paper's ranges x that;
    with ``swings``, each robot on its own swing of a course of that distribution."""
    ranges = s.ranges if range_scale is None else PAPER_RANGES.scaled(range_scale)
    seed = s.pool_seed if seed is None else seed
    return swing_env.build_pool(s.pool_size, seed, s.sim_dt, ranges, swings=swings)


def course_spec(data: experts.ExpertData) -> CourseSpec | None:
    """The course distribution of a dataset of course experts (``targets="course"``), or
    None for row experts (older files have no ``targets``: row)."""
    c = data.config
    if c.get("targets", "row") != "course":
        return None
    return CourseSpec(1, c["gap_min"], c["gap_max"], c["step_min"], c["step_max"])


def experts_path(config: Any) -> Path:
    """The expert dataset of a gail config: ``experts_path``, or the shipped 1024 experts."""
    p = getattr(config, "experts_path", "")
    return Path(p) if p else experts.SHIPPED_EXPERTS
