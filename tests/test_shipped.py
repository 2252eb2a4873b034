"""The shipped artefacts do what the README says they do (``pytest -k shipped`` runs these).

Each test measures: a broken or untrained artefact fails it.

* ``brachx/data/nominal_reference.npz``: the shipped plan is the optimum of its own problem
  (re-solved from the straight line, the same J);
* ``brachx/data/experts.npz``: the documented set (1024 robots drawn by its own config, all
  converged, spread over the paper's ranges, tracked within the documented hand error), and
  its stored plans are optima (three re-solved);
* ``checkpoints/grasp_net``: holds the robot on 32 scenarios drawn from a key the grasp job
  never used, like the teacher;
* ``checkpoints/gail``: swings the full model in MJX (tests/eval/test_table1.py, which
  needs the compiled full-model rollout that its Table 1 test pays for anyway);
* ``checkpoints/gail_course``: reads the next bar: in its training model it brings the hand
  onto bars of course swings it never saw, where the row policy (which reads no bar) stays
  centimetres off.
"""

from __future__ import annotations

import dataclasses
import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from brachx import trajopt
from brachx.control.pd import NOMINAL_REFERENCE
from brachx.datasets import experts, grasp_data
from brachx.learn import grasp_net
from brachx.robot.config import default_robot
from brachx.robot.perturb import (
    PAPER_RANGES,
    perturbed_robot,
    sample_perturbations,
    start_angles,
)
from brachx.utils.paths import REPO_ROOT

EXPERTS_RESOLVED = (0, 511, 1023)  # experts re-solved next to the nominal plan


@pytest.fixture(scope="module")
def shipped_experts():
    return np.load(experts.SHIPPED_EXPERTS)


@pytest.fixture(scope="module")
def drawn(shipped_experts):
    """The experts job's settings as the set records them, and the perturbations they draw."""
    cfg = json.loads(str(shipped_experts["config_json"]))
    names = {f.name for f in dataclasses.fields(experts.ExpertSettings)}
    settings = experts.ExpertSettings(**{k: v for k, v in cfg.items() if k in names})
    pert = sample_perturbations(
        jax.random.key(settings.seed), settings.num_experts, settings.ranges
    )
    return settings, pert


@pytest.fixture(scope="module")
def resolved(float64_module, drawn):
    """The shipped nominal problem solved again from the straight line, and three shipped
    experts' problems rebuilt from the set's config and solved again as the experts job
    solves them (warm-started from the nominal plan): (problems, nominal solution, experts'
    solutions, the nominal file's arrays)."""
    problem, nominal = trajopt.load_solution(NOMINAL_REFERENCE)
    s, pert = drawn
    probs = []
    for i in EXPERTS_RESOLVED:
        robot = perturbed_robot(default_robot(), pert, i)
        probs.append(
            trajopt.swing_problem(
                robot, start_angles(robot, pert.angle_offset[i]), s.horizon,
                s.torque_limit or None, hand_b=s.hand_b,
            )
        )  # fmt: skip
    options = trajopt.SolverOptions(num_nodes=int(nominal["N"]), max_iterations=s.max_iterations)
    sol = trajopt.single_solver(options)(problem)
    warm = trajopt.batch_solver_warm(options)(trajopt.stack_problems(probs), sol.x, sol.u)
    return probs, sol, warm, nominal


def test_shipped_nominal_plan_is_the_optimum_of_its_problem(resolved):
    _, sol, _, nominal = resolved
    assert bool(nominal["converged"]) and float(nominal["max_defect"]) <= 1e-8
    assert bool(sol.converged), trajopt.report(sol)
    j, j_file = float(sol.objective), float(nominal["objective"])
    assert abs(j - j_file) <= 1e-6 * j_file, (j, j_file)
    np.testing.assert_allclose(np.asarray(sol.x), nominal["x"], atol=1e-4)


def test_shipped_experts_are_the_documented_set(shipped_experts, drawn):
    z = shipped_experts
    settings, pert = drawn
    doc = (REPO_ROOT / "docs" / "gail.md").read_text()
    k = int(re.search(r"The\s+experts job: (\d+) of (\d+) converged", doc).group(2))
    assert k == 1024 and settings.num_experts == k  # what docs/gail.md says was shipped
    n = z["converged"].shape[0]
    assert n == k and z["states"].shape == (k, 401, 5) and z["torques"].shape == (k, 400, 1)
    assert z["converged"].all() and float(z["max_defect"].max()) <= 1e-8
    # The robots are the ones the config's seed draws, spread over the paper's ranges.
    ranges = settings.ranges
    assert ranges == PAPER_RANGES
    np.testing.assert_allclose(z["mass_scale"], pert.mass_scale, rtol=1e-12)
    np.testing.assert_allclose(z["length_offset"], pert.length_offset, atol=1e-12)
    np.testing.assert_allclose(z["angle_offset"], pert.angle_offset, atol=1e-12)
    for name, r in (("mass_scale", ranges.mass), ("length_offset", ranges.length)):
        centred = z[name] - (1.0 if name == "mass_scale" else 0.0)
        assert np.all(np.abs(centred) <= r) and np.all(np.abs(centred).max(axis=0) > 0.95 * r)
    ang = np.degrees(z["angle_offset"])
    assert np.all(np.abs(ang) <= ranges.angle_deg) and np.all(np.std(ang, axis=0) > 5.0)
    # PD tracks every plan onto the next bar (docs/gail.md: median 2.56 cm, max 4.64 cm).
    he = z["hand_error"]
    assert np.median(he) < 0.03 and he.max() < 0.05
    assert np.all(np.abs(z["torques"]) <= default_robot().elbow_torque_limit + 1e-5)
    assert np.std(z["torques"][:, :, 0], axis=0).max() > 0.5  # different robots, different plans


def test_shipped_experts_store_optimal_plans(resolved, shipped_experts):
    """A stored plan is feasible for the problem rebuilt from the set's config, with the
    stored J, and solving that problem again as the job does gives the same J.  (From the
    straight line, expert 511 converges to another local optimum, J 0.8 % higher.)"""
    probs, _, warm, _ = resolved
    z = shipped_experts
    for j, i in enumerate(EXPERTS_RESOLVED):
        x, u = jnp.asarray(z["x_opt"][i]), jnp.asarray(z["u_opt"][i])
        assert float(jnp.max(jnp.abs(trajopt.defects(x, u, probs[j])))) <= 1e-8
        stored = float(z["objective"][i])
        assert float(trajopt.objective(x, u, probs[j])) == pytest.approx(stored, rel=1e-12)
        assert bool(warm.converged[j]), (i, trajopt.report(jax.tree.map(lambda a, j=j: a[j], warm)))
        got = float(warm.objective[j])
        assert abs(got - stored) <= 1e-6 * stored, (i, got, stored)
        np.testing.assert_allclose(np.asarray(warm.x[j]), z["x_opt"][i], atol=1e-4)


def test_shipped_grasp_regressor_holds_scenarios_it_never_saw():
    """32 scenarios from a key the grasp job never split (it uses key(seed) split in three):
    the regressor holds at least 29 (measured: 32; at its documented held-out rate, 96.9 %,
    fewer than 29 has probability 1.7 %), and no more than one fewer than the teacher.
    With zeroed weights the regressor commands no torque and holds none (measured on the
    first 16: 0)."""
    net = grasp_net.load_grasp_net(grasp_net.SHIPPED)
    sc = grasp_data.sample_scenarios(jax.random.key(2026), 32, grasp_data.ScenarioRanges())
    learned = grasp_data.run_scenarios(sc, grasp_net.controller(net))
    teacher = grasp_data.run_scenarios(sc, grasp_data.teacher(net.torque_limit))
    k, k_teacher = int(learned.success.sum()), int(teacher.success.sum())
    assert k >= 29 and k >= k_teacher - 1, (k, k_teacher, learned.slip)
    assert learned.finite.all() and learned.contact[learned.success].all()
    assert np.median(learned.slip) < 0.005


def test_shipped_course_policy_reaches_bars_of_course_swings_it_never_saw():
    """128 swings on 32 robots, each on a swing of a course of the default distribution drawn
    with a seed no job used (777), in the training model: the conditioned policy catches all
    of them (measured: 128 of 128, median closest 4.0 mm, 96.9 % within 3 cm); the shipped
    row policy, the same network without the bar inputs, catches most within the 10 cm
    trigger but stays a median 4.4 cm off (25.8 % within 3 cm)."""
    from brachx.learn import gail
    from brachx.robot.course import CourseSpec

    s = gail.Settings(pool_size=32)
    pool = gail.build_pool(s, seed=777, swings=CourseSpec())
    course = gail.load_policy(REPO_ROOT / "checkpoints" / "gail_course")
    assert course.context[-2:] == ("bar_dx", "bar_dz")
    got = gail.evaluate(course, pool, s, 128, jax.random.key(99))
    row_policy = gail.load_policy(REPO_ROOT / "checkpoints" / "gail")
    row = gail.evaluate(row_policy, pool, s, 128, jax.random.key(99))
    assert got["success"] >= 0.95 and got["within_3cm"] >= 0.75, got
    assert got["min_dist_median"] < 0.01 and row["min_dist_median"] > 0.02, (got, row)
