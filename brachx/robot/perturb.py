"""Perturbed robots: the paper's perturbation ranges, seeded draws, and the robots they make.

Paper Sec. 4: link masses x U(1 - 0.2, 1 + 0.2), link lengths + U(-3 cm, +3 cm), initial
joint angles (q1, q2) + U(-10 deg, +10 deg).  :data:`PAPER_RANGES` is the one place these
numbers live; every job's ranges default to it and scale it.  The bars stay where the
nominal robot has them (``bar_spacing`` is fixed to the nominal spacing), so the target
posture of a perturbed robot is the inverse kinematics that puts its hand on the next bar.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from brachx.robot import mjcf
from brachx.robot.config import RobotConfig, default_robot


@dataclasses.dataclass(frozen=True)
class Ranges:
    """Half-widths of the uniform perturbations."""

    mass: float = 0.2  # link masses x U(1 - r, 1 + r) [-]
    length: float = 0.03  # link lengths + U(-r, r) [m]
    angle_deg: float = 10.0  # start (q1, q2) + U(-r, r) [deg]

    def scaled(self, scale: float, angles_only: bool = False) -> Ranges:
        """These ranges times ``scale``; with ``angles_only`` the robot is not perturbed."""
        robot = not angles_only
        return Ranges(
            self.mass * scale * robot, self.length * scale * robot, self.angle_deg * scale
        )


PAPER_RANGES = Ranges()  # the paper's ranges (Sec. 4), the experts' and the evaluation's


class Perturbation(NamedTuple):
    """K sampled perturbations (numpy, float64)."""

    mass_scale: np.ndarray  # (K, 2) [-]
    length_offset: np.ndarray  # (K, 2) [m]
    angle_offset: np.ndarray  # (K, 2) [rad]


def sample_perturbations(key: jax.Array, k: int, ranges: Ranges) -> Perturbation:
    """K uniform perturbations from ``key`` (split once per quantity)."""
    k_mass, k_len, k_ang = jax.random.split(key, 3)
    u = lambda kk: np.asarray(jax.random.uniform(kk, (k, 2), jnp.float32, -1.0, 1.0), np.float64)  # noqa: E731
    return Perturbation(
        mass_scale=1.0 + ranges.mass * u(k_mass),
        length_offset=ranges.length * u(k_len),
        angle_offset=math.radians(ranges.angle_deg) * u(k_ang),
    )


def perturbed_robot(base: RobotConfig, p: Perturbation, i: int) -> RobotConfig:
    """RobotConfig of perturbation ``i`` (validated); the bar row keeps the nominal spacing."""
    return base.replace(
        link_mass1=base.link_mass1 * float(p.mass_scale[i, 0]),
        link_mass2=base.link_mass2 * float(p.mass_scale[i, 1]),
        link_length1=base.link_length1 + float(p.length_offset[i, 0]),
        link_length2=base.link_length2 + float(p.length_offset[i, 1]),
        bar_spacing=base.spacing,
    )


def swapped(cfg: RobotConfig) -> RobotConfig:
    """The robot seen from hand B: link 2 becomes the first link (hand B holding)."""
    return cfg.replace(
        link_length1=cfg.link_length2,
        link_length2=cfg.link_length1,
        link_mass1=cfg.link_mass2,
        link_mass2=cfg.link_mass1,
    )


def start_angles(cfg: RobotConfig, angle_offset: np.ndarray | None = None) -> np.ndarray:
    """(2,) start (q1, q2) [rad]: the robot's start posture plus ``angle_offset``."""
    q0 = np.asarray(mjcf.start_posture(cfg), np.float64)
    return q0 + (0.0 if angle_offset is None else np.asarray(angle_offset))


def sample_robots(
    n: int,
    scale: float,
    seed: int,
    base: RobotConfig | None = None,
    ranges: Ranges = PAPER_RANGES,
    angles_only: bool = False,
) -> tuple[list[RobotConfig], np.ndarray, Perturbation]:
    """n perturbed robots at ``scale`` x ``ranges``, their start angles (n, 2) [rad] and
    the draws; with ``angles_only`` only the start angles are perturbed."""
    if n < 1:
        raise ValueError(f"number of episodes n = {n} must be >= 1")
    if not (scale >= 0 and math.isfinite(scale)):
        raise ValueError(f"perturbation scale = {scale!r} must be finite and >= 0")
    base = base or default_robot()
    pert = sample_perturbations(jax.random.key(seed), n, ranges.scaled(scale, angles_only))
    cfgs = [perturbed_robot(base, pert, i) for i in range(n)]
    q0 = np.stack([start_angles(c, pert.angle_offset[i]) for i, c in enumerate(cfgs)])
    return cfgs, q0, pert
