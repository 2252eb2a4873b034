"""Robot and world settings that define the MJCF (static Python configuration).

Every field has a unit in its comment.  :func:`validate` checks ranges and the
geometric feasibility of the bar row, and names the bad field and value.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

# The paper quotes about 1.1 kg for each link together with its hand [kg].
PAPER_LINK_PLUS_HAND_MASS = 1.1


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field and value."""


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Settings of the brachiator and its bar row (SI units throughout)."""

    # --- links -------------------------------------------------------------
    link_length1: float = 0.30  # pivot (hand A grasp axis) to elbow axis [m]
    link_length2: float = 0.30  # elbow axis to hand B grasp axis [m]
    link_mass1: float = 0.4555  # link 1 without its hand; + hand = 1.1 kg [kg]
    link_mass2: float = 0.4555  # link 2 without its hand [kg]
    link_radius: float = 0.02  # visual capsule radius and rod inertia [m]
    elbow_torque_limit: float = 12.0  # elbow motor saturation [N m]
    elbow_range_deg: float = 160.0  # symmetric elbow limit [deg]
    elbow_damping: float = 0.01  # elbow viscous damping [N m s/rad]
    wrist_damping: float = 0.005  # passive wrist ("shoulder") damping [N m s/rad]
    wrist_torque_limit: float = 4.0  # wrist servo saturation [N m]
    # --- hands ---------------------------------------------------------------
    finger_torque_limit: float = 1.2  # per finger joint [N m]
    finger_damping: float = 0.05  # finger joint damping [N m s/rad]
    finger_armature: float = 2e-4  # reflected rotor inertia per finger joint [kg m^2]
    hand_friction: float = 1.2  # sliding friction, hand geoms on bars [-]
    # Time constant of the hand-bar contacts (MJCF solref); the shortest MuJoCo allows is
    # 2 x timestep.  MuJoCo's constraints leave out the J'(q) qdot term of a contact
    # point's acceleration, which is zero for the hand at the root of the tree (hand A) but
    # about omega^2 l for a hand at the end of the swinging arm (hand B); the contact's
    # velocity feedback, 2 / timeconst, is what pulls that error back, so a hand B grip
    # creeps round its bar about timeconst / 2 x omega^2 l per second (docs/model.md).
    contact_timeconst: float = 0.004  # [s]
    grasp_radius: float = 0.02  # bar radius the hand's grasp point is designed for [m]
    # --- bars ----------------------------------------------------------------
    bar_radius: float = 0.02  # [m]
    bar_spacing: float = 0.0  # centre to centre [m]; 0 = sqrt(l1^2 + l2^2)
    bar_count: int = 6  # number of bars in the row [-]
    bar_height: float = 1.6  # bar axis height above the floor [m]
    bar_half_length: float = 0.12  # along y [m]
    first_bar: int = 1  # index of the bar that hand A holds at the start [-]
    # --- simulation ------------------------------------------------------------
    timestep: float = 0.002  # [s]
    solver_iterations: int = 4  # Newton iterations [-]
    ls_iterations: int = 8  # line-search iterations [-]
    max_geom_pairs: int = 12  # MJX: nearest candidate pairs per collision type [-]
    max_contact_points: int = 24  # MJX: nearest contacts per collision type [-]

    @property
    def spacing(self) -> float:
        """Bar spacing actually used [m]."""
        if self.bar_spacing > 0:
            return self.bar_spacing
        return math.hypot(self.link_length1, self.link_length2)

    def replace(self, **changes: Any) -> RobotConfig:
        """Copy with ``changes``, validated."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ConfigError(f"unknown RobotConfig field(s): {sorted(unknown)}")
        return validate(dataclasses.replace(self, **changes))


_POSITIVE = (
    "link_length1",
    "link_length2",
    "link_mass1",
    "link_mass2",
    "link_radius",
    "elbow_torque_limit",
    "elbow_range_deg",
    "wrist_torque_limit",
    "finger_torque_limit",
    "finger_armature",
    "hand_friction",
    "contact_timeconst",
    "grasp_radius",
    "bar_radius",
    "bar_height",
    "bar_half_length",
    "timestep",
)
_NON_NEGATIVE = ("elbow_damping", "wrist_damping", "finger_damping", "bar_spacing")
_POSITIVE_INT = ("bar_count", "solver_iterations", "ls_iterations")


def validate(cfg: RobotConfig) -> RobotConfig:
    """Return ``cfg`` if valid, else raise :class:`ConfigError` naming the field."""
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if f.type == "int":
            if not isinstance(v, int) or isinstance(v, bool):
                raise ConfigError(f"RobotConfig.{f.name} must be an int, got {v!r}")
        elif not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise ConfigError(f"RobotConfig.{f.name} must be a finite number, got {v!r}")
    for name in _POSITIVE:
        if getattr(cfg, name) <= 0:
            raise ConfigError(f"RobotConfig.{name} must be > 0, got {getattr(cfg, name)!r}")
    for name in _NON_NEGATIVE:
        if getattr(cfg, name) < 0:
            raise ConfigError(f"RobotConfig.{name} must be >= 0, got {getattr(cfg, name)!r}")
    for name in _POSITIVE_INT:
        if getattr(cfg, name) < 1:
            raise ConfigError(f"RobotConfig.{name} must be >= 1, got {getattr(cfg, name)!r}")
    if cfg.bar_count < 3:
        raise ConfigError(f"RobotConfig.bar_count must be >= 3 for one swing, got {cfg.bar_count}")
    if not 0 < cfg.first_bar < cfg.bar_count - 1:
        raise ConfigError(
            f"RobotConfig.first_bar must lie in [1, bar_count - 2] = [1, {cfg.bar_count - 2}]"
            f" so that both hands start on bars, got {cfg.first_bar}"
        )
    if cfg.elbow_range_deg >= 180:
        raise ConfigError(f"RobotConfig.elbow_range_deg must be < 180, got {cfg.elbow_range_deg}")
    if cfg.grasp_radius > 0.035:
        raise ConfigError(
            f"RobotConfig.grasp_radius={cfg.grasp_radius} m is too thick (max 0.035 m)"
        )
    if cfg.bar_radius > 0.035:
        raise ConfigError(
            f"RobotConfig.bar_radius={cfg.bar_radius} m is too thick for the hand to wrap"
            " (max 0.035 m)"
        )
    reach = cfg.link_length1 + cfg.link_length2
    if cfg.spacing >= reach:
        raise ConfigError(
            f"RobotConfig.bar_spacing={cfg.spacing:.4f} m is beyond the robot's reach"
            f" (link_length1 + link_length2 = {reach:.4f} m)"
        )
    if cfg.spacing <= abs(cfg.link_length1 - cfg.link_length2) or cfg.spacing < 4 * cfg.bar_radius:
        raise ConfigError(f"RobotConfig.bar_spacing={cfg.spacing:.4f} m is too short")
    if cfg.bar_height <= reach + 0.3:
        raise ConfigError(
            f"RobotConfig.bar_height={cfg.bar_height} m must exceed the hanging robot's"
            f" length {reach + 0.3:.2f} m"
        )
    if cfg.timestep > 0.01:
        raise ConfigError(f"RobotConfig.timestep={cfg.timestep} s is too large (max 0.01 s)")
    if cfg.contact_timeconst < 2 * cfg.timestep - 1e-12:
        raise ConfigError(
            f"RobotConfig.contact_timeconst={cfg.contact_timeconst} s is below 2 x timestep"
            f" = {2 * cfg.timestep:g} s, which MuJoCo would silently raise it to"
        )
    return cfg


def default_robot() -> RobotConfig:
    """The paper's robot: equal 0.30 m links, 1.1 kg per link with hand."""
    return validate(RobotConfig())
