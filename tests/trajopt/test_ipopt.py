"""CasADi + IPOPT on the swing NLP (an independent symbolic model) against the JAX solver."""

from __future__ import annotations

import importlib.util
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from brachx import trajopt
from brachx.robot import acrobot
from brachx.trajopt import ipopt

pytestmark = pytest.mark.usefixtures("float64_module")
needs_casadi = pytest.mark.skipif(
    importlib.util.find_spec("casadi") is None, reason="needs casadi (pip install brachx[bench])"
)

N = 15


def _paper() -> trajopt.Problem:
    """The paper's problem: rigid two-link swing model, no release floor, no wedge."""
    return trajopt.swing_problem(horizon=0.8, hand_b="rigid")


def _servo() -> trajopt.Problem:
    """The full model's swing: servoed hand, release floor and approach wedge on."""
    return trajopt.swing_problem(horizon=0.8, hand_b="servo")


def _departure() -> trajopt.Problem:
    """A course swing that starts wide (after a 0.5 m gap) and ends folded (before a 0.31 m
    one), planned over 1.4 s with the departure wedge, which is active at its optimum."""
    from brachx.robot import course
    from brachx.robot.config import default_robot
    from brachx.robot.perturb import swapped

    cfg = default_robot()
    rc = swapped(cfg)
    wide = course.reach_posture(cfg.link_length1, cfg.link_length2, 0.5, 0.0)
    folded = course.reach_posture(rc.link_length1, rc.link_length2, 0.31, 0.0)
    return trajopt.swing_problem(
        rc, course.swapped_frame(wide), 1.4, hand_b="servo", qf=folded,
        departure=(0.15, *trajopt.departure_side("servo")[1:]),
    )  # fmt: skip


def _al(pr: trajopt.Problem, iterations: int = trajopt.DEFAULT_OPTIONS.max_iterations):
    """The JAX augmented-Lagrangian solution (eager: quicker here than compiling the jit)."""
    return trajopt.solve(pr, trajopt.SolverOptions(num_nodes=N, max_iterations=iterations))


@needs_casadi
@pytest.mark.parametrize("make", [_paper, _servo], ids=["rigid", "servo"])
def test_casadi_dynamics_equal_the_jax_closed_form(make):
    import casadi as ca

    pr = make()
    params = ipopt._unpack(ca, ca.DM(ipopt.parameter_vector(pr)))[0]
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u = rng.normal(size=4) * [1.0, 1.0, 5.0, 5.0], rng.normal(size=1) * 5.0
        ref = acrobot.forward_dynamics(pr.params, jnp.asarray(x), jnp.asarray(u))
        got = np.asarray(ipopt.forward_dynamics(ca, params, ca.DM(x), float(u[0]))).ravel()
        np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-13, atol=1e-12)


@needs_casadi
@pytest.mark.parametrize("make", [_paper, _servo, _departure], ids=["rigid", "servo", "departure"])
def test_ipopt_and_the_al_solver_find_the_same_optimum(make):
    pr = make()
    if make is not _paper:  # the floor and the wedge are active at the optimum
        assert bool(np.asarray(trajopt.approach_window(pr, N)).any())
        assert float(trajopt.lower_bounds(pr, N)[0]) == pytest.approx(1.0)
    sol = _al(pr, 1000 if make is _departure else trajopt.DEFAULT_OPTIONS.max_iterations)
    assert bool(sol.converged), trajopt.report(sol)
    if make is _departure:  # ... and so is the departure wedge, at its one node (t = 0.1 s)
        on = np.asarray(trajopt.departure_window(pr, N))
        assert on.sum() == 1
        g = np.asarray(trajopt.path_constraints(sol.x, pr))[on]
        assert np.abs(g).max() <= 1e-8
    res = ipopt.solve_ipopt(pr, N)
    assert res["success"], res["return_status"]
    assert res["x"].shape == (N, 4) and res["u"].shape == (N, 1)
    assert res["objective"] == pytest.approx(float(sol.objective), rel=1e-6)
    np.testing.assert_allclose(res["x"], np.asarray(sol.x), atol=1e-5)
    np.testing.assert_allclose(res["u"], np.asarray(sol.u), atol=1e-4)
    for key in ("max_defect", "max_boundary", "max_bound_violation", "max_path_violation"):
        assert res[key] <= 1e-9, (key, res[key])
    assert res["seconds"] > 0 and res["iterations"] > 0


@needs_casadi
def test_one_build_serves_other_robots_and_starts():
    pr = _paper()
    first = ipopt.solve_ipopt(pr, N)  # built here or by an earlier test
    heavier = pr.params._replace(mass=pr.params.mass * 1.1)
    other = pr._replace(params=heavier, x0=pr.x0.at[0].add(0.1))
    res = ipopt.solve_ipopt(other, N)
    assert res["build_seconds"] == 0.0 and res["success"], res["return_status"]
    assert abs(res["objective"] - first["objective"]) > 1e-3 * first["objective"]


@needs_casadi
def test_infeasible_problem_is_reported_as_not_solved():
    # |u| <= 0.05 N m cannot swing the robot to the next bar in 0.8 s.
    weak = _paper()._replace(u_max=jnp.asarray(0.05), u_min=jnp.asarray(-0.05))
    res = ipopt.solve_ipopt(weak, N, max_iter=200)
    assert not res["success"], res["return_status"]
    assert res["return_status"] != "Solve_Succeeded"
    assert max(res["max_defect"], res["max_boundary"]) > 1e-3


def test_missing_casadi_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi raises ImportError
    monkeypatch.setattr(ipopt, "_SOLVERS", {})  # nothing built yet
    with pytest.raises(ImportError, match=r"pip install 'brachx\[bench\]'"):
        ipopt.solve_ipopt(_paper(), N)


def test_parameter_vector_rejects_a_batch():
    batch = jax.tree.map(lambda a: jnp.stack([a, a]), _paper())
    with pytest.raises(ValueError, match="one robot"):
        ipopt.parameter_vector(batch)
