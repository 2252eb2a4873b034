"""Pure-functional MJX brachiation environment over the full model, with per-swing metrics.

``env = BrachiationEnv(m, spec, grasp_fn)`` closes over the static parts
(addresses, the bar row, the grasp controller); everything that varies
between episodes is a traced input:

* :class:`EnvParams`: the (possibly perturbed) ``mjx.Model`` and the start
  angles, so one compiled rollout serves a whole batch of perturbed robots
  (build the batch with :func:`robot_batch`);
* :class:`brachx.control.brachiation.Gains`: controller settings.

``state = env.reset(rng, params, gains)`` and ``state = env.step(params,
gains, state, action)`` are pure; ``action`` is the swing policy's elbow torque in the
holding frame [N m] (a policy reads ``env.observe(state)``, see
:func:`brachx.control.brachiation.observe`).  :meth:`BrachiationEnv.rollout` scans a
policy over ``n_steps``; ``jax.vmap`` it over a batch.

Per-swing metrics (:class:`SwingStats`, arrays of ``spec.max_swings``) are
accumulated inside the jitted step.  Swing k runs from its start to the
start of swing k+1 (swing + hold + release).  It succeeds when

1. the grasp triggered and the hold began before ``swing_timeout``;
2. the new hand stayed on its bar (grasp point within ``fall_distance`` of
   the bar axis in x-z) from ``settle_time`` into the hold (the bar seated in
   the closing hand) until ``check_time`` after the old hand let go (the
   start of swing k+1);
3. over that window the grasp point travelled (in x-z, relative to where it
   settled) less than ``max_slip`` and the hand rolled around the bar (its
   world tilt) less than ``max_slip_roll``.  The model is planar (root
   joints x, z and rotation about y), so slip along the bar (y) is zero by
   construction and is not measured;
4. the old hand did not drop its bar during the swing (before it let go, in a
   ricochetal move) and the state stayed finite and bounded.

A fault (NaN or |qvel| above ``max_speed``) freezes that environment's
physics state, ends its episode and is counted with its cause; it cannot
reach other environments or the statistics of the finished swings.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from brachx.control import brachiation as br
from brachx.control import grasp
from brachx.robot import mjcf, servo, sim
from brachx.robot.batch import batched_mjx_model
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.sim import make_data

# Failure causes (SwingStats.cause); OK also means "not decided yet" for pending swings.
OK, MISSED, FELL, DROPPED, SLIPPED, FAULT, UNFINISHED = range(7)
CAUSES = ("ok", "missed", "fell", "dropped", "slipped", "fault", "unfinished")


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """Static settings of the environment and of the success test."""

    max_swings: int = 3  # metric slots (swings per episode + 1) [-]
    check_time: float = 1.0  # the new hand must hold this long after the old one let go [s]
    settle_time: float = 0.3  # the check starts this long into the hold (bar seated) [s]
    fall_distance: float = (
        0.08  # grasp point farther than this from its bar axis: bar out of the hand [m]
    )
    max_slip: float = 0.03  # success: grasp-point travel (x-z) over its window [m]
    max_slip_roll: float = 1.0  # success: |delta tilt| around the bar over its window [rad]
    swing_timeout: float = 2.0  # a swing that has not begun its hold by then missed [s]
    max_speed: float = 200.0  # |qvel| above this is a diverged state [rad/s, m/s]

    def validate(self) -> EnvSpec:
        for name in (
            "check_time",
            "settle_time",
            "fall_distance",
            "max_slip",
            "max_slip_roll",
            "swing_timeout",
            "max_speed",
        ):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"EnvSpec.{name} = {v!r} must be > 0")
        if self.max_swings < 1:
            raise ValueError(f"EnvSpec.max_swings = {self.max_swings!r} must be >= 1")
        return self


class EnvParams(NamedTuple):
    """Traced per-episode inputs."""

    mx: mjx.Model  # the robot (one slice of a perturbed batch)
    q0: jax.Array  # (2,) start (q1, q2) with hand A holding [rad]


class SwingStats(NamedTuple):
    """Per-swing metrics, each (max_swings,)."""

    started: jax.Array  # bool
    triggered: jax.Array  # bool: the grasp controller took over the swinging hand
    caught: jax.Array  # bool: the hold began
    decided: jax.Array  # bool: success or failure is final
    success: jax.Array  # bool
    cause: jax.Array  # int32, index into CAUSES
    t_trigger: jax.Array  # time of the trigger since the swing began [s]
    swing_time: jax.Array  # swing start to hold start [s]
    cycle_time: jax.Array  # swing start to the next swing's start (swing + hold + release) [s]
    energy: jax.Array  # integral of sum |tau * dq| over all actuators [J]
    energy_elbow: jax.Array  # integral of |tau * dq| of the elbow [J]
    u2: jax.Array  # integral of tau_elbow^2 [N^2 m^2 s]
    peak_torque: jax.Array  # max |tau_elbow| [N m]
    slip: jax.Array  # max travel (x-z) of the new hand's grasp point over its window [m]
    slip_roll: jax.Array  # max |delta tilt| of the new hand over its window [rad]
    offset: jax.Array  # max x-z distance of the new grasp point from its bar axis [m]
    regrasps: jax.Array  # re-grasps of the new grip before the old hand let go [-]


class Check(NamedTuple):
    """The holds being verified, one slot per hand (A, B); each field (2, ...)."""

    active: jax.Array  # bool
    swing: jax.Array  # int32: the swing in which this hand caught its bar
    bar: jax.Array  # int32
    t_hold: jax.Array  # time since the hold began [s]
    settled: jax.Array  # bool: t_hold >= settle_time; xz0, roll0 are set
    xz0: jax.Array  # (2, 2) grasp point (x, z) once settled [m]
    roll0: jax.Array  # hand tilt once settled [rad]
    t_released: jax.Array  # time since the old hand let go; < 0 before [s]


class State(NamedTuple):
    """Environment state (a pytree)."""

    data: mjx.Data
    ctrl: br.CtrlState
    stats: SwingStats
    check: Check
    holder_bar: jax.Array  # int32: bar of the holding hand
    done: jax.Array  # bool: the episode has ended (failure or fault); metrics frozen
    fault: jax.Array  # bool: a NaN or diverged state occurred
    steps: jax.Array  # int32 physics steps taken
    bars: jax.Array  # (n_bars, 2) bar axes (x, z) of the episode (its row or course) [m]


class Sensed(NamedTuple):
    """What the controller and the success test read of a physics state; stands in for an
    ``mjx.Data`` when the physics is MuJoCo C (:meth:`BrachiationEnv.start`)."""

    qpos: jax.Array  # (nq,)
    qvel: jax.Array  # (nv,)
    site_xpos: jax.Array  # (nsite, 3) [m]


class Trace(NamedTuple):
    """Optional per-step records of :meth:`BrachiationEnv.rollout` (leading time axis)."""

    qpos: jax.Array  # (T, nq)
    obs: jax.Array  # (T, 5)
    action: jax.Array  # (T,) elbow torque in the holding frame [N m]
    phase: jax.Array  # (T,)
    swing: jax.Array  # (T,)


def _empty_stats(n: int) -> SwingStats:
    z = jnp.zeros(n)
    b = jnp.zeros(n, bool)
    return SwingStats(
        started=b.at[0].set(True),
        triggered=b,
        caught=b,
        decided=b,
        success=b,
        cause=jnp.zeros(n, jnp.int32),
        t_trigger=z - 1.0,
        swing_time=z,
        cycle_time=z,
        energy=z,
        energy_elbow=z,
        u2=z,
        peak_torque=z,
        slip=z,
        slip_roll=z,
        offset=z,
        regrasps=z,
    )


class BrachiationEnv:
    """The environment; see the module docstring."""

    def __init__(
        self,
        m: mujoco.MjModel,
        spec: EnvSpec | None = None,
        grasp_fn: Callable | None = None,
        cfg: RobotConfig | None = None,
    ) -> None:
        self.cfg = cfg or default_robot()
        self.spec = (spec or EnvSpec()).validate()
        self.m = m
        self.lay = br.layout(m)
        self.sites, self.bar_xz = br.sites_and_bars(m)
        self.bar_ids = br.bar_geoms(m)
        lim = self.cfg.finger_torque_limit
        self.grasp_fn = grasp_fn or (lambda q, dq: grasp.close_torques(q, dq, lim))
        self.dt = float(m.opt.timestep)
        self.act_dof = jnp.asarray([int(m.jnt_dofadr[m.actuator_trnid[i, 0]]) for i in range(m.nu)])
        # Start qpos: hand A closed on its bar (fingers do not depend on the arm).
        self.qpos_template = jnp.asarray(grasp.closed_start_qpos(self.cfg), jnp.float32)
        self.first_bar = int(self.cfg.first_bar)

    # -- reset / observe / step ------------------------------------------------------------

    def reset(self, rng: jax.Array, params: EnvParams, gains: br.Gains) -> State:
        """Start of an episode: hand A holds bar ``first_bar`` at arm angles ``params.q0``."""
        del rng  # start states are inputs (params.q0); kept for the usual signature
        qpos = start_qpos(self.lay, self.qpos_template, params.q0)
        # poses only: the first step reads site_xpos, and mjx.step recomputes the rest
        data = make_data(params.mx, qpos, kinematics_only=True)
        return self.start(data, params.mx.geom_pos[self.bar_ids][:, jnp.array([0, 2])])

    def start(self, data, bars: jax.Array | None = None) -> State:
        """The state at the start of an episode whose physics is ``data`` (an ``mjx.Data``,
        or any pytree with ``qpos``, ``qvel`` and ``site_xpos``, e.g. :class:`Sensed`) on
        the bars ``bars`` (n_bars, 2) (x, z) [m] (default: those of the env's model)."""
        cs = br.initial_state(self.first_bar + 1)
        n = self.spec.max_swings
        i32 = jnp.int32
        check = Check(
            active=jnp.zeros(2, bool),
            swing=jnp.full(2, -1, i32),
            bar=jnp.full(2, self.first_bar, i32),
            t_hold=jnp.zeros(2),
            settled=jnp.zeros(2, bool),
            xz0=jnp.zeros((2, 2)),
            roll0=jnp.zeros(2),
            t_released=jnp.full(2, -1.0),
        )
        return State(
            data=data,
            ctrl=cs,
            stats=_empty_stats(n),
            check=check,
            holder_bar=jnp.array(self.first_bar, i32),
            done=jnp.array(False),
            fault=jnp.array(False),
            steps=jnp.array(0, i32),
            bars=jnp.asarray(self.bar_xz if bars is None else bars, jnp.float32),
        )

    def observe(self, state: State) -> jax.Array:
        """Swing-policy input (5,) [t, q1, q2, dq1, dq2] in the holding frame."""
        return br.observe(self.lay, state.ctrl, state.data.qpos, state.data.qvel)

    def step(self, params: EnvParams, gains: br.Gains, state: State, action: jax.Array) -> State:
        """One physics step with elbow torque ``action`` [N m] (holding frame) during SWING."""
        ctrl, cs_next = self.command(gains, state, action)
        d_new = self.physics(params.mx, state.data.replace(ctrl=ctrl))
        return self.advance(state, ctrl, cs_next, d_new)

    def command(
        self, gains: br.Gains, state: State, action: jax.Array
    ) -> tuple[jax.Array, br.CtrlState]:
        """The actuator commands (nu,) of this step and the controller's next state."""
        d = state.data
        gp = d.site_xpos[self.sites]
        return br.control(
            self.lay, gains, self.grasp_fn, state.ctrl, d.qpos, d.qvel, gp, state.bars,
            self.dt, action,
        )  # fmt: skip

    def advance(self, state: State, ctrl: jax.Array, cs_next: br.CtrlState, d_new) -> State:
        """The state after the physics stepped to ``d_new`` under ``ctrl``: the fault check,
        the metrics and the success test.  ``d_new`` is of the kind of ``state.data`` (an
        ``mjx.Data``, or a :class:`Sensed` of a MuJoCo C step)."""
        sp, lay, dt = self.spec, self.lay, self.dt
        d, cs = state.data, state.ctrl
        ok = (
            jnp.all(jnp.isfinite(d_new.qpos))
            & jnp.all(jnp.isfinite(d_new.qvel))
            & (jnp.max(jnp.abs(d_new.qvel)) < sp.max_speed)
        )
        new_fault = ok == False  # noqa: E712 (traced)
        # Freeze a faulted environment so that no NaN is carried on.
        d_new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), d_new, d)
        live = ~state.done
        k = jnp.clip(cs.swing, 0, sp.max_swings - 1)
        st = state.stats

        # Energy and torque of this step, booked to the current swing.
        qd = d_new.qvel[self.act_dof]
        tau_e = ctrl[lay.act_elbow]
        add = lambda arr, v: arr.at[k].add(jnp.where(live & ok, v, 0.0))  # noqa: E731
        st = st._replace(
            energy=add(st.energy, jnp.sum(jnp.abs(ctrl * qd)) * dt),
            energy_elbow=add(st.energy_elbow, jnp.abs(tau_e * qd[lay.act_elbow]) * dt),
            u2=add(st.u2, tau_e**2 * dt),
            peak_torque=st.peak_torque.at[k].max(jnp.where(live & ok, jnp.abs(tau_e), 0.0)),
        )

        # Grasp points and hand tilts after the step.
        gp_new = d_new.site_xpos[self.sites]
        _, _, tilt, _ = br.holding_frame(lay, d_new.qpos, d_new.qvel, cs_next.holding)
        dist = lambda hand, bar: jnp.linalg.norm(gp_new[hand, jnp.array([0, 2])] - state.bars[bar])  # noqa: E731

        # Transitions taken in this step.
        newly_trig = cs_next.triggered & ~cs.triggered
        to_hold = (cs_next.phase == br.HOLD) & (cs.phase == br.SWING)
        to_swing = (cs_next.phase == br.SWING) & (cs.phase == br.RELEASE)
        t_now = cs.t_swing + dt
        st = st._replace(
            triggered=st.triggered.at[k].set(st.triggered[k] | (newly_trig & live)),
            t_trigger=st.t_trigger.at[k].set(
                jnp.where(newly_trig & live, cs_next.t_trigger, st.t_trigger[k])
            ),
            caught=st.caught.at[k].set(st.caught[k] | (to_hold & live)),
            swing_time=st.swing_time.at[k].set(jnp.where(to_hold & live, t_now, st.swing_time[k])),
            cycle_time=st.cycle_time.at[k].set(jnp.where(live, t_now, st.cycle_time[k])),
        )
        k_next = jnp.clip(k + 1, 0, sp.max_swings - 1)
        st = st._replace(started=st.started.at[k_next].set(st.started[k_next] | (to_swing & live)))

        # Hold checks, one per hand (their windows overlap: swing k's runs into
        # swing k+1's hold).  The hand that catches in this swing starts its check.
        swinging = 1 - cs.holding
        ch = state.check
        # A re-grasp (Gains.regrasp_open) judges the grip it re-closed: its check starts
        # again there, the travel and roll of the first closing forgotten.
        again = br.reclosed(cs, cs_next) & live
        st = st._replace(
            slip=st.slip.at[k].set(jnp.where(again, 0.0, st.slip[k])),
            slip_roll=st.slip_roll.at[k].set(jnp.where(again, 0.0, st.slip_roll[k])),
            offset=st.offset.at[k].set(jnp.where(again, 0.0, st.offset[k])),
            regrasps=st.regrasps.at[k].add(jnp.where(again, 1.0, 0.0)),
        )
        mine = (jnp.arange(2) == swinging) & (to_hold | again)
        ch = Check(
            active=ch.active | mine,
            swing=jnp.where(mine, k, ch.swing),
            bar=jnp.where(mine, cs.target_bar, ch.bar),
            t_hold=jnp.where(mine, 0.0, ch.t_hold + dt),
            settled=ch.settled & ~mine,
            xz0=ch.xz0,
            roll0=ch.roll0,
            t_released=jnp.where(mine, -1.0, ch.t_released),
        )
        xz = gp_new[:, jnp.array([0, 2])]  # (2, 2)
        settle_now = ch.active & ~ch.settled & (ch.t_hold >= sp.settle_time)
        # At a swap the old hand lets go: the new holder's post-release clock starts.
        released_now = to_swing & (jnp.arange(2) == swinging)
        ch = ch._replace(
            settled=ch.settled | settle_now,
            xz0=jnp.where(settle_now[:, None], xz, ch.xz0),
            roll0=jnp.where(settle_now, tilt, ch.roll0),
            t_released=jnp.where(
                released_now, 0.0, jnp.where(ch.t_released >= 0, ch.t_released + dt, -1.0)
            ),
        )
        j = jnp.clip(ch.swing, 0, sp.max_swings - 1)  # (2,)
        chk_live = ch.active & ch.settled & live
        d_chk = jnp.linalg.norm(xz - state.bars[ch.bar], axis=-1)
        slip = jnp.linalg.norm(xz - ch.xz0, axis=-1)
        roll = jnp.abs(servo.wrap_angle(tilt - ch.roll0))
        z2 = jnp.zeros(2)
        st = st._replace(
            offset=st.offset.at[j].max(jnp.where(chk_live, d_chk, z2)),
            slip=st.slip.at[j].max(jnp.where(chk_live, slip, z2)),
            slip_roll=st.slip_roll.at[j].max(jnp.where(chk_live, roll, z2)),
        )
        dropped = chk_live & (d_chk > sp.fall_distance)
        # A hand that lets go for a flight (Gains.let_go) ends its own check there: it has
        # held the robot through the hold, the release and the swing up to its let-go.
        letting_go = (jnp.arange(2) == cs.holding) & cs_next.flying & ~cs.flying
        finished = chk_live & ((ch.t_released >= sp.check_time) | letting_go)
        slipped = (st.slip[j] > sp.max_slip) | (st.slip_roll[j] > sp.max_slip_roll)
        close_ok = finished & ~dropped & ~slipped
        close_bad = chk_live & (dropped | (finished & slipped))
        cause_j = jnp.where(dropped, DROPPED, SLIPPED)
        # Scatter the (at most two) decisions; inactive hands write index j with False.
        st = st._replace(
            decided=st.decided.at[j].max(close_ok | close_bad),
            success=st.success.at[j].max(close_ok),
            cause=st.cause.at[j].max(jnp.where(close_bad, cause_j, 0)),
        )
        ch = ch._replace(active=ch.active & ~(close_ok | close_bad))

        # Failures of the current swing: the holding hand fell off, a timeout, a fault.
        holder_bar = jnp.where(to_swing, cs.target_bar, state.holder_bar)
        # A hand that let go for a flight (Gains.let_go) is away from its bar on purpose.
        holding_on = (cs.phase == br.SWING) & ~cs.flying
        fell = live & holding_on & (dist(cs.holding, state.holder_bar) > sp.fall_distance)
        fell = fell & ~to_swing
        missed = live & (cs.phase == br.SWING) & (cs.t_swing > sp.swing_timeout)
        fault_now = live & new_fault
        fail_k = fell | missed | fault_now
        cause_k = jnp.where(fault_now, FAULT, jnp.where(fell, FELL, MISSED))
        already = st.decided[k]
        st = st._replace(
            decided=st.decided.at[k].set(st.decided[k] | fail_k),
            cause=st.cause.at[k].set(jnp.where(fail_k & ~already, cause_k, st.cause[k])),
        )
        # A fault also fails the holds being checked (they cannot be verified any more).
        pend = ch.active & fault_now & (ch.swing != k)
        st = st._replace(
            decided=st.decided.at[j].max(pend),
            cause=st.cause.at[j].max(jnp.where(pend, FAULT, 0)),
        )
        # A hand that lost its bar ends the episode (the robot cannot continue);
        # a hold that slipped too far fails its swing but the episode goes on.
        done = state.done | fail_k | jnp.any(close_bad & dropped)
        return State(
            data=d_new,
            ctrl=cs_next,
            stats=st,
            check=ch,
            holder_bar=holder_bar,
            done=done,
            fault=state.fault | new_fault,
            steps=state.steps + 1,
            bars=state.bars,
        )

    def physics(self, mx: mjx.Model, d: mjx.Data) -> mjx.Data:
        """One physics step, ``mjx.step``.  :meth:`step` reads only ``qpos``, ``qvel`` and
        ``site_xpos`` of the result, so a subclass may step another simulator here (the
        soak benchmark steps MuJoCo C) and keep the controller and the metrics."""
        return sim.step(mx, d)

    # -- rollout ---------------------------------------------------------------------------

    def rollout(
        self,
        policy: Callable[[jax.Array, jax.Array], jax.Array],
        params: EnvParams,
        gains: br.Gains,
        n_steps: int,
        record_every: int = 0,
        until: Callable[[State], jax.Array] | None = None,
        chunk: int = 100,
    ) -> tuple[State, Trace | None]:
        """Run ``policy(obs (5,), ctrl) -> elbow torque`` for ``n_steps`` in a ``lax.scan``
        (``ctrl`` the :class:`brachx.control.brachiation.CtrlState`: a policy reads the holding
        hand, or the swing index for per-swing plans, from it).

        With ``record_every`` = k > 0 a :class:`Trace` of every k-th step is
        returned (for replay and plots); otherwise ``None``.  Without a record, ``until``
        (state -> bool, :func:`brachx.eval.rollouts.settled`), checked every ``chunk`` steps,
        stops the episode there (under ``vmap`` each is held where it stopped; the last
        ``n_steps % chunk`` steps run for all).
        """
        s0 = self.reset(jax.random.key(0), params, gains)

        def one(s, _):
            obs = self.observe(s)
            a = policy(obs, s.ctrl)
            s = self.step(params, gains, s, a)
            return s, (s.data.qpos, obs, a, s.ctrl.phase, s.ctrl.swing)

        if record_every <= 0:
            stepped = lambda c, x: (one(c, x)[0], None)  # noqa: E731
            if until is None:
                s, _ = jax.lax.scan(stepped, s0, None, length=n_steps)
                return finalize(s), None
            full = n_steps // chunk

            def body(c):
                return jax.lax.scan(stepped, c[0], None, length=chunk)[0], c[1] + 1

            s, _ = jax.lax.while_loop(
                lambda c: (c[1] < full) & ~until(c[0]), body, (s0, jnp.int32(0))
            )
            s, _ = jax.lax.scan(stepped, s, None, length=n_steps - full * chunk)
            return finalize(s), None

        def chunk(s, _):
            s, rec = jax.lax.scan(one, s, None, length=record_every)
            return s, jax.tree.map(lambda a: a[-1], rec)

        s, rec = jax.lax.scan(chunk, s0, None, length=n_steps // record_every)
        return finalize(s), Trace(*rec)

    def run_until(
        self,
        policy: Callable[[jax.Array, jax.Array], jax.Array],
        params: EnvParams,
        gains: br.Gains,
        state: State,
        stop: Callable[[State], jax.Array],
        max_steps: int,
        chunk: int = 50,
    ) -> State:
        """Step ``state`` with ``policy`` until ``stop(state)`` holds (the state it first held
        in is returned as it was) or for at most ``max_steps`` (a multiple of ``chunk``
        steps): one segment of an episode whose next part needs something computed between
        the segments, such as a move planned from the state the last one left.  Under
        ``vmap`` the loop runs until every episode has stopped; each is held where it did."""

        def one(s, _):
            s_new = self.step(params, gains, s, policy(self.observe(s), s.ctrl))
            halt = stop(s)
            return jax.tree.map(lambda a, b: jnp.where(halt, a, b), s, s_new), None

        def body(c):
            s, i = c
            s, _ = jax.lax.scan(one, s, None, length=chunk)
            return s, i + chunk

        def cond(c):
            s, i = c
            return (i < max_steps) & ~stop(s)

        s, _ = jax.lax.while_loop(cond, body, (state, jnp.array(0, jnp.int32)))
        return s


def finalize(state: State) -> State:
    """Mark swings that started but were not decided by the end of the rollout UNFINISHED."""
    st = state.stats
    open_ = st.started & ~st.decided
    return state._replace(stats=st._replace(cause=jnp.where(open_, UNFINISHED, st.cause)))


def steps_for(n_swings: int, gains: br.Gains, spec: EnvSpec, dt: float, margin: float = 0.2) -> int:
    """Physics steps for ``n_swings`` nominal cycles plus the last hold check [-] (a cycle
    with a secure handover may wait up to ``secure_wait`` longer, and each of its re-grasps
    adds ``regrasp_open`` and another ``hold_time``); every swing at the longest
    ``swing_time`` where it is given swing by swing."""
    swing = float(np.max(np.asarray(gains.swing_time)))
    cycle = swing + float(gains.hold_time) + float(np.max(np.asarray(gains.release_time)))
    if float(gains.secure_offset) > 0:
        cycle += float(gains.secure_wait)
        if float(gains.regrasp_open) > 0:  # each re-grasp: open, then a whole hold again
            cycle += float(gains.regrasp_tries) * (
                float(gains.regrasp_open) + float(gains.hold_time)
            )
    seconds = n_swings * (cycle + margin) + spec.check_time + 0.05
    return int(np.ceil(seconds / dt))


def start_qpos(lay: br.Layout, template: jax.Array, q0: jax.Array) -> jax.Array:
    """Full-model qpos at the start of an episode: ``template`` (hand A closed on its bar)
    with the arm at ``q0 = (q1, q2)`` [rad] and hand B upright (:func:`servo.full_state`).
    """
    q0 = jnp.asarray(q0)
    upright = servo.full_state(3, q0, jnp.zeros_like(q0))[0][2]
    qpos = jnp.asarray(template)
    qpos = qpos.at[lay.wrist[0]].set(q0[0]).at[lay.elbow].set(q0[1])
    return qpos.at[lay.wrist[1]].set(upright.astype(qpos.dtype))


def seat_old_bar(m: mujoco.MjModel, cfg: RobotConfig, q0: np.ndarray) -> np.ndarray:
    """Move the bar that hand B has just let go of into hand B at the start posture ``q0``.

    An episode starts the moment hand B lets go of its old bar (bar ``first_bar - 1``).
    With perturbed lengths or start angles, hand B's grasp point is up to several cm away
    from that bar's nominal place, and 2 cm inside it for almost half of the in-distribution
    draws (a state no robot can be in).  The bar is therefore placed where hand B held it:
    its axis through the grasp point ``grasp_b`` (x, z) at ``q0``.  The other bars keep the
    row's spacing.  Changes ``m.geom_pos`` in place; returns the bar's new (x, z) [m].
    """
    d = mujoco.MjData(m)
    lay = br.layout(m)
    d.qpos[:] = np.asarray(start_qpos(lay, jnp.asarray(m.key_qpos[0]), jnp.asarray(q0)))
    mujoco.mj_kinematics(m, d)
    xz = d.site("grasp_b").xpos[[0, 2]].copy()
    bar = m.geom(f"bar{cfg.first_bar - 1}").id
    m.geom_pos[bar, 0], m.geom_pos[bar, 2] = xz
    return xz


def robot_batch(
    cfgs: list[RobotConfig],
    always: tuple[str, ...] = (),
    q0: np.ndarray | None = None,
    courses: np.ndarray | None = None,
    flight: bool = False,
) -> tuple[mjx.Model, mjx.Model, mujoco.MjModel]:
    """(batched mjx.Model, its vmap in_axes, the first robot's MjModel) of full models, on
    their bar rows or, robot i, on the course ``courses[i]`` (n, B, 2) (with ``flight``
    gaps allowed, :func:`brachx.robot.course.check_course`).

    Pass ``always = brachx.robot.batch.perturbed_fields()`` to give every perturbation size
    the same in_axes, so that one compiled rollout serves them all.  With the start angles
    ``q0`` (n, 2) each robot's old bar is seated in its hand B (:func:`seat_old_bar`).
    """
    bars = [None] * len(cfgs) if courses is None else list(courses)
    models = [mjcf.build_full_model(c, b, flight) for c, b in zip(cfgs, bars, strict=True)]
    if q0 is not None:
        for m, c, q in zip(models, cfgs, q0, strict=True):
            seat_old_bar(m, c, q)
    mx, axes = batched_mjx_model(models, always)
    return mx, axes, models[0]
