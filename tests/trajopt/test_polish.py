"""KKT polishing: it finishes a course swing the augmented Lagrangian stalls on, agrees with
IPOPT there, and accepts nothing that is not a strict local minimum."""

from __future__ import annotations

import importlib.util

import jax.numpy as jnp
import numpy as np
import pytest

from brachx import trajopt
from brachx.trajopt import polish

pytestmark = pytest.mark.usefixtures("float64_module")
N = 21


def _fold() -> trajopt.Problem:
    """The hardest course swing: it starts wide, after a 0.5 m gap, and ends folded before a
    0.31 m one, in 0.8 s, under the approach wedge without its slope."""
    from brachx.robot import course
    from brachx.robot.config import default_robot
    from brachx.robot.perturb import swapped

    cfg = default_robot()
    rc = swapped(cfg)
    wide = course.reach_posture(cfg.link_length1, cfg.link_length2, 0.5, 0.0)
    folded = course.reach_posture(rc.link_length1, rc.link_length2, 0.31, 0.0)
    pr = trajopt.swing_problem(rc, course.swapped_frame(wide), 0.8, hand_b="servo", qf=folded)
    return pr._replace(approach_slope=pr.approach_slope * 0)


@pytest.fixture(scope="module")
def stalled():
    """The fold, its augmented-Lagrangian result after 1000 steps, and the options."""
    options = trajopt.SolverOptions(num_nodes=N, max_iterations=1000)
    pr = _fold()
    return pr, trajopt.single_solver(options)(pr), options


@pytest.fixture(scope="module")
def polished(stalled):
    """The stalled result polished."""
    pr, sol, options = stalled
    return polish.polish_solution(pr, sol, options)


def test_polish_finishes_a_swing_the_augmented_lagrangian_stalls_on(stalled, polished):
    pr, sol, options = stalled
    assert not bool(sol.converged)  # the constraints stall near 1e-7, the gradient near 1e-5
    out = polished
    assert bool(out.converged), trajopt.report(out)
    tol_c, tol_s = options.tolerances(jnp.float64)
    assert float(out.max_defect) <= tol_c and float(out.max_path_violation) <= tol_c
    assert float(out.stationarity) <= tol_s
    assert np.all(np.asarray(out.nu) >= 0)
    # the wedge is active at the optimum, and the cost hardly moves from the stalled point
    assert np.any(np.asarray(out.nu)[2 * N :] > 0)
    assert abs(float(out.objective) - float(sol.objective)) < 1e-3 * float(sol.objective)


@pytest.mark.skipif(importlib.util.find_spec("casadi") is None, reason="needs casadi")
def test_the_polished_swing_is_ipopts_optimum(stalled, polished):
    pr, _, _ = stalled
    out = polished
    ref = trajopt.solve_ipopt(pr, N)
    assert ref["success"]
    # IPOPT relaxes its bounds by 1e-8 (its optimum sits 1e-9 beyond the wedge), so the two
    # costs agree to about 1e-7 relative
    np.testing.assert_allclose(float(out.objective), ref["objective"], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(out.x), ref["x"], atol=1e-4)


def test_polish_leaves_far_points_and_converged_solutions_alone(stalled):
    pr, _, options = stalled
    # From the straight line with zero multipliers Newton diverges; the input comes back.
    line = trajopt.SolverOptions(num_nodes=N, max_iterations=1)
    start = trajopt.single_solver(line)(pr)
    out = polish.polish_solution(pr, start, options)
    assert not bool(out.converged)
    np.testing.assert_array_equal(np.asarray(out.x), np.asarray(start.x))
    # A converged solution is returned as it is (never re-marked as polished).
    easy = trajopt.swing_problem(horizon=0.8, hand_b="servo")
    done = trajopt.single_solver(options)(easy)
    assert bool(done.converged)
    assert not bool(polish.polished_point(easy, done, options).converged)
    again = polish.polish_solution(easy, done, options)
    np.testing.assert_array_equal(np.asarray(again.x), np.asarray(done.x))


def test_only_a_strict_local_minimum_has_the_right_inertia():
    # min f(x, y) s.t. y = 0: the KKT matrix [[H, a], [a^T, 0]] with a = (0, 1)
    def kkt(h: np.ndarray, a: np.ndarray) -> jnp.ndarray:
        m = np.zeros((2 + a.shape[1], 2 + a.shape[1]))
        m[:2, :2], m[:2, 2:], m[2:, :2] = h, a, a.T
        return jnp.asarray(m)

    a = np.array([[0.0], [1.0]])
    assert bool(polish.is_local_minimum(kkt(np.diag([2.0, -5.0]), a), 2, 1))  # x^2 - 5 y^2
    assert not bool(polish.is_local_minimum(kkt(np.diag([-2.0, 1.0]), a), 2, 1))  # -x^2: max
    assert not bool(polish.is_local_minimum(kkt(np.diag([0.0, 1.0]), a), 2, 1))  # flat in x
    # the same constraint twice: dependent gradients make the matrix singular
    twice = np.array([[0.0, 0.0], [1.0, 1.0]])
    assert not bool(polish.is_local_minimum(kkt(np.diag([2.0, 1.0]), twice), 2, 2))


def test_retries_polish_what_they_leave_unconverged(stalled):
    pr, sol, options = stalled
    batch = trajopt.stack_problems([pr, pr])
    first = trajopt.stack_problems([sol, sol])
    short = trajopt.SolverOptions(num_nodes=N, max_iterations=250)
    out, stage = trajopt.retry_failures(batch, first, short, retry_iterations=1000)
    assert np.all(np.asarray(out.converged)), stage
    assert np.all(stage == 1)  # the straight line's 1000 steps, polished
