"""DAgger relabelling with the experts' own feedback law (beyond the paper).

The experts are PD trackers of per-robot plans, so their torque is known in every state
(:class:`ExpertLaw`); rolling the policy out on the experts' own robots from their starts
and labelling the visited states with that torque gives on-policy regression targets.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from brachx.datasets import experts
from brachx.envs.swing import RobotPool, pool_of
from brachx.learn.gail.settings import Settings
from brachx.robot import servo
from brachx.robot.perturb import Perturbation, Ranges


class ExpertLaw(NamedTuple):
    """The experts' feedback law along their recorded swings (for DAgger labels).

    The experts are PD trackers, ``tau = kp (q2_des - q2) + kd (dq2_des - dq2)``
    (Eq. 7, elbow only); along its own recorded rollout expert k applied
    ``torques[k, i]`` in ``states[k, i]``, so by linearity the expert's torque in
    any other state (t_i, q, dq) is ``torques[k, i] + kp (q2_k,i - q2) +
    kd (dq2_k,i - dq2)``, clipped.  From t = T on, PD holds the plan's terminal
    state ``final[k]`` (the posture with hand B on the bar, at rest), as PD does
    in the full model: ``kp (q2_F - q2) + kd (dq2_F - dq2)``.  (Holding the last
    recorded state instead would push the caught hand toward where the expert's
    tracking left it, centimetres off the bar.)
    """

    states: jax.Array  # (K, S+1, 5) [t, q1, q2, dq1, dq2] recorded every dt
    torques: jax.Array  # (K, S, 1) [N m]
    final: jax.Array  # (K, 4) the plan's terminal state xF [rad, rad/s]
    dt: float  # recording period [s]
    kp: float  # [N m / rad]
    kd: float  # [N m s / rad]
    limit: float  # torque clip [N m]


def expert_law(data: experts.ExpertData, limit: float) -> ExpertLaw:
    """The :class:`ExpertLaw` of a loaded dataset (every row converged, see ``load_experts``)."""
    st = np.asarray(data.states, np.float32)
    if not np.all(np.isfinite(st)):
        raise ValueError("expert_law needs converged experts only (load_experts(..., True))")
    dt = float(st[0, 1, 0] - st[0, 0, 0])
    cfg = data.config
    return ExpertLaw(
        jnp.asarray(st),
        jnp.asarray(np.asarray(data.torques, np.float32)),
        jnp.asarray(np.asarray(data.arrays["xF"], np.float32)),
        dt,
        float(cfg["kp"]),
        float(cfg["kd"]),
        float(limit),
    )


def expert_torque(law: ExpertLaw, k: jax.Array, obs: jax.Array) -> jax.Array:
    """Expert ``k``'s elbow torque (1,) [N m] in the state ``obs`` (>= 5,) [t, q1, q2, dq1, dq2]."""
    n = law.torques.shape[1]
    i_t = jnp.round(obs[0] / law.dt).astype(jnp.int32)
    i = jnp.clip(i_t, 0, n - 1)
    x = law.states[k, i]
    track = law.torques[k, i, 0] + servo.pd_law(law.kp, law.kd, x[2], obs[2], x[4], obs[4], jnp.inf)
    xf = law.final[k]
    hold = servo.pd_law(law.kp, law.kd, xf[1], obs[2], xf[3], obs[4], jnp.inf)
    tau = jnp.where(i_t >= n, hold, track)
    return jnp.clip(tau, -law.limit, law.limit)[None]


class Dagger(NamedTuple):
    """What DAgger relabelling needs: the experts' robots and their feedback law."""

    pool: RobotPool  # robot k = expert k, starting where it started
    law: ExpertLaw


def expert_pool(data: experts.ExpertData, sim_dt: float) -> RobotPool:
    """The expert dataset's own robots, robot k = expert k, starting at its ``x0`` posture
    and swinging to its bar (``bar_offset``).

    For DAgger relabelling (:func:`expert_torque`): a rollout on robot k from
    ``q_start[k]`` with no angle perturbation starts where expert k started.
    """
    a, cfg = data.arrays, data.config
    pert = Perturbation(
        mass_scale=np.asarray(a["mass_scale"], np.float64),
        length_offset=np.asarray(a["length_offset"], np.float64),
        angle_offset=np.asarray(a["angle_offset"], np.float64),
    )
    ranges = Ranges(float(cfg["mass_range"]), float(cfg["length_range"]))
    x0 = np.asarray(a["x0"], np.float64)[:, :2]
    return pool_of(pert, sim_dt, ranges, q_start=x0, bar=np.asarray(a["bar_offset"], np.float64))


def make_dagger(s: Settings, data: experts.ExpertData) -> Dagger:
    """The :class:`Dagger` of a loaded (converged-only) expert dataset."""
    return Dagger(expert_pool(data, s.sim_dt), expert_law(data, s.torque_limit))
