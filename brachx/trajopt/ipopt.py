"""An independent reference solver for the swing NLP: CasADi + IPOPT on the identical problem.

Owns :func:`solve_ipopt`.  The NLP of :mod:`brachx.trajopt.problem` (paper Eq. 6 with the
release floor and the two wedges) is written symbolically in CasADi (``casadi.SX``),
with the simplified acrobot re-written from the formulas of
:func:`brachx.robot.acrobot.forward_dynamics` (closed form, servoed hand, damping and
armature included; nothing of JAX inside the symbolic graph), and solved by IPOPT with its
exact Hessian of the Lagrangian (CasADi's algorithmic differentiation of the SX graph).

Variables and constraints, in the order of :mod:`~brachx.trajopt.problem`::

    z  (5 N,)   the node blocks w_k = (x_k, u_k) raveled (X (N, 4), U (N, 1))
    g  (4 N + 4 + P,)  defects (N-1, 4) raveled, x_1 - x0, x_N - xF  (= 0), then the
                path constraints (<= 0) at the P window nodes, in node order: the
                departure wedge ex_h - m_d + s_d ez_h, the approach wedge dx_h - m_a - s_a dz_h
    u bounds    lo_k <= u_k <= u_max as IPOPT variable bounds (lo = :func:`lower_bounds`)

Everything numeric about one problem (the robot parameters, x0, xF, T, m_a, s_a, m_d, s_d)
is the NLP parameter vector ``p``, and the torque bounds are the per-call variable bounds,
so one built solver (cached per N, the wedges' windows and IPOPT settings) serves every problem of
that shape: 64 perturbed robots cost one build.

Tolerances, chosen to match the JAX solver's float64 defaults (:class:`SolverOptions`:
max|c| and bound violation <= 1e-9, |grad of the Lagrangian|_inf <= 1e-7):
``constr_viol_tol = 1e-9`` and ``dual_inf_tol = 1e-7`` (both absolute, unscaled),
``compl_inf_tol = 1e-9``, the overall scaled ``tol = 1e-8`` and the "acceptable" early
termination off (``acceptable_iter = 0``; only ``Solve_Succeeded`` counts as success).
IPOPT's default ``bound_relax_factor = 1e-8`` stays (with 0 the servo problems end in
restoration failures): ``honor_original_bounds = yes`` puts the final U back inside its
bounds, and ``constr_viol_tol`` holds the wedge to 1e-9.  Default (monotone)
barrier update; exact Hessian.  Single-threaded: IPOPT with MUMPS (sequential), CasADi's
bundled OpenBLAS set to one thread.

CasADi is an optional dependency (``pip install brachx[bench]``); it is imported on the
first call only.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import numpy as np

from brachx.robot.acrobot import AcrobotParams
from brachx.trajopt.problem import (
    NODE_DIM,
    STATE_DIM,
    Problem,
    approach_window,
    departure_window,
    lower_bounds,
    trapezoid_weights,
)
from brachx.trajopt.solver import initial_guess

# Shapes of the AcrobotParams leaves in the parameter vector p (their field order).
PARAM_SHAPES: dict[str, tuple[int, ...]] = {
    "length1": (),
    "length2": (),
    "mass": (2,),
    "com": (2, 2),
    "inertia": (2,),
    "armature": (2,),
    "damping": (2,),
    "gravity": (),
    "hand_mass": (),
    "hand_offset": (2,),
}
NUM_ROBOT = sum(int(np.prod(s)) for s in PARAM_SHAPES.values())  # 18
# p = (robot (18,), x0 (4,), xF (4,), T, m_a, s_a, m_d, s_d)
NUM_PARAMETERS = NUM_ROBOT + 2 * STATE_DIM + 5

DEFAULT_IPOPT: dict[str, float] = {
    "tol": 1e-8,  # overall scaled NLP error [-]
    "constr_viol_tol": 1e-9,  # max |c| and bound violation, unscaled [rad, rad/s, N m, m]
    "dual_inf_tol": 1e-7,  # |grad of the Lagrangian|_inf, unscaled [-]
    "compl_inf_tol": 1e-9,  # max complementarity, unscaled [-]
}


def casadi_module():
    """The casadi module (imported here: it is an optional dependency)."""
    try:
        import casadi  # noqa: PLC0415
    except ImportError:
        raise ImportError(
            "the IPOPT reference solver needs casadi: pip install 'brachx[bench]'"
        ) from None
    _single_thread_blas(casadi)
    return casadi


@functools.cache
def _single_thread_blas(casadi) -> None:
    """Set CasADi's bundled OpenBLAS (the one MUMPS calls) to one thread, once."""
    import ctypes  # noqa: PLC0415
    from pathlib import Path  # noqa: PLC0415

    for lib in sorted(Path(casadi.__file__).parent.glob("libcasadi-tp-openblas.so*")):
        try:
            ctypes.CDLL(str(lib)).openblas_set_num_threads(1)
            return
        except (OSError, AttributeError):
            continue


def robot_vector(params: AcrobotParams) -> np.ndarray:
    """(18,) float64: the AcrobotParams leaves of one robot raveled in field order."""
    out = []
    for name, shape in PARAM_SHAPES.items():
        leaf = np.asarray(getattr(params, name), np.float64)
        if leaf.shape != shape:
            raise ValueError(f"params.{name} has shape {leaf.shape}, expected {shape} (one robot)")
        out.append(leaf.ravel())
    return np.concatenate(out)


def robot_unpack(ca, flat) -> AcrobotParams:
    """Symbolic AcrobotParams from the (18,) vector of :func:`robot_vector`."""
    leaves, i = {}, 0
    for name, shape in PARAM_SHAPES.items():
        size = int(np.prod(shape))
        piece = flat[i : i + size]
        # row-major like numpy's ravel: (2, 2) is filled as [[p0, p1], [p2, p3]]
        leaves[name] = ca.reshape(piece, shape[1], shape[0]).T if len(shape) == 2 else piece
        i += size
    return AcrobotParams(**leaves)


def parameter_vector(problem: Problem) -> np.ndarray:
    """p (NUM_PARAMETERS,) float64 of one problem: robot, x0, xF, T, m_a, s_a, m_d, s_d (SI
    units)."""
    scalars = (
        problem.horizon,
        problem.approach_margin,
        problem.approach_slope,
        problem.departure_margin,
        problem.departure_slope,
    )
    rest = [np.asarray(problem.x0, np.float64), np.asarray(problem.xf, np.float64)]
    return np.concatenate([robot_vector(problem.params), *rest, np.asarray(scalars, np.float64)])


def _unpack(ca, p) -> tuple[AcrobotParams, Any, Any, Any, tuple[Any, Any], tuple[Any, Any]]:
    """Symbolic (params, x0 (4,), xF (4,), T, (m_a, s_a), (m_d, s_d)) from p (the layout
    above)."""
    i = NUM_ROBOT
    x0, xf = p[i : i + STATE_DIM], p[i + STATE_DIM : i + 2 * STATE_DIM]
    i += 2 * STATE_DIM
    wedges = (p[i + 1], p[i + 2]), (p[i + 3], p[i + 4])
    return robot_unpack(ca, p[:NUM_ROBOT]), x0, xf, p[i], *wedges


def forward_dynamics(ca, p: AcrobotParams, x, u):
    """dx/dt (4,) as a CasADi expression: :func:`brachx.robot.acrobot.forward_dynamics`
    (``closed_form_terms`` and the servoed hand's reaction), formula for formula.

    ``p`` holds CasADi scalars/vectors in the AcrobotParams layout; x (4,) [rad, rad/s],
    u () [N m].  Works on numbers too (``ca.DM``).
    """
    sin, cos = ca.sin, ca.cos
    q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
    a1, b1, a2, b2 = p.com[0, 0], p.com[0, 1], p.com[1, 0], p.com[1, 1]
    m1, m2 = p.mass[0], p.mass[1]
    i1, i2 = p.inertia[0], p.inertia[1]
    l1, l2, grav = p.length1, p.length2, p.gravity
    # closed_form_terms: M, C dq + G
    c2, s2 = cos(q2), sin(q2)
    r1sq, r2sq = a1 * a1 + b1 * b1, a2 * a2 + b2 * b2
    h = l1 * (a2 * c2 - b2 * s2)
    dh = -l1 * (a2 * s2 + b2 * c2)
    m22 = m2 * r2sq + i2
    m12 = m22 + m2 * h
    m11 = m1 * r1sq + i1 + m2 * (l1 * l1 + 2.0 * h) + m22 + p.armature[0]
    m22 = m22 + p.armature[1]
    s_phi1, c_phi1 = sin(q1), cos(q1)
    s_phi2, c_phi2 = sin(q1 + q2), cos(q1 + q2)
    g2 = grav * m2 * (a2 * s_phi2 + b2 * c_phi2)
    g1 = grav * (m1 * (a1 * s_phi1 + b1 * c_phi1) + m2 * l1 * s_phi1) + g2
    bias1 = m2 * dh * (2.0 * dq1 * dq2 + dq2 * dq2) + g1
    bias2 = -m2 * dh * dq1 * dq1 + g2
    # the servoed hand's reaction, k(v) = r_x v_z - r_z v_x
    rx, rz = p.hand_offset[0], p.hand_offset[1]
    k_e1, k_e2 = rx * s_phi1 - rz * c_phi1, rx * s_phi2 - rz * c_phi2
    k_d1, k_d2 = -rx * c_phi1 - rz * s_phi1, -rx * c_phi2 - rz * s_phi2
    w = dq1 + dq2
    mh = p.hand_mass
    r1 = mh * (l1 * k_e1 + l2 * k_e2)
    r2 = mh * l2 * k_e2
    tau0 = mh * (rx * grav - l1 * dq1**2 * k_d1 - l2 * w * w * k_d2)
    tau1 = -p.damping[0] * dq1 - bias1 - tau0
    tau2 = u - p.damping[1] * dq2 - bias2 - tau0
    a11, a12 = m11 + r1, m12 + r2
    a21, a22 = m12 + r1, m22 + r2
    det = a11 * a22 - a12 * a21
    ddq1 = (a22 * tau1 - a12 * tau2) / det
    ddq2 = (a11 * tau2 - a21 * tau1) / det
    return ca.vertcat(dq1, dq2, ddq1, ddq2)


def hand_xz(ca, p: AcrobotParams, q1, q2):
    """(x_h, z_h) of the grasp point [m] (:func:`brachx.trajopt.problem.hand_xz`)."""
    x = p.length1 * ca.sin(q1) + p.length2 * ca.sin(q1 + q2)
    z = -p.length1 * ca.cos(q1) - p.length2 * ca.cos(q1 + q2)
    return x, z


def nlpsol_options(settings: tuple[tuple[str, Any], ...]) -> dict[str, Any]:
    """CasADi ``nlpsol`` options of every IPOPT solve here: silent, exact Hessian, MUMPS, no
    "acceptable" early exit, the final point inside its bounds; ``settings`` on top."""
    return {
        "print_time": False,
        "ipopt": {
            "print_level": 0,
            "sb": "yes",
            "hessian_approximation": "exact",
            "linear_solver": "mumps",
            "acceptable_iter": 0,
            "honor_original_bounds": "yes",
            **dict(settings),
        },
    }


_SOLVERS: dict[tuple, Any] = {}  # built solvers by (N, the wedges' windows, IPOPT settings)

Windows = tuple[tuple[bool, ...], tuple[bool, ...]]  # (approach (N,), departure (N,))


def _solver(num_nodes: int, window: Windows, settings: tuple[tuple[str, Any], ...]):
    """(IPOPT solver, seconds spent building it now: 0 when cached) for N, the wedges'
    windows (approach, departure; (N,) bool each) and the IPOPT settings."""
    key = (num_nodes, window, settings)
    if key in _SOLVERS:
        return _SOLVERS[key], 0.0
    t0 = time.perf_counter()
    _SOLVERS[key] = _build(num_nodes, window, settings)
    return _SOLVERS[key], time.perf_counter() - t0


def _build(num_nodes: int, window: Windows, settings: tuple[tuple[str, Any], ...]):
    """The CasADi ``nlpsol`` (IPOPT, exact Hessian) of the NLP with N nodes, the approach
    and departure wedges at the nodes of ``window`` and the IPOPT options ``settings``."""
    ca = casadi_module()
    n = num_nodes
    z = ca.SX.sym("z", n * NODE_DIM)
    p = ca.SX.sym("p", NUM_PARAMETERS)
    params, x0, xf, horizon, (margin, slope), (margin_d, slope_d) = _unpack(ca, p)
    w = ca.reshape(z, NODE_DIM, n)  # column k is node k: (x_k, u_k)
    xs = [w[:STATE_DIM, k] for k in range(n)]
    us = [w[STATE_DIM, k] for k in range(n)]
    f = [forward_dynamics(ca, params, xs[k], us[k]) for k in range(n)]
    dt = horizon / (n - 1)
    weights = np.asarray(trapezoid_weights(n, np.float64))
    objective = dt * sum(float(weights[k]) * us[k] * us[k] for k in range(n))
    rows = [xs[k + 1] - xs[k] - 0.5 * dt * (f[k] + f[k + 1]) for k in range(n - 1)]
    rows += [xs[0] - x0, xs[-1] - xf]
    xh_f, zh_f = hand_xz(ca, params, xf[0], xf[1])
    xh_0, zh_0 = hand_xz(ca, params, x0[0], x0[1])
    approach, departure = window
    for k in np.flatnonzero(np.logical_or(approach, departure)):
        xh, zh = hand_xz(ca, params, xs[k][0], xs[k][1])
        if departure[k]:
            rows.append((xh - xh_0) - margin_d + slope_d * (zh - zh_0))
        elif approach[k]:
            rows.append((xh - xh_f) - margin - slope * (zh - zh_f))
    opts = nlpsol_options(settings)
    nlp = {"x": z, "p": p, "f": objective, "g": ca.vertcat(*rows)}
    return ca.nlpsol("swing_ipopt", "ipopt", nlp, opts)


def solve_ipopt(
    problem: Problem,
    num_nodes: int,
    init: tuple[np.ndarray, np.ndarray] | None = None,
    tol: float = DEFAULT_IPOPT["tol"],
    constr_viol_tol: float = DEFAULT_IPOPT["constr_viol_tol"],
    dual_inf_tol: float = DEFAULT_IPOPT["dual_inf_tol"],
    compl_inf_tol: float = DEFAULT_IPOPT["compl_inf_tol"],
    max_iter: int = 1000,
    ipopt_options: dict[str, Any] | None = None,
) -> dict:
    """Solve Eq. (6) of ONE problem (unbatched, float64) with CasADi + IPOPT.

    Args:
      problem: one :class:`Problem` (leaves without a batch axis; cast to float64).
      num_nodes: N.
      init: warm start (X (N, 4), U (N, 1)); default :func:`initial_guess` (the straight
        line with its velocity, as the JAX solver's default).
      tol, constr_viol_tol, dual_inf_tol, compl_inf_tol, max_iter: IPOPT's options of the
        same names (module docstring).
      ipopt_options: further IPOPT options (e.g. ``{"print_level": 5}``), by name.

    Returns:
      dict with x (N, 4), u (N, 1), objective [N^2 m^2 s], max_defect, max_boundary
      [rad, rad/s], max_bound_violation [N m], max_path_violation [m], success (IPOPT's
      own verdict: ``Solve_Succeeded``), return_status, iterations, seconds (the IPOPT
      call only) and build_seconds (building the symbolic NLP and its derivatives; 0 when
      a cached solver of the same shape was reused).
    """
    n = num_nodes
    window = tuple(
        tuple(bool(v) for v in np.asarray(f(problem, n)))
        for f in (approach_window, departure_window)
    )
    rows = sum(a or d for a, d in zip(*window, strict=True))
    settings = (
        ("tol", float(tol)),
        ("constr_viol_tol", float(constr_viol_tol)),
        ("dual_inf_tol", float(dual_inf_tol)),
        ("compl_inf_tol", float(compl_inf_tol)),
        ("max_iter", int(max_iter)),
        *sorted((ipopt_options or {}).items()),
    )
    solver, build_seconds = _solver(n, window, settings)
    x_init, u_init = initial_guess(problem, n) if init is None else init
    z0 = np.concatenate([np.asarray(x_init, np.float64), np.asarray(u_init, np.float64)], 1)
    lo = np.asarray(lower_bounds(problem, n), np.float64)
    lbx = np.full((n, NODE_DIM), -np.inf)
    ubx = np.full((n, NODE_DIM), np.inf)
    lbx[:, STATE_DIM], ubx[:, STATE_DIM] = lo, float(problem.u_max)
    num_eq = STATE_DIM * (n + 1)
    lbg = np.r_[np.zeros(num_eq), np.full(rows, -np.inf)]
    ubg = np.zeros(num_eq + rows)
    t0 = time.perf_counter()
    out = solver(
        x0=z0.ravel(),
        p=parameter_vector(problem),
        lbx=lbx.ravel(),
        ubx=ubx.ravel(),
        lbg=lbg,
        ubg=ubg,
    )
    seconds = time.perf_counter() - t0
    stats = solver.stats()
    w = np.asarray(out["x"], np.float64).reshape(n, NODE_DIM)
    g = np.asarray(out["g"], np.float64).ravel()
    u = w[:, STATE_DIM]
    bound_viol = np.maximum(0.0, np.maximum(u - float(problem.u_max), lo - u)).max()
    return {
        "x": w[:, :STATE_DIM],
        "u": w[:, STATE_DIM:],
        "objective": float(out["f"]),
        "max_defect": float(np.abs(g[: STATE_DIM * (n - 1)]).max()),
        "max_boundary": float(np.abs(g[STATE_DIM * (n - 1) : num_eq]).max()),
        "max_bound_violation": float(bound_viol),
        "max_path_violation": float(np.maximum(0.0, g[num_eq:]).max(initial=0.0)),
        "success": bool(stats["success"]) and stats["return_status"] == "Solve_Succeeded",
        "return_status": str(stats["return_status"]),
        "iterations": int(stats["iter_count"]),
        "seconds": seconds,
        "build_seconds": build_seconds,
    }
