"""Grasp scenarios, teacher data collection and grasp-success evaluation (MuJoCo C).

A *scenario* is one attempt of hand A to grasp its bar and carry the robot:

1. **Close.**  The robot is held (root joints deleted via ``MjSpec``, as in
   :func:`brachx.control.grasp.closed_start_qpos`; the arm is pinned at ``arm_q``)
   while a controller closes hand A for ``close_time`` [s], starting from the
   finger state ``(finger_q0, finger_dq0)``.  The bar has radius
   ``bar_radius`` and its axis sits ``bar_offset`` away from the hand's
   nominal grasp point.
2. **Hold.**  The robot is released into the full model (38 DOF) with arm
   velocities ``arm_dq`` and swings freely from hand A for ``hold_time`` [s];
   the controller keeps driving hand A, hand B is opened, the arm is passive.

Success: after the first ``settle_time`` [s] of the hold, the grasp point (hand
A's body origin, site ``grasp_a``) moves less than ``max_slip`` [m] for the rest
of the hold, the simulation stays finite (no NaN, no MuJoCo instability
warning), and hand A still touches its bar at the end.  The settling window is
there because a bar met off-centre seats itself in the hook when the load comes
on: the hand moves by up to the approach offset in the first ~50 ms, which is
not slip; the displacement since release is reported separately (``travel``).

Scenarios are pytrees of arrays sampled with ``jax.random`` (pure, vmappable);
the simulation itself runs in MuJoCo C, many scenarios in lockstep so that a
controller is called once per time step on a batch of hands ``(N, 16)``.  A
controller is ``controller(q (N, 16) [rad], dq (N, 16) [rad/s]) -> tau (N, 16)
[N m]`` (NumPy or JAX arrays); torques are clipped to the actuator limit before
they are applied.

Bar offset convention: ``bar_offset = (x, z)`` in the world (and hand A) frame;
+x points away from the palm (the palm's front face is 1 mm from the bar at
zero offset, so negative x would start the bar inside the palm), +z points
along the fingers.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from brachx.control import grasp
from brachx.robot import hand, mjcf
from brachx.robot.config import RobotConfig, default_robot
from brachx.robot.perturb import PAPER_RANGES

Controller = Callable[[Any, Any], Any]


@functools.cache
def finger_ranges() -> np.ndarray:
    """(16, 2) finger joint ranges [rad] of one hand, read from the compiled MJCF."""
    m = mjcf.build_full_model(default_robot())
    ids = [m.joint(n).id for n in hand.finger_joint_names("a_")]
    ranges = np.array(m.jnt_range[ids])
    ranges.setflags(write=False)
    return ranges


class Scenario(NamedTuple):
    """One grasp scenario (leading batch axes ``...`` allowed on every field)."""

    bar_radius: jax.Array  # (...,) bar radius [m]
    bar_offset: jax.Array  # (..., 2) bar axis minus nominal grasp point, world (x, z) [m]
    finger_q0: jax.Array  # (..., 16) hand A finger positions when closing starts [rad]
    finger_dq0: jax.Array  # (..., 16) hand A finger velocities when closing starts [rad/s]
    arm_q: jax.Array  # (..., 2) (wrist_a, elbow) held while closing [rad]
    arm_dq: jax.Array  # (..., 2) (wrist_a, elbow) velocities at release [rad/s]


@dataclasses.dataclass(frozen=True)
class ScenarioRanges:
    """Distribution of scenarios (static configuration); every draw is uniform."""

    bar_radius: tuple[float, float] = (0.015, 0.03)  # [m]
    offset_x: tuple[float, float] = (0.0, 0.01)  # bar offset away from the palm [m]
    offset_z: tuple[float, float] = (-0.01, 0.01)  # bar offset along the fingers [m]
    finger_q_noise: float = 0.15  # open posture + U(-a, a), clipped to joint ranges [rad]
    finger_dq_noise: float = 1.0  # finger velocities U(-a, a) [rad/s]
    arm_q_noise_deg: float = PAPER_RANGES.angle_deg  # start posture (q1, q2) + U(-a, a) [deg]
    arm_dq_range: float = 2.0  # arm velocities at release U(-a, a) [rad/s]


@dataclasses.dataclass(frozen=True)
class EpisodeSettings:
    """Timing and success threshold of a scenario (static configuration)."""

    close_time: float = grasp.CLOSE_TIME  # robot held while the hand closes [s]
    hold_time: float = 1.0  # robot free, hanging from hand A [s]
    settle_time: float = 0.1  # after release, the bar seats itself in the hook [s]
    max_slip: float = 0.01  # largest grasp-point displacement after settling [m]
    record_every: int = 2  # keep every k-th control step as training data [-]
    chunk: int = 32  # scenarios simulated in lockstep (memory: ~16 MB each) [-]


def sample_scenarios(
    rng: jax.Array, n: int, ranges: ScenarioRanges, cfg: RobotConfig | None = None
) -> Scenario:
    """``n`` scenarios drawn from ``ranges`` (fields with leading axis ``n``)."""
    return _sample(rng, n, ranges, cfg or default_robot())


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _sample(rng: jax.Array, n: int, ranges: ScenarioRanges, cfg: RobotConfig) -> Scenario:
    ks = jax.random.split(rng, 7)
    lim = jnp.asarray(finger_ranges())
    u = lambda k, shape, lo, hi: jax.random.uniform(k, shape, minval=lo, maxval=hi)  # noqa: E731
    a = ranges.finger_q_noise
    q0 = jnp.clip(jnp.asarray(grasp.OPEN_TARGET) + u(ks[2], (n, 16), -a, a), lim[:, 0], lim[:, 1])
    start = jnp.asarray(mjcf.start_posture(cfg))
    return Scenario(
        bar_radius=u(ks[0], (n,), *ranges.bar_radius),
        bar_offset=jnp.stack(
            [u(ks[1], (n,), *ranges.offset_x), u(ks[6], (n,), *ranges.offset_z)], axis=-1
        ),
        finger_q0=q0,
        finger_dq0=u(ks[3], (n, 16), -ranges.finger_dq_noise, ranges.finger_dq_noise),
        arm_q=start
        + u(
            ks[4],
            (n, 2),
            -math.radians(ranges.arm_q_noise_deg),
            math.radians(ranges.arm_q_noise_deg),
        ),
        arm_dq=u(ks[5], (n, 2), -ranges.arm_dq_range, ranges.arm_dq_range),
    )


def nominal_scenario(cfg: RobotConfig | None = None, n: int = 1) -> Scenario:
    """``n`` copies of the nominal scenario: ``cfg``'s bar, no offset, open hand, at rest."""
    cfg = cfg or default_robot()
    return Scenario(
        bar_radius=jnp.full((n,), cfg.bar_radius),
        bar_offset=jnp.zeros((n, 2)),
        finger_q0=jnp.tile(jnp.asarray(grasp.OPEN_TARGET), (n, 1)),
        finger_dq0=jnp.zeros((n, 16)),
        arm_q=jnp.tile(jnp.asarray(mjcf.start_posture(cfg)), (n, 1)),
        arm_dq=jnp.zeros((n, 2)),
    )


def take(sc: Scenario, idx: Any) -> Scenario:
    """Scenarios ``idx`` (an index or index array along the leading axis)."""
    return jax.tree.map(lambda x: x[idx], sc)


def teacher(limit: float) -> Controller:
    """The scripted teacher :func:`brachx.control.grasp.close_torques` on a batch (NumPy)."""
    return lambda q, dq: grasp.close_torques(np.asarray(q), np.asarray(dq), limit)


class Outcome(NamedTuple):
    """Per-scenario results of :func:`run_scenarios` (NumPy, leading axis N)."""

    success: np.ndarray  # (N,) bool
    slip: np.ndarray  # (N,) largest grasp-point displacement after settling [m] (inf: diverged)
    travel: np.ndarray  # (N,) largest grasp-point displacement since release [m]
    roll: np.ndarray  # (N,) range of the hand's rotation about the bar during the hold [rad]
    finite: np.ndarray  # (N,) bool: no NaN and no MuJoCo instability warning
    contact: np.ndarray  # (N,) bool: hand A touches its bar at the end
    q: np.ndarray | None  # (N, T, 16) recorded finger positions [rad] (record=True)
    dq: np.ndarray | None  # (N, T, 16) recorded finger velocities [rad/s]
    tau: np.ndarray | None  # (N, T, 16) torques the controller commanded (clipped) [N m]


# Per-scenario fields of an Outcome (the rest are recorded trajectories).
SUMMARY_FIELDS = ("success", "slip", "travel", "roll", "finite", "contact")


def failure_causes(out: Outcome) -> dict[str, int]:
    """Counts of failed scenarios by cause: diverged, lost contact, slipped (in contact)."""
    diverged = ~out.finite
    lost = out.finite & ~out.contact
    slipped = out.finite & out.contact & ~out.success
    return {
        "diverged": int(diverged.sum()),
        "lost_contact": int(lost.sum()),
        "slip": int(slipped.sum()),
    }


class _Idx(NamedTuple):
    qa: np.ndarray
    da: np.ndarray
    aa: np.ndarray
    qb: np.ndarray
    db: np.ndarray
    ab: np.ndarray
    arm_q: np.ndarray
    arm_d: np.ndarray


def _indices(m: mujoco.MjModel) -> _Idx:
    qa, da, aa = grasp.hand_indices(m, "a_")
    qb, db, ab = grasp.hand_indices(m, "b_")
    arm_q = np.array([mjcf.joint_qpos_index(m, n) for n in mjcf.ARM_JOINTS])
    arm_d = np.array([mjcf.joint_dof_index(m, n) for n in mjcf.ARM_JOINTS])
    return _Idx(qa, da, aa, qb, db, ab, arm_q, arm_d)


def _models(cfg: RobotConfig, offset: np.ndarray) -> tuple[mujoco.MjModel, mujoco.MjModel]:
    """(held model without root joints and with hand A moved by -offset, full model)."""
    full = mjcf.build_full_model(cfg)
    spec = mjcf.held_spec(cfg)
    body = spec.body("hand_a")
    body.pos = np.asarray(body.pos) - np.array([offset[0], 0.0, offset[1]])
    return spec.compile(), full


_BAD = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


def _diverged(d: mujoco.MjData) -> bool:
    return any(d.warning[w].number > 0 for w in _BAD) or not (
        np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    )


def _start(
    sc: Scenario, i: int, cfg: RobotConfig
) -> tuple[mujoco.MjModel, mujoco.MjData, mujoco.MjModel]:
    """Held model and data at the start of closing, and the full model, of scenario ``i``."""
    held, full = _models(cfg.replace(bar_radius=float(sc.bar_radius[i])), sc.bar_offset[i])
    d_full = mujoco.MjData(full)
    mujoco.mj_resetDataKeyframe(full, d_full, full.key("start").id)
    d = mujoco.MjData(held)
    d.qpos[:] = d_full.qpos[3:]
    ih = _indices(held)
    q1, q2 = (float(v) for v in sc.arm_q[i])
    d.qpos[ih.arm_q] = (q1, q2, mjcf.upright_wrist_b(q1, q2))
    d.qpos[ih.qa] = sc.finger_q0[i]
    d.qvel[ih.da] = sc.finger_dq0[i]
    mujoco.mj_forward(held, d)
    return held, d, full


class _Lockstep:
    """N (model, data) pairs stepped together; the controller sees all hands at once."""

    def __init__(self, models, datas, controller: Controller, limit: float) -> None:
        self.models, self.datas = models, datas
        self.idx = _indices(models[0])
        self.controller, self.limit = controller, limit
        self.arm_hold = np.stack([d.qpos[self.idx.arm_q] for d in datas])

    def hands(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ix = self.idx
        return (
            np.stack([d.qpos[ix.qa] for d in self.datas]),
            np.stack([d.qvel[ix.da] for d in self.datas]),
            np.stack([d.qpos[ix.qb] for d in self.datas]),
            np.stack([d.qvel[ix.db] for d in self.datas]),
        )

    def step(self, pin_arm: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control step; returns hand A's (q, dq, tau) (N, 16) before it."""
        ix, lim = self.idx, self.limit
        qa, dqa, qb, dqb = self.hands()
        tau = np.clip(np.asarray(self.controller(qa, dqa), dtype=np.float64), -lim, lim)
        tau_b = grasp.open_torques(qb, dqb, lim)
        for i, (m, d) in enumerate(zip(self.models, self.datas, strict=True)):
            d.ctrl[ix.aa] = tau[i]
            d.ctrl[ix.ab] = tau_b[i]
            mujoco.mj_step(m, d)
            if pin_arm:  # the robot is held while the hand closes
                d.qpos[ix.arm_q] = self.arm_hold[i]
                d.qvel[ix.arm_d] = 0.0
        return qa, dqa, tau


def _run_chunk(
    sc: Scenario, controller: Controller, cfg: RobotConfig, ep: EpisodeSettings, record: bool
) -> Outcome:
    n = int(sc.bar_radius.shape[0])
    starts = [_start(sc, i, cfg) for i in range(n)]
    lim = cfg.finger_torque_limit
    close = _Lockstep([s[0] for s in starts], [s[1] for s in starts], controller, lim)
    recs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    n_close = int(round(ep.close_time / cfg.timestep))
    n_hold = int(round(ep.hold_time / cfg.timestep))
    n_settle = int(round(ep.settle_time / cfg.timestep))
    for k in range(n_close):
        out = close.step(pin_arm=True)
        if record and k % ep.record_every == 0:
            recs.append(out)

    # Release: the held state goes into the full model, root at the hand's offset.
    full = [s[2] for s in starts]
    datas = []
    for i, (m, dh) in enumerate(zip(full, close.datas, strict=True)):
        d = mujoco.MjData(m)
        d.qpos[:3] = (-sc.bar_offset[i, 0], -sc.bar_offset[i, 1], 0.0)
        d.qpos[3:] = dh.qpos
        d.qvel[3:] = dh.qvel
        d.qvel[[mjcf.joint_dof_index(m, j) for j in mjcf.ARM_JOINTS[:2]]] = sc.arm_dq[i]
        mujoco.mj_forward(m, d)
        datas.append(d)
    finite = np.array([not _diverged(d) for d in close.datas])
    hold = _Lockstep(full, datas, controller, lim)
    site, body = full[0].site("grasp_a").id, full[0].body("hand_a").id
    grasp_pt = lambda: np.stack([d.site_xpos[site] for d in datas])  # noqa: E731
    g_release = grasp_pt()
    g_settled = g_release
    travel, slip = np.zeros(n), np.zeros(n)
    roll_lo, roll_hi = np.full(n, np.inf), np.full(n, -np.inf)
    for k in range(n_hold):
        out = hold.step(pin_arm=False)
        if record and (n_close + k) % ep.record_every == 0:
            recs.append(out)
        g = grasp_pt()
        if k + 1 == n_settle:
            g_settled = g
        travel = np.maximum(travel, np.linalg.norm(g - g_release, axis=1))
        if k + 1 >= n_settle:
            slip = np.maximum(slip, np.linalg.norm(g - g_settled, axis=1))
        xm = np.stack([d.xmat[body] for d in datas])
        roll = np.arctan2(xm[:, 2], xm[:, 8])  # rotation about -y (see grasp.grasp_record)
        roll_lo, roll_hi = np.minimum(roll_lo, roll), np.maximum(roll_hi, roll)

    bar = full[0].geom(f"bar{cfg.first_bar}").id
    hand_geoms = {g for g in range(full[0].ngeom) if full[0].geom(g).name.startswith("a_")}
    contact = np.zeros(n, bool)
    for i, d in enumerate(datas):
        finite[i] &= not _diverged(d)
        for c in d.contact[: d.ncon]:
            pair = (int(c.geom1), int(c.geom2))
            contact[i] |= bar in pair and bool(hand_geoms & set(pair))
    slip = np.where(finite & np.isfinite(slip), slip, np.inf)
    travel = np.where(finite & np.isfinite(travel), travel, np.inf)
    success = finite & contact & (slip < ep.max_slip)
    q = dq = tau = None
    if record:
        q, dq, tau = (np.stack([r[j] for r in recs], axis=1) for j in range(3))
    return Outcome(success, slip, travel, roll_hi - roll_lo, finite, contact, q, dq, tau)


def run_scenarios(
    sc: Scenario,
    controller: Controller,
    cfg: RobotConfig | None = None,
    ep: EpisodeSettings | None = None,
    record: bool = False,
    progress: Callable[[int], None] | None = None,
) -> Outcome:
    """Simulate every scenario of ``sc`` (leading axis N) with ``controller`` on hand A.

    With ``record`` the finger states and commanded torques of every
    ``ep.record_every``-th control step (close and hold) are returned,
    shape (N, T, 16).  ``progress`` is called with the scenarios of each chunk as it ends.
    """
    cfg = cfg or default_robot()
    ep = ep or EpisodeSettings()
    sc = jax.tree.map(lambda x: np.asarray(x, np.float64), sc)
    n = sc.bar_radius.shape[0]
    parts = []
    for s in range(0, n, ep.chunk):
        parts.append(_run_chunk(take(sc, slice(s, s + ep.chunk)), controller, cfg, ep, record))
        if progress is not None:
            progress(min(ep.chunk, n - s))
    return Outcome(
        *(None if parts[0][j] is None else np.concatenate([p[j] for p in parts]) for j in range(9))
    )


class Dataset(NamedTuple):
    """Teacher samples: inputs and targets of the grasp regressor (float32)."""

    q: np.ndarray  # (S, 16) finger positions [rad]
    dq: np.ndarray  # (S, 16) finger velocities [rad/s]
    tau: np.ndarray  # (S, 16) teacher torques [N m]


def to_dataset(out: Outcome) -> Dataset:
    """Samples of the successful scenarios of a recorded ``out``, flattened over time."""
    if out.q is None:
        raise ValueError("to_dataset needs an Outcome recorded with record=True")
    keep = out.success
    flat = lambda x: x[keep].reshape(-1, x.shape[-1]).astype(np.float32)  # noqa: E731
    return Dataset(flat(out.q), flat(out.dq), flat(out.tau))
