"""The brachiation controller: swing tracking, grasp trigger, hold, release, role swap.

A pure state machine over arrays, shared by MJX rollouts and MuJoCo C runs.
One step of :func:`control` reads the robot state (qpos, qvel and the two
grasp points) and the controller state, and returns the 35 actuator
commands and the next controller state.

Phases of one swing (``phase``):

0. SWING   the holding hand's fingers keep their grip; the elbow tracks the
           reference (paper Eq. 7) in the holding frame; the swinging hand's
           wrist keeps that hand upright; once the swinging grasp point is
           within ``trigger_radius`` of the target bar, its fingers switch
           from opening to the grasp controller.  A ricochetal move (``let_go``
           finite) opens the holding hand that long into the swing: the robot flies,
           the let-go hand's wrist holds the angle it had (the flight model's lock),
           the elbow goes on tracking the reference, and the catch is the same
           trigger on the target bar.
1. HOLD    entered when the reference has ended and the grasp is triggered:
           both hands grip for ``hold_time``; the elbow holds the final pose.  With a
           secure handover (``secure_offset`` > 0) the old hand waits, past
           ``hold_time``, until the new hand's grasp point has stayed within
           ``secure_offset`` of its bar's axis for ``secure_time`` (the grip is seated),
           or until ``secure_wait`` more has passed.  With a re-grasp
           (``regrasp_open`` > 0 and a secure handover) a grip that is not seated at
           ``hold_time`` is re-closed instead: the new hand opens for ``regrasp_open``
           while the elbow, stiff at ``kp``, brings it to the plan's final pose (the
           bar's inverse kinematics), then closes again, the elbow still stiff for
           another ``regrasp_open``; the hold then starts again from the re-close.  At
           most ``regrasp_tries`` times per handover; after the last one the secure
           wait applies.
2. RELEASE the old hand opens for ``release_time``; then the roles swap and
           the next SWING starts from the resulting state.

Holding frame: with hand A holding, (q1, q2) = (link 1 absolute angle,
elbow); with hand B holding, q1 = absolute angle of link 2 seen from hand B
(pointing to the elbow) and q2 = -elbow, so one reference (solved once in
the swing model) serves every swing.  Angles about world -y, see
``docs/model.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from brachx import trajopt
from brachx.control import grasp, pd
from brachx.robot import mjcf, servo
from brachx.robot.config import RobotConfig

SWING, HOLD, RELEASE = 0, 1, 2
PD_KP, PD_KD = 40.0, 2.0  # Eq. (7) gains of the full model's elbow [N m/rad, N m s/rad]
# The plan's own elbow torque added to Eq. (7), x this: 0 is the paper's pure PD, the default.
FEEDFORWARD = 0.0  # [-]
# Elbow stiffness of the PD trackers while both hands hold and the old hand releases (HOLD,
# RELEASE): PD_KP holds the plan's final pose (the paper); a lower value lets the arm give
# to the closed chain of the two grips instead of pushing the new hand off its bar.
HOLD_KP = PD_KP  # [N m/rad]
TRIGGER_RADIUS = 0.10  # grasp trigger distance of the swinging hand to its bar (paper) [m]
# The trigger arms this long before the swing's earliest end (Gains.swing_time); longer than
# any swing, the default: armed from the start (the paper).
TRIGGER_WINDOW = 10.0  # [s]
HOLD_TIME = 1.0  # both hands hold this long before the old hand lets go [s]
# Secure handover (HOLD above); offset 0 turns it off: the paper's timed release, the default.
SECURE_OFFSET = 0.0  # [m]
SECURE_TIME = 0.1  # [s]
SECURE_WAIT = 0.5  # [s]
# Re-grasp of a grip the secure handover judges not seated (HOLD above); 0 s: off, the
# default (the paper has none).
REGRASP_OPEN = 0.0  # [s]
REGRASP_TRIES = 1  # [-]
# Holding-hand roll servo: the holding wrist's torque driving that hand's world tilt back to
# upright (stiffness, damping); 0, 0 leaves the holding wrist passive, the paper's
# underactuated swing and the default.  A seated grip does not turn, so the servo then
# gives no torque; it acts only on a hand that rolls around its bar.
ROLL_KP = 0.0  # [N m/rad]
ROLL_KD = 0.0  # [N m s/rad]
# ... whose stiffness acts only on the roll beyond this dead band, so that it leaves the
# swing alone until a grip turns towards the success test's roll limit; 0: on all of it [rad]
ROLL_DEADBAND = 0.0  # [rad]
# Flight (Gains.let_go): the holding hand never lets go in a swing, the default (every bar
# within reach, the paper); a ricochetal move sets the plan's release time.
LET_GO = float("inf")  # [s]
# The tracking of per-gap plans on bar courses (the course job's defaults, docs/courses.md):
# the plan's torque as feedforward, a compliant hold and a damped holding wrist.  Measured
# on 64 five-handhold courses, 75.0 % completed against 34.4 % with the paper's settings.
COURSE_FEEDFORWARD = 1.0  # [-]
COURSE_HOLD_KP = 0.0  # [N m/rad]
COURSE_ROLL_KD = 0.1  # [N m s/rad]
# ... with a stiff roll servo beyond a 0.5 rad dead band, which catches the grips that turn
# towards the 1 rad limit with the next swing: 69.5 % of the 128 twenty-handhold evaluation
# courses completed against 58.6 % with the damper alone (docs/courses.md).
COURSE_ROLL_KP = 2.0  # [N m/rad]
COURSE_ROLL_DEADBAND = 0.5  # [rad]
# ... and a re-grasp of a new grip that has not come within 1 cm of its bar's axis (the
# secure handover's judgement) by the end of the hold: 48.4 % of the 128 twenty-handhold
# evaluation courses completed against 37.5 % without it.
COURSE_SECURE_OFFSET = 0.01  # [m]
COURSE_REGRASP_OPEN = 0.1  # [s]
# ... and the released hand tilted 45 deg forward early in a swing instead of 30
# (servo.RELEASE_TILT_DEG): its fingers hook the old bar less when a swing folds after a
# long gap (docs/courses.md, "Short gaps after long ones").
COURSE_RELEASE_TILT_DEG = 45.0  # [deg]
# The release tilt of the course swings that fold (brachx.control.plans.folds): 90 deg, so
# that their released fingers turn off the old bar; the grips the bigger tilt's reaction
# would turn, the roll servo's dead band above holds.  Tuned with 4 ms contacts on 64
# ten-handhold tuning courses: PD 100 % completed against 93.8 % at 75 deg, the conditioned
# policy 96.9 % against 84.4 % (84.4 % against 68.8 % at 1x; docs/courses.md).
COURSE_FOLD_TILT_DEG = 90.0  # [deg]
# The old hand of a swing that folds opens this long before the swing starts, the elbow held
# as in the hold; 0 starts every swing at the release, the paper's handover.  0.1 s fails on
# those tuning courses: PD 28.1 % completed, the policy 10.9 % (docs/courses.md).
COURSE_FOLD_RELEASE = 0.0  # [s]


class Gains(NamedTuple):
    """Traced controller settings."""

    kp: jax.Array  # () elbow PD stiffness [N m/rad]
    kd: jax.Array  # () elbow PD damping [N m s/rad]
    feedforward: jax.Array  # () x the plan's elbow torque added to the PD law [-]
    hold_kp: jax.Array  # () elbow stiffness of the PD trackers in HOLD and RELEASE [N m/rad]
    elbow_limit: jax.Array  # () elbow safety limit [N m]
    wrist_kp: jax.Array  # () swinging-wrist stiffness [N m/rad]
    wrist_kd: jax.Array  # () swinging-wrist damping [N m s/rad]
    finger_limit: jax.Array  # () finger torque limit [N m]
    trigger_radius: jax.Array  # () grasp trigger distance [m] (paper: 0.10)
    trigger_window: jax.Array  # () the trigger arms this long before swing_time [s]
    hold_time: jax.Array  # () [s]
    # The old hand opens this long before the next swing starts [s]: () for every swing, or
    # (S,) swing by swing (entry k: the release before swing k).
    release_time: jax.Array
    # Earliest end of a swing (the reference's T) [s]: () for every swing, or (S,) swing by
    # swing (the last entry for the swings after), as for let_go.
    swing_time: jax.Array
    release_tilt: jax.Array  # () or (S,) forward tilt of the released hand early in a swing [rad]
    secure_offset: jax.Array  # () new grip secure: grasp point this close to its bar; 0 off [m]
    secure_time: jax.Array  # () ... for this long before the old hand lets go [s]
    secure_wait: jax.Array  # () longest wait past hold_time for a secure grip [s]
    regrasp_open: jax.Array  # () an unseated new grip opens this long, then re-closes; 0 off [s]
    regrasp_tries: jax.Array  # () most re-grasps per handover [-]
    roll_kp: jax.Array  # () holding-hand roll servo stiffness; 0 with roll_kd: passive [N m/rad]
    roll_kd: jax.Array  # () holding-hand roll servo damping [N m s/rad]
    roll_deadband: jax.Array  # () roll_kp acts on the tilt beyond +-this [rad]
    # The holding hand lets go this long into a swing and the robot flies; inf: never [s].
    # () for every swing, or (S,) swing by swing (the last entry for the swings after).
    let_go: jax.Array


class CtrlState(NamedTuple):
    """Controller state of one episode (a pytree of scalars)."""

    holding: jax.Array  # () int32: 0 hand A holds, 1 hand B holds
    phase: jax.Array  # () int32: SWING, HOLD or RELEASE
    t_phase: jax.Array  # () time since the phase began [s]
    t_swing: jax.Array  # () time since the swing began [s]
    triggered: jax.Array  # () bool: grasp controller active on the swinging hand
    t_trigger: jax.Array  # () time of the trigger within the swing [s]
    swing: jax.Array  # () int32: index of the current swing
    target_bar: jax.Array  # () int32: bar the swinging hand must catch
    t_secure: jax.Array  # () time the new grip has been secure without a break [s]
    flying: jax.Array  # () bool: the holding hand has let go in this swing (``Gains.let_go``)
    wrist_lock: jax.Array  # () the let-go hand's wrist angle, held through the flight [rad]
    regrasps: jax.Array  # () int32: re-grasps begun in this handover
    t_regrasp: jax.Array  # () time since the current re-grasp began; < 0: none [s]


class Layout(NamedTuple):
    """Static addresses in the full model (numpy, closed over by the jitted code)."""

    root: np.ndarray  # (3,) qpos/qvel of root_x, root_z, root_rot
    wrist: np.ndarray  # (2,) qpos of wrist_a, wrist_b
    elbow: int
    wrist_d: np.ndarray  # (2,) dof addresses of the wrists
    elbow_d: int
    finger_q: np.ndarray  # (2, 16) qpos of both hands' fingers
    finger_d: np.ndarray  # (2, 16) dofs
    finger_act: np.ndarray  # (2, 16) actuator ids
    act_elbow: int
    act_wrist: np.ndarray  # (2,)
    nu: int


def layout(m: mujoco.MjModel) -> Layout:
    """Addresses of the joints and actuators the controller uses."""
    qa, da, aa = grasp.hand_indices(m, "a_")
    qb, db, ab = grasp.hand_indices(m, "b_")
    return Layout(
        root=np.array([mjcf.joint_qpos_index(m, n) for n in mjcf.ROOT_JOINTS]),
        wrist=np.array([mjcf.joint_qpos_index(m, n) for n in ("wrist_a", "wrist_b")]),
        elbow=mjcf.joint_qpos_index(m, "elbow"),
        wrist_d=np.array([mjcf.joint_dof_index(m, n) for n in ("wrist_a", "wrist_b")]),
        elbow_d=mjcf.joint_dof_index(m, "elbow"),
        finger_q=np.stack([qa, qb]),
        finger_d=np.stack([da, db]),
        finger_act=np.stack([aa, ab]),
        act_elbow=m.actuator("elbow").id,
        act_wrist=np.array([m.actuator("wrist_a").id, m.actuator("wrist_b").id]),
        nu=m.nu,
    )


def holding_frame(lay: Layout, qpos: jax.Array, qvel: jax.Array, holding: jax.Array):
    """(q (2,), dq (2,)) in the frame of the holding hand, and the hand tilts (2,) and rates."""
    rot, drot = qpos[lay.root[2]], qvel[lay.root[2]]
    wa, wb = qpos[lay.wrist[0]], qpos[lay.wrist[1]]
    dwa, dwb = qvel[lay.wrist_d[0]], qvel[lay.wrist_d[1]]
    e, de = qpos[lay.elbow], qvel[lay.elbow_d]
    link1, dlink1 = rot + wa, drot + dwa
    link2, dlink2 = link1 + e, dlink1 + de
    # Both frames wrap q1 to [-pi, pi): the root turns a full circle every two swings, and a
    # policy that reads q1 (GAIL) must see the same angle on every swing.
    q_a = jnp.stack([servo.wrap_angle(link1), e])
    dq_a = jnp.stack([dlink1, de])
    q_b = jnp.stack([servo.wrap_angle(link2 + jnp.pi), -e])
    dq_b = jnp.stack([dlink2, -de])
    hold_b = holding == 1
    q = jnp.where(hold_b, q_b, q_a)
    dq = jnp.where(hold_b, dq_b, dq_a)
    # World tilt of each hand about -y (0 = upright, fingers up).
    tilt = servo.wrap_angle(jnp.stack([rot, link2 + jnp.pi + wb]))
    dtilt = jnp.stack([drot, dlink2 + dwb])
    return q, dq, tilt, dtilt


def initial_state(first_target_bar: int) -> CtrlState:
    """Controller state at the start of an episode (hand A holds, swinging forward)."""
    i32, f = jnp.int32, jnp.float32
    return CtrlState(
        holding=jnp.array(0, i32),
        phase=jnp.array(SWING, i32),
        t_phase=jnp.array(0.0, f),
        t_swing=jnp.array(0.0, f),
        triggered=jnp.array(False),
        t_trigger=jnp.array(-1.0, f),
        swing=jnp.array(0, i32),
        target_bar=jnp.array(first_target_bar, i32),
        t_secure=jnp.array(0.0, f),
        flying=jnp.array(False),
        wrist_lock=jnp.array(0.0, f),
        regrasps=jnp.array(0, i32),
        t_regrasp=jnp.array(-1.0, f),
    )


def observe(lay: Layout, cs: CtrlState, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
    """Swing-policy input (5,): [t since the swing began, q1, q2, dq1, dq2] (s, rad, rad/s).

    Angles are in the holding frame, so one policy serves every swing.
    """
    q, dq, _, _ = holding_frame(lay, qpos, qvel, cs.holding)
    return jnp.concatenate([cs.t_swing[None], q, dq])


def per_swing(value: jax.Array, swing: jax.Array) -> jax.Array:
    """() the entry of swing ``swing`` of a setting that is () for every swing or (S,) swing
    by swing (the last entry for the swings after)."""
    v = jnp.atleast_1d(value)
    return v[jnp.clip(swing, 0, v.shape[0] - 1)]


def regrasping(g: Gains, cs: CtrlState) -> jax.Array:
    """() bool: a re-grasp is under way (the new hand open, or re-closing on a stiff elbow)."""
    return (cs.phase == HOLD) & (cs.t_regrasp >= 0) & (cs.t_regrasp < 2 * g.regrasp_open)


def reclosed(cs: CtrlState, nxt: CtrlState) -> jax.Array:
    """() bool: the step from ``cs`` to ``nxt`` re-closed a re-grasped hand (the hold
    started again; the only restart of a phase within itself)."""
    return (cs.phase == HOLD) & (nxt.phase == HOLD) & (nxt.t_phase < cs.t_phase)


def hold_command(q_final: jax.Array, g: Gains, obs: jax.Array, tau: jax.Array, ctrl) -> jax.Array:
    """``tau`` while the swing runs; in HOLD and RELEASE the elbow PD on the plan's final
    angle ``q_final`` [rad] with stiffness ``g.hold_kp`` (and damping ``g.kd``), ``g.kp``
    while a re-grasp is under way [N m]."""
    if ctrl is None:
        return tau
    kp = jnp.where(regrasping(g, ctrl), g.kp, g.hold_kp)
    hold = servo.pd_law(kp, g.kd, q_final, obs[2], 0.0, obs[4], g.elbow_limit)
    return jnp.where(ctrl.phase == SWING, tau, hold)


def pd_swing(ref: pd.Reference, g: Gains):
    """The PD swing policy of paper Eq. (7): ``(obs (5,), ctrl) -> elbow torque`` [N m]
    (holding frame; one reference serves both hands); see :func:`hold_command` for the hold."""

    def policy(obs: jax.Array, ctrl: CtrlState | None = None) -> jax.Array:
        tau = pd.elbow_command(ref, g, g.elbow_limit, obs[0], obs[1:3], obs[3:5], g.feedforward)
        return hold_command(ref.x[-1, pd.ELBOW], g, obs, tau[0], ctrl)

    return policy


def control(
    lay: Layout,
    g: Gains,
    grasp_fn,
    cs: CtrlState,
    qpos: jax.Array,
    qvel: jax.Array,
    grasp_points: jax.Array,
    bar_xz: jax.Array,
    dt: float,
    tau_swing: jax.Array,
) -> tuple[jax.Array, CtrlState]:
    """Actuator commands (nu,) and the next controller state.

    ``tau_swing`` () is the swing policy's elbow torque in the holding frame
    [N m], clipped to the safety limit.  The swing policy keeps the elbow
    through HOLD and RELEASE too (its time input runs on past the swing; PD
    then holds the plan's final pose, so the catching hand completes its
    arrival while the fingers close).
    ``grasp_fn(q (16,), dq (16,)) -> tau (16,)`` is the grasp controller
    (the scripted teacher or the learned regressor); ``grasp_points`` (2, 3)
    are the sites ``grasp_a``/``grasp_b``; ``bar_xz`` (n_bars, 2) the bar axes.
    """
    h = cs.holding
    s = 1 - h  # swinging hand
    q, dq, tilt, dtilt = holding_frame(lay, qpos, qvel, h)
    tau_frame = jnp.clip(tau_swing, -g.elbow_limit, g.elbow_limit)
    tau_elbow = jnp.where(h == 1, -tau_frame, tau_frame)

    # Swinging wrist keeps its hand upright, after the release motion that clears the old
    # bar (servo.release_tilt, the same profile as the swing model's servo); the
    # holding wrist is passive unless its roll servo is on (Gains.roll_kp, roll_kd).
    tilt_to = servo.release_tilt(cs.t_swing, per_swing(g.release_tilt, cs.swing))
    target = jnp.where(cs.phase == SWING, tilt_to, 0.0)
    tau_servo = servo.wrist_servo(tilt[s], dtilt[s], target, g.wrist_kp, g.wrist_kd)
    # Flight: from g.let_go into the swing the holding hand is open and its wrist holds the
    # angle it had at the let-go (the flight model's lock, brachx.robot.flight.FlightLocks).
    let_go_at = per_swing(g.let_go, cs.swing)
    let_go = (cs.phase == SWING) & ~cs.flying & (cs.t_swing >= let_go_at)
    flying = cs.flying | let_go
    in_flight = flying & (cs.phase == SWING)
    wrist_h = qpos[jnp.asarray(lay.wrist)[h]]
    wrist_lock = jnp.where(let_go, wrist_h, cs.wrist_lock).astype(cs.wrist_lock.dtype)
    dwrist_h = qvel[jnp.asarray(lay.wrist_d)[h]]
    tau_lock = servo.pd_law(
        g.wrist_kp, g.wrist_kd, wrist_lock, wrist_h, 0.0, dwrist_h, servo.WRIST_LIMIT
    )
    # The holding hand: passive (roll gains 0, the paper), or its roll servoed back upright;
    # the stiffness pulls it back only to the edge of the dead band (0: upright).
    edge = jnp.clip(tilt[h], -g.roll_deadband, g.roll_deadband)
    tau_roll = servo.wrist_servo(tilt[h], dtilt[h], edge, g.roll_kp, g.roll_kd)
    # Torques on the hands' tilts; one on wrist_a turns link 1 against hand A, so hand A's
    # wrist needs the opposite sign.
    on_tilt = jnp.zeros(2).at[s].set(tau_servo).at[h].set(tau_roll)
    tau_wrist = jnp.array([-1.0, 1.0]) * on_tilt
    tau_wrist = tau_wrist.at[h].set(jnp.where(in_flight, tau_lock, tau_wrist[h]))

    fq = qpos[lay.finger_q]
    fd = qvel[lay.finger_d]
    grip_h = grasp_fn(fq[h], fd[h])
    open_s = grasp.open_torques(fq[s], fd[s], g.finger_limit)
    close_s = grasp_fn(fq[s], fd[s])
    open_h = grasp.open_torques(fq[h], fd[h], g.finger_limit)
    releasing = cs.phase == RELEASE
    tau_h = jnp.where(releasing | in_flight, open_h, grip_h)
    reopened = regrasping(g, cs) & (cs.t_regrasp < g.regrasp_open)
    tau_s = jnp.where(cs.triggered & ~reopened, close_s, open_s)
    tau_fingers = jnp.zeros((2, 16)).at[h].set(tau_h).at[s].set(tau_s)
    tau_fingers = jnp.clip(tau_fingers, -g.finger_limit, g.finger_limit)

    ctrl = jnp.zeros(lay.nu)
    ctrl = ctrl.at[lay.act_elbow].set(tau_elbow)
    ctrl = ctrl.at[lay.act_wrist].set(tau_wrist)
    ctrl = ctrl.at[lay.finger_act.reshape(-1)].set(tau_fingers.reshape(-1))

    # Phase transitions.
    dist = jnp.linalg.norm(grasp_points[s, jnp.array([0, 2])] - bar_xz[cs.target_bar])
    swing_end = per_swing(g.swing_time, cs.swing)
    armed = cs.t_swing >= swing_end - g.trigger_window
    newly = (~cs.triggered) & (dist < g.trigger_radius) & (cs.phase == SWING) & armed
    triggered = cs.triggered | newly
    t_trigger = jnp.where(newly, cs.t_swing, cs.t_trigger)
    to_hold = (cs.phase == SWING) & triggered & (cs.t_swing >= swing_end)
    off = g.secure_offset <= 0
    t_secure = jnp.where((cs.phase == HOLD) & (dist < g.secure_offset), cs.t_secure + dt, 0.0)
    secure = off | (t_secure >= g.secure_time)
    seated = secure | (cs.t_phase >= g.hold_time + g.secure_wait)
    # A re-grasp begins where the hold has run its time on a grip that is not seated; at its
    # re-close (regrasp_open later) the hold starts again.
    in_regrasp = regrasping(g, cs)
    begin = (
        (cs.phase == HOLD)
        & ~in_regrasp
        & (g.regrasp_open > 0)
        & (cs.t_phase >= g.hold_time)
        & ~secure
        & (cs.regrasps < g.regrasp_tries)
    )
    t_regrasp = jnp.where(begin, 0.0, jnp.where(in_regrasp, cs.t_regrasp + dt, -1.0))
    reclose = in_regrasp & (cs.t_regrasp < g.regrasp_open) & (t_regrasp >= g.regrasp_open)
    t_regrasp = jnp.where(in_regrasp & (t_regrasp >= 2 * g.regrasp_open), -1.0, t_regrasp)
    to_release = (cs.phase == HOLD) & (cs.t_phase >= g.hold_time) & seated & ~begin & ~in_regrasp
    # the release before swing k lasts that swing's release_time
    release_for = per_swing(g.release_time, cs.swing + 1)
    to_swing = (cs.phase == RELEASE) & (cs.t_phase >= release_for)
    phase = jnp.where(to_hold, HOLD, jnp.where(to_release, RELEASE, cs.phase))
    phase = jnp.where(to_swing, SWING, phase)
    changed = to_hold | to_release | to_swing | reclose
    nxt = CtrlState(
        holding=jnp.where(to_swing, s, h).astype(jnp.int32),
        phase=phase.astype(jnp.int32),
        t_phase=jnp.where(changed, 0.0, cs.t_phase + dt),
        t_swing=jnp.where(to_swing, 0.0, cs.t_swing + dt),
        triggered=jnp.where(to_swing, False, triggered),
        t_trigger=jnp.where(to_swing, -1.0, t_trigger),
        swing=jnp.where(to_swing, cs.swing + 1, cs.swing).astype(jnp.int32),
        target_bar=jnp.where(to_swing, cs.target_bar + 1, cs.target_bar).astype(jnp.int32),
        t_secure=jnp.where(to_release | begin, 0.0, t_secure),
        flying=jnp.where(to_swing, False, flying),
        wrist_lock=wrist_lock,
        regrasps=jnp.where(to_swing, 0, cs.regrasps + begin).astype(jnp.int32),
        t_regrasp=jnp.where(to_swing, -1.0, t_regrasp).astype(cs.t_regrasp.dtype),
    )
    return ctrl, nxt


def bar_geoms(m: mujoco.MjModel) -> np.ndarray:
    """Geom ids (n_bars,) of the bars ``bar0``, ``bar1``, ... in bar order."""
    bars = [m.geom(i) for i in range(m.ngeom) if m.geom(i).name.startswith("bar")]
    return np.array([g.id for g in sorted(bars, key=lambda g: int(g.name[3:]))])


def sites_and_bars(m: mujoco.MjModel) -> tuple[np.ndarray, jax.Array]:
    """Site ids of grasp_a, grasp_b (2,) and bar axes (x, z) (n_bars, 2) [m] in bar order."""
    sites = np.array([m.site("grasp_a").id, m.site("grasp_b").id])
    xz = m.geom_pos[bar_geoms(m)][:, [0, 2]]
    return sites, jnp.asarray(xz, jnp.float32)


def c_episode(
    m: mujoco.MjModel,
    swing_fn,
    gains: Gains,
    grasp_fn,
    qpos0,
    n_steps: int,
    first_target: int,
    on_step=None,
):
    """An episode in MuJoCo C (the controller jitted once); returns (qpos (T, nq), phases).

    ``swing_fn(obs (5,), ctrl: CtrlState) -> elbow torque`` is the swing policy
    (:func:`pd_swing` or a learned one), see :func:`observe`.  ``on_step(d: MjData)``, if
    given, reads each step's physics state after it (contact forces, say).
    """
    lay = layout(m)
    sites, bar_xz = sites_and_bars(m)
    dt = float(m.opt.timestep)

    def ctrl_step(cs, qpos, qvel, gp):
        tau = swing_fn(observe(lay, cs, qpos, qvel), cs)
        return control(lay, gains, grasp_fn, cs, qpos, qvel, gp, bar_xz, dt, tau)

    step_ctrl = jax.jit(ctrl_step)
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    mujoco.mj_forward(m, d)
    cs = initial_state(first_target)
    qs, phases = [], []
    for _ in range(n_steps):
        ctrl, cs = step_ctrl(
            cs,
            d.qpos.astype(np.float32),
            d.qvel.astype(np.float32),
            d.site_xpos[sites].astype(np.float32),
        )
        d.ctrl[:] = np.asarray(ctrl)
        mujoco.mj_step(m, d)
        if on_step is not None:
            on_step(d)
        qs.append(d.qpos.copy())
        phases.append((int(cs.phase), int(cs.swing), int(cs.holding), bool(cs.triggered)))
    return np.array(qs), phases


def default_gains(
    elbow_limit: float = RobotConfig.elbow_torque_limit,
    finger_limit: float = RobotConfig.finger_torque_limit,
    swing_time: float = trajopt.DEFAULT_HORIZON,
) -> Gains:
    """The controller's default settings (PD tuned on the nominal robot); the eval job's
    config (``configs/eval.py``) takes its defaults from here."""
    f = jnp.float32
    return Gains(
        kp=f(PD_KP),
        kd=f(PD_KD),
        feedforward=f(FEEDFORWARD),
        hold_kp=f(HOLD_KP),
        elbow_limit=f(elbow_limit),
        wrist_kp=f(servo.WRIST_KP),
        wrist_kd=f(servo.WRIST_KD),
        finger_limit=f(finger_limit),
        trigger_radius=f(TRIGGER_RADIUS),
        trigger_window=f(TRIGGER_WINDOW),
        hold_time=f(HOLD_TIME),
        release_time=f(0.0),
        swing_time=f(swing_time),
        release_tilt=f(servo.RELEASE_TILT),
        secure_offset=f(SECURE_OFFSET),
        secure_time=f(SECURE_TIME),
        secure_wait=f(SECURE_WAIT),
        regrasp_open=f(REGRASP_OPEN),
        regrasp_tries=f(REGRASP_TRIES),
        roll_kp=f(ROLL_KP),
        roll_kd=f(ROLL_KD),
        roll_deadband=f(ROLL_DEADBAND),
        let_go=f(LET_GO),
    )
