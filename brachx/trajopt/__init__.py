"""Trajectory optimisation of one swing (paper Eq. 3-6): trapezoidal collocation solved by an
augmented Lagrangian in JAX, jitted and vmapped over batches of robots.

Modules, bottom to top: :mod:`~brachx.trajopt.problem` (the NLP as pure functions of a
:class:`Problem` pytree), :mod:`~brachx.trajopt.newton` (the structured Newton system),
:mod:`~brachx.trajopt.solver` (:func:`solve`), :mod:`~brachx.trajopt.batch` (batched solves
and retries), :mod:`~brachx.trajopt.swing` (the problem of a robot's swing),
:mod:`~brachx.trajopt.reference` (scipy on the same NLP), :mod:`~brachx.trajopt.ipopt`
(CasADi + IPOPT on the same NLP, an independent symbolic model), :mod:`~brachx.trajopt.io`
(``.npz`` files) and ``python -m brachx.trajopt`` (:mod:`~brachx.trajopt.__main__`).

The names below are the public API, importable from ``brachx.trajopt`` directly.
"""

from brachx.trajopt.batch import (
    RETRY_STAGES,
    STIFF_PENALTY,
    batch_program,
    batch_solver,
    batch_solver_guesses,
    batch_solver_warm,
    retry_failures,
    solve_batch_with_retries,
    stack_problems,
)
from brachx.trajopt.io import load_solution, save_solution
from brachx.trajopt.ipopt import solve_ipopt
from brachx.trajopt.problem import (
    CONTROL_DIM,
    DEFAULT_HORIZON,
    DEFAULT_NUM_NODES,
    NODE_DIM,
    PARAM_UNITS,
    STATE_DIM,
    Problem,
    TrajoptInputError,
    approach_constraints,
    approach_window,
    augmented_lagrangian,
    bound_constraints,
    check_approach,
    check_release,
    check_request,
    cost,
    defects,
    dynamics,
    enable_float64,
    equality_constraints,
    hand_xz,
    inequality_constraints,
    lower_bounds,
    make_problem,
    node_times,
    objective,
    rest_state,
    trapezoid_weights,
)
from brachx.trajopt.reference import solve_reference
from brachx.trajopt.solver import (
    DEFAULT_OPTIONS,
    Solution,
    SolverOptions,
    cost_sensitivity,
    initial_guess,
    node_derivative,
    report,
    single_solver,
    solve,
    solve_checked,
)
from brachx.trajopt.swing import approach_side, release_floor, swing_problem

__all__ = [
    "CONTROL_DIM",
    "DEFAULT_HORIZON",
    "DEFAULT_NUM_NODES",
    "DEFAULT_OPTIONS",
    "NODE_DIM",
    "PARAM_UNITS",
    "RETRY_STAGES",
    "STATE_DIM",
    "STIFF_PENALTY",
    "Problem",
    "Solution",
    "SolverOptions",
    "TrajoptInputError",
    "approach_constraints",
    "approach_side",
    "approach_window",
    "augmented_lagrangian",
    "batch_program",
    "batch_solver",
    "batch_solver_guesses",
    "batch_solver_warm",
    "bound_constraints",
    "check_approach",
    "check_release",
    "check_request",
    "cost",
    "cost_sensitivity",
    "defects",
    "dynamics",
    "enable_float64",
    "equality_constraints",
    "hand_xz",
    "inequality_constraints",
    "initial_guess",
    "load_solution",
    "lower_bounds",
    "make_problem",
    "node_derivative",
    "node_times",
    "objective",
    "release_floor",
    "report",
    "rest_state",
    "retry_failures",
    "save_solution",
    "single_solver",
    "solve",
    "solve_batch_with_retries",
    "solve_checked",
    "solve_ipopt",
    "solve_reference",
    "stack_problems",
    "swing_problem",
    "trapezoid_weights",
]
