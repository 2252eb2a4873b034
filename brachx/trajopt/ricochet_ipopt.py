"""The reference multi-phase "ricochetal" NLP: swing, release, flight and catch, in CasADi + IPOPT.

Owns :func:`solve_ricochet` (and :func:`simulate`, its check by simulation), the CasADi
flight model :func:`flight_dynamics_function` (the symbolic twin of
:func:`brachx.robot.flight.forward_dynamics`) and the table of ``docs/trajopt.md``
("Swing and flight: the reference NLP", ``python -m brachx.trajopt.ricochet_ipopt``).

Phases, all in the world frame with the holding bar's grasp point at the origin::

    1  swing    x (N1, 4) [q1, q2, dq1, dq2], u1 (N1,), duration T1 in [T1_min, T1_max]:
                the acrobot of :func:`brachx.trajopt.ipopt.forward_dynamics` with the
                swing model the full model's controller moves (``swing_model.params_for(cfg)``),
                x_1 = x0 (e.g. the start posture at rest, hand B leaving its bar).
    2  release  y_1 = from_swing(x_N1, pivot = (0, 0)): the pivot at rest, theta = q1,
                the joint rates carried over (state continuity; no impulse).
    3  flight   y (N2, 8) [x, z, theta, q2, rates], u2 (N2,), duration T2 in
                [T2_min, T2_max]: the flight model (both hands open, wrists locked at
                ``locks``; ``flight.params_for(cfg, locks)``).
    4  catch    hand B's grasp point at the target bar (gap, height) at the last flight
                node, its speed |v_B| <= v_catch (the bar is fixed, so this is its speed
                relative to the bar), and with ``approach=True`` v_Bx >= 0 and v_Bz >= 0:
                the hand arrives moving forward and upward, i.e. from the near side and
                from below (the catch-side half of the wedge idea of the swing NLP, as
                two sign constraints on the end velocity only).

Trapezoidal collocation in both phases with dt_i = T_i / (N_i - 1); objective
sum_k w_k u_k^2 dt_i over both phases (the paper's minimum torque squared, trapezoid
weights) + ``time_weight`` (T1 + T2).  |u| <= u_max and |q2| <= the elbow range are
variable bounds.  The flight dynamics are built symbolically from the same energies as the
JAX model (CasADi jacobians of the link centres of mass give M; the bias is
Mdot ds - dK/ds + dV/ds), and solved for the accelerations with a symbolic 4x4 solve.

Initial guess (one per T1 guess, the best converged one kept): the swing is a growing
oscillation q1(t) = sgn A(t) cos(phi(t)), sgn the side x0 starts on (-1 from rest), A
linear from |q1(0)| to the amplitude that puts q1 at the release guess, phi from 0 to
n pi - pi/3 (n odd, the half-swings nearest T1 / ``HALF_PERIOD``, so the guess ends
rising towards +x), q2 on a straight line to the release guess, the rates the guess's
time derivatives, u = 0; the flight is the straight line (constant velocity) from the
release pose to the pose that puts hand B on the target bar with the release posture.
T1 is bounded to [0.2, 1.5] s by default: longer pumping swings lower the objective
further but swing near the inverted posture, where the replay diverges (below).

Tolerances as :mod:`brachx.trajopt.ipopt` (constr_viol_tol 1e-9, only ``Solve_Succeeded``
counts).  :func:`simulate` re-integrates the solution: classic RK4 at ``substeps`` steps
per collocation interval with the linearly interpolated torque held over each fine step at
its midpoint, the swing with :func:`brachx.robot.acrobot.forward_dynamics` and the flight
with :func:`brachx.robot.flight.rollout` from the simulated release, and reports the miss
distance of hand B's simulated grasp point from the bar at t = T1 + T2 (the collocation
error; it shrinks as N grows).

Left out: the wrists are locked for the whole flight (at ``FlightLocks.at_release`` of a
nominal posture, the start posture by default; :func:`plan_flight` re-solves with the
locks of the solution's release); hand A is
not part of link 1 in the swing and is in the flight (its kinetic energy at the release,
small, is not accounted for); no contacts (links or hands against the bars), no grip
(release and catch are instantaneous, the catch has no impact model) and no floor.

CasADi is an optional dependency (``pip install brachx[bench]``); it is imported on the
first call only.
"""

from __future__ import annotations

import functools
import math
import time
from typing import Any

import numpy as np

from brachx.robot import acrobot, flight, mjcf, swing_model
from brachx.robot.acrobot import AcrobotParams
from brachx.robot.config import RobotConfig, default_robot
from brachx.trajopt.ipopt import (
    DEFAULT_IPOPT,
    NUM_ROBOT,
    casadi_module,
    hand_xz,
    nlpsol_options,
    robot_unpack,
    robot_vector,
)
from brachx.trajopt.ipopt import forward_dynamics as swing_dynamics
from brachx.trajopt.problem import trapezoid_weights
from brachx.trajopt.ricochet import (
    LOCK_ITERATIONS,
    RELEASE_GUESS,
    T1_BOUNDS,
    T1_GUESSES,
    T2_BOUNDS,
    T2_GUESS,
    V_CATCH,
    RicochetSolution,
    default_locks,
    guess_nodes,
    half_swings_for,
)

# p = (swing robot (18,), flight robot (18,), x0 (4,), target (2,), v_catch, time_weight)
NUM_PARAMETERS = 2 * NUM_ROBOT + 4 + 2 + 2
SWING_NODE = 5  # (x (4,), u)
FLIGHT_NODE = 9  # (y (8,), u)


def _direction(ca, a):
    return ca.vertcat(ca.sin(a), -ca.cos(a))


def _across(ca, a):
    return ca.vertcat(ca.cos(a), ca.sin(a))


def _coms(ca, p: AcrobotParams, s):
    """The two link centres of mass (x, z) [m] in the world (flight.com_positions)."""
    a1, a2 = s[2], s[2] + s[3]
    base = s[0:2]
    c1 = base + p.com[0, 0] * _direction(ca, a1) + p.com[0, 1] * _across(ca, a1)
    elbow = base + p.length1 * _direction(ca, a1)
    c2 = elbow + p.com[1, 0] * _direction(ca, a2) + p.com[1, 1] * _across(ca, a2)
    return c1, c2


def hand_b_xz(ca, p: AcrobotParams, s):
    """Hand B's grasp point (2,) [m], world (flight.hand_b_position)."""
    return s[0:2] + ca.vertcat(*hand_xz(ca, p, s[2], s[3]))


@functools.cache
def flight_dynamics_function():
    """CasADi Function (p (18,), y (8,), u (1,)) -> dy/dt (8,) of the flight model.

    M(s) = sum_b m_b J_b^T J_b + sum_b I_b w_b w_b^T + diag(0, 0, armature) with J_b the
    CasADi jacobian of link b's centre of mass; bias = (dM/dt) ds - dK/ds + dV/ds; the
    elbow torque and the damping as :func:`brachx.robot.flight.forward_dynamics`.
    """
    ca = casadi_module()
    pf = ca.SX.sym("p", NUM_ROBOT)
    y = ca.SX.sym("y", 8)
    u = ca.SX.sym("u", 1)
    p = robot_unpack(ca, pf)
    s, ds = y[0:4], y[4:8]
    coms = _coms(ca, p, s)
    jw = [ca.DM([[0, 0, 1, 0]]), ca.DM([[0, 0, 1, 1]])]
    m = ca.diag(ca.vertcat(0, 0, p.armature[0], p.armature[1]))
    for b in range(2):
        jv = ca.jacobian(coms[b], s)
        m = m + p.mass[b] * (jv.T @ jv) + p.inertia[b] * (jw[b].T @ jw[b])
    kinetic = 0.5 * ds.T @ m @ ds
    potential = p.gravity * (p.mass[0] * coms[0][1] + p.mass[1] * coms[1][1])
    bias = ca.jacobian(m @ ds, s) @ ds - ca.gradient(kinetic, s) + ca.gradient(potential, s)
    damping = ca.vertcat(0, 0, p.damping[0] * ds[2], p.damping[1] * ds[3])
    tau = ca.vertcat(0, 0, 0, u) - damping - bias
    dds = ca.solve(m, tau)
    return ca.Function("flight_dynamics", [pf, y, u], [ca.vertcat(ds, dds)])


_SOLVERS: dict[tuple, Any] = {}


def _solver(n1: int, n2: int, settings: tuple[tuple[str, Any], ...]):
    """(IPOPT solver, build seconds: 0 when cached) of the NLP with N1, N2 nodes."""
    key = (n1, n2, settings)
    if key in _SOLVERS:
        return _SOLVERS[key], 0.0
    t0 = time.perf_counter()
    _SOLVERS[key] = _build(n1, n2, settings)
    return _SOLVERS[key], time.perf_counter() - t0


def _layout(n1: int, n2: int) -> dict[str, slice]:
    """Slices of the decision vector z: w1 (5 N1), T1, w2 (9 N2), T2."""
    a = SWING_NODE * n1
    b = a + 1 + FLIGHT_NODE * n2
    return {"w1": slice(0, a), "T1": slice(a, a + 1), "w2": slice(a + 1, b), "T2": slice(b, b + 1)}


def _num_eq(n1: int, n2: int) -> int:
    """Equality rows of g: x0, swing defects, release, flight defects, catch position."""
    return 4 + 4 * (n1 - 1) + 8 + 8 * (n2 - 1) + 2


def _build(n1: int, n2: int, settings: tuple[tuple[str, Any], ...]):
    ca = casadi_module()
    lay = _layout(n1, n2)
    nz = lay["T2"].stop
    z = ca.SX.sym("z", nz)
    p = ca.SX.sym("p", NUM_PARAMETERS)
    ps, pf = robot_unpack(ca, p[0:NUM_ROBOT]), p[NUM_ROBOT : 2 * NUM_ROBOT]
    i = 2 * NUM_ROBOT
    x0, target, v_catch, time_weight = p[i : i + 4], p[i + 4 : i + 6], p[i + 6], p[i + 7]
    pflight = robot_unpack(ca, pf)
    fdyn = flight_dynamics_function()
    w1 = ca.reshape(z[lay["w1"]], SWING_NODE, n1)
    w2 = ca.reshape(z[lay["w2"]], FLIGHT_NODE, n2)
    t1, t2 = z[lay["T1"]], z[lay["T2"]]
    xs = [w1[:4, k] for k in range(n1)]
    u1 = [w1[4, k] for k in range(n1)]
    ys = [w2[:8, k] for k in range(n2)]
    u2 = [w2[8, k] for k in range(n2)]
    dt1, dt2 = t1 / (n1 - 1), t2 / (n2 - 1)
    f1 = [swing_dynamics(ca, ps, xs[k], u1[k]) for k in range(n1)]
    f2 = [fdyn(pf, ys[k], u2[k]) for k in range(n2)]
    wt1, wt2 = (np.asarray(trapezoid_weights(n, np.float64)) for n in (n1, n2))
    objective = dt1 * sum(float(wt1[k]) * u1[k] ** 2 for k in range(n1))
    objective += dt2 * sum(float(wt2[k]) * u2[k] ** 2 for k in range(n2))
    objective += time_weight * (t1 + t2)
    rows = [xs[0] - x0]
    rows += [xs[k + 1] - xs[k] - 0.5 * dt1 * (f1[k] + f1[k + 1]) for k in range(n1 - 1)]
    xe = xs[-1]
    rows.append(ys[0] - ca.vertcat(0, 0, xe[0], xe[1], 0, 0, xe[2], xe[3]))
    rows += [ys[k + 1] - ys[k] - 0.5 * dt2 * (f2[k] + f2[k + 1]) for k in range(n2 - 1)]
    s_end, ds_end = ys[-1][0:4], ys[-1][4:8]
    hand = hand_b_xz(ca, pflight, s_end)
    v_hand = ca.jacobian(hand, s_end) @ ds_end
    rows.append(hand - target)
    # inequalities (<= 0): catch speed, then the approach signs
    rows.append(ca.sumsqr(v_hand) - v_catch**2)
    rows += [-v_hand[0], -v_hand[1]]
    opts = nlpsol_options(settings)
    nlp = {"x": z, "p": p, "f": objective, "g": ca.vertcat(*rows)}
    solver = ca.nlpsol("ricochet_ipopt", "ipopt", nlp, opts)
    extra = ca.Function("catch_velocity", [z, p], [v_hand])
    return solver, extra


def _guess(
    x0: np.ndarray,
    target: np.ndarray,
    t1: float,
    t2: float,
    n1: int,
    n2: int,
    release: tuple[float, float],
    pflight: AcrobotParams,
) -> np.ndarray:
    """Initial z: :func:`brachx.trajopt.ricochet.guess_nodes` in this NLP's layout."""
    w1, w2 = guess_nodes(
        np.asarray(x0), np.asarray(target), t1, t2, half_swings_for(t1), n1, n2, pflight, release
    )
    w1, w2 = np.asarray(w1, np.float64), np.asarray(w2, np.float64)
    return np.concatenate([w1.ravel(), [t1], w2.ravel(), [t2]])


def solve_ricochet(
    cfg: RobotConfig | None = None,
    gap: float = 0.75,
    height: float = 0.0,
    x0: np.ndarray | None = None,
    v_catch: float = V_CATCH,
    n1: int = 100,
    n2: int = 30,
    t1_bounds: tuple[float, float] = T1_BOUNDS,
    t2_bounds: tuple[float, float] = T2_BOUNDS,
    t1_guesses: tuple[float, ...] | None = None,
    t2_guess: float = T2_GUESS,
    release_guess: tuple[float, float] = RELEASE_GUESS,
    approach: bool = True,
    time_weight: float = 0.0,
    u_max: float | None = None,
    locks: flight.FlightLocks | None = None,
    max_iter: int = 1000,
    start: dict | None = None,
    simulate_check: bool = True,
    ipopt_options: dict[str, Any] | None = None,
    release_box: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """Solve the swing-release-flight-catch NLP (module docstring) from each T1 guess.

    Args:
      cfg: the robot (default :func:`default_robot`).
      gap, height: the target bar's grasp point (x, z) [m] relative to the holding bar.
      x0: start state (4,) [q1, q2, dq1, dq2]; default the start posture at rest.
      v_catch: bound on hand B's speed at the catch [m/s].
      n1, n2: nodes of the swing and the flight.
      t1_bounds, t2_bounds: [min, max] of T1, T2 [s].
      t1_guesses: T1 initial guesses [s], each with the odd number of half-swings
        nearest T1 / HALF_PERIOD; default 0.6, 1.0, 1.5 s clipped into ``t1_bounds``.
      t2_guess: T2 initial guess [s]; release_guess: (q1, q2) [rad] at the release.
      approach: require v_Bx >= 0 and v_Bz >= 0 at the catch.
      time_weight: weight on T1 + T2 in the objective [N^2 m^2].
      u_max: elbow torque bound [N m]; default ``cfg.elbow_torque_limit``.
      locks: flight wrist locks; default :func:`default_locks`.
      simulate_check: also run :func:`simulate` on the kept solution.
      start: one solve from this trajectory (x1 (N1, 4), u1 (N1,), y2 (N2, 8), u2 (N2,),
        T1, T2: a JAX solution, say) instead of the T1 guesses.
      release_box: (lo (4,), hi (4,)) bounds on the release state x1(T1) [rad, rad/s], on
        top of the elbow range; default none.

    Returns:
      dict with x1 (N1, 4), u1 (N1,), y2 (N2, 8), u2 (N2,), T1, T2 [s], objective,
      max_violation (constraints and bounds, unscaled), success, return_status,
      iterations, seconds (the IPOPT calls, all guesses), build_seconds, catch_velocity
      (2,) and catch_speed [m/s], converged (how many guesses ended in Solve_Succeeded),
      tries (per guess: T1 guess, success, objective, violation), and with the check
      ``sim_miss`` [m], ``sim_catch_speed`` [m/s].  The best is the lowest objective among
      the converged guesses, else the one with the smallest violation.
    """
    cfg = cfg or default_robot()
    ps = swing_model.params_for(cfg)
    pf = flight.params_for(cfg, locks or default_locks(cfg))
    if x0 is None:
        x0 = np.array([*mjcf.start_posture(cfg), 0.0, 0.0])
    x0 = np.asarray(x0, np.float64)
    u_max = float(cfg.elbow_torque_limit if u_max is None else u_max)
    q2_max = math.radians(cfg.elbow_range_deg)
    target = np.array([gap, height], np.float64)
    settings = (
        ("tol", DEFAULT_IPOPT["tol"]),
        ("constr_viol_tol", DEFAULT_IPOPT["constr_viol_tol"]),
        ("dual_inf_tol", DEFAULT_IPOPT["dual_inf_tol"]),
        ("compl_inf_tol", DEFAULT_IPOPT["compl_inf_tol"]),
        ("max_iter", int(max_iter)),
        *sorted((ipopt_options or {}).items()),
    )
    (solver, catch_fn), build_seconds = _solver(n1, n2, settings)
    lay = _layout(n1, n2)
    nz = lay["T2"].stop
    lbx, ubx = np.full(nz, -np.inf), np.full(nz, np.inf)
    w1lo = np.full((n1, SWING_NODE), -np.inf)
    w1hi = -w1lo
    w1lo[:, 1], w1hi[:, 1] = -q2_max, q2_max
    w1lo[:, 4], w1hi[:, 4] = -u_max, u_max
    w2lo = np.full((n2, FLIGHT_NODE), -np.inf)
    w2hi = -w2lo
    w2lo[:, 3], w2hi[:, 3] = -q2_max, q2_max
    w2lo[:, 8], w2hi[:, 8] = -u_max, u_max
    if release_box is not None:
        lo, hi = (np.asarray(b, np.float64) for b in release_box)
        w1lo[-1, :4], w1hi[-1, :4] = np.maximum(w1lo[-1, :4], lo), np.minimum(w1hi[-1, :4], hi)
    lbx[lay["w1"]], ubx[lay["w1"]] = w1lo.ravel(), w1hi.ravel()
    lbx[lay["w2"]], ubx[lay["w2"]] = w2lo.ravel(), w2hi.ravel()
    lbx[lay["T1"]], ubx[lay["T1"]] = t1_bounds
    lbx[lay["T2"]], ubx[lay["T2"]] = t2_bounds
    neq = _num_eq(n1, n2)
    lbg = np.r_[np.zeros(neq), -np.inf, -np.inf, -np.inf]
    ubg = np.r_[np.zeros(neq), 0.0, (0.0, 0.0) if approach else (np.inf, np.inf)]
    p = np.r_[robot_vector(ps), robot_vector(pf), x0, target, v_catch, time_weight]
    if t1_guesses is None:
        t1_guesses = tuple(float(np.clip(t, *t1_bounds)) for t in T1_GUESSES)
    t2_0 = float(np.clip(t2_guess, *t2_bounds))
    tries, best, seconds, iterations = [], None, 0.0, 0
    if start is not None:  # one solve from a given trajectory instead of the guesses
        t1_guesses = (float(start["T1"]),)
    for t1_0 in t1_guesses:
        if start is None:
            z0 = _guess(x0, target, t1_0, t2_0, n1, n2, release_guess, pf)
        else:
            w1 = np.column_stack([start["x1"], start["u1"]])
            w2 = np.column_stack([start["y2"], start["u2"]])
            z0 = np.concatenate([w1.ravel(), [start["T1"]], w2.ravel(), [start["T2"]]])
        z0 = np.clip(z0, lbx, ubx)
        t0 = time.perf_counter()
        out = solver(x0=z0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        seconds += time.perf_counter() - t0
        stats = solver.stats()
        iterations += int(stats["iter_count"])
        zs = np.asarray(out["x"], np.float64).ravel()
        g = np.asarray(out["g"], np.float64).ravel()
        viol = max(
            float(np.max(np.maximum(0.0, np.maximum(lbg - g, g - ubg)))),
            float(np.max(np.maximum(0.0, np.maximum(lbx - zs, zs - ubx)))),
        )
        ok = bool(stats["success"]) and stats["return_status"] == "Solve_Succeeded"
        rec = {
            "z": zs,
            "objective": float(out["f"]),
            "max_violation": viol,
            "success": ok,
            "return_status": str(stats["return_status"]),
            "iterations": int(stats["iter_count"]),
            "t1_guess": t1_0,
        }
        tries.append({k: rec[k] for k in ("t1_guess", "success", "objective", "max_violation")})
        key = (not ok, rec["objective"] if ok else rec["max_violation"])
        if best is None or key < best[0]:
            best = (key, rec)
    rec = best[1]
    zs = rec["z"]
    w1 = zs[lay["w1"]].reshape(n1, SWING_NODE)
    w2 = zs[lay["w2"]].reshape(n2, FLIGHT_NODE)
    v = np.asarray(catch_fn(zs, p), np.float64).ravel()
    result = {
        "x1": w1[:, :4],
        "u1": w1[:, 4],
        "y2": w2[:, :8],
        "u2": w2[:, 8],
        "T1": float(zs[lay["T1"]][0]),
        "T2": float(zs[lay["T2"]][0]),
        "objective": rec["objective"],
        "max_violation": rec["max_violation"],
        "success": rec["success"],
        "return_status": rec["return_status"],
        "iterations": iterations,
        "seconds": seconds,
        "build_seconds": build_seconds,
        "catch_velocity": v,
        "catch_speed": float(np.linalg.norm(v)),
        "converged": sum(t["success"] for t in tries),
        "tries": tries,
        "gap": float(gap),
        "height": float(height),
    }
    if simulate_check:
        result.update(simulate(result, ps, pf, target))
    return result


def plan_flight(
    cfg: RobotConfig,
    gap: float,
    height: float = 0.0,
    x0: np.ndarray | None = None,
    start: dict | None = None,
    iterations: int = LOCK_ITERATIONS,
    n1: int = 40,
    n2: int = 20,
    tilt: float = 0.0,
    release_box: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """One robot's move as :func:`brachx.trajopt.ricochet.plan_flights` plans it (the flight's
    wrists locked at the planned release), by IPOPT: from the T1 guesses with the start
    posture's locks, or from ``start`` (a result of this function) with its release locks
    (a failed warm start is solved again from the guesses), then ``iterations`` re-solves
    with the locks of its own release; the holding hand at the world tilt ``tilt`` on its
    bar [rad]; ``release_box`` as in :func:`solve_ricochet`.  The result of
    :func:`solve_ricochet`, with the ``locks`` of its problem."""

    def solve(locks, start):
        return solve_ricochet(
            cfg, gap, height, x0, n1=n1, n2=n2, locks=locks, start=start,
            simulate_check=False, release_box=release_box,
        )  # fmt: skip

    locks = default_locks(cfg)
    if start is not None:
        locks = flight.FlightLocks.at_release(*start["x1"][-1, :2], tilt)
    r = solve(locks, start)
    if start is not None and not r["success"]:
        r = solve(locks, None)
    for _ in range(iterations):
        locks = flight.FlightLocks.at_release(*r["x1"][-1, :2], tilt)
        r = solve(locks, r)
    return r | {"locks": locks}


def as_solution(r: dict) -> RicochetSolution:
    """A result of :func:`solve_ricochet` as the JAX solver's solution (NumPy leaves)."""
    f = lambda a: np.asarray(a, np.float64)  # noqa: E731
    return RicochetSolution(
        x1=f(r["x1"]), u1=f(r["u1"]), y2=f(r["y2"]), u2=f(r["u2"]), t1=f(r["T1"]),
        t2=f(r["T2"]), objective=f(r["objective"]), max_violation=f(r["max_violation"]),
        converged=np.asarray(r["success"]), guesses_converged=np.asarray(r["converged"]),
        iterations=np.asarray(r["iterations"]), catch_velocity=f(r["catch_velocity"]),
    )  # fmt: skip


def simulate(result: dict, ps: AcrobotParams, pf: AcrobotParams, target, substeps: int = 20):
    """Re-integrate ``result``'s torques (module docstring); returns

    ``sim_miss`` [m]: hand B's distance from the target at t = T1 + T2, the whole
    trajectory replayed open loop from x0 (swing RK4, release, :func:`flight.rollout`);
    ``sim_flight_miss`` [m]: the same for the flight alone, from the collocated release;
    ``sim_release_error`` (max |x_sim(T1) - x_N1|) [rad, rad/s]; ``sim_catch_speed``
    [m/s] of the open-loop replay; ``sim_step_error`` (max over the intervals of both
    phases of |RK4 over one interval from node k - node k+1|) [rad, rad/s, m, m/s]: the
    local collocation error, which the open-loop replay amplifies by the swing's
    instability (a long pumping swing near the inverted posture replays badly whatever N).
    """
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415
    from jax.experimental import enable_x64  # noqa: PLC0415

    def fine(u: np.ndarray, t: float) -> tuple[np.ndarray, float]:
        n = len(u) - 1
        h = t / (n * substeps)
        tm = (np.arange(n * substeps) + 0.5) * h
        return np.interp(tm, np.linspace(0.0, t, n + 1), u)[:, None], h

    def rk4(f, h):
        def step(x, uk):
            k1 = f(x, uk)
            k2 = f(x + 0.5 * h * k1, uk)
            k3 = f(x + 0.5 * h * k2, uk)
            k4 = f(x + h * k3, uk)
            return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), None

        return lambda x, us: jax.lax.scan(step, x, us)[0]

    with enable_x64():
        ps64 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), ps)
        pf64 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), pf)
        x1, y2 = jnp.asarray(result["x1"], jnp.float64), jnp.asarray(result["y2"], jnp.float64)
        u1, h1 = fine(np.asarray(result["u1"]), result["T1"])
        u2, h2 = fine(np.asarray(result["u2"]), result["T2"])
        swing = rk4(lambda x, uk: acrobot.forward_dynamics(ps64, x, uk), h1)
        fly = rk4(lambda y, uk: flight.forward_dynamics(pf64, y, uk), h2)
        x_end = swing(x1[0], jnp.asarray(u1))
        ys = flight.rollout(pf64, flight.from_swing(x_end, jnp.zeros(2, jnp.float64)), u2, h2)
        hand = np.asarray(flight.hand_b_position(pf64, ys[-1, :4]))
        v = np.asarray(flight.hand_b_velocity(pf64, ys[-1]))
        ys_f = flight.rollout(pf64, y2[0], u2, h2)
        hand_f = np.asarray(flight.hand_b_position(pf64, ys_f[-1, :4]))
        step1 = jax.vmap(swing)(x1[:-1], jnp.asarray(u1).reshape(len(x1) - 1, substeps, 1))
        step2 = jax.vmap(fly)(y2[:-1], jnp.asarray(u2).reshape(len(y2) - 1, substeps, 1))
        step_error = max(float(jnp.abs(step1 - x1[1:]).max()), float(jnp.abs(step2 - y2[1:]).max()))
    return {
        "sim_miss": float(np.linalg.norm(hand - np.asarray(target))),
        "sim_flight_miss": float(np.linalg.norm(hand_f - np.asarray(target))),
        "sim_release_error": float(np.abs(np.asarray(x_end) - result["x1"][-1]).max()),
        "sim_catch_speed": float(np.linalg.norm(v)),
        "sim_step_error": step_error,
        "sim_release": np.asarray(x_end),
    }


def table(gaps=(0.60, 0.75, 0.90, 1.0), **kwargs) -> list[dict]:
    """Solve each gap from the start posture and from rest (rows for ``docs/trajopt.md``)."""
    cfg = kwargs.pop("cfg", None) or default_robot()
    starts = {
        "start posture": np.array([*mjcf.start_posture(cfg), 0.0, 0.0]),
        "rest": np.zeros(4),
    }
    rows = []
    for name, x0 in starts.items():
        for gap in gaps:
            r = solve_ricochet(cfg, gap=gap, x0=x0, **kwargs)
            rows.append({"start": name, **r})
    return rows


def main() -> None:  # pragma: no cover - the command of docs/trajopt.md
    import argparse  # noqa: PLC0415

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gaps", type=float, nargs="+", default=[0.60, 0.75, 0.90, 1.0])
    ap.add_argument("--v-catch", type=float, default=1.0)
    ap.add_argument("--n1", type=int, default=100)
    ap.add_argument("--n2", type=int, default=30)
    args = ap.parse_args()
    print(
        "| start | gap [m] | success | converged | objective [N^2 m^2 s] | T1 [s] | T2 [s] "
        "| catch speed [m/s] | max viol | sim miss [mm] | flight miss [mm] | step err | IPOPT s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in table(tuple(args.gaps), v_catch=args.v_catch, n1=args.n1, n2=args.n2):
        print(
            f"| {r['start']} | {r['gap']:.2f} | {r['success']} | {r['converged']}/"
            f"{len(r['tries'])} | {r['objective']:.3f} | {r['T1']:.3f} | {r['T2']:.3f} "
            f"| {r['catch_speed']:.3f} | {r['max_violation']:.1e} | "
            f"{1e3 * r['sim_miss']:.2f} | {1e3 * r['sim_flight_miss']:.2f} | "
            f"{r['sim_step_error']:.1e} | {r['seconds']:.1f} |",
            flush=True,
        )


if __name__ == "__main__":  # pragma: no cover
    main()
