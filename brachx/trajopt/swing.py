"""Swing problems of a robot: the NLP of one swing built from a :class:`RobotConfig`.

The simplified-model parameters are read from the robot's compiled swing model (the MJCF
is the one source of truth); the boundary states are rest at the start posture (or a
given start) and rest at the inverse-kinematics posture that puts the swinging hand on the
next bar.

Constraints beyond the paper belong to the full model's hand (``hand_b = "servo"``);
the simpler swing models get none:

* Release floor (``Problem.release_torque/release_time``): the elbow torque is at least
  :data:`RELEASE_TORQUE` [N m] at the nodes up to :data:`RELEASE_TIME` [s].  The
  unconstrained optimum starts with about -1.4 N m, which lifts the released hand by ~5 mm
  into its old bar (the palm lies against it); +1 N m for 40 ms lets the hand drop and back
  off first.  Measured with PD tracking in the servo swing model with the palm-bar
  contact, nominal robot: old-bar impulse 0.78 N s without the floor, 0 with it.
* Approach wedge (``Problem.approach_*``): over the last :data:`APPROACH_TIME` [s] the
  catching hand's grasp point stays on the near side of its target bar, at most
  :data:`APPROACH_MARGIN` [m] past it at the bar's height and :data:`APPROACH_SLOPE` [m/m]
  farther on the near side per metre below it.  The open hand rises to the bar from below
  with its fingers up along the bar's near side; plans that overshoot and come back, or
  rise straight under it, strike the bar with the fingertips.
* Departure wedge (``Problem.departure_*``, the course plans only): over the first
  :data:`DEPARTURE_TIME` [s] the released hand drops off its old bar before it moves ahead,
  at most :data:`DEPARTURE_MARGIN` [m] ahead at the bar's height and :data:`DEPARTURE_SLOPE`
  [m/m] more per metre of drop.  Its fingers are still round the bar: a plan that sweeps the
  hand ahead at the bar's height hooks their proximal links on it.
"""

from __future__ import annotations

import numpy as np

from brachx.robot import mjcf, swing_model
from brachx.robot.acrobot import AcrobotParams
from brachx.robot.config import RobotConfig, default_robot
from brachx.trajopt.problem import DEFAULT_HORIZON, Problem, make_problem, rest_state

RELEASE_TORQUE = 1.0  # u_r [N m]
RELEASE_TIME = 0.04  # t_r [s]
APPROACH_TIME = 0.3  # t_a [s]
APPROACH_MARGIN = 0.0  # m_a [m]
APPROACH_SLOPE = 0.2  # s_a [-]
# The departure wedge of the course plans' folding swings (swing_problem's default is none).
# Off (t_d = 0) by default: with it, and the longer horizons it needs, fewer tuning courses
# complete (docs/courses.md, "Planning per gap"); the margin and slope are those measured.
DEPARTURE_TIME = 0.0  # t_d [s]
DEPARTURE_MARGIN = 0.005  # m_d [m]
DEPARTURE_SLOPE = 0.5  # s_d [-]


def _servo_only(hand_b: str, values: tuple[float, ...]) -> tuple[float, ...]:
    """``values`` for the servo model (the full model's hand), zeros for the simpler ones."""
    swing_model.check_hand_b(hand_b)
    return values if hand_b == "servo" else (0.0,) * len(values)


def release_floor(hand_b: str) -> tuple[float, float]:
    """(u_r [N m], t_r [s]) of the swing plans for ``hand_b``: the servo model (the full
    model's hand) gets the release floor, the simpler models none (0, 0)."""
    return _servo_only(hand_b, (RELEASE_TORQUE, RELEASE_TIME))


def approach_side(hand_b: str) -> tuple[float, float, float]:
    """(t_a [s], m_a [m], s_a [-]) of the swing plans for ``hand_b``: the servo model (the
    full model's hand) gets the approach wedge, the simpler models none (0, 0, 0)."""
    return _servo_only(hand_b, (APPROACH_TIME, APPROACH_MARGIN, APPROACH_SLOPE))


def departure_side(hand_b: str) -> tuple[float, float, float]:
    """(t_d [s], m_d [m], s_d [-]) of the course plans for ``hand_b``: the servo model (the
    full model's hand) gets the departure wedge, the simpler models none (0, 0, 0)."""
    return _servo_only(hand_b, (DEPARTURE_TIME, DEPARTURE_MARGIN, DEPARTURE_SLOPE))


def swing_problem(
    cfg: RobotConfig | None = None,
    q0: np.ndarray | None = None,
    horizon: float = DEFAULT_HORIZON,
    u_max: float | None = None,
    dtype=None,
    hand_b: str = swing_model.DEFAULT_HAND_B,
    release: tuple[float, float] | None = None,
    approach: tuple[float, float, float] | None = None,
    departure: tuple[float, float, float] | None = None,
    params: AcrobotParams | None = None,
    qf: np.ndarray | None = None,
) -> Problem:
    """The swing of ``cfg``: rest at ``q0`` (default: the start posture) to rest at ``qf``
    (default: the target posture; paper Sec. 4.2; (-45, -90) -> (+45, +90) deg for the
    default robot; a course gives each swing its own, :mod:`brachx.robot.course`).

    ``u_max`` defaults to ``cfg.elbow_torque_limit``; the parameters are read from the
    compiled swing model of ``cfg`` (``hand_b``: see
    :func:`brachx.robot.swing_model.derive_swing_spec`).  ``release`` (u_r, t_r) and
    ``approach`` (t_a, m_a, s_a) default to :func:`release_floor` and :func:`approach_side`
    of ``hand_b``; ``departure`` (t_d, m_d, s_d) to none (the course plans pass
    :func:`departure_side`).  ``params`` are the robot's simplified-model parameters when the caller
    has built its swing model already (they are read from it otherwise).
    """
    cfg = cfg or default_robot()
    start = mjcf.start_posture(cfg) if q0 is None else tuple(np.asarray(q0, float))
    return make_problem(
        params or swing_model.acrobot_params(swing_model.build_swing_model(cfg, hand_b)),
        rest_state(start),
        rest_state(mjcf.target_posture(cfg) if qf is None else tuple(np.asarray(qf, float))),
        horizon,
        cfg.elbow_torque_limit if u_max is None else u_max,
        dtype=dtype,
        release=release_floor(hand_b) if release is None else release,
        approach=approach_side(hand_b) if approach is None else approach,
        departure=(0.0, 0.0, 0.0) if departure is None else departure,
    )
