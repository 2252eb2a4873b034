"""The multi-phase ricochetal NLP (swing, release, flight, catch) in JAX, jitted and vmapped.

Owns :class:`RicochetProblem`, :func:`make_problem`, :func:`check_ricochet_request`, the
initial guess :func:`guess_nodes` (shared with the CasADi reference
:mod:`brachx.trajopt.ricochet_ipopt`), the chain structure of the NLP and
:func:`solve_ricochet`, which solves a batch of problems from several T1 guesses in one
compiled call and keeps each problem's best converged guess.

The NLP is the reference's, term by term (so the two agree to the tolerances; checked in
``tests/trajopt/test_ricochet.py``):

1. swing on the holding bar at (0, 0): the swing model as the full model's controller
   moves it (``swing_model.params_for(cfg)``, hand B servoed upright), N1 nodes,
   x_1 = x0, T1 in bounds;
2. release: y_1 = ``flight.from_swing(x_N1, (0, 0))`` (the pivot at rest, theta = q1);
3. flight: the flight model (``flight.params_for(cfg, locks)``), N2 nodes, T2 in bounds;
4. catch at the last flight node: hand B's grasp point at the target (gap, height),
   |v_B| <= v_catch and, with ``approach`` = 1, v_Bx >= 0 and v_Bz >= 0;

trapezoidal collocation with dt_i = T_i / (N_i - 1) in both phases, objective
sum u^2 dt over both (the paper's minimum torque squared) + ``time_weight`` (T1 + T2),
|u| <= u_max and |q2| <= the elbow range at every node.

As a :class:`brachx.trajopt.chain.Chain`: every node is w (13,) = (state (8,), u, T,
s (3,)): a swing node's state is (q1, q2, dq1, dq2) padded with four zeros, a flight
node's is (x, z, theta, q2, rates); T is the node's copy of its phase's duration, linked
by T_{k+1} = T_k.  The catch inequalities g <= 0 are posed as g + s = 0 with the slacks
s >= 0 of the last node (their bounds in the PHR term); measured on the 0.5 m gap and on
8 perturbed problems (``brachx.bench.ricochet.draw(8, 1)``, 600 Newton steps per guess),
the slack form converged 6 of 8 where g in the PHR term directly converged 3, and reached
IPOPT's optimum on every variant of the 0.5 m gap where the direct form stopped in a worse
local one when the speed bound was loose.  The padded entries and the unused slacks have
the objective 1/2 pad^2 and no constraint, so they stay exactly zero and add nothing.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from brachx.robot import acrobot, flight, mjcf, swing_model
from brachx.robot.acrobot import AcrobotParams
from brachx.robot.config import RobotConfig, default_robot
from brachx.trajopt.chain import Chain, ChainSolution, Phase, solve_chain
from brachx.trajopt.problem import trapezoid_weights
from brachx.trajopt.solver import SolverOptions
from brachx.utils.errors import InputError

NODE = 13  # (state (8,), u, T, catch slacks (3,))
U, T = 8, 9  # indices of the torque and the phase duration in a node
S = slice(10, 13)  # the catch inequalities' slacks (used at the last node only)
HALF_PERIOD = 0.6  # about the hanging robot's half period of swing [s], for the guesses
T1_BOUNDS = (0.2, 1.5)  # [s]: longer pumping swings pass near the inverted posture
T2_BOUNDS = (0.05, 1.0)  # [s]
T1_GUESSES = (0.6, 1.0, 1.5)  # [s], clipped into the T1 bounds
T2_GUESS = 0.25  # [s]
RELEASE_GUESS = (math.pi / 4, 0.0)  # (q1, q2) [rad] at the release, for the guesses
V_CATCH = 1.0  # bound on hand B's speed at the catch [m/s]
LOCK_ITERATIONS = 2  # re-solves with the flight's wrists locked at the release (plan_flights)

# rho_0 = 100: from the guess, 1000 (the swing solver's) stalls at a violation of 1e-4 on
# the gap of 0.5 m (400 steps) where 100 converges; 60 inner steps per multiplier update
# converged 7 of 8 tuning problems (600 steps per guess) against 6 with 30, 0 with 10 or 5.
# 2000 steps: with the servo swing phase the nominal gaps of 0.45-0.7 m from T1 = 0.6 s
# converge 6 of 6 (in 502-1607 steps) against 3 of 6 with 1000.
DEFAULT_OPTIONS = SolverOptions(max_iterations=2000, max_inner=60, penalty_init=100.0)


class RicochetProblem(NamedTuple):
    """One ricochetal move (a pytree; a batch adds a leading axis to every leaf)."""

    swing: AcrobotParams  # the swing phase's acrobot
    flight: AcrobotParams  # the flight model (both hands open, wrists locked)
    x0: jax.Array  # (4,) start [q1, q2, dq1, dq2] [rad, rad/s]
    target: jax.Array  # (2,) the target bar's grasp point (x, z) from the holding bar's [m]
    v_catch: jax.Array  # () bound on |v_B| at the catch [m/s]
    approach: jax.Array  # () 1: v_Bx, v_Bz >= 0 at the catch; 0: no sign constraint
    time_weight: jax.Array  # () weight on T1 + T2 [N^2 m^2]
    u_max: jax.Array  # () elbow torque bound [N m]
    q2_max: jax.Array  # () elbow angle bound [rad]
    t1_bounds: jax.Array  # (2,) [s]
    t2_bounds: jax.Array  # (2,) [s]


def check_ricochet_request(
    gap: float,
    height: float,
    v_catch: float,
    t1_bounds: tuple[float, float],
    t2_bounds: tuple[float, float],
) -> None:
    """Refuse a request that cannot be posed, naming the field and value (InputError).

    A gap that no swing and flight can cross is not refused here: it is posed, and the
    solver reports it as not converged with its violation.
    """
    for name, v in (("gap", gap), ("height", height), ("v_catch", v_catch)):
        if not math.isfinite(v):
            raise InputError(f"{name}={v} must be finite")
    if gap <= 0:
        raise InputError(f"gap={gap} must be > 0 m")
    if v_catch < 0:
        raise InputError(f"v_catch={v_catch} must be >= 0 m/s")
    for name, (lo, hi) in (("t1_bounds", t1_bounds), ("t2_bounds", t2_bounds)):
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise InputError(f"{name}=({lo}, {hi}) must be finite with 0 < min <= max [s]")


def check_nodes(n1: int, n2: int) -> None:
    """Refuse fewer than 3 collocation nodes in either phase (InputError, naming it)."""
    for name, n in (("n1", n1), ("n2", n2)):
        if n < 3:
            raise InputError(f"{name}={n} must be >= 3 nodes")


def default_locks(cfg: RobotConfig) -> flight.FlightLocks:
    """The wrist locks of the flight: the start posture's release."""
    return flight.FlightLocks.at_release(*mjcf.start_posture(cfg))


def make_problem(
    cfg: RobotConfig | None = None,
    gap: float = 0.75,
    height: float = 0.0,
    x0: np.ndarray | None = None,
    v_catch: float = V_CATCH,
    t1_bounds: tuple[float, float] = T1_BOUNDS,
    t2_bounds: tuple[float, float] = T2_BOUNDS,
    approach: bool = True,
    time_weight: float = 0.0,
    u_max: float | None = None,
    locks: flight.FlightLocks | None = None,
    dtype=np.float64,
) -> RicochetProblem:
    """The problem for robot ``cfg`` (default :func:`default_robot`); ``x0`` defaults to
    the start posture at rest, ``u_max`` to ``cfg.elbow_torque_limit``, ``locks`` to
    :func:`default_locks`.  Float64 needs ``jax_enable_x64``."""
    cfg = cfg or default_robot()
    check_ricochet_request(gap, height, v_catch, t1_bounds, t2_bounds)
    if x0 is None:
        x0 = np.array([*mjcf.start_posture(cfg), 0.0, 0.0])
    x0 = np.asarray(x0, np.float64)
    if x0.shape != (4,) or not np.all(np.isfinite(x0)):
        raise InputError(f"x0={x0.tolist()} must be 4 finite numbers [rad, rad/s]")
    a = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return RicochetProblem(
        swing=jax.tree.map(a, swing_model.params_for(cfg)),
        flight=jax.tree.map(a, flight.params_for(cfg, locks or default_locks(cfg))),
        x0=a(x0),
        target=a([gap, height]),
        v_catch=a(v_catch),
        approach=a(1.0 if approach else 0.0),
        time_weight=a(time_weight),
        u_max=a(cfg.elbow_torque_limit if u_max is None else u_max),
        q2_max=a(math.radians(cfg.elbow_range_deg)),
        t1_bounds=a(t1_bounds),
        t2_bounds=a(t2_bounds),
    )


def half_swings_for(t1: float) -> int:
    """The odd number of half-swings nearest ``t1`` / HALF_PERIOD (at least 1) [-]."""
    return 2 * max(0, round((t1 / HALF_PERIOD - 1) / 2)) + 1


def guess_nodes(
    x0: jax.Array,
    target: jax.Array,
    t1: jax.Array,
    t2: jax.Array,
    half_swings: int,
    n1: int,
    n2: int,
    pflight: AcrobotParams,
    release: tuple[float, float] = RELEASE_GUESS,
) -> tuple[jax.Array, jax.Array]:
    """Initial (swing nodes (N1, 5) (x, u), flight nodes (N2, 9) (y, u)) for the T1 guess
    ``t1`` and T2 guess ``t2`` [s] (traceable), ``half_swings`` (static, odd).

    The swing is a growing oscillation q1(t) = sgn A(t) cos(phi(t)), sgn the side x0 starts
    on (-1 from rest), A linear from |q1(0)| to the amplitude that puts q1 at the release
    guess, phi from 0 to n pi - pi/3 (n odd, the half-swings nearest t1 / HALF_PERIOD, so
    the guess ends rising towards +x); q2 on a straight line to the release guess; the
    rates the guess's time derivatives; u = 0.  The flight is the straight line (constant
    velocity) from the release pose to the pose that puts hand B on the target with the
    release posture.
    """
    q1r, q2r = release
    t = jnp.linspace(0.0, t1, n1)
    sgn = jnp.where(x0[0] != 0, jnp.sign(x0[0]), -1.0)
    phi_end = half_swings * math.pi - math.pi / 3
    omega = phi_end / t1
    phi = omega * t
    a0, a1 = jnp.abs(x0[0]), q1r / (sgn * math.cos(phi_end))
    amp = a0 + (a1 - a0) * t / t1
    q1 = sgn * amp * jnp.cos(phi)
    dq1 = sgn * ((a1 - a0) / t1 * jnp.cos(phi) - amp * omega * jnp.sin(phi))
    q2 = x0[1] + (q2r - x0[1]) * t / t1
    dq2 = jnp.full(n1, 1.0) * (q2r - x0[1]) / t1
    x = jnp.stack([q1, q2, dq1, dq2], 1).at[0].set(x0)
    w1 = jnp.concatenate([x, jnp.zeros((n1, 1), x.dtype)], 1)
    s0 = jnp.stack([0.0 * x[-1, 0], 0.0 * x[-1, 0], x[-1, 0], x[-1, 1]])
    s1 = s0.at[:2].set(target - acrobot.hand_position(pflight, s0[2:]))
    tau = jnp.linspace(0.0, 1.0, n2)[:, None]
    s = s0 + (s1 - s0) * tau
    ds = jnp.broadcast_to((s1 - s0) / t2, (n2, 4))
    return w1, jnp.concatenate([s, ds, jnp.zeros((n2, 1), x.dtype)], 1)


def catch_inequalities(p: RicochetProblem, w: jax.Array) -> jax.Array:
    """(3,) <= 0 at the catch: |v_B|^2 <= v_catch^2 and, with ``approach``, -v_Bx, -v_Bz."""
    v = flight.hand_b_velocity(p.flight, w[:8])
    return jnp.stack([v @ v - p.v_catch**2, -p.approach * v[0], -p.approach * v[1]])


def _bounds(w: jax.Array, q2: jax.Array, p: RicochetProblem, tb: jax.Array) -> jax.Array:
    """(6,) <= 0: |u| <= u_max, |q2| <= q2_max, T in tb."""
    return jnp.stack(
        [
            w[U] - p.u_max,
            -w[U] - p.u_max,
            q2 - p.q2_max,
            -q2 - p.q2_max,
            w[T] - tb[1],
            tb[0] - w[T],
        ]
    )


@functools.lru_cache(maxsize=8)
def ricochet_chain(n1: int, n2: int) -> Chain:
    """The NLP (module docstring) with N1 swing and N2 flight nodes as a chain."""
    wt1, wt2 = trapezoid_weights(n1, np.float64), trapezoid_weights(n2, np.float64)

    def swing_objective(p: RicochetProblem, k, w):
        run = wt1[k].astype(w.dtype) * w[U] ** 2 * w[T] / (n1 - 1)
        pads = 0.5 * (jnp.sum(w[4:8] ** 2) + jnp.sum(w[S] ** 2))
        return run + p.time_weight * w[T] / n1 + pads

    def flight_objective(p: RicochetProblem, k, w):
        run = wt2[k].astype(w.dtype) * w[U] ** 2 * w[T] / (n2 - 1) + p.time_weight * w[T] / n2
        return run + jnp.where(k < n2 - 1, 0.5 * jnp.sum(w[S] ** 2), 0.0)

    def release(p: RicochetProblem, wa, wb):
        return wb[:8] - flight.from_swing(wa[:4], jnp.zeros(2, wa.dtype))

    def catch(p: RicochetProblem, w):
        hand = flight.hand_b_position(p.flight, w[:4]) - p.target
        return jnp.concatenate([hand, catch_inequalities(p, w) + w[S]])

    def swing_dynamics(p: RicochetProblem, w):
        return acrobot.forward_dynamics(p.swing, w[:4], w[U : U + 1])

    def flight_dynamics(p: RicochetProblem, w):
        return flight.forward_dynamics(p.flight, w[:8], w[U : U + 1])

    swing = Phase(
        n1,
        4,
        T,
        swing_dynamics,
        swing_objective,
        lambda p, k, w: _bounds(w, w[1], p, p.t1_bounds),
    )
    fly = Phase(
        n2,
        8,
        T,
        flight_dynamics,
        flight_objective,
        lambda p, k, w: jnp.concatenate([_bounds(w, w[3], p, p.t2_bounds), -w[S]]),
    )
    return Chain(
        node_dim=NODE,
        phases=(swing, fly),
        joints=(release,),
        first=lambda p, w: w[:4] - p.x0,
        last=catch,
    )


def initial_nodes(p: RicochetProblem, t1: float, t2: float, n1: int, n2: int) -> jax.Array:
    """The chain's nodes (N1 + N2, 13) of :func:`guess_nodes` from the T1 guess ``t1`` and
    the T2 guess ``t2`` clipped into the problem's bounds (the half-swings from ``t1``), the
    elbow angles clipped into theirs, the catch slacks where the guess's catch puts them."""
    t1c = jnp.clip(t1, p.t1_bounds[0], p.t1_bounds[1])
    t2c = jnp.clip(t2, p.t2_bounds[0], p.t2_bounds[1])
    w1, w2 = guess_nodes(p.x0, p.target, t1c, t2c, half_swings_for(t1), n1, n2, p.flight)
    dtype = p.x0.dtype
    sw = jnp.zeros((n1, NODE), dtype)
    sw = sw.at[:, :4].set(w1[:, :4]).at[:, T].set(t1c)
    fl = jnp.zeros((n2, NODE), dtype).at[:, :8].set(w2[:, :8]).at[:, T].set(t2c)
    w = jnp.concatenate([sw, fl])
    q2max = p.q2_max
    w = w.at[:n1, 1].set(jnp.clip(w[:n1, 1], -q2max, q2max))
    w = w.at[n1:, 3].set(jnp.clip(w[n1:, 3], -q2max, q2max))
    return w.at[-1, S].set(jnp.maximum(0.0, -catch_inequalities(p, w[-1])))


class RicochetSolution(NamedTuple):
    """The kept guess of one problem (a batch adds a leading axis)."""

    x1: jax.Array  # (N1, 4) swing states [rad, rad/s]
    u1: jax.Array  # (N1,) swing torques [N m]
    y2: jax.Array  # (N2, 8) flight states [m, rad, m/s, rad/s]
    u2: jax.Array  # (N2,) flight torques [N m]
    t1: jax.Array  # () swing duration [s]
    t2: jax.Array  # () flight duration [s]
    objective: jax.Array  # () sum u^2 dt + time_weight (T1 + T2) [N^2 m^2 s]
    max_violation: jax.Array  # () largest equality or inequality violation
    converged: jax.Array  # () bool: the kept guess converged
    guesses_converged: jax.Array  # () int: how many T1 guesses converged
    iterations: jax.Array  # () int: Newton steps, all guesses together
    catch_velocity: jax.Array  # (2,) hand B at the catch [m/s]


def objective(p: RicochetProblem, w: jax.Array, n1: int) -> jax.Array:
    """sum u^2 dt over both phases + time_weight (T1 + T2) [N^2 m^2 s] of nodes w (N, 13),
    with each phase's duration its first node's (the pads and slacks left out)."""
    n2 = w.shape[0] - n1
    t1, t2 = w[0, T], w[n1, T]
    run1 = jnp.sum(trapezoid_weights(n1, w.dtype) * w[:n1, U] ** 2) * t1 / (n1 - 1)
    run2 = jnp.sum(trapezoid_weights(n2, w.dtype) * w[n1:, U] ** 2) * t2 / (n2 - 1)
    return run1 + run2 + p.time_weight * (t1 + t2)


def _keep_best(p: RicochetProblem, sols: ChainSolution, n1: int) -> RicochetSolution:
    """The lowest-objective converged guess (else the least violating) of (G,) solutions."""
    viol = jnp.maximum(sols.max_equality, sols.max_inequality)
    key = jnp.where(sols.converged, sols.objective, jnp.inf)
    best = jnp.where(jnp.any(sols.converged), jnp.argmin(key), jnp.argmin(viol))
    w = sols.w[best]
    return RicochetSolution(
        x1=w[:n1, :4],
        u1=w[:n1, U],
        y2=w[n1:, :8],
        u2=w[n1:, U],
        t1=w[0, T],
        t2=w[n1, T],
        objective=objective(p, w, n1),
        max_violation=viol[best],
        converged=sols.converged[best],
        guesses_converged=jnp.sum(sols.converged),
        iterations=jnp.sum(sols.iterations),
        catch_velocity=flight.hand_b_velocity(p.flight, w[-1, :8]),
    )


def start_nodes(p: RicochetProblem, sol: RicochetSolution) -> jax.Array:
    """The chain's nodes (N1 + N2, 13) of one solution, to start a solve from (its catch
    slacks where its catch puts them for ``p``)."""
    n1, n2 = sol.x1.shape[0], sol.y2.shape[0]
    dtype = p.x0.dtype
    sw = jnp.zeros((n1, NODE), dtype).at[:, :4].set(sol.x1).at[:, U].set(sol.u1)
    fl = jnp.zeros((n2, NODE), dtype).at[:, :8].set(sol.y2).at[:, U].set(sol.u2)
    w = jnp.concatenate([sw.at[:, T].set(sol.t1), fl.at[:, T].set(sol.t2)])
    return w.at[-1, S].set(jnp.maximum(0.0, -catch_inequalities(p, w[-1])))


@functools.lru_cache(maxsize=8)
def _program(n1: int, n2: int, options: SolverOptions):
    """``jit(vmap(one))``: each problem solved from each of its (G, N1 + N2, 13) start nodes,
    the best kept.  A warm start is G = 1, so a solve from one T1 guess and a solve from a
    solution run the same program (one compilation, about 2 min on 2 cores)."""
    chain = ricochet_chain(n1, n2)

    def one(p: RicochetProblem, w0: jax.Array) -> RicochetSolution:
        sols = jax.vmap(lambda w: solve_chain(chain, p, w, options))(w0)
        return _keep_best(p, sols, n1)

    return jax.jit(jax.vmap(one))


@functools.lru_cache(maxsize=8)
def _guess_program(n1: int, n2: int, guesses: tuple[float, ...], t2: float):
    """``jit(vmap)`` of :func:`initial_nodes` over a batch: (B, G, N1 + N2, 13)."""
    nodes = lambda p: jnp.stack([initial_nodes(p, g, t2, n1, n2) for g in guesses])  # noqa: E731
    return jax.jit(jax.vmap(nodes))


_start_program = jax.jit(jax.vmap(lambda p, s: start_nodes(p, s)[None]))  # (B, 1, N1 + N2, 13)


def solve_ricochet(
    problems: RicochetProblem,
    n1: int = 40,
    n2: int = 20,
    t1_guesses: tuple[float, ...] = T1_GUESSES,
    t2_guess: float = T2_GUESS,
    options: SolverOptions = DEFAULT_OPTIONS,
    start: RicochetSolution | None = None,
) -> RicochetSolution:
    """Solve a batch of problems (every leaf with a leading axis B) from each T1 guess, or
    each from its solution in ``start`` (a batch of B, N1 and N2 nodes), in one compiled
    program per (n1, n2, options, number of starts); returns the batch of kept guesses.
    Only ``converged`` ones may be used."""
    check_nodes(n1, n2)
    if start is not None:
        got = (start.x1.shape[-2], start.y2.shape[-2])
        if got != (n1, n2):
            raise InputError(f"start has (n1, n2)={got}, the solve asks for {(n1, n2)}")
        w0 = _start_program(problems, start)
    elif not t1_guesses:
        raise InputError("t1_guesses=() must name at least one T1 guess [s]")
    else:
        guesses = tuple(float(g) for g in t1_guesses)
        w0 = _guess_program(n1, n2, guesses, float(t2_guess))(problems)
    return _program(n1, n2, options)(problems, w0)


def release_locks(
    sol: RicochetSolution, tilts: np.ndarray | None = None
) -> list[flight.FlightLocks]:
    """The wrist locks of each solution's release posture (a batch gives a list), the holding
    hands at the world tilts ``tilts`` (B,) [rad] (default upright)."""
    x = np.asarray(sol.x1, np.float64)[..., -1, :2].reshape(-1, 2)
    t = np.zeros(len(x)) if tilts is None else np.asarray(tilts, np.float64).reshape(-1)
    return [
        flight.FlightLocks.at_release(float(q1), float(q2), float(ti))
        for (q1, q2), ti in zip(x, t, strict=True)
    ]


def plan_flights(
    cfgs: list[RobotConfig],
    gap: float,
    height: float = 0.0,
    x0s: np.ndarray | None = None,
    start: RicochetSolution | None = None,
    iterations: int = LOCK_ITERATIONS,
    n1: int = 40,
    n2: int = 20,
    options: SolverOptions = DEFAULT_OPTIONS,
    tilts: np.ndarray | None = None,
) -> tuple[RicochetProblem, RicochetSolution]:
    """Ricochetal moves of the robots ``cfgs`` over one gap, with the flight model's wrists
    locked where the planned swing leaves them; returns (problems, solutions), batches of
    ``len(cfgs)``.  Float64 needs ``jax_enable_x64``.

    The flight model fuses each hand into its link at a lock angle, and the full model
    releases its bar at the plan's release posture, not at the start posture of
    :func:`default_locks`: on the nominal robot at 0.75 m those locks put the flight's
    centre of mass 3.1 cm ahead of the full model's and its velocity 10 % high, and the
    released hand falls 5-15 cm short of the bar.  So the moves are solved (from the T1
    guesses with :func:`default_locks`, or from ``start``, a batch of one solution per
    robot, with that solution's release locks; a warm start that fails is solved again from
    the guesses), and then ``iterations`` times again from their own solutions with the locks
    of their own release (:func:`release_locks`); on the
    nominal robot at 0.75 m the release angle moves by 0.12, then 0.017, then 0.001 rad.
    ``x0s`` (B, 4) are the start states (default each robot's start posture at rest),
    ``tilts`` (B,) the holding hands' world tilts on their bars [rad] (default upright, as
    they close at the start; after swings on a bar the hand has rolled around it).
    """
    if iterations < 0:
        raise InputError(f"iterations={iterations} must be >= 0")
    if start is None:
        locks = [default_locks(c) for c in cfgs]
    else:
        locks = release_locks(start, tilts)
        if len(locks) != len(cfgs):
            raise InputError(f"start has {len(locks)} solutions for {len(cfgs)} robots")

    def problems(locks):
        x0 = [None] * len(cfgs) if x0s is None else list(np.asarray(x0s, np.float64))
        return stack(
            [
                make_problem(c, gap=gap, height=height, x0=x, locks=k)
                for c, x, k in zip(cfgs, x0, locks, strict=True)
            ]
        )

    probs = problems(locks)
    sol = solve_ricochet(probs, n1, n2, options=options, start=start)
    if start is not None and not bool(np.all(np.asarray(sol.converged))):
        # a warm start that failed is solved again from the T1 guesses
        fresh = solve_ricochet(probs, n1, n2, options=options)
        sol = merge(sol, fresh, np.asarray(fresh.converged) & ~np.asarray(sol.converged))
    for _ in range(iterations):
        probs = problems(release_locks(sol, tilts))
        sol = solve_ricochet(probs, n1, n2, options=options, start=sol)
    return probs, sol


def merge(a: RicochetSolution, b: RicochetSolution, take_b: np.ndarray) -> RicochetSolution:
    """The batch of ``a`` with ``b``'s solutions where ``take_b`` (B,) is true."""
    take = jnp.asarray(take_b)
    pick = lambda x, y: jnp.where(take.reshape(take.shape + (1,) * (x.ndim - 1)), y, x)  # noqa: E731
    return jax.tree.map(pick, a, b)


def stack(problems: list[RicochetProblem]) -> RicochetProblem:
    """A batch from single problems."""
    return jax.tree.map(lambda *a: jnp.stack(a), *problems)
