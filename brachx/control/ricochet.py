"""Ricochetal moves on the full model: the reference the controller tracks through swing and
flight, and the controller settings of one move.

A move is a solution of :mod:`brachx.trajopt.ricochet` (swing on the holding bar for T1,
release, flight for T2, catch).  The brachiation controller (:mod:`brachx.control.brachiation`)
runs it as one swing: the elbow tracks :func:`move_reference` by Eq. (7) in the holding frame
(in flight q1 is the flight model's link-1 angle theta, q2 the elbow: the same frame),
the holding hand opens at ``Gains.let_go`` = T1 - ``LET_GO_LEAD`` and the catch is the usual
trigger on the target bar with ``Gains.swing_time`` = T1 + T2 (:func:`move_gains`).

``LET_GO_LEAD``: the fingers take about 0.1 s to open (1.2 N m per joint), and the hook
holds the bar until they have.  Measured on the nominal robot from its start posture (plans
with their wrists locked at the release, see :func:`brachx.trajopt.ricochet.plan_flights`):
with the hand opened at T1 the bar holds it 0.1 s longer and hand B falls 15-18 cm short.
In MuJoCo C (scripted grasp, IPOPT's plans) leads of 0.02-0.06 s catch the 0.65 and 0.75 m
gaps, 0.02-0.04 s the 0.85 m gap and only 0.02 s the 0.95 m gap, whose faster swing leaves
the bar sooner; on the JAX solver's plan of the 0.75 m gap (another local optimum) 0.02 and
0.04 s catch in MuJoCo C.  In MJX (the grasp regressor) the same plan is caught and held with
leads of 0.03 and 0.04 s, and missed with 0, 0.01, 0.02, 0.06, 0.08 and 0.1 s: MJX's contacts
let the opening hand go a little later.  Over 64 episodes in MJX (the nominal robot, start
angles drawn over the expert ranges, seed 5, IPOPT's plans, the grasp regressor) with the
paper's trigger distance of 0.10 m: leads of 0.01, 0.015, 0.02, 0.03, 0.04 and 0.05 s caught
and held 0, 7.8, 81.2, 70.3, 59.4 and 57.8 %, the failures mostly fingers closed in front of
the bar; with ``TRIGGER_RADIUS`` = 0.06 m, 0.02 and 0.03 s both 100 % [94.3, 100] (0.14 m:
0 %).  The lead is 0.03 s, the farther of the two from the cliff below 0.02 s.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from brachx.control import brachiation as br
from brachx.control import pd
from brachx.robot import acrobot, flight
from brachx.trajopt.ricochet import RicochetProblem, RicochetSolution

LET_GO_LEAD = 0.03  # the holding hand opens this long before the planned release [s]
# The swinging hand's fingers close within this of the target bar [m] (0.10 in a swing, the
# paper's): the flight brings the hand in at about 0.3 m/s, so at 0.10 m they close in front
# of the bar (measured below).
TRIGGER_RADIUS = 0.06
REFERENCE_NODES = 401  # samples of a move's reference, uniform over T1 + T2 [-]
FLIGHT_ANGLES = np.array([2, 3, 6, 7])  # (theta, q2, dtheta, dq2) of a flight state y (8,)


def _phase_reference(t_end, x, u, derivative) -> pd.Reference:
    n = x.shape[0]
    dx = jax.vmap(derivative)(x, u[:, None])
    return pd.Reference(jnp.linspace(0.0, t_end, n), x, dx, u[:, None])


@functools.partial(jax.jit, static_argnames=("nodes", "dtype"))  # one program, not op by op
def move_reference(
    problem: RicochetProblem, sol: RicochetSolution, nodes: int = REFERENCE_NODES, dtype=jnp.float32
) -> pd.Reference:
    """The :class:`~brachx.control.pd.Reference` of one move (``jax.vmap`` it for batches):
    ``nodes`` uniform samples over [0, T1 + T2] of each phase's collocation interpolant
    (:func:`brachx.control.pd.reference_at`), the flight's states as (theta, q2, dtheta,
    dq2), each sample's derivative that of its phase's model at the sample."""
    r1 = _phase_reference(
        sol.t1, sol.x1, sol.u1, lambda x, u: acrobot.forward_dynamics(problem.swing, x, u)
    )
    r2 = _phase_reference(
        sol.t2, sol.y2, sol.u2, lambda y, u: flight.forward_dynamics(problem.flight, y, u)
    )
    t = jnp.linspace(0.0, sol.t1 + sol.t2, nodes)

    def sample(tk):
        xs, us = pd.reference_at(r1, tk)
        ys, uf = pd.reference_at(r2, tk - sol.t1)
        fs = acrobot.forward_dynamics(problem.swing, xs, us)
        ff = flight.forward_dynamics(problem.flight, ys, uf)[FLIGHT_ANGLES]
        swing = tk <= sol.t1
        x = jnp.where(swing, xs, ys[FLIGHT_ANGLES])
        return x, jnp.where(swing, fs, ff), jnp.where(swing, us, uf)

    x, dx, u = jax.vmap(sample)(t)
    cast = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    return pd.Reference(cast(t), cast(x), cast(dx), cast(u))


def move_gains(
    g: br.Gains,
    sol: RicochetSolution,
    lead: float = LET_GO_LEAD,
    trigger_radius: float = TRIGGER_RADIUS,
    swing: int | jax.Array = 0,
    swings: int = 2,
) -> br.Gains:
    """``g`` for the episode's swing ``swing`` (of ``swings``) run as the move ``sol`` (one,
    or a batch with ``g``'s leaves batched alike): let-go (T1 - ``lead`` in that swing,
    never in the others: they hold on), swing time (T1 + T2) [s] and the grasp trigger
    distance [m]."""
    f = g.let_go.dtype
    t1 = jnp.asarray(sol.t1, f)
    let_go = jnp.where(jnp.arange(swings) == swing, (t1 - lead)[..., None], jnp.inf).astype(f)
    return g._replace(
        let_go=let_go,
        swing_time=jnp.asarray(sol.t1 + sol.t2, f),
        trigger_radius=jnp.full_like(g.trigger_radius, trigger_radius),
    )
