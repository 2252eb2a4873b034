"""The brachiator MJCF: generated from a :class:`RobotConfig`, compiled by MuJoCo.

Kinematic tree of the full model (38 DOF)::

    world
      hand_a        root_x, root_z (slides), root_rot (hinge): the planar root
        16 finger joints (a_*)
        link1       wrist_a: passive hinge whose axis is hand A's grasp point
          link2     elbow: the actuated joint
            hand_b  wrist_b: hinge at hand B's grasp point
              16 finger joints (b_*)

All hinges turn about world -y (see :mod:`brachx.robot.acrobot` for the sign
convention).  The wrist axes pass through the grasp points, i.e. through the
bar when a hand holds one, so the holding wrist is the paper's passive
shoulder and the hand's grip carries forces only, not the swing's torque.
Hand B is mounted turned by 180 deg about y so that the robot is symmetric
under exchanging the hands.  A bar whose radius differs from ``grasp_radius`` is met with the grasp point
shifted along x so that the palm still just clears the bar.  Keyframe
``start`` is the paper's initial
posture (q1, q2) = (-45 deg, -90 deg) with hand A on bar ``first_bar`` and
hand B on the bar before it.

Only hand geoms collide, and only with bars (contype 2 against conaffinity
2); links, bars and the floor are otherwise visual.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from brachx.robot import course, hand
from brachx.robot.config import RobotConfig, default_robot, validate
from brachx.utils.files import write_text_atomic
from brachx.utils.paths import MJCF_DIR

DEFAULT_MJCF = MJCF_DIR / "brachiator.xml"  # the default robot, generated (see tests)

ROOT_JOINTS = ("root_x", "root_z", "root_rot")
ARM_JOINTS = ("wrist_a", "elbow", "wrist_b")
HANDS = ("a_", "b_")
# Actuator order: elbow, the two wrists, then 16 fingers of hand A and of hand B.
ARM_ACTUATORS = ("elbow", "wrist_a", "wrist_b")


def _f(x: float) -> str:
    return f"{x:.12g}"


def bar_positions(cfg: RobotConfig) -> np.ndarray:
    """(bar_count, 2) bar axis positions (x, z) [m]; bar ``first_bar`` is at x = 0."""
    k = np.arange(cfg.bar_count) - cfg.first_bar
    return np.stack([k * cfg.spacing, np.full(cfg.bar_count, cfg.bar_height)], axis=1)


def start_posture(cfg: RobotConfig) -> tuple[float, float]:
    """(q1, q2) [rad] that puts hand B on the bar before hand A's, level with it.

    For equal links this is the paper's (-45 deg, -90 deg); unequal links
    give the mirror image of :func:`target_posture`.
    """
    q1, q2 = target_posture(cfg)
    return (-q1, -q2)


def target_posture(cfg: RobotConfig) -> tuple[float, float]:
    """(q1, q2) [rad] with hand B on the next bar, level with the pivot (elbow down).

    Solves the planar two-link inverse kinematics for a target at
    (+spacing, 0) relative to the pivot; (+45 deg, +90 deg) for equal links.
    """
    return course.reach_posture(cfg.link_length1, cfg.link_length2, cfg.spacing, 0.0)


def upright_wrist_b(q1: float, q2: float) -> float:
    """wrist_b angle [rad] that keeps hand B upright (as hand A) for arm angles q1, q2."""
    return math.remainder(-math.pi - (q1 + q2), 2 * math.pi)


def _rod_inertia(mass: float, length: float, radius: float) -> str:
    transverse = mass * (3 * radius**2 + length**2) / 12
    return f"{_f(transverse)} {_f(transverse)} {_f(mass * radius**2 / 2)}"


def _finger_actuators(cfg: RobotConfig, prefix: str) -> str:
    lim = cfg.finger_torque_limit
    return "\n".join(
        f'<motor name="{j}" joint="{j}" ctrlrange="{-lim} {lim}" forcerange="{-lim} {lim}"/>'
        for j in hand.finger_joint_names(prefix)
    )


def mjcf_xml(
    cfg: RobotConfig | None = None, bars: np.ndarray | None = None, flight: bool = False
) -> str:
    """MJCF text of the full model for ``cfg`` (validated), on its bar row or on the course
    ``bars`` (B, 2) (checked by :func:`brachx.robot.course.check_course`, with ``flight``
    gaps beyond reach allowed; hand A starts on bar ``first_bar``, the floor and the camera
    span the course)."""
    cfg = validate(cfg or default_robot())
    l1, l2, r = cfg.link_length1, cfg.link_length2, cfg.link_radius
    if bars is None:
        bars = bar_positions(cfg)
        span = (cfg.bar_count - 1) * cfg.spacing
        centre_x = (cfg.bar_count - 1) / 2 * cfg.spacing - cfg.first_bar * cfg.spacing
    else:
        bars = course.check_course(bars, cfg, flight=flight)
        span = float(bars[-1, 0] - bars[0, 0])
        centre_x = float(bars[-1, 0] + bars[0, 0]) / 2
    hl = cfg.bar_half_length
    bar_geoms = "\n".join(
        f'<geom name="bar{k}" class="bar" fromto="{_f(x)} {-hl} {_f(z)} {_f(x)} {hl} {_f(z)}"/>'
        for k, (x, z) in enumerate(bars)
    )
    q1, q2 = start_posture(cfg)
    wb = upright_wrist_b(q1, q2)
    # qpos order follows the tree: root(3), hand A fingers(16), wrist_a, elbow,
    # wrist_b, hand B fingers(16).
    key_qpos = " ".join(["0 0 0"] + ["0"] * hand.HAND_DOF + [_f(q1), _f(q2), _f(wb)])
    key_qpos += " " + " ".join(["0"] * hand.HAND_DOF)
    hand_x, hand_z = bars[cfg.first_bar]
    return f"""<mujoco model="brachx_brachiator">
  <!-- Generated by brachx.robot.mjcf.mjcf_xml from brachx.robot.config.RobotConfig; do not edit by hand. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(cfg.timestep)}" integrator="implicitfast" solver="Newton"
          iterations="{cfg.solver_iterations}" ls_iterations="{cfg.ls_iterations}"
          cone="pyramidal" gravity="0 0 -9.81">
    <flag eulerdamp="disable"/>
  </option>
  <size memory="8M"/>
  <custom>
    <numeric name="max_geom_pairs" data="{cfg.max_geom_pairs}"/>
    <numeric name="max_contact_points" data="{cfg.max_contact_points}"/>
  </custom>
  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>
  <default>
    <default class="finger">
      <joint type="hinge" damping="{_f(cfg.finger_damping)}" armature="{_f(cfg.finger_armature)}"/>
    </default>
    <default class="wrist">
      <joint type="hinge" axis="0 -1 0" damping="{_f(cfg.wrist_damping)}" armature="0.0005"/>
    </default>
    <default class="hand_contact">
      <geom contype="2" conaffinity="0" condim="3" friction="{_f(cfg.hand_friction)} 0.005 0.0001"
            solref="{_f(cfg.contact_timeconst)} 1" solimp="0.95 0.99 0.001" rgba="0.25 0.25 0.28 1"/>
    </default>
    <default class="hand_visual">
      <geom contype="0" conaffinity="0" rgba="0.35 0.35 0.38 1"/>
    </default>
    <default class="link_visual">
      <geom type="capsule" contype="0" conaffinity="0" rgba="0.85 0.45 0.15 1"/>
    </default>
    <default class="bar">
      <geom type="capsule" size="{_f(cfg.bar_radius)}" contype="0" conaffinity="2" condim="3"
            friction="{_f(cfg.hand_friction)} 0.005 0.0001" solref="{_f(cfg.contact_timeconst)} 1"
            solimp="0.95 0.99 0.001" rgba="0.55 0.4 0.25 1"/>
    </default>
  </default>
  <worldbody>
    <light name="sun" pos="0 -2 4" dir="0 0.5 -1" directional="true"/>
    <geom name="floor" type="plane" size="{_f(span + 2)} 1 0.05" pos="{_f(centre_x)} 0 0"
          contype="0" conaffinity="0" rgba="0.8 0.8 0.8 1"/>
    <camera name="side" pos="{_f(centre_x)} {-(span + 1.5):.4g} {_f(cfg.bar_height - 0.35)}"
            xyaxes="1 0 0 0 0 1" fovy="45"/>
    {bar_geoms}
    <body name="hand_a" pos="{_f(hand_x + cfg.grasp_radius - cfg.bar_radius)} 0 {_f(hand_z)}">
      <joint name="root_x" type="slide" axis="1 0 0"/>
      <joint name="root_z" type="slide" axis="0 0 1"/>
      <joint name="root_rot" type="hinge" axis="0 -1 0"/>
      <site name="grasp_a" size="0.006" rgba="1 0 0 1"/>
      {hand.hand_children_xml("a_", cfg.grasp_radius)}
      <body name="link1">
        <joint name="wrist_a" class="wrist"/>
        <inertial pos="0 0 {_f(-l1 / 2)}" mass="{_f(cfg.link_mass1)}"
                  diaginertia="{_rod_inertia(cfg.link_mass1, l1, r)}"/>
        <geom name="link1" class="link_visual" size="{_f(r)}"
              fromto="0 0 {_f(-min(0.11, 0.4 * l1))} 0 0 {_f(-l1)}"/>
        <body name="link2" pos="0 0 {_f(-l1)}">
          <joint name="elbow" type="hinge" axis="0 -1 0" damping="{_f(cfg.elbow_damping)}"
                 range="{_f(-math.radians(cfg.elbow_range_deg))} {_f(math.radians(cfg.elbow_range_deg))}"/>
          <inertial pos="0 0 {_f(-l2 / 2)}" mass="{_f(cfg.link_mass2)}"
                    diaginertia="{_rod_inertia(cfg.link_mass2, l2, r)}"/>
          <geom name="link2" class="link_visual" size="{_f(r)}"
                fromto="0 0 0 0 0 {_f(-l2 + min(0.11, 0.4 * l2))}"/>
          <body name="hand_b" pos="0 0 {_f(-l2)}" quat="0 0 1 0">
            <joint name="wrist_b" class="wrist"/>
            <site name="grasp_b" size="0.006" rgba="0 0 1 1"/>
            {hand.hand_children_xml("b_", cfg.grasp_radius)}
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="elbow" joint="elbow" ctrlrange="{-cfg.elbow_torque_limit} {cfg.elbow_torque_limit}"/>
    <motor name="wrist_a" joint="wrist_a" ctrlrange="{-cfg.wrist_torque_limit} {cfg.wrist_torque_limit}"/>
    <motor name="wrist_b" joint="wrist_b" ctrlrange="{-cfg.wrist_torque_limit} {cfg.wrist_torque_limit}"/>
    {_finger_actuators(cfg, "a_")}
    {_finger_actuators(cfg, "b_")}
  </actuator>
  <keyframe>
    <key name="start" qpos="{key_qpos}"/>
  </keyframe>
</mujoco>
"""


def build_full_model(
    cfg: RobotConfig | None = None, bars: np.ndarray | None = None, flight: bool = False
) -> mujoco.MjModel:
    """Compiled full model (38 DOF, 35 actuators) for ``cfg`` (on the course ``bars``, with
    ``flight`` gaps allowed, see :func:`mjcf_xml`)."""
    return mujoco.MjModel.from_xml_string(mjcf_xml(cfg, bars, flight))


def write_default_mjcf(path: Path = DEFAULT_MJCF) -> Path:
    """Regenerate ``mjcf/brachiator.xml`` from the default config."""
    return write_text_atomic(path, mjcf_xml(default_robot()))


def joint_qpos_index(m: mujoco.MjModel, name: str) -> int:
    """Address of joint ``name`` in qpos."""
    return int(m.jnt_qposadr[m.joint(name).id])


def joint_dof_index(m: mujoco.MjModel, name: str) -> int:
    """Address of joint ``name`` in qvel."""
    return int(m.jnt_dofadr[m.joint(name).id])


def held_spec(cfg: RobotConfig | None = None) -> mujoco.MjSpec:
    """MjSpec of the full model with the root joints and keyframes deleted (hand A fixed)."""
    spec = mujoco.MjSpec.from_string(mjcf_xml(cfg))
    for name in ROOT_JOINTS:
        spec.delete(spec.joint(name))
    for key in list(spec.keys):
        spec.delete(key)
    return spec
