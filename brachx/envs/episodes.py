"""What the full-model episodes of a job share: the bar row, the success test, the controller
gains and the grasp controller, built once from the job's config, and the perturbed robots
of one evaluation cell.

The eval, Table 1 and fine-tune jobs (``configs/eval.py`` and the configs derived from it)
read these fields: ``swings``, ``bar_count``, ``contact_timeconst``, ``kp``, ``kd``,
``feedforward``, ``hold_kp``, ``hold_time``, ``secure_offset``, ``secure_time``,
``secure_wait``, ``regrasp_open``, ``regrasp_tries``, ``trigger_radius``,
``trigger_window``, ``release_tilt_deg``, ``check_time``, ``fall_distance``, ``max_slip``
and ``max_slip_roll``.  Their defaults are :class:`~brachx.robot.config.RobotConfig`'s,
:class:`~brachx.envs.brachiation.EnvSpec`'s and
:func:`~brachx.control.brachiation.default_gains`'s."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from brachx.control import brachiation as br
from brachx.envs.brachiation import BrachiationEnv, EnvSpec, robot_batch
from brachx.robot import mjcf
from brachx.robot.batch import perturbed_fields, varying_fields
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.perturb import sample_robots

# The hand-bar contact time constant of every run made before it was a config field [s].
LEGACY_CONTACT_TIMECONST = 0.01


@dataclasses.dataclass
class Cell:
    """The perturbed robots of one evaluation cell, batched."""

    cfgs: list[RobotConfig]
    q0: np.ndarray  # (n, 2) start angles [rad]
    mx: mjx.Model  # the batch (leading axis n on the perturbed fields)
    axes: mjx.Model  # its vmap in_axes
    env: BrachiationEnv


class EpisodeSetup:
    """The environment settings of a job; one :class:`BrachiationEnv` serves all its cells."""

    def __init__(self, base: RobotConfig, spec: EnvSpec, gains: br.Gains, grasp_fn: Callable):
        self.base, self.spec, self.gains, self.grasp_fn = base, spec.validate(), gains, grasp_fn
        self.always = perturbed_fields(base)  # one batch layout for every perturbation size
        self._env: BrachiationEnv | None = None
        self._course_envs: dict[int, BrachiationEnv] = {}
        self._course_always: dict[int, tuple[str, ...]] = {}

    @classmethod
    def from_config(cls, config: Any, grasp_fn: Callable) -> EpisodeSetup:
        """The setup of an eval-style config (fields in the module docstring)."""
        swings = int(config.swings)
        base = default_robot().replace(
            bar_count=max(int(config.bar_count), swings + 3),
            # a run's config written before this field had 10 ms contacts; replayed so
            contact_timeconst=float(config.get("contact_timeconst", LEGACY_CONTACT_TIMECONST)),
        )
        spec = EnvSpec(
            max_swings=swings + 1,
            check_time=float(config.check_time),
            fall_distance=float(config.fall_distance),
            max_slip=float(config.max_slip),
            max_slip_roll=float(config.max_slip_roll),
        )
        gains = br.default_gains(
            elbow_limit=base.elbow_torque_limit, finger_limit=base.finger_torque_limit
        )._replace(
            kp=jnp.float32(config.kp),
            kd=jnp.float32(config.kd),
            feedforward=jnp.float32(config.feedforward),
            hold_kp=jnp.float32(config.hold_kp),
            hold_time=jnp.float32(config.hold_time),
            secure_offset=jnp.float32(config.secure_offset),
            secure_time=jnp.float32(config.secure_time),
            secure_wait=jnp.float32(config.secure_wait),
            regrasp_open=jnp.float32(config.regrasp_open),
            regrasp_tries=jnp.float32(config.regrasp_tries),
            roll_kp=jnp.float32(config.roll_kp),
            roll_kd=jnp.float32(config.roll_kd),
            # a run's config written before this field: no dead band, as it ran
            roll_deadband=jnp.float32(config.get("roll_deadband", br.ROLL_DEADBAND)),
            trigger_radius=jnp.float32(config.trigger_radius),
            # a run's config written before this field: armed from the start, as it ran
            trigger_window=jnp.float32(config.get("trigger_window", br.TRIGGER_WINDOW)),
            release_tilt=jnp.float32(math.radians(float(config.release_tilt_deg))),
        )
        return cls(base, spec, gains, grasp_fn)

    def env(self, m0: mujoco.MjModel) -> BrachiationEnv:
        """The environment (built on the first call, from any robot of the row)."""
        if self._env is None:
            self._env = BrachiationEnv(m0, self.spec, self.grasp_fn, cfg=self.base)
        return self._env

    def cell(self, n: int, scale: float, seed: int, angles_only: bool = False) -> Cell:
        """``n`` robots and starts drawn at ``scale`` x the paper's ranges with ``seed``
        (:func:`brachx.robot.perturb.sample_robots`), each with its old bar seated."""
        cfgs, q0, _ = sample_robots(n, scale, seed, self.base, angles_only=angles_only)
        mx, axes, m0 = robot_batch(cfgs, self.always, q0)
        return Cell(cfgs, q0, mx, axes, self.env(m0))

    def course_fields(self, courses: np.ndarray) -> tuple[str, ...]:
        """The batch layout of robots on courses of ``courses.shape[1]`` bars: what the robots
        perturb plus what differs between courses (bar, floor and camera places, the model's
        extent), from a probe batch; one per bar count, so every such cell shares a layout."""
        n_bars = int(courses.shape[1])
        if n_bars not in self._course_always:
            probe, _, _ = sample_robots(4, 1.0, 12345, self.base)
            bars = courses[np.arange(4) % len(courses)].copy()
            bars[:, 2:, 0] += 1e-3 * np.arange(4)[:, None]  # the handholds differ in any batch
            models = [mjcf.build_full_model(c, b) for c, b in zip(probe, bars, strict=True)]
            found = set(varying_fields(models)) | set(self.always)
            self._course_always[n_bars] = tuple(sorted(found))
        return self._course_always[n_bars]

    def course_env(self, m0: mujoco.MjModel) -> BrachiationEnv:
        """The environment of courses with ``m0``'s number of bars (built once per count; it
        reads each episode's bars from the episode's model)."""
        n_bars = len(br.bar_geoms(m0))
        if n_bars not in self._course_envs:
            self._course_envs[n_bars] = BrachiationEnv(m0, self.spec, self.grasp_fn, cfg=self.base)
        return self._course_envs[n_bars]

    def course_cell(
        self, courses: np.ndarray, scale: float, seed: int, angles_only: bool = False
    ) -> Cell:
        """One episode per course of ``courses`` (n, B, 2), robots and starts drawn as in
        :meth:`cell`; every cell of B bars shares one batch layout (one compiled rollout)."""
        n = int(courses.shape[0])
        cfgs, q0, _ = sample_robots(n, scale, seed, self.base, angles_only=angles_only)
        mx, axes, m0 = robot_batch(cfgs, self.course_fields(courses), q0, courses)
        return Cell(cfgs, q0, mx, axes, self.course_env(m0))
