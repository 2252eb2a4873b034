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
           from opening to the grasp controller.
1. HOLD    entered when the reference has ended and the grasp is triggered:
           both hands grip for ``hold_time``; the elbow holds the final pose.
2. RELEASE the old hand opens for ``release_time``; then the roles swap and
           the next SWING starts from the resulting state.

Holding frame: with hand A holding, (q1, q2) = (link 1 absolute angle,
elbow); with hand B holding, q1 = absolute angle of link 2 seen from hand B
(pointing to the elbow) and q2 = -elbow, so one reference (solved once in
the swing model) serves every swing.  Angles about world -y, see
``docs/model.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from brachx import grasp, model, swing_model

SWING, HOLD, RELEASE = 0, 1, 2


class Reference(NamedTuple):
    """A swing reference in the holding frame (a pytree)."""

    t: jax.Array  # (N,) node times, t[0] = 0 [s]
    q: jax.Array  # (N, 2) joint angles [rad]
    dq: jax.Array  # (N, 2) joint velocities [rad/s]
    u: jax.Array  # (N,) elbow torque of the simplified model [N m] (not applied by PD)


class Gains(NamedTuple):
    """Traced controller settings."""

    kp: jax.Array  # () elbow PD stiffness [N m/rad]
    kd: jax.Array  # () elbow PD damping [N m s/rad]
    elbow_limit: jax.Array  # () elbow safety limit [N m]
    wrist_kp: jax.Array  # () swinging-wrist stiffness [N m/rad]
    wrist_kd: jax.Array  # () swinging-wrist damping [N m s/rad]
    finger_limit: jax.Array  # () finger torque limit [N m]
    trigger_radius: jax.Array  # () grasp trigger distance [m] (paper: 0.10)
    hold_time: jax.Array  # () [s]
    release_time: jax.Array  # () [s]
    swing_time: jax.Array  # () earliest end of a swing (the reference's T) [s]
    release_tilt: jax.Array  # () forward tilt of the released hand early in a swing [rad]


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
        root=np.array([model.joint_qpos_index(m, n) for n in model.ROOT_JOINTS]),
        wrist=np.array([model.joint_qpos_index(m, n) for n in ("wrist_a", "wrist_b")]),
        elbow=model.joint_qpos_index(m, "elbow"),
        wrist_d=np.array([model.joint_dof_index(m, n) for n in ("wrist_a", "wrist_b")]),
        elbow_d=model.joint_dof_index(m, "elbow"),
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
    q_a = jnp.stack([swing_model.wrap_angle(link1), e])
    dq_a = jnp.stack([dlink1, de])
    q_b = jnp.stack([swing_model.wrap_angle(link2 + jnp.pi), -e])
    dq_b = jnp.stack([dlink2, -de])
    hold_b = holding == 1
    q = jnp.where(hold_b, q_b, q_a)
    dq = jnp.where(hold_b, dq_b, dq_a)
    # World tilt of each hand about -y (0 = upright, fingers up).
    tilt = swing_model.wrap_angle(jnp.stack([rot, link2 + jnp.pi + wb]))
    dtilt = jnp.stack([drot, dlink2 + dwb])
    return q, dq, tilt, dtilt


def reference_at(ref: Reference, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Linearly interpolated (q_des (2,), dq_des (2,)) at time t, held past the end."""
    tc = jnp.clip(t, ref.t[0], ref.t[-1])
    q = jax.vmap(lambda col: jnp.interp(tc, ref.t, col), in_axes=1)(ref.q)
    dq = jax.vmap(lambda col: jnp.interp(tc, ref.t, col), in_axes=1)(ref.dq)
    past = t > ref.t[-1]
    return q, jnp.where(past, 0.0, dq)


def pd_elbow(q, dq, q_des, dq_des, g: Gains) -> jax.Array:
    """Paper Eq. (7) on the actuated joint, clipped to the safety limit [N m]."""
    tau = g.kp * (q_des[1] - q[1]) + g.kd * (dq_des[1] - dq[1])
    return jnp.clip(tau, -g.elbow_limit, g.elbow_limit)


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
    )


def observe(lay: Layout, cs: CtrlState, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
    """Swing-policy input (5,): [t since the swing began, q1, q2, dq1, dq2] (s, rad, rad/s).

    Angles are in the holding frame, so one policy serves every swing.
    """
    q, dq, _, _ = holding_frame(lay, qpos, qvel, cs.holding)
    return jnp.concatenate([cs.t_swing[None], q, dq])


def pd_swing(ref: Reference, g: Gains):
    """The PD swing policy of paper Eq. (7): ``obs (5,) -> elbow torque`` [N m] (holding frame)."""

    def policy(obs: jax.Array, holding: jax.Array | None = None) -> jax.Array:
        del holding  # one reference serves both hands (holding frame)
        q_des, dq_des = reference_at(ref, obs[0])
        return pd_elbow(obs[1:3], obs[3:5], q_des, dq_des, g)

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
    # bar (swing_model.release_tilt, the same profile as the swing model's servo); the
    # holding wrist is passive.
    target = jnp.where(cs.phase == SWING, swing_model.release_tilt(cs.t_swing, g.release_tilt), 0.0)
    servo = swing_model.wrist_servo(tilt[s], dtilt[s], target, g.wrist_kp, g.wrist_kd)
    # Torque on wrist_a turns link 1 against hand A, so hand A's tilt needs the opposite sign.
    tau_wrist = jnp.zeros(2).at[s].set(jnp.where(s == 0, -servo, servo))

    fq = qpos[lay.finger_q]
    fd = qvel[lay.finger_d]
    grip_h = grasp_fn(fq[h], fd[h])
    open_s = grasp.open_torques(fq[s], fd[s], g.finger_limit)
    close_s = grasp_fn(fq[s], fd[s])
    open_h = grasp.open_torques(fq[h], fd[h], g.finger_limit)
    releasing = cs.phase == RELEASE
    tau_h = jnp.where(releasing, open_h, grip_h)
    tau_s = jnp.where(cs.triggered, close_s, open_s)
    tau_fingers = jnp.zeros((2, 16)).at[h].set(tau_h).at[s].set(tau_s)
    tau_fingers = jnp.clip(tau_fingers, -g.finger_limit, g.finger_limit)

    ctrl = jnp.zeros(lay.nu)
    ctrl = ctrl.at[lay.act_elbow].set(tau_elbow)
    ctrl = ctrl.at[lay.act_wrist].set(tau_wrist)
    ctrl = ctrl.at[lay.finger_act.reshape(-1)].set(tau_fingers.reshape(-1))

    # Phase transitions.
    dist = jnp.linalg.norm(grasp_points[s, jnp.array([0, 2])] - bar_xz[cs.target_bar])
    newly = (~cs.triggered) & (dist < g.trigger_radius) & (cs.phase == SWING)
    triggered = cs.triggered | newly
    t_trigger = jnp.where(newly, cs.t_swing, cs.t_trigger)
    to_hold = (cs.phase == SWING) & triggered & (cs.t_swing >= g.swing_time)
    to_release = (cs.phase == HOLD) & (cs.t_phase >= g.hold_time)
    to_swing = (cs.phase == RELEASE) & (cs.t_phase >= g.release_time)
    phase = jnp.where(to_hold, HOLD, jnp.where(to_release, RELEASE, cs.phase))
    phase = jnp.where(to_swing, SWING, phase)
    changed = to_hold | to_release | to_swing
    nxt = CtrlState(
        holding=jnp.where(to_swing, s, h).astype(jnp.int32),
        phase=phase.astype(jnp.int32),
        t_phase=jnp.where(changed, 0.0, cs.t_phase + dt),
        t_swing=jnp.where(to_swing, 0.0, cs.t_swing + dt),
        triggered=jnp.where(to_swing, False, triggered),
        t_trigger=jnp.where(to_swing, -1.0, t_trigger),
        swing=jnp.where(to_swing, cs.swing + 1, cs.swing).astype(jnp.int32),
        target_bar=jnp.where(to_swing, cs.target_bar + 1, cs.target_bar).astype(jnp.int32),
    )
    return ctrl, nxt


def sites_and_bars(m: mujoco.MjModel) -> tuple[np.ndarray, jax.Array]:
    """Site ids of grasp_a, grasp_b (2,) and bar axes (x, z) (n_bars, 2) [m] in bar order."""
    sites = np.array([m.site("grasp_a").id, m.site("grasp_b").id])
    bars = sorted(
        (m.geom(i) for i in range(m.ngeom) if m.geom(i).name.startswith("bar")),
        key=lambda g: int(g.name[3:]),
    )
    return sites, jnp.asarray(np.array([[b.pos[0], b.pos[2]] for b in bars]), jnp.float32)


def c_episode(
    m: mujoco.MjModel,
    swing_fn,
    gains: Gains,
    grasp_fn,
    qpos0,
    n_steps: int,
    first_target: int,
):
    """An episode in MuJoCo C (the controller jitted once); returns (qpos (T, nq), phases).

    ``swing_fn(obs (5,), holding ()) -> elbow torque`` is the swing policy
    (:func:`pd_swing` or a learned one), see :func:`observe`.
    """
    lay = layout(m)
    sites, bar_xz = sites_and_bars(m)
    dt = float(m.opt.timestep)

    def ctrl_step(cs, qpos, qvel, gp):
        tau = swing_fn(observe(lay, cs, qpos, qvel), cs.holding)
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
        qs.append(d.qpos.copy())
        phases.append((int(cs.phase), int(cs.swing), int(cs.holding), bool(cs.triggered)))
    return np.array(qs), phases


NOMINAL_REFERENCE = Path(__file__).resolve().parent / "data" / "nominal_reference.npz"


def load_reference(path: Path | str = NOMINAL_REFERENCE) -> Reference:
    """A swing reference from a trajectory-optimisation npz (keys t, x (N, 4), u (N, 1)).

    The shipped default is the nominal solve ``python -m brachx.trajopt --hand_b servo
    --out brachx/data/nominal_reference.npz`` (T = 0.8 s, N = 41).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no reference trajectory at {path}")
    z = np.load(path)
    missing = {"t", "x", "u"} - set(z.files)
    if missing:
        raise ValueError(f"{path} is not a trajectory file: missing {sorted(missing)}")
    f = jnp.float32
    return Reference(
        t=jnp.asarray(z["t"], f),
        q=jnp.asarray(z["x"][:, :2], f),
        dq=jnp.asarray(z["x"][:, 2:], f),
        u=jnp.asarray(z["u"][:, 0], f),
    )


def default_gains(
    elbow_limit: float = 12.0, finger_limit: float = 1.2, swing_time: float = 0.8
) -> Gains:
    """Gains used by the tests and the demo (PD tuned on the nominal robot)."""
    f = jnp.float32
    return Gains(
        kp=f(40.0),
        kd=f(2.0),
        elbow_limit=f(elbow_limit),
        wrist_kp=f(swing_model.WRIST_KP),
        wrist_kd=f(swing_model.WRIST_KD),
        finger_limit=f(finger_limit),
        trigger_radius=f(0.10),
        hold_time=f(1.0),
        release_time=f(0.0),
        swing_time=f(swing_time),
        release_tilt=f(swing_model.RELEASE_TILT),
    )
